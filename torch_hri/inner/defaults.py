"""Per-joint controller settings derived from the robot model, so a new arm runs without hand tuning.

Every per-joint setting of the tracking controllers has a default computed from the model at its
home pose q_h: the joint inertia m_i = M(q_h)_ii (armature included) and the torque limit τ_i.

- PD + gravity (``pd.K``, ``pd.D``): a stiffness giving the natural frequency ω_K on the joint's own
  inertia, capped so that an error of ``e_sat`` rad alone reaches the torque limit, and critical
  damping (ζ = 1) for that stiffness::

      K_i = min(m_i ω_K², τ_i / e_sat),      D_i = 2 ζ √(K_i m_i)

  (for the Panda this gives K ≈ [580, 580, 580, 580, 80, 80, 67], D ≈ [59, 80, 58, 49, 7, 7, 5];
  franka_ros' example uses K = [600, 600, 600, 600, 250, 150, 50], D = [50, 50, 50, 20, 20, 20, 10]).
- PID (``pid.K_I``): K_I = κ_I K with κ_I = 10 (the best of our Panda sweep, docs/panda.md).
- ABLF / adaptive NN (``ablf.K2``, ``adaptive_nn.K2``): the z2 gain as a fraction of the torque
  limit, K2_i = c_2 τ_i (c_2 = 0.46 s: the Panda's tuned 40 N·m·s/rad on its 87 N·m joints), i.e.
  a velocity error of 1/c_2 ≈ 2.2 rad/s alone saturates the joint; capped at
  K2_i ≤ m_i / (4 τ_lag) so the z2 loop's bandwidth K2_i / m_i stays a quarter of what the loop's
  lag allows. τ_lag = 2.5 dt + 1/(2π f_c) is the lag of a sampled loop with a one-sample command delay
  (1.5 dt of hold and computation, 1 dt of delay) and libfranka's f_c = 100 Hz command filter -- the
  ``sensing`` defaults; 4.1 ms at 1 kHz, 6.6 ms at 500 Hz.
- ``ablf.k_i`` and ``adaptive_nn.k``: one linearised z1 gain per joint, shared by both learned laws so that
  they compare fairly (the same gains near z1 = 0, the same K2 and the same network: the barrier is then
  the only difference). The ABLF virtual control (eq. 35) is α = q̇_r − k_i (k_a + z1)(k_b − z1) z1, so
  near z1 = 0 its gain is k_i k_a k_b, which grows with the square of the joint range (the bounds of eq. 39
  are the distances to the joint limits); the barrier-free comparator's is α = q̇_r − k z1. Both get::

      g_i = min(λ_i, k_z1 · max(1, k_a(q_h) k_b(q_h))),   λ_i = min(λ_1, λ_lag,i),   λ_1 = 200 1/s
      ablf.k_i = g_i / (k_a(q_h) k_b(q_h)),   adaptive_nn.k = max(g_i − 1/K2_i, g_i / 2)


  where λ_lag,i = (φ / τ_lag)² m_i / K2_i, φ = 0.3 rad, keeps the natural frequency of the
  linearised joint loop, ω_i = √(K2_i g_i / m_i), at φ / τ_lag: at most 0.3 rad of phase lost to the
  lag at ω_i. g_i is, per joint, the larger of the two gains these rules gave before they were matched,
  the ABLF's min(λ_i, k_z1 k_a k_b) (k_i ≤ k_z1 = 50, the paper's value) and the comparator's
  min(λ_i, k_z1), so neither law is slowed on any joint except where the lag rule asks for it
  (λ_i < k_z1, possible only for τ_lag above 7.2 ms: K2_i ≤ m_i / (4 τ_lag) gives λ_lag,i ≥ 4φ² / τ_lag),
  and the ABLF's k_i exceeds k_z1 only on a joint with k_a k_b < 1 rad² at home. On the
  Panda and the UR5e every k_a k_b at home exceeds 1, so the ABLF's k_i is what the unmatched rule gave
  (k_i = min(k_z1, λ_i / (k_a k_b))) and the comparator's k rises from k_z1 to the ABLF's gain less 1/K2
  (Panda: g ≈ [200, 147, 196, 105, 140, 149, 104] 1/s). The match holds at home: with the
  time-varying bounds of eq. 39 the ABLF's gain k_i k_a(q_r) k_b(q_r) follows the reference along the
  task (it is largest where q_r is mid-range), the comparator's stays g. The stability check below
  slows the pair by the same factors per joint (s_i: both stiffnesses × s_i, both K2 × √s_i; the comparator's k
  absorbs its unscaled 1, :func:`~torch_hri.inner.stability.scale_gains`), so the match survives it.

  The comparator's law is τ = −z1 − K2 z2 − ..., so its linearised stiffness is 1 + K2 k against the ABLF's
  K2 k_i k_a k_b = K2 g: with k = g − 1/K2 both are K2 g, and both dampings K2 (:func:`comparator_gain`). The 1
  is nothing on the Panda (K2 g ~ 4000 N·m/rad) but not on a light wrist: MuJoCo Menagerie's iiwa 14 has
  K2 = 0.038 on joint 7, K2 g = 2.1, and with k = g the comparator was 50 % stiffer there (its error 14 % below
  the ABLF's over the arm; matched, 9 % above).

  (k_i = 50 gives 100-400 1/s on the Panda's joints; a UR-class ±2π joint gets k_i ≈ 2-5. Without the
  scaling its z1 loop runs at ~2000 1/s, and with the realistic encoder and velocity noise of the
  ``sensing`` section the UR5e leaves the barrier within 0.5 s; at λ_1 = 400 it still does. The lag
  term matters for light joints: MuJoCo Menagerie's iiwa 14, with a 2 ms step and no armature
  (m_7 = 0.001 kg·m²), diverged within 1.3 s without it, and holds with it.)
- ``ablf.continuous_bound`` (rad; only for an arm with continuous joints, hinges without a range):
  the constant barrier bound ±k a continuous joint keeps around its reference, in place of the
  eq. 39 bounds it has no limits for (:func:`derive_continuous_bound`): the median over the limited
  arm joints of the distance from home to the nearer margined limit, min(k_a(q_h), k_b(q_h)), so the
  continuous joint's envelope (and its ABLF gain k_i k_a k_b below) is as wide as its neighbours',
  capped at π (an error beyond π is closer the other way round); √(λ_1 / k_z1) = 2 rad when no
  joint is limited (the bound at which the k_z1-capped ABLF gain k_z1 k² reaches λ_1). In the
  rule for g above k_a = k_b = that bound on a continuous joint.
- ``ablf.k_a``, ``ablf.k_b`` (only used with ``bounds: constant``): +∞, i.e. the distance from the
  reference to the margined joint limits along the task; the default ``bounds: joint_limits``
  (eq. 39) derives the bounds from the joint limits directly.
- ``sim.z1_0``: zeros.

- The network's adaptation gain (``nn.gamma``, a scalar) is scaled per joint by the joint's inertia,
  Γ_i = gamma · min(1, m_i / m_ref), m_ref = 0.1 kg·m² (:func:`adaptation_gain_scale`): a weight
  update changes the joint torque by Γ S Sᵀ z2 per second, which acts on m_i, so the learning loop's
  speed is ∝ Γ / m_i. The factor is 1 on every joint of the Panda (m_i ≥ 0.107) and the UR5e
  (m_i ≥ 0.100); on a wrist without armature (MuJoCo Menagerie's iiwa 14: m_7 = 0.001) the
  unscaled gain made ABLF + NN diverge within 1.1 s while the same ABLF without network held.

The check on the whole arm (:mod:`torch_hri.inner.stability`): the rules above see each joint's own
inertia m_i = M_ii, but the joints are coupled through M's off-diagonal terms; a joint whose neighbours
can turn with it moves less inertia than M_ii (1 / (M⁻¹)_ii, 12 times less on joint 1 of MuJoCo
Menagerie's Kinova Gen3 at home), and gains sized on M_ii can be unstable. The tracking commands and
the demo therefore check every controller's derived gains on the arm's own linearised, sampled loop at
home (M(q_h), the command path's delay and low-pass, a zero-order hold: spectral radius ρ) and slow
down, by a common factor that keeps each joint's damping ratio, the ones whose ρ exceeds ρ_max
(:func:`~torch_hri.inner.stability.stable_gains`; the Gen3's derived PD: ρ = 1.39, the per-joint view
0.96; scaled to stiffness × 0.07). The shipped Panda and UR5e pass unchanged.

Explicit per-joint values in a config always win (the check only reports them); a list of the wrong
length is an error naming the key. The network's input scales come from the task's reference (its joint ranges and peak
velocities, :func:`~torch_hri.inner.builtin_controllers.make_compensator`), so they follow the arm too.
"""

from __future__ import annotations

import dataclasses

import torch

__all__ = ["GainRules", "DerivedGains", "derive_gains", "derive_continuous_bound", "home_bounds", "z1_gain", "comparator_gain",
           "adaptation_gain_scale", "scaled_gamma", "M_REF"]

#: kg·m², the joint inertia at and above which the network adapts with the configured gain
M_REF = 0.1


@dataclasses.dataclass(frozen=True)
class GainRules:
    """The constants of the rules in the module docstring."""

    omega_k: float = 25.0  # rad/s, PD natural frequency on the joint inertia
    e_sat: float = 0.15  # rad, PD error that alone reaches the torque limit
    zeta: float = 1.0  # PD damping ratio
    kappa_i: float = 10.0  # K_I / K
    c2: float = 0.46  # s, K2 / τ_max
    k_z1: float = 50.0  # 1/s, z1 gain (the paper's k_i = 50; z1_gain)
    lambda_1: float = 200.0  # 1/s, largest effective ABLF z1 gain k_i k_a k_b at home
    phase: float = 0.3  # rad, phase the ABLF joint loop may lose to the loop's lag
    filter_hz: float = 100.0  # Hz, the command low-pass assumed in the lag (libfranka's)


@dataclasses.dataclass
class DerivedGains:
    """Per-joint defaults (each ``(n,)`` float64) and the model numbers they came from."""

    K: torch.Tensor
    D: torch.Tensor
    K_I: torch.Tensor
    K2: torch.Tensor
    k: torch.Tensor  # adaptive NN z1 gain: 1 + K2 k = K2 k_i k_a k_b at home (comparator_gain)
    k_i: torch.Tensor  # ABLF z1 gain: k / (k_a k_b) at home
    inertia: torch.Tensor  # m_i = M(q_home)_ii
    torque_limit: torch.Tensor

    def as_lists(self) -> dict[str, list[float]]:
        """The gains as plain lists (for result.json), rounded to 6 significant digits."""
        return {k: [float(f"{v:.6g}") for v in getattr(self, k).tolist()]
                for k in ("K", "D", "K_I", "K2", "k", "k_i", "inertia", "torque_limit")}


def derive_continuous_bound(robot, bound_margin: float = 0.05, rules: GainRules | None = None) -> float:
    """The default ``ablf.continuous_bound`` [rad] of the module docstring for ``robot``: the median over
    its limited joints of min(q_h − (q_min + m), (q_max − m) − q_h), at most π (floored at 1e-3);
    √(λ_1 / k_z1) when no joint is limited."""
    r = rules or GainRules()
    q = robot.q_home.to(torch.float64)
    lo = robot.q_min.to(torch.float64) + bound_margin
    hi = robot.q_max.to(torch.float64) - bound_margin
    limited = torch.isfinite(lo) & torch.isfinite(hi)
    if not bool(limited.any()):
        return float((r.lambda_1 / r.k_z1) ** 0.5)
    dist = torch.minimum(q - lo, hi - q)[limited]
    return float(dist.median().clamp(1e-3, torch.pi))


def derive_gains(robot, dt: float, bound_margin: float = 0.05, rules: GainRules | None = None,
                 continuous_bound: float | None = None) -> DerivedGains:
    """The per-joint defaults of the module docstring for ``robot`` (a ``DynamicModel`` with
    ``q_home``, ``q_min``, ``q_max`` and ``torque_limit``) at the control period ``dt`` [s], with the
    barrier kept ``bound_margin`` rad inside the joint limits; ``continuous_bound`` [rad]: k_a = k_b on
    the joints without limits (±inf, continuous joints; None: :func:`derive_continuous_bound`)."""
    r = rules or GainRules()
    if not dt > 0:
        raise ValueError(f"dt: must be > 0, got {dt}")
    q = robot.q_home.to(torch.float64)
    m = robot.mass_matrix(q).diagonal().to(torch.float64)
    tau = robot.torque_limit.to(torch.float64)
    if not bool(torch.isfinite(tau).all()):
        raise ValueError("robot.torque_limit: every joint needs a finite torque limit to derive gains")
    K = torch.minimum(m * r.omega_k**2, tau / r.e_sat)
    D = 2.0 * r.zeta * torch.sqrt(K * m)
    lag = 2.5 * dt + 1.0 / (2.0 * torch.pi * r.filter_hz)
    K2 = torch.minimum(r.c2 * tau, m / (4.0 * lag))
    ka, kb = home_bounds(robot, bound_margin, continuous_bound, r)
    lam = torch.minimum(torch.full_like(m, r.lambda_1), (r.phase / lag) ** 2 * m / K2)
    g = z1_gain(ka, kb, lam, r.k_z1)  # the linear z1 gain both learned laws share (module docstring)
    # the ABLF's k_i k_a k_b = g at home; where k_a k_b >= 1 that is min(k_z1, λ/(k_a k_b)), formed as such so the
    # gains a run had before the comparator was matched stay the same to the bit
    k_i = torch.where(ka * kb >= 1.0, torch.clamp(lam / (ka * kb), max=r.k_z1), g / (ka * kb))
    k = comparator_gain(g, K2)
    return DerivedGains(K=K, D=D, K_I=r.kappa_i * K, K2=K2, k=k, k_i=k_i, inertia=m, torque_limit=tau)


def comparator_gain(g, K2) -> torch.Tensor:
    """k = max(g − 1/K2, g/2): (n,), the barrier-free comparator's z1 gain whose linearised stiffness 1 + K2 k (its
    −z1 term adds the 1) equals the ABLF's K2 k_i k_a k_b = K2 g (module docstring). ``g``: the shared z1 gain
    (:func:`z1_gain`), ``K2``: the shared z2 gain, both (n,). On a joint with K2 g < 2 N·m/rad the 1 alone is at
    least half the ABLF's stiffness and no positive k matches it; k = g/2 keeps the comparator's α a feedback
    (MuJoCo Menagerie's Unitree Z1, joint 6: K2 g = 0.8)."""
    g = torch.as_tensor(g, dtype=torch.float64)
    K2 = torch.as_tensor(K2, dtype=torch.float64)
    return torch.maximum(g - 1.0 / K2, 0.5 * g)


def z1_gain(k_a, k_b, lam, k_z1: float = GainRules.k_z1) -> torch.Tensor:
    """g = min(λ, k_z1 · max(1, k_a k_b)): (n,), the linearised z1 gain (1/s) that ``adaptive_nn.k`` and the
    ABLF's k_i k_a k_b share at home (module docstring): per joint the larger of the unmatched ABLF gain
    min(λ, k_z1 k_a k_b) and the comparator's min(λ, k_z1). ``k_a``, ``k_b``: the bounds at home
    (:func:`home_bounds`); ``lam``: the cap λ_i (n,) or scalar."""
    ka = torch.as_tensor(k_a, dtype=torch.float64)
    kb = torch.as_tensor(k_b, dtype=torch.float64)
    lam = torch.as_tensor(lam, dtype=torch.float64)
    return torch.minimum(lam, k_z1 * torch.clamp(ka * kb, min=1.0))


def home_bounds(robot, bound_margin: float = 0.05, continuous_bound: float | None = None,
                rules: GainRules | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(k_a, k_b): (n,) float64 each, the eq. 39 barrier bounds at rest at home, q_h − (q_min + margin)
    and (q_max − margin) − q_h (floored at 1e-3 rad); on a continuous joint both are ``continuous_bound``
    (None: :func:`derive_continuous_bound`). The k_i rule and the stability check
    (:mod:`torch_hri.inner.stability`) linearise the ABLF about them."""
    q = robot.q_home.to(torch.float64)
    lo = robot.q_min.to(torch.float64) + bound_margin
    hi = robot.q_max.to(torch.float64) - bound_margin
    ka = (q - lo).clamp_min(1e-3)
    kb = (hi - q).clamp_min(1e-3)
    free = ~(torch.isfinite(lo) & torch.isfinite(hi))  # continuous joints: the constant bound, not +inf
    if bool(free.any()):
        cb = (derive_continuous_bound(robot, bound_margin, rules) if continuous_bound is None
              else float(continuous_bound))
        ka = torch.where(free, torch.full_like(ka, cb), ka)
        kb = torch.where(free, torch.full_like(kb, cb), kb)
    return ka, kb


def adaptation_gain_scale(robot, m_ref: float = M_REF) -> torch.Tensor:
    """s_i = min(1, M(q_home)_ii / m_ref): (n,) float64, the per-joint factor of the network's Γ."""
    m = robot.mass_matrix(robot.q_home.to(torch.float64)).diagonal().to(torch.float64)
    return torch.clamp(m / m_ref, max=1.0)


def scaled_gamma(gamma: float, robot) -> list[float]:
    """The per-joint network gains Γ_i = gamma · :func:`adaptation_gain_scale` (robot)_i: (n,) as a list."""
    return (gamma * adaptation_gain_scale(robot)).tolist()
