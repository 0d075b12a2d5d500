"""The shipped controllers, registered in :mod:`torch_hri.inner.registry` with one builder per dialect.

``"arm"`` (``panda tracking``, ``tracking --robot``, ``panda trials``): the sections of
:class:`~torch_hri.experiments.arm_tracking.PandaTrackingConfig` (``pd``, ``pid``, and the learned
settings block ``tuned``/``paper`` with ``ablf``, ``adaptive_nn``, ``nn``); every learned controller
gets the nominal gravity compensation the real robot adds in torque mode
(:class:`~torch_hri.inner.baselines.GravityCompensated`).

``"two_link"`` (``inner eval``, ``inner train``, the 2-DOF benchmark): the sections of
:class:`~torch_hri.inner.config.InnerLoopConfig` (``ablf``, ``nn``, ``pd``, ``adaptive_nn``).

Also here: the arm dialect's barrier and network from a config section and the task's reference
(:func:`make_barrier`, :func:`make_compensator`), shared by every arm command.
"""

from __future__ import annotations

import torch

from .barrier import AsymmetricBarrier
from .baselines import GravityCompensated, PDGravity, PIDGravity
from .bounded_ablf import BoundedABLFController
from .controllers import ABLFController, AdaptiveNNController, ModelBasedABLF, PDController
from .defaults import home_bounds, scaled_gamma
from .rbf import RBFCompensator
from .registry import ControllerContext, _register_builtin

__all__ = ["make_barrier", "make_compensator", "ALPHA_DOT_VELOCITY_ERROR", "network_z2_gain"]


# ------------------------------------------------------------------------------------------ arm dialect


def make_barrier(robot, cfg, ref) -> AsymmetricBarrier:
    """The ABLF constraint set −k_a < z1 < k_b for the robot's n joints from an arm ``ablf:`` section.

    ``cfg.bounds == "joint_limits"``: the time-varying bounds of eq. (39) from the joint limits less
    ``bound_margin`` (:meth:`AsymmetricBarrier.from_joint_limits`). ``"constant"``: ``k_a``, ``k_b``
    [rad] (resolved: no nulls), each shrunk to the smallest distance from ``ref.q_r`` (T, n) to the
    margined limits along the task (:meth:`AsymmetricBarrier.constant`). Either way a joint without
    limits (±inf: a continuous joint) keeps the constant bound ``cfg.continuous_bound`` [rad] around
    the reference (at most ``k_a``/``k_b`` with constant bounds); it must be set (resolved) then.
    """
    cb = getattr(cfg, "continuous_bound", None)
    if cfg.bounds == "joint_limits":
        return AsymmetricBarrier.from_joint_limits(robot.q_min, robot.q_max, cfg.bound_margin, continuous_bound=cb)
    lo = robot.q_min + cfg.bound_margin
    hi = robot.q_max - cfg.bound_margin
    ka = torch.minimum(torch.tensor(cfg.k_a, dtype=torch.float64), (ref.q_r - lo).amin(0))
    kb = torch.minimum(torch.tensor(cfg.k_b, dtype=torch.float64), (hi - ref.q_r).amin(0))
    free = ~(torch.isfinite(torch.as_tensor(lo)) & torch.isfinite(torch.as_tensor(hi)))
    if bool(free.any()):
        if cb is None:
            raise ValueError(f"ablf.continuous_bound: joint {int(free.nonzero()[0])} has no limits (a continuous "
                             f"joint); set the constant bound [rad] its barrier keeps around the reference")
        ka = torch.where(free, ka.clamp(max=cb), ka)
        kb = torch.where(free, kb.clamp(max=cb), kb)
    return AsymmetricBarrier.constant(ka, kb)


#: rad/s, the velocity error whose feedback term g ż1 the network's α̇ input scale covers (make_compensator).
#: 0.025 still left the path ringing at ~56 Hz once the weights had grown (MuJoCo Menagerie's ARX L5, elbow:
#: network torque rate p99 830 N·m/s at 5 s); 0.1 removed it there and on the Unitree Z1 and Kinova Gen3
#: (docs/robots.md), at the cost of a coarser q̈_r feature where g is large (the low-cost arm)
ALPHA_DOT_VELOCITY_ERROR = 0.1


def network_z2_gain(cfg, n: int) -> float:
    """sup‖S‖² / κ [N·m·s/rad]: the mid-band z2 gain of a low-frequency network of the ``nn`` block ``cfg``
    (:func:`make_compensator`), ‖S(u)‖² = Σ_j exp(−‖u − c_j‖² / v) over all normalised inputs u (the inputs
    leave [−1, 1] too). The corner and grid centres are the product of one axis set P, so the sum factorises,
    ‖S(u)‖² = Π_k Σ_{p∈P} exp(−(u_k − p)² / v), and its supremum is the d-th power of the 1-D one (found on a
    fine grid of [−3, 3], where it lies: beyond ±1 every term decays)."""
    if not cfg.lf_gain > 0:
        raise ValueError(f"nn.lf_gain: the network's z2 gain sup‖S‖²/κ needs κ > 0, got {cfg.lf_gain}")
    d = 4 * n if cfg.layout == "single" else 4
    v = float(cfg.variance)
    axis = (torch.tensor([-1.0, 1.0], dtype=torch.float64) if cfg.centres == "corners"
            else torch.linspace(-1.0, 1.0, cfg.grid_points, dtype=torch.float64))
    x = torch.linspace(-3.0, 3.0, 60001, dtype=torch.float64)
    f = torch.exp(-(x[:, None] - axis[None, :]) ** 2 / v).sum(-1)
    return float(f.max()) ** d / cfg.lf_gain


def make_compensator(cfg, ref, robot=None, z1_gain=None, z2_gain=None) -> RBFCompensator:
    """Per-joint networks with inputs normalised by their operating range along the reference (arm ``nn:``).

    With ``robot``, joint i adapts with Γ_i = ``cfg.gamma`` · s_i, the inertia scaling of
    :func:`torch_hri.inner.defaults.adaptation_gain_scale` (1 for every Panda and UR5e joint).

    offset = centre of q_r (q) and 0 (velocities); scale = half-range of q_r (q), max|q̇_r| (q̇ and α),
    max|q̈_r| (α̇), each floored by ``scale_floor``. ``ref.q_r, ref.qd_r, ref.qdd_r``: (T, n).

    ``z1_gain`` (n,) [1/s]: the laws' linearised z1 gain g (:func:`shared_z1_gain`: k + 1/K2, the ABLF's k_i k_a k_b
    at home for a matched pair). α differs from q̇_r by g z1, small while tracking; α̇ = q̈_r − g ż1 near z1 = 0 is not small: its
    feedback part is the velocity error times g (200 1/s on a ±2π joint), and a slow task's q̈_r scale
    (often the 0.5 floor) makes the network's α̇ input a velocity feedback path of gain ~ Ŵ g / s_α̇ with a sign
    the weights choose. On the Menagerie xArm7 that path rang at the Nyquist rate (torque rate p99 ~2000
    N·m/s against PD's 55, 1340 samples above 1000 N·m/s). With ``z1_gain`` the α̇ scale also covers
    g · :data:`ALPHA_DOT_VELOCITY_ERROR`, a velocity error of 0.1 rad/s::

        s_α̇,i = max(max|q̈_r,i|, scale_floor[3], g_i · 0.1 rad/s)

    The path's velocity gain is then about |Ŵ_i| ∂S/∂u / 0.1 rad/s whatever g: with 0.025 rad/s it grew with the
    weights until it rang at ~56 Hz on MuJoCo Menagerie's ARX L5 (elbow: network torque rate p99 830 N·m/s, 24
    samples above 1000 N·m/s in 5 s); with 0.1 its p99 is 6 N·m/s and the joint error 12 % lower.

    ``z2_gain`` (n,) [N·m·s/rad]: the laws' K2 (the smaller of the two per joint), for low-frequency learning. Seen from z2 the network is a
    filter from z2 to its torque: with S frozen, ‖S‖² Γ (s + λ) / (s (s + κΓ + λ)), a gain ‖S‖²/κ between λ and
    κΓ whatever the joint (up to 14 N·m·s/rad with the shipped κ = 0.1 and 16 corner nodes of variance 1.5), on top
    of K2. A wrist whose K2 is 0.1-1 (its inertia bounds K2 through the loop's lag,
    :mod:`torch_hri.inner.defaults`) then has its z2 loop 10-100 times faster than the lag allows, and rings
    (MuJoCo Menagerie's i2rt YAM: torque rate p99 ~1900 N·m/s against PD's 25). With ``z2_gain`` a joint whose
    K2 is below the network's gain gets its network scaled down to it, r_i = min(1, K2_i κ / sup‖S‖²)
    (:func:`network_z2_gain`)::

        Γ_i ← r_i Γ_i,   σ_i = σ / r_i,   κ_i = κ / r_i

    which is the same network with its output multiplied by r_i (Ŵ' = r_i Ŵ obeys the law with these
    settings): the same corner frequencies, and a mid-band gain at most K2_i. r = 1 where K2 >= 14
    (every joint of the shipped Panda config, K2 = 40: Γ, σ, κ unchanged; its α̇ scale does change, above).
    """
    n = ref.q_r.shape[-1]
    gamma = cfg.gamma if robot is None else scaled_gamma(cfg.gamma, robot)
    sigma, kappa = cfg.sigma, cfg.lf_gain
    if z2_gain is not None:
        K2 = torch.as_tensor(z2_gain, dtype=torch.float64).expand(n)
        if not bool((torch.isfinite(K2) & (K2 > 0)).all()):
            raise ValueError(f"K2: must be finite and > 0 per joint, got {K2.tolist()}")
    if z2_gain is not None and cfg.adaptation == "low_frequency" and cfg.lf_gain > 0:
        r = torch.clamp(K2 / network_z2_gain(cfg, n), max=1.0)
        if bool((r < 1.0).any()):
            gamma = (torch.as_tensor(gamma, dtype=torch.float64).expand(n) * r).tolist()
            sigma = (cfg.sigma / r).tolist()
            kappa = (cfg.lf_gain / r).tolist()
    if not cfg.normalise:
        return RBFCompensator(n, layout=cfg.layout, centres=cfg.centres, grid_points=cfg.grid_points,
                              variance=cfg.variance, gamma=gamma, sigma=sigma, leakage=cfg.leakage,
                              adaptation=cfg.adaptation, lf_gain=kappa, lf_bandwidth=cfg.lf_bandwidth)
    qr = ref.q_r
    off_q = 0.5 * (qr.amax(0) + qr.amin(0))
    fl = torch.tensor(cfg.scale_floor, dtype=torch.float64)
    s_q = torch.maximum(0.5 * (qr.amax(0) - qr.amin(0)), fl[0].expand(n))
    vmax = ref.qd_r.abs().amax(0)
    s_v = torch.maximum(vmax, fl[1].expand(n))
    s_a = torch.maximum(vmax, fl[2].expand(n))
    s_ad = torch.maximum(ref.qdd_r.abs().amax(0), fl[3].expand(n))
    if z1_gain is not None:
        g = torch.as_tensor(z1_gain, dtype=torch.float64).expand(n)
        s_ad = torch.maximum(s_ad, g * ALPHA_DOT_VELOCITY_ERROR)
    if cfg.layout == "per_joint":
        z = torch.zeros(n)
        offset = torch.stack([off_q, z, z, z], -1).to(torch.float64)  # (n, 4)
        scale = torch.stack([s_q, s_v, s_a, s_ad], -1)
    else:
        offset = torch.cat([off_q, torch.zeros(3 * n, dtype=torch.float64)])
        scale = torch.cat([s_q, s_v, s_a, s_ad])
    return RBFCompensator(n, layout=cfg.layout, centres=cfg.centres, grid_points=cfg.grid_points, variance=cfg.variance,
                          offset=offset, scale=scale, gamma=gamma, sigma=sigma, leakage=cfg.leakage,
                          adaptation=cfg.adaptation, lf_gain=kappa, lf_bandwidth=cfg.lf_bandwidth)


def shared_z1_gain(settings) -> list[float]:
    """g = k + 1/K2 per joint from a settings block's ``adaptive_nn`` (k, K2): the comparator's stiffness over K2,
    (1 + K2 k) / K2, which for a matched pair is the ABLF's k_i k_a k_b at home, also after the stability check
    slowed them (:func:`~torch_hri.inner.stability.scale_gains` keeps 1 + K2 k = K2 k_i k_a k_b; only the g/2 floor
    of :func:`~torch_hri.inner.defaults.comparator_gain` breaks it). Both networks get the α̇ scale of this g
    (:func:`make_compensator`). For an unmatched pair (the ``paper`` block: k_i = 50 against k = 50) it is the
    comparator's: the ABLF's 8-times-larger gain would give its network an 8-times-larger α̇ scale, and the
    paper-settings ABLF, unstable with the sensing's lag (docs/panda.md), then left its barrier on the Panda."""
    return [x + 1.0 / b for x, b in zip(settings.adaptive_nn.k, settings.adaptive_nn.K2)]


def _network_z2_gains(settings) -> list[float]:
    """The smaller of the two laws' K2 per joint: the one network both get is scaled to it (:func:`make_compensator`)."""
    return [min(a, b) for a, b in zip(settings.ablf.K2, settings.adaptive_nn.K2)]


def _arm_pd(ctx: ControllerContext, _):
    c = ctx.config
    return PDGravity(ctx.robot, K=c.pd.K, D=c.pd.D, torque_limit=ctx.robot.torque_limit, validate=ctx.validate)


def _arm_pid(ctx: ControllerContext, _):
    c = ctx.config
    return PIDGravity(ctx.robot, K_I=c.pid.K_I, K=c.pd.K, D=c.pd.D, i_max=c.pid.i_max,
                      torque_limit=ctx.robot.torque_limit, validate=ctx.validate)


def _arm_adaptive_nn(ctx: ControllerContext, _):
    s, robot = ctx.settings, ctx.robot
    comp = make_compensator(s.nn, ctx.reference, robot, z1_gain=shared_z1_gain(s), z2_gain=_network_z2_gains(s))
    inner = AdaptiveNNController(robot, comp, k_i=s.adaptive_nn.k, K2=s.adaptive_nn.K2, barrier=ctx.barrier,
                                 validate=ctx.validate)
    return GravityCompensated(inner, robot)


def _arm_ablf(network: bool):
    def build(ctx: ControllerContext, _):
        b, robot = ctx.settings.ablf, ctx.robot
        # the same network as adaptive_nn's (the fair comparison): its α̇ scale from the shared z1 gain
        comp = (make_compensator(ctx.settings.nn, ctx.reference, robot, z1_gain=shared_z1_gain(ctx.settings),
                                 z2_gain=_network_z2_gains(ctx.settings))
                if network else None)
        # gain_schedule "home": the linear gain k_i k_a k_b held at its value at home (the bounds k_i was derived
        # or matched with, floored as there), the one the comparator shares
        # (with bounds "constant" too: the bounds there are shrunk along the task, below the home ones the gains
        # were matched with; the held gain k_i k_a,0 k_b,0 / (k_a k_b) is then one constant per joint)
        hold = None
        if b.gain_schedule == "home":
            ka0, kb0 = home_bounds(robot, b.bound_margin, b.continuous_bound)
            hold = ka0 * kb0
        if b.t_max is None:
            inner = ABLFController(robot, ctx.barrier, k_i=b.k_i, K2=b.K2, compensator=comp, pinv=b.pinv, eps=b.eps,
                                   validate=ctx.validate, gain_hold=hold)
        else:  # the bounded virtual control for saturating torques (torch_hri.inner.bounded_ablf)
            inner = BoundedABLFController(robot, ctx.barrier, k_i=b.k_i, K2=b.K2, compensator=comp, pinv=b.pinv,
                                          eps=b.eps, t_max=b.t_max, freeze_above=b.freeze_above, validate=ctx.validate,
                                          gain_hold=hold)
        return GravityCompensated(inner, robot)

    return build


# ------------------------------------------------------------------------------------------ two-link dialect


def _two_link(name: str):
    def build(ctx: ControllerContext, _):
        from .config import build_compensator, torch_dtype

        cfg, robot = ctx.config, ctx.robot
        dt = torch_dtype(cfg.dtype)
        a, bar, lim = cfg.ablf, ctx.barrier, cfg.ablf.torque_limit
        if name == "pd":
            return PDController(robot, cfg.pd.Kp, cfg.pd.Kd, barrier=bar, torque_limit=lim, dtype=dt)
        if name == "adaptive_nn":
            return AdaptiveNNController(robot, build_compensator(cfg, robot.n_dof), cfg.adaptive_nn.k,
                                        cfg.adaptive_nn.K2, barrier=bar, torque_limit=lim, dtype=dt)
        if name == "model_based":
            oracle = ctx.oracle_model if ctx.oracle_model is not None else robot
            return ModelBasedABLF(oracle, bar, a.k_i, a.K2, a.pinv, a.eps, torque_limit=lim, dtype=dt)
        comp = None if name == "ablf_no_nn" else build_compensator(cfg, robot.n_dof, adapt=name == "ablf_nn")
        return ABLFController(robot, bar, a.k_i, a.K2, comp, a.pinv, a.eps, lim, dtype=dt)

    return build


_register_builtin("pd", {"arm": _arm_pd, "two_link": _two_link("pd")},
                  "PD (+ nominal gravity on the arms): the franka_ros joint-impedance baseline")
_register_builtin("pid", {"arm": _arm_pid}, "PID + nominal gravity, with a clamped integral")
_register_builtin("adaptive_nn", {"arm": _arm_adaptive_nn, "two_link": _two_link("adaptive_nn")},
                  "the adaptive NN controller without a barrier (the paper's ref. [33])")
_register_builtin("ablf_nn", {"arm": _arm_ablf(True), "two_link": _two_link("ablf_nn")},
                  "the paper's ABLF + adaptive RBF network (eq. 46)")
_register_builtin("ablf_no_nn", {"arm": _arm_ablf(False), "two_link": _two_link("ablf_no_nn")},
                  "the ABLF law without its network (ablation)")
_register_builtin("model_based", {"two_link": _two_link("model_based")},
                  "the model-based ABLF oracle on the true dynamics (eq. 44)")
_register_builtin("ablf_frozen_nn", {"two_link": _two_link("ablf_frozen_nn")},
                  "ABLF + a network that does not adapt")
