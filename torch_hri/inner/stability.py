"""The arm's own linearised, sampled closed loop at rest at home, and its spectral radius.

The per-joint rules of :mod:`torch_hri.inner.defaults` size every joint's gains on its own inertia
m_i = M(q_h)_ii, as if the joints were decoupled. The off-diagonal terms of M can make the coupled
loop unstable although every decoupled joint loop is stable (MuJoCo Menagerie's Kinova Gen3: no
armature, a 2 ms step, light wrist links). This module builds the discrete-time loop of the whole arm
and says whether it is stable; :func:`stable_gains` scales derived gains until it is.

Plant, linearised about rest at q_h (gravity compensated exactly, e = q − q_h)::

    M ë + D_v ė = u               M = M(q_h) (n, n), armature included (robot.mass_matrix);
                                  D_v = diag(joint damping), MuJoCo's dof_damping (robot.damping), or 0

held over each sample (zero-order hold) and discretised exactly, x = [e; ė]::

    x_{k+1} = A_d x_k + B_d u_k,   [[A_d, B_d], [0, I]] = expm([[A_c, B_c], [0, 0]] · dt),
    A_c = [[0, I], [0, −M⁻¹ D_v]],  B_c = [[0], [M⁻¹]]

Controller, linearised on the sampled measurements (e_k, ė_k) as an equivalent PD (:func:`equivalent_pd`)::

    τ_k = −K_p e_k − K_d ė_k − K_I ι_k,   ι_{k+1} = ι_k + dt · e_k       (ι, K_I: the PID's integral only)

Command path, as :mod:`torch_hri.sim.sensing` builds it (libfranka's low-pass, then the delay)::

    f_k = f_{k−1} + a (τ_k − f_{k−1}),  a = lowpass_gain(dt, f_c)       (a = 1 without the filter)
    u_k = f_{k−d}                        d = delay_steps (1 with ``sensing.command_delay``)

State vector (N = (2 + i + max(d, 1)) n, i = 1 with K_I, else 0) and the loop ``s_{k+1} = A s_k``::

    s_k = [e_k, ė_k, (ι_k), f_{k−1}, f_{k−2}, …, f_{k−max(d,1)}]

A (N, N) is :func:`closed_loop_matrix`; the loop is exponentially stable about home iff its spectral
radius ρ(A) = max |eig(A)| < 1 (:func:`spectral_radius`), and a perturbation decays as ρ^k.

Left out: the rate limiter (1 N·m per 1 ms sample: inactive for the small perturbations a
linearisation is about), the torque clip and the velocity guard (inactive at rest), sensor noise and
quantisation, the network (weights zero, as at the start of a run: neither its output nor its adaptive
law, whose learning loop can still destabilise a loop this check passes), the Coriolis terms
(quadratic in q̇), ``sensing.dq_source: difference`` / ``dq_cutoff_hz`` (the check assumes the
measured q̇, the default), MuJoCo's own integrator (its implicit-Euler step, not an exact hold), and the
outer loop: in the double-loop demo the admittance closes a second loop through the measured force, and
with the joint-torque estimate that loop amplifies a 1e-12 N·m perturbation about tenfold every 20 ms
until an encoder quantum bounds it (measured on the default demo); this check says nothing about it.

Shapes: M (n, n); per-joint gains (n,) or full (n, n) matrices; float64 throughout.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping, Optional

import torch

from ..sim.libfranka import lowpass_gain

__all__ = ["DECAY_MIN", "MASS_MARGIN", "CONTROLLER_KEYS", "rho_max_for", "closed_loop_matrix", "spectral_radius",
           "loop_spectral_radius", "zoh", "equivalent_pd", "scale_gains", "stable_gains"]

#: 1/s, the slowest decay rate :func:`stable_gains` accepts for any mode: ρ_max = exp(−DECAY_MIN · dt)
DECAY_MIN = 1.0
#: the lighter plant the loop must also be stable on: M scaled by this (the plant's perturbation draws link
#: masses in [0.8, 1.2] by default)
MASS_MARGIN = 0.7

#: the gains of each controller :func:`stable_gains` checks, in the names of the arm config's sections
CONTROLLER_KEYS = {"pd": ("K", "D"), "pid": ("K", "D", "K_I"), "ablf": ("k_i", "K2"), "adaptive_nn": ("k", "K2")}


def _f64(x) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float64)


def _gain_matrix(name: str, g, n: int) -> torch.Tensor:
    """(n, n) from a per-joint (n,) gain (a diagonal) or a full (n, n) matrix."""
    g = _f64(g)
    if g.dim() == 0:
        return g * torch.eye(n, dtype=torch.float64)
    if g.shape == (n,):
        return torch.diag(g)
    if g.shape == (n, n):
        return g
    raise ValueError(f"{name}: expected ({n},) or ({n}, {n}), got {tuple(g.shape)}")


def zoh(M, dt: float, damping=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(A_d (2n, 2n), B_d (2n, n)): the exact zero-order-hold discretisation of M ë + D_v ė = u with
    the state [e; ė] over one sample ``dt`` [s] (module docstring). ``damping``: D_v as (n,) or (n, n)
    (None: 0)."""
    M = _f64(M)
    n = M.shape[-1]
    if M.shape != (n, n):
        raise ValueError(f"M: expected a square (n, n) matrix, got {tuple(M.shape)}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    Minv = torch.linalg.inv(M)
    I, Z = torch.eye(n, dtype=torch.float64), torch.zeros(n, n, dtype=torch.float64)
    Dv = Z if damping is None else _gain_matrix("damping", damping, n)
    big = torch.zeros(3 * n, 3 * n, dtype=torch.float64)
    big[:n, n:2 * n] = I
    big[n:2 * n, n:2 * n] = -Minv @ Dv
    big[n:2 * n, 2 * n:] = Minv
    E = torch.linalg.matrix_exp(big * dt)
    return E[:2 * n, :2 * n], E[:2 * n, 2 * n:]


def closed_loop_matrix(M, K_p, K_d, dt: float, delay_steps: int = 1, cutoff_hz: Optional[float] = 100.0,
                       K_I=None, damping=None) -> torch.Tensor:
    """A (N, N): the sampled closed loop s_{k+1} = A s_k of the module docstring.

    Args:
        M: (n, n) joint-space inertia at the operating point (armature included).
        K_p, K_d: equivalent stiffness and damping, (n,) per joint or (n, n) (:func:`equivalent_pd`).
        dt: sample time = the hold of the plant [s].
        delay_steps: d, whole samples between the controller's torque and the plant (sensing: 1).
        cutoff_hz: f_c of the first-order command low-pass (libfranka's form,
            :func:`~torch_hri.sim.libfranka.lowpass_gain`); None: no filter.
        K_I: (n,) or (n, n) integral gain of a PID (its Euler integral ι_{k+1} = ι_k + dt e_k); None: none.
        damping: D_v (n,) or (n, n) viscous joint damping of the plant; None: 0.

    Returns:
        A: (N, N) float64, N = (2 + [K_I given] + max(d, 1)) n, state layout in the module docstring.
    """
    M = _f64(M)
    n = M.shape[-1]
    if isinstance(delay_steps, bool) or not isinstance(delay_steps, int) or delay_steps < 0:
        raise ValueError(f"delay_steps: must be an integer >= 0, got {delay_steps!r}")
    Ad, Bd = zoh(M, dt, damping)
    a = 1.0 if cutoff_hz is None else lowpass_gain(float(dt), float(cutoff_hz))
    Kp, Kd = _gain_matrix("K_p", K_p, n), _gain_matrix("K_d", K_d, n)
    integ = K_I is not None
    d = delay_steps
    L = max(d, 1)  # filter memory f_{k-1} is kept even without a delay
    ni = n if integ else 0
    N = 2 * n + ni + L * n
    # τ_k = Ktau s_k
    Ktau = torch.zeros(n, N, dtype=torch.float64)
    Ktau[:, :n] = -Kp
    Ktau[:, n:2 * n] = -Kd
    if integ:
        Ktau[:, 2 * n:2 * n + n] = -_gain_matrix("K_I", K_I, n)
    f0 = 2 * n + ni  # where f_{k-1} sits
    I = torch.eye(n, dtype=torch.float64)
    # f_k = (1 − a) f_{k−1} + a τ_k
    Fk = a * Ktau
    Fk[:, f0:f0 + n] += (1.0 - a) * I
    # u_k = f_{k−d}: the newest filter output without a delay, else the oldest slot of the delay line
    U = Fk if d == 0 else torch.zeros(n, N, dtype=torch.float64)
    if d > 0:
        U[:, f0 + (d - 1) * n:f0 + d * n] = I
    A = torch.zeros(N, N, dtype=torch.float64)
    A[:2 * n, :2 * n] = Ad
    A[:2 * n] += Bd @ U
    if integ:
        A[2 * n:2 * n + n, :n] = dt * I
        A[2 * n:2 * n + n, 2 * n:2 * n + n] = I
    A[f0:f0 + n] = Fk
    for j in range(1, L):  # the delay line shifts: slot j holds f_{k−1−j}
        A[f0 + j * n:f0 + (j + 1) * n, f0 + (j - 1) * n:f0 + j * n] = I
    return A


def spectral_radius(A) -> float:
    """ρ(A) = max |λ_i(A)| of a square matrix A (N, N)."""
    return float(torch.linalg.eigvals(_f64(A)).abs().max())


def loop_spectral_radius(M, K_p, K_d, dt: float, delay_steps: int = 1, cutoff_hz: Optional[float] = 100.0,
                         K_I=None, damping=None) -> float:
    """ρ(:func:`closed_loop_matrix` (same arguments))."""
    return spectral_radius(closed_loop_matrix(M, K_p, K_d, dt, delay_steps, cutoff_hz, K_I, damping))


def equivalent_pd(controller: str, gains: Mapping, k_a=None, k_b=None, pinv: str = "damped",
                  p: int = 1) -> tuple[torch.Tensor, torch.Tensor, Optional[torch.Tensor]]:
    """(K_p, K_d, K_I or None), each (n,): the controller's law linearised at rest on the reference
    (e = q − q_r, ė = q̇ − q̇_r small, q̇_r = q̈_r = 0, f = 0, network weights zero; the nominal gravity
    it adds cancels the plant's exactly), τ ≈ −K_p e − K_d ė − K_I ∫e.

    ``controller`` and its ``gains`` (keys of :data:`CONTROLLER_KEYS`, (n,) each):

    - ``"pd"`` (K, D): τ = −K e − D ė, so K_p = K, K_d = D.
    - ``"pid"`` (K, D, K_I): the PD's and K_I (the integral's clamp is inactive near rest).
    - ``"ablf"`` (k_i, K2; also ``"ablf_nn"``, ``"ablf_no_nn"``), eq. 46: α = −T(e),
      T_i = k_i (k_a + e)(k_b − e) e, z2 = ė + T(e), τ = −(z2ᵀ)⁺ (s + cᵀz2) − K2 z2. T'(0) = k_i k_a k_b,
      and the (z2ᵀ)⁺ terms are of second order at the origin for ``pinv`` = damped (z2/(‖z2‖² + ε²) ·
      O(e², e z2)) and vanish for exact (0 while ‖z2‖ ≤ ε), so K_p = K2 k_i k_a k_b, K_d = K2.
      ``substitute`` replaces (z2ᵀ)⁺ cᵀz2 by c = e^{2p−1}/(κ^{2p} − e^{2p}): for p = 1 that adds the
      one-sided slopes 1/k_b² (e > 0) and 1/k_a² (e < 0); we add the larger, 1/min(k_a, k_b)².
      ``k_a``, ``k_b``: (n,) the bounds at the operating point (:func:`~torch_hri.inner.defaults.home_bounds`).
      The bounded virtual control (``t_max``) is linear there too (|T| < t_max).
    - ``"adaptive_nn"`` (k, K2): α = −k e, z2 = ė + k e, τ = −e − K2 z2, so K_p = 1 + K2 k, K_d = K2.
    """
    g = {k: _f64(v) for k, v in gains.items()}
    if controller in ("ablf_nn", "ablf_no_nn"):
        controller = "ablf"
    if controller not in CONTROLLER_KEYS:
        raise ValueError(f"controller: expected one of {tuple(CONTROLLER_KEYS)}, got {controller!r}")
    missing = [k for k in CONTROLLER_KEYS[controller] if k not in g]
    if missing:
        raise ValueError(f"gains: {controller} needs {list(CONTROLLER_KEYS[controller])}, missing {missing}")
    if controller in ("pd", "pid"):
        return g["K"], g["D"], (g["K_I"] if controller == "pid" else None)
    if controller == "adaptive_nn":
        return 1.0 + g["K2"] * g["k"], g["K2"], None
    if k_a is None or k_b is None:
        raise ValueError("k_a, k_b: the ABLF's linearisation needs the barrier bounds at the operating point")
    ka, kb = _f64(k_a), _f64(k_b)
    Kp = g["K2"] * g["k_i"] * ka * kb
    if pinv == "substitute" and p == 1:
        Kp = Kp + 1.0 / torch.minimum(ka, kb) ** 2
    return Kp, g["K2"], None


def scale_gains(controller: str, gains: Mapping, s) -> dict:
    """The gains of ``controller`` with the loop slowed by the time-scale factor c = √s, s in (0, 1] (a float,
    or an (n,) tensor: one factor per joint):
    its stiffness K_p times s and its damping K_d times √s, so every joint keeps its damping ratio
    ζ = K_d / (2 √(K_p m)) and the loop's continuous-time poles move towards the origin by c.

    pd: K·s, D·√s; pid: also K_I·s^{3/2} (the integral's pole follows); ablf: k_i·√s, K2·√s
    (K_p = K2 k_i k_a k_b); adaptive_nn: K2·√s and k such that K_p = 1 + K2 k is × s too (k' = (s (1 + K2 k) − 1) /
    (K2 √s), at least k √s / 2)."""
    if isinstance(s, torch.Tensor):  # one factor per joint, (n,)
        s = s.to(torch.float64)
        c = s.sqrt()
    else:
        c = math.sqrt(s)
    g = {k: _f64(v) for k, v in gains.items()}
    if controller in ("pd", "pid"):
        out = {"K": g["K"] * s, "D": g["D"] * c}
        if controller == "pid":
            out["K_I"] = g["K_I"] * s * c
        return out
    if controller in ("ablf", "ablf_nn", "ablf_no_nn"):
        return {"k_i": g["k_i"] * c, "K2": g["K2"] * c}
    if controller == "adaptive_nn":
        # K_p = 1 + K2 k: the whole stiffness × s (as the ABLF's, so a matched pair stays matched), with K2 × √s,
        # i.e. k' = (s (1 + K2 k) − 1) / (K2 √s); floored at k √s / 2 (comparator_gain's floor) where the 1 alone
        # exceeds the target
        K2s = g["K2"] * c
        k = torch.maximum((s * (1.0 + g["K2"] * g["k"]) - 1.0) / K2s, 0.5 * g["k"] * c)
        return {"k": k, "K2": K2s}
    raise ValueError(f"controller: expected one of {tuple(CONTROLLER_KEYS)}, got {controller!r}")


def _rounded(x: float) -> float:
    return float(f"{x:.6g}")


def rho_max_for(dt: float, decay_min: float = DECAY_MIN) -> float:
    """ρ_max = exp(−decay_min · dt): the spectral radius of a loop whose slowest mode decays e-fold in
    1/decay_min seconds (0.9990 at 1 ms, 0.9980 at 2 ms for the default 1/s)."""
    return math.exp(-decay_min * dt)


def stable_gains(robot, dt: float, gains: Mapping[str, Mapping], *, k_a=None, k_b=None,
                 explicit: Iterable[str] = (), rho_max: Optional[float] = None, mass_margin: float = MASS_MARGIN,
                 delay_steps: int = 1, cutoff_hz: Optional[float] = 100.0, damping: bool = True,
                 pinv: str = "damped", s_min: float = 1e-4, tied: Iterable[Iterable[str]] = ()) -> tuple[dict, dict]:
    """Gains whose linearised loop on ``robot``'s own M(q_h) passes the check below, and what was found.

    The check: ρ ≤ ρ_max on the model's M and on a plant ``mass_margin`` times as heavy (0.7: a plant
    30 % lighter than the model, armature included, beyond the ±20 % link masses the simulated plant
    draws; a lighter arm is the dangerous direction, the same gains acting on less inertia), ρ_max = ``rho_max`` or, when
    None, :func:`rho_max_for` (dt): every mode decays at least e-fold per second. Why these numbers:
    the shipped Panda's derived gains pass unchanged (1 ms, the sensing defaults: ρ = 0.9907 PD,
    0.9977 PID, 0.9969 ABLF, 0.9969 adaptive NN, whose gains match the ABLF's near z1 = 0 (0.9949 with
    the unmatched k = 50); the slowest, the PID's integral, decays at 2.3/s, 2.3 times ρ_max's rate;
    at 0.7 M 0.9914, 0.9968, 0.9956, 0.9956). The slow modes of a sound loop
    sit close to 1 at a 1 kHz sample (e^{−σ dt}), so ρ_max must be too; the margin against the
    lag-driven oscillation that destabilises the per-joint rule on a coupled arm is the lighter plant.

    Args:
        robot: a DynamicModel with ``q_home`` and ``mass_matrix`` (and ``damping`` (n,), used when
            ``damping`` is true: MuJoCo's dof_damping of the file, the least the plant has, since the
            plant's perturbation only adds damping).
        dt: control period [s]; ``delay_steps``, ``cutoff_hz``: the command path (:func:`closed_loop_matrix`).
        gains: ``{name: {key: (n,)}}``; ``name`` is one of :data:`CONTROLLER_KEYS` or ends in
            ``.<one of them>`` (``"tuned.ablf"``); ``pid`` carries the ``pd`` gains it shares.
            ``k_a``, ``k_b`` (n,): the ABLF bounds at home (needed for an ``ablf`` entry).
        explicit: the names whose gains the config set (any of their keys): only checked and
            reported, never scaled (explicit values win).
        pinv: the ABLF's (z2ᵀ)⁺ mode (:func:`equivalent_pd`); s_min: the smallest stiffness factor tried.
        tied: groups of names (not ``pd``/``pid``) that are slowed together: each non-explicit member ends
            with the smallest scale found for the non-explicit members of its group (the ABLF and the
            barrier-free adaptive NN, whose derived gains match near z1 = 0, stay matched: their k_i k_a k_b
            and k, and their K2, all scale by √s). A member scaled further than its own search asked is
            re-checked at that scale; its record says ``"tied"``: the group's names.

    A controller that fails is slowed by :func:`scale_gains` with the largest stiffness factor s ≤ 1 found
    that passes: a geometric scan down from 1 (s ← s/√2) to the first passing s, then bisection between it
    and the failing one before (the check is not monotone over all of (0, 1]: as s → 0 the slowest poles go
    to 1, so a bisection on (0, 1] alone could end on the wrong side). ``pid`` is checked with ``pd``'s
    result (they share ``pd.K``, ``pd.D``: its "scale" is ``pd``'s) and, unless explicit, with K_I scaled by
    ``pd``'s s^{3/2} (:func:`scale_gains`: the integral keeps its place relative to the slowed PD); if it
    still fails, K_I alone is lowered by the same search ("K_I_scale": its total factor).

    Returns:
        (gains, record): ``gains`` the input with the scaled controllers replaced ((n,) float64 tensors);
        ``record[name]`` = {"rho": ρ of the given gains, "rho_light": that on the lighter plant,
        "rho_rule": ρ of the same loop with M replaced by its diagonal (the decoupled joints the per-joint
        rules assume), "scale": s (1: unchanged; the damping-like terms scale by √s), "rho_after",
        "rho_light_after": those of the returned gains, "passed": both ≤ ρ_max, "explicit"}.
    """
    q = robot.q_home.to(torch.float64)
    M = robot.mass_matrix(q).to(torch.float64)
    Mdiag = torch.diag(M.diagonal())
    Dv = getattr(robot, "damping", None) if damping else None
    Dv = None if Dv is None else _f64(Dv)
    rmax = rho_max_for(dt) if rho_max is None else float(rho_max)
    explicit = set(explicit)

    def rho(name: str, g: Mapping, mass: torch.Tensor) -> float:
        Kp, Kd, KI = equivalent_pd(name.rsplit(".", 1)[-1], g, k_a, k_b, pinv)
        return loop_spectral_radius(mass, Kp, Kd, dt, delay_steps, cutoff_hz, KI, Dv)

    def worst(name: str, g: Mapping) -> tuple[float, float]:
        return rho(name, g, M), rho(name, g, M * mass_margin)

    out = {k: dict(v) for k, v in gains.items()}
    record: dict = {}
    scales: dict = {}  # unrounded, for pid
    for name in sorted(gains, key=lambda x: x != "pd"):  # pid needs pd's result
        kind = name.rsplit(".", 1)[-1]
        g = {k: _f64(v) for k, v in out[name].items()}
        fixed = name in explicit
        s, ki_scale = 1.0, 1.0
        r0, r_rule = worst(name, g), rho(name, g, Mdiag)  # the gains as given
        if kind == "pid" and "pd" in record:
            g["K"], g["D"] = _f64(out["pd"]["K"]), _f64(out["pd"]["D"])
            s = scales["pd"]
            if not fixed:
                ki_scale = s ** 1.5
                g["K_I"] = g["K_I"] * ki_scale
        r1 = worst(name, g)
        if max(r1) > rmax and not fixed:
            if kind == "pid":
                KI = g["K_I"]
                t, r1 = _largest_passing_scale(lambda x: worst(name, {**g, "K_I": KI * x}), rmax, s_min)
                g["K_I"], ki_scale = KI * t, ki_scale * t
            else:
                rho_of = lambda x: worst(name, scale_gains(kind, g, x))  # noqa: E731
                s = None
                if kind == "pd" and "pid" in gains and "pid" not in explicit:
                    # pid runs on pd's K and D: pd's per-joint factors must leave pid's loop (K_I x s^1.5) a passing
                    # one too, or no K_I may pass on a joint slowed to the edge of pd's own check; where no such
                    # factors are found, pd alone with one common factor and pid's K_I search, as before
                    KI = _f64(gains["pid"]["K_I"])
                    both = lambda x: tuple(  # noqa: E731
                        max(a, b) for a, b in zip(rho_of(x), worst("pid", scale_gains("pid", {**g, "K_I": KI}, x))))
                    s, _ = _joint_scales(both, rmax, s_min, len(q), common_fallback=False)
                    if s is None:
                        c, _ = _largest_passing_scale(rho_of, rmax, s_min)
                        s = torch.full((len(q),), c, dtype=torch.float64)
                if s is None:
                    s, _ = _joint_scales(rho_of, rmax, s_min, len(q))
                g = scale_gains(kind, g, s)
                r1 = worst(name, g)
        out[name], scales[name] = g, s
        record[name] = {"rho": _rounded(r0[0]), "rho_light": _rounded(r0[1]), "rho_rule": _rounded(r_rule),
                        "scale": _rounded(_smallest(s)), "joint_scale": _joint_list(s, len(q)),
                        "rho_after": _rounded(r1[0]), "rho_light_after": _rounded(r1[1]),
                        "passed": bool(max(r1) <= rmax), "explicit": fixed}
        if kind == "pid":
            record[name]["K_I_scale"] = _rounded(_smallest(ki_scale))
    for group in tied:
        group = [name for name in group if name in gains]
        free = [name for name in group if name not in explicit]
        if not free:
            continue
        n = len(q)
        s = _joint_vector(scales[free[0]], n)
        for name in free[1:]:
            s = torch.minimum(s, _joint_vector(scales[name], n))  # per joint, the smallest factor of the group
        for name in group:
            record[name]["tied"] = list(group)
            if name in explicit or bool(torch.equal(_joint_vector(scales[name], n), s)):
                continue
            kind = name.rsplit(".", 1)[-1]
            if kind in ("pd", "pid"):
                raise ValueError(f"tied: {name!r} cannot be tied (pd and pid share pd's gains)")
            g = scale_gains(kind, {k: _f64(v) for k, v in gains[name].items()}, s)
            r1 = worst(name, g)
            out[name], scales[name] = g, s
            record[name].update(scale=_rounded(_smallest(s)), joint_scale=_joint_list(s, n), rho_after=_rounded(r1[0]),
                                rho_light_after=_rounded(r1[1]), passed=bool(max(r1) <= rmax))
    return out, record


def _joint_vector(s, n: int) -> torch.Tensor:
    return s.to(torch.float64) if isinstance(s, torch.Tensor) else torch.full((n,), float(s), dtype=torch.float64)


def _smallest(s) -> float:
    return float(s.min()) if isinstance(s, torch.Tensor) else float(s)


def _joint_list(s, n: int) -> list[float]:
    return [_rounded(float(v)) for v in _joint_vector(s, n)]


def _joint_scales(rho_of, rho_max: float, s_min: float, n: int, max_rounds: int = 100, common_fallback: bool = True):
    """(s, (ρ, ρ_light)(s)): per-joint stiffness factors s (n,) in [s_min, 1] with max ρ ≤ rho_max, slowing only the
    joints the unstable modes need (:func:`stable_gains`).

    Greedy: from s = 1, each round divides by √2 the one joint's factor whose division lowers max ρ the most, until
    the check passes, so every factor is a power of 1/√2 and the last division leaves some margin (which PID, whose
    K and D are PD's, needs for its integral: gains raised back to the edge left no K_I that passes). On MuJoCo
    Menagerie's Kinova Gen3 the derived PD needs joints 1 and 3 only (× 0.088, × 0.044; one common factor: × 0.070
    on every joint). Where the greedy rounds do not pass within ``max_rounds``, the common factor of
    :func:`_largest_passing_scale` (the same on every joint), as before."""
    s = torch.ones(n, dtype=torch.float64)
    cur = rho_of(s)
    rounds = 0
    while max(cur) > rho_max and rounds < max_rounds:
        best = None
        for j in range(n):
            if s[j] / math.sqrt(2.0) < s_min:
                continue
            t = s.clone()
            t[j] = t[j] / math.sqrt(2.0)
            r = rho_of(t)
            if best is None or max(r) < max(best[0]):
                best = (r, t)
        if best is None:
            break
        cur, s = best
        rounds += 1
    if max(cur) > rho_max:
        if not common_fallback:
            return None, cur
        c, r = _largest_passing_scale(lambda x: rho_of(torch.full((n,), x, dtype=torch.float64)), rho_max, s_min)
        return torch.full((n,), c, dtype=torch.float64), r
    return s, cur


def _largest_passing_scale(rho_of, rho_max: float, s_min: float, iters: int = 40):
    """(s, (ρ, ρ_light)(s)): the largest s in [s_min, 1] found with max ρ ≤ rho_max (see :func:`stable_gains`);
    where none passes, the s of the smallest max ρ seen."""
    hi, s = 1.0, 1.0 / math.sqrt(2.0)
    best = (1.0, rho_of(1.0))
    while s >= s_min:
        r = rho_of(s)
        if max(r) < max(best[1]):
            best = (s, r)
        if max(r) <= rho_max:
            lo, r_lo = s, r
            for _ in range(iters):
                if hi / lo < 1.0 + 1e-4:
                    break
                mid = math.sqrt(lo * hi)
                rm = rho_of(mid)
                if max(rm) <= rho_max:
                    lo, r_lo = mid, rm
                else:
                    hi = mid
            return lo, r_lo
        hi, s = s, s / math.sqrt(2.0)
    return best
