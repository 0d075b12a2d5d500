"""Sampled-data closed-loop simulation of an inner-loop controller on a torch plant (docs/paper_notes.md §2.2).

At each sample t_k the controller computes τ_k (and the adaptive-law input); τ_k is held over
[t_k, t_k + dt) while the plant is advanced by one RK4 step with the force f taken at the RK4
stage times; then Ŵ takes one Euler step (``controller.adapt(diag, dt)``). A continuous RK4 of
the whole closed loop (controller re-evaluated at every stage, Ŵ and the low-frequency filter
state Ŵ_f integrated by RK4 as well, with the rate ``adapt`` steps: ``adapt_rate``, the same law
and the same adaptation gate) is the cross-check (:func:`rollout_continuous`).

Everything is differentiable (no in-place updates of the state), so gradients flow from the
recorded errors back to gains, network parameters and initial states.

Shapes: ``q0, qd0: (B, n)`` (any leading batch dims, or ``(n,)``); recorded series
``(T, B, n)`` at the sample times t_k = k dt, k = 0 … T−1; final state ``(B, n)``.

``reference(t) -> (q_r, q̇_r, q̈_r)`` and ``force(t) -> f`` must accept a tensor ``t`` of any
shape ``(...)`` and return ``(..., n)`` / ``(..., m)`` (broadcasting against the batch): the loop
tabulates them for all sample and half-sample times in one call.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, Optional, Protocol

import torch

__all__ = [
    "Plant",
    "PaperReference",
    "PaperForce",
    "RolloutResult",
    "rollout",
    "rollout_continuous",
    "rk4_step",
    "summarize",
]


class Plant(Protocol):
    """What :func:`rollout`, :func:`rollout_continuous` and :func:`rk4_step` need of a robot (structural type).

    Any object with ``n_dof`` (number of joints n) and ``forward_dynamics(q, qd, tau, f=None) -> q̈``
    qualifies, e.g. :class:`~torch_hri.robots.two_link.TwoLinkArm`: q, qd, tau: (..., n) in rad, rad/s,
    N·m; f: (..., 2) the tip force [N] entering as Jᵀf (eq. 1), or None for no force.
    """

    n_dof: int

    def forward_dynamics(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor,
                         f: Optional[torch.Tensor] = None) -> torch.Tensor:
        """q̈: (..., n)."""
        ...


class PaperReference:
    """Sec. 4.1 reference q_r = [0.1 sin t + 0.5 cos t, 0.1 cos t + 0.5 sin t]; q̈_r = −q_r.

    ``__call__(t) -> (q_r, q̇_r, q̈_r)``, each (..., 2) for a float t or a tensor t of shape (...,).
    """

    n_dof = 2

    def __init__(self, dtype: torch.dtype = torch.float64, device=None) -> None:
        self.dtype, self.device = dtype, device

    def __call__(self, t) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        t = torch.as_tensor(t, dtype=self.dtype, device=self.device)
        s, c = torch.sin(t), torch.cos(t)
        q_r = torch.stack((0.1 * s + 0.5 * c, 0.1 * c + 0.5 * s), -1)
        qd_r = torch.stack((0.1 * c - 0.5 * s, -0.1 * s + 0.5 * c), -1)
        return q_r, qd_r, -q_r


class PaperForce:
    """Sec. 4.1 tip force f(t) = a ⊙ [sin t + 1, cos t + 0.5] N with amplitude a (scalar or (B, 1))."""

    def __init__(self, amplitude: float | torch.Tensor = 1.0, dtype: torch.dtype = torch.float64, device=None) -> None:
        self.amplitude = torch.as_tensor(amplitude, dtype=dtype, device=device)
        self.dtype, self.device = dtype, device

    def __call__(self, t) -> torch.Tensor:
        t = torch.as_tensor(t, dtype=self.dtype, device=self.device)
        return self.amplitude * torch.stack((torch.sin(t) + 1.0, torch.cos(t) + 0.5), -1)


@dataclasses.dataclass
class RolloutResult:
    """Recorded closed-loop series (sample times) and per-robot summaries.

    Series (every ``record_every``-th sample): ``t: (T,)``, ``q, qd, q_r, z1, z2, tau, nn_out:
    (T, B, n)``, ``margin, V1: (T, B)``, ``w_norm, s_norm: (T, B)`` (zeros without a network).
    Summaries over *all* samples: ``min_margin: (B,)`` [rad], ``bounds_held: (B,)`` bool (inside
    at every sample and at the final state), ``finite: (B,)`` bool, ``peak_torque: (B, n)``.
    """

    t: torch.Tensor
    q: torch.Tensor
    qd: torch.Tensor
    q_r: torch.Tensor
    z1: torch.Tensor
    z2: torch.Tensor
    tau: torch.Tensor
    nn_out: torch.Tensor
    margin: torch.Tensor
    V1: torch.Tensor
    w_norm: torch.Tensor
    s_norm: torch.Tensor
    q_final: torch.Tensor
    qd_final: torch.Tensor
    min_margin: torch.Tensor
    bounds_held: torch.Tensor
    finite: torch.Tensor
    peak_torque: torch.Tensor
    dt: float
    t_final: float


def rk4_step(plant: Plant, q, qd, tau, f0, fh, f1, dt: float):
    """One RK4 step of q̈ = plant(q, q̇, τ, f) with τ held; f0, fh, f1 = f(t), f(t + dt/2), f(t + dt)."""
    a1 = plant.forward_dynamics(q, qd, tau, f0)
    q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
    a2 = plant.forward_dynamics(q2, v2, tau, fh)
    q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
    a3 = plant.forward_dynamics(q3, v3, tau, fh)
    q4, v4 = q + dt * v3, qd + dt * a3
    a4 = plant.forward_dynamics(q4, v4, tau, f1)
    q_new = q + (dt / 6.0) * (qd + 2 * v2 + 2 * v3 + v4)
    qd_new = qd + (dt / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
    return q_new, qd_new


def _num_steps(dt: float, t_final: float) -> int:
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"sim.dt: must be > 0, got {dt}")
    if not (t_final > 0 and math.isfinite(t_final)):
        raise ValueError(f"sim.t_final: must be > 0, got {t_final}")
    n = int(round(t_final / dt))
    if n < 1:
        raise ValueError(f"sim.t_final / sim.dt: need at least one step, got t_final={t_final}, dt={dt}")
    return n


def _initial(controller, q0, qd0, reference, force, reset: bool = True):
    t0 = torch.zeros((), dtype=q0.dtype, device=q0.device)  # keeps the reference on q0's device
    q_r, qd_r, qdd_r = reference(t0)
    f = force(t0)
    batch = torch.broadcast_shapes(q0.shape, qd0.shape)[:-1]
    q0, qd0 = q0.expand(batch + q0.shape[-1:]), qd0.expand(batch + qd0.shape[-1:])
    # Validate once on the initial state (shapes, dtype, NaN, inside the barrier) before anything
    # is reset; the per-step checks are then switched off. Per-robot weights of another batch (a
    # previous run's) are checked as the reset that follows will shape them, and put back on an error.
    args = (q0, qd0, q_r.expand_as(q0), qd_r.expand_as(q0), qdd_r.expand_as(q0), f.expand(batch + f.shape[-1:]))
    stale = [c for c in controller.compensators() if tuple(c.W.shape[:-3]) not in ((), tuple(batch))] if reset else []
    saved = [(c, c.W, c.W_f) for c in stale]
    for c in stale:
        c.reset(list(batch))
    try:
        controller.check_inputs(*args)
    except BaseException:
        for c, W, W_f in saved:
            c.W, c.W_f = W, W_f
        raise
    return q0, qd0, batch


def _network(controller):
    """The controller's one RBF network, or None (the rollouts integrate a single Ŵ)."""
    comps = controller.compensators()
    if len(comps) > 1:
        raise ValueError(f"controller: the rollout integrates one network's Ŵ, {type(controller).__name__} has {len(comps)}")
    return comps[0] if comps else None


def _adaptive_law(controller, comp):
    """The (sub)module whose ``adapt`` steps ``comp`` and whose ``adapt_rate`` gives that step's rate: the
    controller itself or, under a wrapper (``GravityCompensated`` …), its inner controller. None when no
    module adapts ``comp`` (a frozen network, a residual that ``adapt`` leaves alone): Ŵ is then held."""
    if comp is None or not comp.adapt_enabled:
        return None
    for m in controller.modules():
        if getattr(m, "compensator", None) is comp and callable(getattr(m, "adapt_rate", None)):
            return m
    return None


def rollout(plant: Plant, controller, reference: Callable, force: Callable, q0: torch.Tensor, qd0: torch.Tensor,
            dt: float = 1e-3, t_final: float = 20.0, record_every: int = 1, reset: bool = True,
            progress: bool = False, desc: str = "rollout", barrier=None) -> RolloutResult:
    """Sampled-data closed loop (zero-order-held τ, RK4 plant, Euler Ŵ) from (q0, qd0).

    Raises ValueError before anything changes if the initial state is outside the barrier or
    inputs are malformed. Samples where the state has left the barrier are flagged in
    ``bounds_held``, never clipped. ``barrier``: the constraint set to judge a controller by when it
    reports no margin of its own (a law without a barrier, e.g. a plugin's), so that every controller
    of a comparison is held to the same bounds; a controller's own margin is used when it has one.
    """
    n_steps = _num_steps(dt, t_final)
    if record_every < 1:
        raise ValueError(f"record_every: must be >= 1, got {record_every}")
    q, qd, batch = _initial(controller, q0, qd0, reference, force, reset)
    if reset:
        controller.reset(batch)
    comp = _network(controller)
    validate = controller.validate
    controller.validate = False
    rec: Dict[str, list] = {k: [] for k in ("t", "q", "qd", "q_r", "z1", "z2", "tau", "nn_out", "margin", "V1",
                                             "w_norm", "s_norm")}
    min_margin = torch.full(batch, float("inf"), dtype=q.dtype, device=q.device)
    held = torch.ones(batch, dtype=torch.bool, device=q.device)
    finite = torch.ones(batch, dtype=torch.bool, device=q.device)
    peak = torch.zeros(batch + (q.shape[-1],), dtype=q.dtype, device=q.device)
    # Reference and force tabulated in one vectorised call each: per-step calls on scalars cost
    # more than the control law. Times are shaped (K, 1, ..., 1) to broadcast against the batch.
    tk = torch.arange(n_steps + 1, dtype=q.dtype, device=q.device) * dt
    tshape = (-1,) + (1,) * len(batch)
    R_q, R_qd, R_qdd = reference(tk.reshape(tshape))
    F_k = force(tk.reshape(tshape))
    F_h = force((tk[:-1] + 0.5 * dt).reshape(tshape))
    steps = range(n_steps)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc=desc, leave=False, mininterval=0.5)
    try:
        for k in steps:
            t = k * dt
            q_r, qd_r, qdd_r, f = R_q[k], R_qd[k], R_qdd[k], F_k[k]
            tau, diag = controller(q, qd, q_r, qd_r, qdd_r, f)
            margin, inside = diag.margin, diag.inside
            if (margin is None or inside is None) and barrier is not None:
                margin, inside = barrier.margin(q - q_r, q_r), barrier.inside(q - q_r, q_r)
            if margin is not None and inside is not None:
                margin = margin.expand(batch)
                # torch.minimum propagates NaN, so a diverged robot ends with NaN margin: flagged below.
                min_margin = torch.minimum(min_margin, margin.detach())
                held = held & inside.expand(batch)
            finite = finite & torch.isfinite(tau).all(-1) & torch.isfinite(q).all(-1)
            peak = torch.maximum(peak, tau.detach().abs())
            if k % record_every == 0:
                rec["t"].append(t)
                rec["q"].append(q)
                rec["qd"].append(qd)
                rec["q_r"].append(q_r.expand_as(q))
                rec["z1"].append(diag.z1)
                rec["z2"].append(diag.z2)
                rec["tau"].append(tau)
                rec["nn_out"].append(diag.nn_out.expand_as(q))
                zero = torch.zeros(batch, dtype=q.dtype, device=q.device)
                rec["margin"].append(zero if margin is None else margin)
                rec["V1"].append(zero if diag.V1 is None else diag.V1.expand(batch))
                rec["w_norm"].append(zero if comp is None else comp.weight_norm().expand_as(zero).detach())
                S = diag.S
                rec["s_norm"].append(zero if S is None else S.detach().flatten(-2).norm(dim=-1).expand(batch))
            q, qd = rk4_step(plant, q, qd, tau, f, F_h[k], F_k[k + 1], dt)
            controller.adapt(diag, dt)
    finally:
        controller.validate = validate
    # the final state must be inside too (a violation in the last step would otherwise be missed)
    judge = getattr(controller, "barrier", None)
    judge = barrier if judge is None else judge
    if judge is not None:
        q_r = R_q[n_steps]
        held = held & judge.inside(q - q_r, q_r).expand(batch)
        min_margin = torch.minimum(min_margin, judge.margin(q - q_r, q_r).detach().expand(batch))
    finite = finite & torch.isfinite(q).all(-1) & torch.isfinite(qd).all(-1)
    held = held & finite & ~torch.isnan(min_margin)
    out = {k: (torch.tensor(v, dtype=q.dtype) if k == "t" else torch.stack(v)) for k, v in rec.items()}
    return RolloutResult(**out, q_final=q, qd_final=qd, min_margin=min_margin, bounds_held=held, finite=finite,
                         peak_torque=peak, dt=dt, t_final=n_steps * dt)


def rollout_continuous(plant: Plant, controller, reference: Callable, force: Callable, q0: torch.Tensor,
                       qd0: torch.Tensor, dt: float = 1e-3, t_final: float = 20.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Continuous closed loop by RK4 on (q, q̇, Ŵ, Ŵ_f), the controller evaluated at every stage.

    The weights follow ``controller.adapt_rate(diag, Ŵ, Ŵ_f)``: the rate whose Euler step is
    ``controller.adapt`` (the network's complete law, low-frequency term included, through the
    controller's adaptation gate, e.g. ``BoundedABLFController(freeze_above=…)``), so this and
    :func:`rollout` integrate the same closed loop and agree to O(dt). Ŵ_f is carried only for a
    low-frequency network. Without an adapting network Ŵ is held.

    Returns (t: (T+1,), q: (T+1, B, n), z1: (T+1, B, n)); afterwards the network holds the final
    Ŵ (and Ŵ_f). The cross-check of :func:`rollout`.
    """
    n_steps = _num_steps(dt, t_final)
    q, qd, batch = _initial(controller, q0, qd0, reference, force)
    controller.reset(batch)
    comp = _network(controller)
    law = _adaptive_law(controller, comp)
    W = comp.W if comp is not None else None
    W_f = comp.W_f if law is not None and comp.low_frequency else None
    validate = controller.validate
    controller.validate = False

    def deriv(t, q, qd, W, W_f):
        q_r, qd_r, qdd_r = reference(t)
        if comp is not None:
            comp.W = W
        tau, diag = controller(q, qd, q_r, qd_r, qdd_r, force(t))
        qdd = plant.forward_dynamics(q, qd, tau, force(t))
        rate = law.adapt_rate(diag, W, W_f) if law is not None else None
        return qd, qdd, rate, diag.z1

    def axpy(X, h, r, part: int):
        return X if r is None or r[part] is None else X + h * r[part]

    ts, qs, z1s = [0.0], [q], []
    try:
        for k in range(n_steps):
            t = k * dt
            v1, a1, r1, z1 = deriv(t, q, qd, W, W_f)
            if k == 0:
                z1s.append(z1)
            v2, a2, r2, _ = deriv(t + dt / 2, q + dt / 2 * v1, qd + dt / 2 * a1, axpy(W, dt / 2, r1, 0),
                                  axpy(W_f, dt / 2, r1, 1))
            v3, a3, r3, _ = deriv(t + dt / 2, q + dt / 2 * v2, qd + dt / 2 * a2, axpy(W, dt / 2, r2, 0),
                                  axpy(W_f, dt / 2, r2, 1))
            v4, a4, r4, _ = deriv(t + dt, q + dt * v3, qd + dt * a3, axpy(W, dt, r3, 0), axpy(W_f, dt, r3, 1))
            q = q + dt / 6 * (v1 + 2 * v2 + 2 * v3 + v4)
            qd = qd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            if law is not None:
                W = W + dt / 6 * (r1.W + 2 * r2.W + 2 * r3.W + r4.W)
                if W_f is not None:
                    W_f = W_f + dt / 6 * (r1.W_f + 2 * r2.W_f + 2 * r3.W_f + r4.W_f)
            ts.append((k + 1) * dt)
            qs.append(q)
            z1s.append(q - reference((k + 1) * dt)[0])
    finally:
        controller.validate = validate
        if comp is not None:
            comp.W = W
            if W_f is not None:
                comp.W_f = W_f
    return torch.tensor(ts, dtype=q.dtype), torch.stack(qs), torch.stack(z1s)


def summarize(res: RolloutResult) -> Dict[str, torch.Tensor]:
    """The benchmark metrics per robot: per-joint (B, n) ``mean_abs_z1, rms_z1, max_abs_z1,
    mean_abs_z1_late`` (t ∈ [t_final/2, t_final]), ``peak_torque, nn_output_rms`` (B, n) and
    ``min_margin`` (B,) [rad], ``bounds_held`` (B,) bool, plus ``tau_rms`` (B, n) and
    ``nn_output_hf_rms`` (B, n): the RMS of the network torque's content above 5 Hz over the whole
    run (:func:`torch_hri.sim.libfranka.high_frequency_rms` on the recorded samples)."""
    from .libfranka import high_frequency_rms

    z1 = res.z1.detach()
    dt_rec = float(res.t[1] - res.t[0]) if res.t.shape[0] > 1 else res.dt
    late = res.t >= 0.5 * res.t_final - 1e-12
    a = z1.abs()
    return {
        "mean_abs_z1": a.mean(0),
        "rms_z1": z1.pow(2).mean(0).sqrt(),
        "max_abs_z1": a.amax(0),
        "mean_abs_z1_late": a[late].mean(0),
        "min_margin": res.min_margin,
        "bounds_held": res.bounds_held,
        "peak_torque": res.peak_torque,
        "nn_output_rms": res.nn_out.detach().pow(2).mean(0).sqrt(),
        "tau_rms": res.tau.detach().pow(2).mean(0).sqrt(),
        "nn_output_hf_rms": high_frequency_rms(res.nn_out.detach(), dt_rec, 5.0).to(z1.dtype),
    }
