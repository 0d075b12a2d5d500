"""Inner-loop joint controllers: ABLF + RBFNN (eq. 46), its baselines and the model-based oracle.

Every controller here follows the contract of :mod:`torch_hri.inner.contract` (n joints,
m = robot.force_dim)::

    tau, diag = controller(q, qd, q_r, qd_r, qdd_r, f)
        q, qd            : (*B, n)  measured joint position / velocity
        q_r, qd_r, qdd_r : (*B, n)  reference and its first two derivatives
        f                : (*B, m)  measured end-effector force (eq. 1: M q̈ + C q̇ + G = τ + Jᵀ f)
        tau              : (*B, n)  joint torque (after the optional saturation)
        diag             : ControlDiag: z1 = q − q_r, z2 = q̇ − α, α, α̇ (*B, n); nn_out = ŴᵀS(Z)
                           (zeros without a network), tau_clipped (*B, n); with a barrier V1, margin
                           (*B,) and inside (*B,) bool; with a network S = S(Z) (*B, G, l)

    controller.adapt(diag, dt)   # explicit adaptive-law step, eq. 48: Ŵ ← Ŵ + dt Ŵ̇(S, z2)
    controller.adapt_rate(diag, W, W_f)  # that law's rate (Ŵ̇, Ŵ̇_f), for continuous integrators
    controller.reset(batch_shape) # Ŵ ← 0 (per-robot weights of shape (*batch_shape, G, k, l))

The sampled-data loop (torch_hri.sim.rollout) calls ``forward`` at t_k, holds τ over the step and
then calls ``adapt(diag, dt)``. ``adapt`` is a no-op for controllers without a network and for a
frozen network (``RBFCompensator(adapt=False)``); ``adapt_rate`` is None there. Both see z2 through
the controller's adaptation gate ``adapt_z2(diag)`` (the identity here; ``BoundedABLFController``
freezes joints with large |z2|), so every integrator of the law (Euler in ``adapt``, RK4 in
``rollout_continuous``, the benchmark's traced step) applies the same gate.

The ABLF virtual control of eqs 35–36 and the barrier terms of eq. 46 are :func:`virtual_control`
(a :class:`VirtualControl`); the barrier controllers pass it through ``_shape_virtual_control``,
the hook ``BoundedABLFController`` overrides to saturate T(z1).

Robot models are injected: ABLF / adaptive-NN / PD need a ``KinematicModel`` (``jacobian``, or a
fused ``jacobian_transpose_times``), the oracle a ``DynamicModel``; scripting needs the robot to be
a scriptable ``nn.Module`` (see :mod:`torch_hri.inner.contract`). Gains are per joint: k_i (n,),
K2 = diag(K2) given as (n,); both are kept positive by the parametrisation gain = exp(log_gain)
(``log_k_i``, ``log_K2`` are ``nn.Parameter`` with ``requires_grad=False`` until a trainer switches
them on; eager forward memoises the exponentials while the parameters are unchanged, ``torch_hri.memo``).

``validate=True`` (default) checks shapes, dtypes, devices, NaN/inf and that z1 lies inside the
barrier, raising before any state changes; benchmarks and the rollout's inner steps turn it off.
"""

from __future__ import annotations

import math
from typing import List, NamedTuple, Optional, Tuple

import torch
from torch import Tensor, nn

from ..memo import memo
from ..robots.base import DynamicModel, KinematicModel
from ..validation import check_finite, check_tensor, per_joint
from .barrier import AsymmetricBarrier
from .contract import ControlDiag, ControlModule
from .rbf import RBFCompensator, WeightRate
from .saturation import TorqueSaturation

__all__ = [
    "InnerController",
    "ABLFController",
    "PDController",
    "AdaptiveNNController",
    "ModelBasedABLF",
    "PINV_MODES",
    "VirtualControl",
    "jacobian_transpose_times",
    "virtual_control",
]

#: How (z2ᵀ)⁺ is formed (docs/paper_notes.md §2.4): damped z2/(‖z2‖²+ε²) (default), exact Moore–Penrose
#: z2/‖z2‖² (0 for ‖z2‖ ≤ ε), or "substitute": the cross term (z2ᵀ)⁺(cᵀz2) replaced by c.
PINV_MODES = ("damped", "exact", "substitute")

#: The diagnostics type of every controller (kept under its old name).
Diag = ControlDiag


def jacobian_transpose_times(robot: KinematicModel, q: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Jᵀ(q) f: (..., n) for f: (..., m); uses the robot's fused method when it has one."""
    fused = getattr(robot, "jacobian_transpose_times", None)
    if fused is not None:
        return fused(q, f)
    return (f.unsqueeze(-2) @ robot.jacobian(q)).squeeze(-2)



class InnerController(ControlModule):
    """Base of the robot-model controllers: the injected robot, optional barrier and saturation,
    input checks; ``adapt``/``reset`` are no-ops unless a network is attached."""

    def __init__(self, robot: KinematicModel, barrier: Optional[AsymmetricBarrier], torque_limit=None,
                 validate: bool = True, dtype: torch.dtype = torch.float64) -> None:
        for attr in ("n_dof", "force_dim", "jacobian"):
            if not hasattr(robot, attr):
                raise TypeError(f"robot: must implement KinematicModel (missing '{attr}'), got {type(robot).__name__}")
        super().__init__(int(robot.n_dof), validate)
        self.robot = robot
        self.force_dim = int(robot.force_dim)
        if barrier is not None and barrier.n_dof != self.n_dof:
            raise ValueError(f"barrier: has {barrier.n_dof} joints but the robot has {self.n_dof}")
        self.barrier = barrier
        self.saturation = None if torque_limit is None else TorqueSaturation(torque_limit, self.n_dof, dtype)
        self.requires_inside = False  # True for the barrier controllers: the law is undefined outside
        self.register_buffer("_ref", torch.zeros((), dtype=dtype))  # carries dtype/device through .to()

    @property
    def dtype(self) -> torch.dtype:
        """The controller's floating dtype (inputs must match; follows ``.to()``)."""
        return self._ref.dtype

    @property
    def device(self) -> torch.device:
        """The controller's device (inputs must match; follows ``.to()``)."""
        return self._ref.device

    def check_inputs(self, q, qd, q_r, qd_r, qdd_r, f) -> None:
        """Shapes (..., n) / (..., m), dtype/device of the controller, finite values, z1 inside."""
        n, m = self.n_dof, self.force_dim
        dt, dev = self.dtype, self.device
        for name, x, size in (("q", q, n), ("qd", qd, n), ("q_r", q_r, n), ("qd_r", qd_r, n), ("qdd_r", qdd_r, n),
                              ("f", f, m)):
            check_tensor(name, x, (size,), dtype=dt, device=dev)
            check_finite(name, x)
        shapes = {q.shape[:-1], qd.shape[:-1], q_r.shape[:-1], qd_r.shape[:-1], qdd_r.shape[:-1], f.shape[:-1]}
        try:
            torch.broadcast_shapes(*shapes)
        except RuntimeError:
            raise ValueError(f"q, qd, q_r, qd_r, qdd_r, f: batch shapes {sorted(shapes)} do not broadcast") from None
        if self.requires_inside and self.barrier is not None:
            self.barrier.check_inside(q - q_r, q_r, what="q - q_r")
        # the robots' own state (q, q̇) sets the batch; the reference and the force may broadcast
        state = tuple(torch.broadcast_shapes(q.shape[:-1], qd.shape[:-1]))
        for comp in self.compensators():  # NaN weights would give NaN torques: refuse to act on them
            if not bool(torch.isfinite(comp.W).all()):
                raise ValueError(f"{type(self).__name__}: the network weights are not finite; reset() or reload them")
            wb = tuple(comp.W.shape[:-3])
            one = math.prod(wb) == 1 and math.prod(state) == 1
            if wb and wb != state and not one:  # per-robot weights: robot i's state, robot i's weights
                raise ValueError(f"q, qd: batch shape {state} does not match the network weights' batch shape {wb}; "
                                 f"call reset({list(state)}) first")

    def _saturate(self, tau: Tensor) -> Tuple[Tensor, Tensor]:
        """(τ_sat, τ − τ_sat): the clipped amount is zeros without a torque limit."""
        if self.saturation is not None:
            return self.saturation(tau)
        else:
            return tau, torch.zeros_like(tau)

    def _barrier_terms(self, z1: Tensor, q_r: Tensor) -> Tuple[Optional[Tensor], Optional[Tensor], Optional[Tensor]]:
        """(V1 (eq. 39), margin, inside): (*B,) each, or Nones without a barrier."""
        bar = self.barrier
        if bar is not None:
            return bar.value(z1, q_r), bar.margin(z1, q_r), bar.inside(z1, q_r)
        else:
            return None, None, None

    def _jt_f(self, q: Tensor, f: Tensor) -> Tensor:
        """Jᵀ(q) f: (*B, n), through the robot's fused method when it has one (a static choice when scripted)."""
        robot = self.robot
        if hasattr(robot, "jacobian_transpose_times"):
            return robot.jacobian_transpose_times(q, f)
        else:
            return (f.unsqueeze(-2) @ robot.jacobian(q)).squeeze(-2)


class _GainsMixin:
    def _init_gains(self, k_i, K2, dtype):
        n = self.n_dof
        self.log_k_i = nn.Parameter(torch.log(per_joint("k_i", k_i, n, dtype, sign="positive")), requires_grad=False)
        self.log_K2 = nn.Parameter(torch.log(per_joint("K2", K2, n, dtype, sign="positive")), requires_grad=False)

    @property
    def k_i(self) -> Tensor:
        return torch.exp(self.log_k_i)

    @property
    def K2(self) -> Tensor:
        return torch.exp(self.log_K2)

    def _exp_gains(self) -> Tuple[Tensor, Tensor]:
        return torch.exp(self.log_k_i), torch.exp(self.log_K2)

    def _gains(self) -> Tuple[Tensor, Tensor]:
        """(k_i, K2) = exp(log gains): (n,) each; memoised in eager while the parameters are unchanged."""
        if torch.jit.is_scripting():
            return self._exp_gains()
        return memo(self, "gains", (self.log_k_i, self.log_K2), self._exp_gains)


# Functional form: the field types stay objects (this module's annotations are strings, which
# TorchScript cannot always resolve for a NamedTuple used from another module: a known limitation of
# its forward-reference handling in NamedTuples).
VirtualControl = NamedTuple("VirtualControl", [
    ("z1", Tensor), ("z2", Tensor), ("alpha", Tensor), ("alpha_dot", Tensor), ("T", Tensor), ("T_dot", Tensor),
    ("c", Tensor), ("s", Tensor), ("den", Tensor), ("kappa_2p", Tensor), ("gap", Tensor),
])
VirtualControl.__doc__ = """The ABLF virtual control (eqs 35–36) and the barrier terms eq. 46 needs; see :func:`virtual_control`.

    All ``(*B, n)`` except ``s`` ``(*B, 1)``::

        z1        = q − q_r
        T         = T(z1),  T_i = k_i (k_a,i + z1,i)(k_b,i − z1,i) z1,i      (the correction of eq. 35)
        T_dot     = Ṫ (analytic, with the bounds' motion when they follow q_r)
        alpha     = α = q̇_r − T          (eq. 35)
        alpha_dot = α̇ = q̈_r − Ṫ
        z2        = q̇ − α                 (eq. 36)
        c         = ∂V1/∂z1 = z1^{2p−1} / (κ^{2p} − z1^{2p}),  κ = k_b where z1 > 0, else k_a
        s         = Σ_i k_i z1,i^{2p} / (κ_i^{2p} − z1,i^{2p})
        den       = κ^{2p} − z1^{2p}
        kappa_2p  = κ^{2p}                 (V1 = Σ log(κ^{2p}/den) / (2p), eq. 39)
        gap       = min(k_a + z1, k_b − z1)   (distance to the nearer bound; > 0 inside)
    """


def virtual_control(q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor, k_i: Tensor, k_a: Tensor,
                    k_b: Tensor, p: int = 1, time_varying: bool = False,
                    moving: Optional[Tensor] = None, hold: Optional[Tensor] = None) -> VirtualControl:
    """The ABLF virtual control of eq. 35 with analytic α̇, and the barrier terms of eq. 46.

    ::

        z1 = q − q_r,   T_i = k_i (k_a,i + z1,i)(k_b,i − z1,i) z1,i,   α = q̇_r − T(z1),   z2 = q̇ − α
        Ṫ_i = ∂T_i/∂z1,i (q̇_i − q̇_r,i),   ∂T_i/∂z1,i = k_i (k_a k_b + 2 (k_b − k_a) z1 − 3 z1²)
        α̇ = q̈_r − Ṫ

    With ``time_varying`` bounds (eq. 39 from joint limits: k̇_a = q̇_r, k̇_b = −q̇_r) Ṫ gains
    k_i z1 (k_b − z1 − k_a − z1) q̇_r, i.e. Ṫ = ∂T/∂z1 q̇ − k_i (k_a + z1)(k_b − z1) q̇_r.

    The linearised gain of T about z1 = 0 is k_i k_a k_b: with eq. 39's bounds it follows the reference
    (a joint whose reference nears a limit loses stiffness as k_a k_b shrinks, one whose home sits near a
    limit gains it along the task). ``hold`` = k_a,0 k_b,0 (n,), the bounds' product at a reference pose,
    holds it at k_i k_a,0 k_b,0 instead: the gain becomes k(t) = k_i k_a,0 k_b,0 / (k_a k_b) > 0 and
    Ṫ gains k̇ (k_a + z1)(k_b − z1) z1 with k̇ = −k (k̇_a k_b + k_a k̇_b)/(k_a k_b) = −k q̇_r (k_b − k_a)/(k_a k_b)
    on the moving joints (0 on constant ones). T keeps the sign of z1 inside the bounds and vanishes on them,
    so the barrier argument (which needs k > 0 only) is unchanged; ``s`` uses k(t).

    Args:
        q, qd: (*B, n) joint position / velocity.
        q_r, qd_r, qdd_r: (*B, n) reference and its derivatives (may broadcast).
        k_i: (n,) gains of eq. 35 (> 0).
        k_a, k_b: (n,) or (*B, n) lower / upper bounds of z1 (−k_a < z1 < k_b), e.g.
            ``barrier.bounds(q_r)`` of an :class:`~torch_hri.inner.barrier.AsymmetricBarrier`.
        p: the barrier's exponent (``barrier.p``).
        time_varying: the bounds move with q_r (``barrier.time_varying``).
        moving: (n,) bool, with ``time_varying``: the joints whose bounds move (``barrier.moving``; the
            others, continuous joints, keep constant bounds: Ṫ = ∂T/∂z1 (q̇ − q̇_r) there); None: all.
        hold: (n,) k_a,0 k_b,0 > 0, the linear gain held at k_i·hold (None: eq. 35 as printed, k_i constant).

    Returns:
        :class:`VirtualControl` (z1, z2, α, α̇, T, Ṫ and the barrier terms c, s, den, κ^{2p}, gap).
        Plain tensor code (scriptable, exportable); the controllers call it in every ``forward``.
    """
    z1 = q - q_r
    a = k_a + z1
    b = k_b - z1
    if hold is not None:
        k_i = k_i * hold / (k_a * k_b)
    kab = k_i * a * b
    T = kab * z1
    kzba = k_i * z1 * (b - a)
    dT = kab + kzba
    if time_varying:
        # eq. 39 bounds move with q_r: k̇_a = q̇_r, k̇_b = −q̇_r, so the extra term
        # k z1 (b k̇_a + a k̇_b) = k z1 (b − a) q̇_r and Ṫ = ∂T/∂z1 (q̇ − q̇_r) + k z1 (b − a) q̇_r
        Tdot = torch.addcmul(dT * qd, kab, qd_r, value=-1.0)
        if hold is not None:  # the held gain moves too: k̇ T/k = −q̇_r (k_b − k_a)/(k_a k_b) T
            Tdot = Tdot - qd_r * (k_b - k_a) / (k_a * k_b) * T
        if moving is not None:
            Tdot = torch.where(moving, Tdot, dT * (qd - qd_r))
    else:
        Tdot = dT * (qd - qd_r)
    alpha = qd_r - T
    alpha_dot = qdd_r - Tdot
    z2 = qd - alpha
    kappa = torch.where(z1 > 0, k_b, k_a)
    if p == 1:
        zp, kp, zodd = z1 * z1, kappa * kappa, z1
    else:
        zp, kp, zodd = z1 ** (2 * p), kappa ** (2 * p), z1 ** (2 * p - 1)
    den = kp - zp
    c = zodd / den
    s = (k_i * zp / den).sum(-1, keepdim=True)
    return VirtualControl(z1, z2, alpha, alpha_dot, T, Tdot, c, s, den, kp, torch.minimum(a, b))


def _pinv_terms(mode: str, eps: float, z2: Tensor, c: Tensor, s: Optional[Tensor]) -> Tensor:
    """−(z2ᵀ)⁺ s − (z2ᵀ)⁺ (cᵀ z2) of eq. 46 (s=None drops the first term, as in eq. 44)."""
    n2 = (z2 * z2).sum(-1, keepdim=True)
    if mode == "damped":
        P = z2 / (n2 + eps * eps)
    else:
        safe = n2 > eps * eps
        P = torch.where(safe, z2 / torch.where(safe, n2, torch.ones_like(n2)), torch.zeros_like(z2))
    if mode == "substitute":
        if s is None:
            return -c
        return -P * s - c
    cz = (c * z2).sum(-1, keepdim=True)
    if s is None:
        return -P * cz
    return -P * (s + cz)


class _NNMixin:
    """The network term −ŴᵀS(Z) (eqs 46–47) and its adaptive law (eq. 48), shared by the controllers
    that carry an optional ``self.compensator``. ``adapt`` (Euler) and ``adapt_rate`` (the rate, for
    continuous integrators) both go through the gate ``adapt_z2``, the one place a subclass changes
    what drives the law."""

    def _network(self, tau: Tensor, q: Tensor, qd: Tensor, alpha: Tensor, alpha_dot: Tensor, q_r: Tensor,
                 qd_r: Tensor, qdd_r: Tensor) -> Tuple[Tensor, Tensor, Optional[Tensor]]:
        """(τ − ŴᵀS(Z), nn_out = ŴᵀS(Z) (*B, n), S (*B, G, l)); (τ, zeros, None) without a network."""
        if self.compensator is not None:
            sig = {"q": q, "qd": qd, "alpha": alpha, "alpha_dot": alpha_dot, "q_r": q_r, "qd_r": qd_r,
                   "qdd_r": qdd_r}
            nn_out, S = self.compensator(sig)
            return tau - nn_out, nn_out, S
        else:
            return tau, torch.zeros_like(tau), None

    @torch.jit.export
    def adapt_z2(self, diag: ControlDiag) -> Tensor:
        """The adaptation gate: the z2 (*B, n) the adaptive law is driven by, from this controller's
        ``diag``; here ``diag.z2`` itself. :meth:`adapt` and :meth:`adapt_rate` both use it."""
        return diag.z2

    @torch.jit.export
    def adapt(self, diag: ControlDiag, dt: float) -> None:
        """(Ŵ, Ŵ_f) ← (Ŵ, Ŵ_f) + dt · rate(S, adapt_z2(diag)): one Euler step of the adaptive law
        (eq. 48, with the network's low-frequency term if it has one) with ``diag`` of this controller's forward."""
        if self.compensator is not None:
            S = diag.S
            if S is None:
                raise ValueError("adapt: diag.S is None; pass the diag returned by this controller's forward")
            z2 = self.adapt_z2(diag)
            if self.validate:
                self.compensator.step(S, z2, dt)
            else:  # the unchecked hot path of rollouts and benchmarks
                self.compensator.step_unchecked(S, z2, dt)

    @torch.jit.export
    def adapt_rate(self, diag: ControlDiag, W: Optional[Tensor] = None,
                   W_f: Optional[Tensor] = None) -> Optional[WeightRate]:
        """The rate :meth:`adapt` integrates: ``compensator.rate(S, adapt_z2(diag), W, W_f)``, a
        :class:`~torch_hri.inner.rbf.WeightRate` (Ŵ̇, Ŵ̇_f) of shape (*B, G, k, l), at the weights W, W_f
        (default: the network's current ones; see :meth:`RBFCompensator.rate`). None where
        :meth:`adapt` is a no-op (no network, or a frozen one)."""
        comp = self.compensator
        if comp is None:
            return None
        if not comp.adapt_enabled:
            return None
        S = diag.S
        if S is None:
            raise ValueError("adapt_rate: diag.S is None; pass the diag returned by this controller's forward")
        return comp.rate(S, self.adapt_z2(diag), W, W_f)

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """Ŵ ← Ŵ(0) per robot, shape (*batch_shape, G, k, l)."""
        if self.compensator is not None:
            self.compensator.reset(batch_shape)


class _ABLFMixin(_GainsMixin):
    """What the two barrier laws (eqs 44 and 46) share: the checked inputs and the terms of eqs 35–36."""

    def _ablf_terms(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                    f: Tensor) -> Tuple[Tensor, VirtualControl]:
        """(K2, the :class:`VirtualControl` after :meth:`_shape_virtual_control`) after the eager input checks."""
        if not torch.jit.is_scripting():
            if self.validate:
                self.check_inputs(q, qd, q_r, qd_r, qdd_r, f)
        k, K2 = self._gains()
        bar = self.barrier
        ka, kb = bar.bounds(q_r)
        hold: Optional[Tensor] = None
        if self.holds_gain:
            hold = self.gain_hold
        vc = virtual_control(q, qd, q_r, qd_r, qdd_r, k, ka, kb, bar.p, bar.time_varying, bar.moving, hold)
        return K2, self._shape_virtual_control(vc, qd, qd_r, qdd_r)

    def _init_gain_hold(self, gain_hold: Optional[Tensor], dtype: torch.dtype) -> None:
        """``gain_hold``: k_a,0 k_b,0 (n,) > 0, the bounds' product at the pose where k_i was chosen (e.g.
        :func:`~torch_hri.inner.defaults.home_bounds` at home), or None (eq. 35 as printed): with it the linear
        gain k_i k_a k_b is held at k_i · gain_hold along the task (:func:`virtual_control`'s ``hold``)."""
        # not persistent (like the network's lf_kappa): the hold is part of how the controller was built, not of
        # its learned state, so a state dict neither carries it into a controller built without one nor lacks it
        self.holds_gain = gain_hold is not None
        if gain_hold is None:
            self.register_buffer("gain_hold", torch.ones(self.n_dof, dtype=dtype), persistent=False)
            return
        h = torch.as_tensor(gain_hold, dtype=dtype).detach().clone()
        if h.shape != (self.n_dof,) or not bool((torch.isfinite(h) & (h > 0)).all()):
            raise ValueError(f"gain_hold: expected k_a k_b > 0 (finite) for each of the {self.n_dof} joints, got "
                             f"{h.tolist() if h.dim() <= 1 else tuple(h.shape)}")
        self.register_buffer("gain_hold", h, persistent=False)

    def _shape_virtual_control(self, vc: VirtualControl, qd: Tensor, qd_r: Tensor, qdd_r: Tensor) -> VirtualControl:
        """The hook on eq. 35: the virtual control the law uses, from :func:`virtual_control`'s; the identity
        here (``BoundedABLFController`` saturates T). Must keep z2 = q̇ − α."""
        return vc


class ABLFController(_NNMixin, _ABLFMixin, InnerController):
    """ABLF + RBFNN law, eq. 46 (docs/paper_notes.md §2.3)::

        τ = −(z2ᵀ)⁺ s − (z2ᵀ)⁺ (cᵀ z2) − K2 z2 − ŴᵀS(Z) − Jᵀ f

    with the damped (z2ᵀ)⁺ = z2/(‖z2‖² + ε²), ε = 1e-3 by default (bounded by 1/(2ε); for
    ‖z2‖ ≲ ε the cancellation in V̇ is only approximate). ``compensator=None`` is the ABLF without
    the network ("ablf_no_nn"); a frozen compensator gives "ablf_frozen_nn".

    Args:
        robot: KinematicModel (jacobian for Jᵀ f).
        barrier: AsymmetricBarrier with per-joint k_a, k_b (paper: 1.0, 1.2), p.
        k_i: (n,) or scalar (paper 50). K2: diagonal (n,) or scalar (paper 3).
        compensator: RBFCompensator or None.
        pinv: one of PINV_MODES; eps: ε of the damped / thresholded inverse.
        torque_limit: optional per-joint |τ| limit (n,).
        gain_hold: optional k_a,0 k_b,0 (n,) > 0, the bounds' product where k_i was chosen (home): the linear
            gain k_i k_a k_b is held at k_i · gain_hold along the task (:func:`virtual_control`'s ``hold``);
            None: k_i constant (eq. 35).
    """

    def __init__(self, robot: KinematicModel, barrier: AsymmetricBarrier, k_i=50.0, K2=3.0,
                 compensator: Optional[RBFCompensator] = None, pinv: str = "damped", eps: float = 1e-3,
                 torque_limit=None, validate: bool = True, dtype: torch.dtype = torch.float64,
                 gain_hold: Optional[Tensor] = None) -> None:
        super().__init__(robot, barrier, torque_limit, validate, dtype)
        if pinv not in PINV_MODES:
            raise ValueError(f"pinv: expected one of {PINV_MODES}, got {pinv!r}")
        if not eps > 0:
            raise ValueError(f"eps: must be > 0, got {eps}")
        if compensator is not None and compensator.n_dof != self.n_dof:
            raise ValueError(f"compensator: has {compensator.n_dof} joints but the robot has {self.n_dof}")
        self._init_gains(k_i, K2, dtype)
        self._init_gain_hold(gain_hold, dtype)
        self.compensator = compensator
        self.pinv, self.eps = pinv, float(eps)
        self.requires_inside = True

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ of eq. 46 and diagnostics; shapes in the module docstring."""
        K2, v = self._ablf_terms(q, qd, q_r, qd_r, qdd_r, f)
        z2 = v.z2
        tau = _pinv_terms(self.pinv, self.eps, z2, v.c, v.s) - K2 * z2
        tau = tau - self._jt_f(q, f)
        tau, nn_out, S = self._network(tau, q, qd, v.alpha, v.alpha_dot, q_r, qd_r, qdd_r)
        V1 = torch.log(v.kappa_2p / v.den).sum(-1) / (2 * self.barrier.p)
        tau, clipped = self._saturate(tau)
        return tau, ControlDiag(v.z1, z2, v.alpha, v.alpha_dot, nn_out, clipped, V1=V1, margin=v.gap.amin(-1),
                                inside=(v.gap > 0).all(-1), S=S)


class AdaptiveNNController(_NNMixin, _GainsMixin, InnerController):
    """Barrier-free adaptive NN comparator (our stand-in for the paper's ref. [33], docs/paper_notes.md §2.2)::

        α = q̇_r − k z1,  z2 = q̇ − α,  τ = −z1 − K2 z2 − ŴᵀS(Z) − Jᵀ f

    same network and adaptive law as the ABLF. ``k_i`` here is the linear gain k (n,), default 50
    (the ABLF's k_i). The barrier, if given, is only used for the margin diagnostics.
    """

    def __init__(self, robot: KinematicModel, compensator: Optional[RBFCompensator], k_i=50.0, K2=3.0,
                 barrier: Optional[AsymmetricBarrier] = None, torque_limit=None, validate: bool = True,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__(robot, barrier, torque_limit, validate, dtype)
        if compensator is not None and compensator.n_dof != self.n_dof:
            raise ValueError(f"compensator: has {compensator.n_dof} joints but the robot has {self.n_dof}")
        self._init_gains(k_i, K2, dtype)
        self.compensator = compensator

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ = −z1 − K2 z2 − ŴᵀS(Z) − Jᵀ f with α = q̇_r − k z1 and diagnostics; shapes in the module docstring."""
        if not torch.jit.is_scripting():
            if self.validate:
                self.check_inputs(q, qd, q_r, qd_r, qdd_r, f)
        k, K2 = self._gains()
        z1 = q - q_r
        alpha = qd_r - k * z1
        alpha_dot = qdd_r - k * (qd - qd_r)
        z2 = qd - alpha
        tau = -z1 - K2 * z2 - self._jt_f(q, f)
        tau, nn_out, S = self._network(tau, q, qd, alpha, alpha_dot, q_r, qd_r, qdd_r)
        V1, margin, inside = self._barrier_terms(z1, q_r)
        tau, clipped = self._saturate(tau)
        return tau, ControlDiag(z1, z2, alpha, alpha_dot, nn_out, clipped, V1=V1, margin=margin, inside=inside, S=S)


class PDController(InnerController):
    """The paper's PD baseline (Sec. 4.1): τ = −K_p (q − q_r) − K_d (q̇ − q̇_r).

    Paper gains K_p = diag(50, 30), K_d = diag(30, 3). No force compensation. Diagnostics report
    z2 = q̇ − q̇_r (α = q̇_r) and, if a barrier is given, the margin to its bounds.
    """

    def __init__(self, robot: KinematicModel, Kp=(50.0, 30.0), Kd=(30.0, 3.0),
                 barrier: Optional[AsymmetricBarrier] = None, torque_limit=None, validate: bool = True,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__(robot, barrier, torque_limit, validate, dtype)
        self.register_buffer("Kp", per_joint("Kp", Kp, self.n_dof, dtype, sign="positive"))
        self.register_buffer("Kd", per_joint("Kd", Kd, self.n_dof, dtype, sign="positive"))

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ = −K_p z1 − K_d (q̇ − q̇_r) and diagnostics (z2 = q̇ − q̇_r); shapes in the module docstring."""
        if not torch.jit.is_scripting():
            if self.validate:
                self.check_inputs(q, qd, q_r, qd_r, qdd_r, f)
        z1 = q - q_r
        ed = qd - qd_r
        tau = -self.Kp * z1 - self.Kd * ed
        nn_out = torch.zeros_like(tau)
        V1, margin, inside = self._barrier_terms(z1, q_r)
        tau, clipped = self._saturate(tau)
        return tau, ControlDiag(z1, ed, qd_r, qdd_r, nn_out, clipped, V1=V1, margin=margin, inside=inside)


class ModelBasedABLF(_ABLFMixin, InnerController):
    """Model-based ABLF law, eq. 44, with the true M, C, G (an oracle)::

        τ0 = −Jᵀ f + C α + G + M α̇ − K2 z2 − (z2ᵀ)⁺ (cᵀ z2)

    ``include_s=True`` adds eq. 46's −(z2ᵀ)⁺ s term. ``robot`` must implement DynamicModel.
    """

    def __init__(self, robot: DynamicModel, barrier: AsymmetricBarrier, k_i=50.0, K2=3.0, pinv: str = "damped",
                 eps: float = 1e-3, include_s: bool = False, torque_limit=None, validate: bool = True,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__(robot, barrier, torque_limit, validate, dtype)
        for attr in ("mass_matrix", "coriolis", "gravity"):
            if not callable(getattr(robot, attr, None)):
                raise TypeError(f"robot: the oracle needs a DynamicModel (missing method '{attr}')")
        if pinv not in PINV_MODES:
            raise ValueError(f"pinv: expected one of {PINV_MODES}, got {pinv!r}")
        self._init_gains(k_i, K2, dtype)
        self._init_gain_hold(None, dtype)
        self.pinv, self.eps, self.include_s = pinv, float(eps), include_s
        self.requires_inside = True

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ0 of eq. 44 (diag.model_terms = C α + G + M α̇) and diagnostics; shapes in the module docstring."""
        K2, v = self._ablf_terms(q, qd, q_r, qd_r, qdd_r, f)
        z2, alpha, alpha_dot = v.z2, v.alpha, v.alpha_dot
        M = self.robot.mass_matrix(q)
        C = self.robot.coriolis(q, qd)
        model = (C @ alpha.unsqueeze(-1) + M @ alpha_dot.unsqueeze(-1)).squeeze(-1) + self.robot.gravity(q)
        tau = model - K2 * z2 - self._jt_f(q, f)
        if self.include_s:
            tau = tau + _pinv_terms(self.pinv, self.eps, z2, v.c, v.s)
        else:
            tau = tau + _pinv_terms(self.pinv, self.eps, z2, v.c, None)
        nn_out = torch.zeros_like(tau)
        V1 = torch.log(v.kappa_2p / v.den).sum(-1) / (2 * self.barrier.p)
        tau, clipped = self._saturate(tau)
        return tau, ControlDiag(v.z1, z2, alpha, alpha_dot, nn_out, clipped, V1=V1, margin=v.gap.amin(-1),
                                inside=(v.gap > 0).all(-1), model_terms=model)
