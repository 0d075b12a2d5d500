"""Joint-space baselines for the Panda: PD + nominal gravity compensation, PID with anti-windup, and
the wrappers that add the nominal model's terms the real robot adds in torque mode.

All follow the controller contract of :mod:`torch_hri.inner.contract` (``ControlModule``)::

    tau, diag = controller(q, qd, q_r, qd_r, qdd_r, f)      # all (*B, n); f (*B, m) is ignored by PD/PID
    controller.adapt(diag, dt)                             # PID: integral step; PD: no-op
    controller.reset(batch_shape)

PD (franka_ros ``joint_impedance_example`` gains, plus the gravity the real robot compensates itself,
here from the *nominal* model while the plant is perturbed)::

    τ = −K (q − q_r) − D (q̇ − q̇_r) + Ĝ(q)
    K = (600, 600, 600, 600, 250, 150, 50) N·m/rad,  D = (50, 50, 50, 20, 20, 20, 10) N·m·s/rad

PID adds −K_I ∫(q − q_r) dt with two anti-windup measures: conditional integration (a joint's
integral is frozen while its torque is saturated *and* integrating would push further into the
limit) and a clamp |∫z1| ≤ i_max per joint.
"""

from __future__ import annotations

from typing import List, Tuple

import torch
from torch import Tensor

from .contract import ControlDiag, ControlModule, diag_with
from ..robots.base import DynamicModel
from ..validation import check_finite, check_tensor, per_joint

__all__ = ["PDGravity", "PIDGravity", "GravityCompensated", "NominalFeedforward", "FRANKA_K", "FRANKA_D"]

FRANKA_K = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
FRANKA_D = (50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0)



def _check_inner(inner, wrapper: str) -> None:
    if not isinstance(inner, ControlModule):
        raise TypeError(f"{wrapper}: inner must be a torch_hri.inner.ControlModule (the controller contract), "
                        f"got {type(inner).__name__}")


class PDGravity(ControlModule):
    """τ = −K z1 − D (q̇ − q̇_r) + Ĝ(q), saturated at ``torque_limit``; z1 = q − q_r.

    Args:
        model: the nominal DynamicModel (gravity only is used).
        K, D: (n,) stiffness and damping (default franka_ros, n = 7). torque_limit: (n,) or None.
        gravity_compensation: add Ĝ(q) (default True, as on the real robot).
    Diagnostics: z2 = q̇ − q̇_r (α = q̇_r, α̇ = q̈_r), nn_out zeros, tau_clipped = τ − τ_sat.
    """

    def __init__(self, model: DynamicModel, K=FRANKA_K, D=FRANKA_D, torque_limit=None,
                 gravity_compensation: bool = True, validate: bool = True, dtype=torch.float64) -> None:
        super().__init__(int(model.n_dof), validate)
        self.model = model
        n = self.n_dof
        self.register_buffer("K", per_joint("K", K, n, dtype, sign="nonnegative"))
        self.register_buffer("D", per_joint("D", D, n, dtype, sign="nonnegative"))
        self.register_buffer("torque_limit", torch.full((n,), float("inf"), dtype=dtype) if torque_limit is None
                             else per_joint("torque_limit", torque_limit, n, dtype, sign="nonnegative"))
        self.gravity_compensation = gravity_compensation

    def check_inputs(self, q, qd, q_r, qd_r, qdd_r, f) -> None:
        """(..., n) joint signals of the controller's dtype, finite (f is not used)."""
        for name, x in (("q", q), ("qd", qd), ("q_r", q_r), ("qd_r", qd_r), ("qdd_r", qdd_r)):
            check_tensor(name, x, (self.n_dof,), dtype=self.K.dtype)
            check_finite(name, x)

    def _pd(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        z1 = q - q_r
        ed = qd - qd_r
        tau = -self.K * z1 - self.D * ed
        if self.gravity_compensation:
            tau = tau + self.model.gravity(q)
        return z1, ed, tau

    def _saturate(self, tau: Tensor) -> Tuple[Tensor, Tensor]:
        lim = self.torque_limit
        sat = torch.maximum(torch.minimum(tau, lim), -lim)
        return sat, tau - sat  # the inner loop's TorqueSaturation convention: clipped = τ − τ_sat

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ_sat of τ = −K z1 − D (q̇ − q̇_r) + Ĝ(q) and diagnostics: (*B, n) each; f is not used."""
        if not torch.jit.is_scripting():
            if self.validate:
                self.check_inputs(q, qd, q_r, qd_r, qdd_r, f)
        z1, ed, tau = self._pd(q, qd, q_r, qd_r)
        tau, clipped = self._saturate(tau)
        return tau, ControlDiag(z1, ed, qd_r, qdd_r, torch.zeros_like(tau), clipped)


class PIDGravity(PDGravity):
    """PD + gravity compensation − K_I ∫(q − q_r) dt with conditional integration and a clamp.

    The other arguments are those of :class:`PDGravity`. The integral is per-robot state
    ``(*batch, n)``, reported as ``diag.integral`` (its value before this step's ``adapt``).

    Args:
        K_I: (n,) integral gains (N·m/(rad·s)).
        i_max: (n,) or scalar clamp on |∫z1| (rad·s).
    """

    def __init__(self, model: DynamicModel, K_I, K=FRANKA_K, D=FRANKA_D, i_max=0.05, torque_limit=None,
                 gravity_compensation: bool = True, validate: bool = True, dtype=torch.float64) -> None:
        super().__init__(model, K, D, torque_limit, gravity_compensation, validate, dtype)
        self.register_buffer("K_I", per_joint("K_I", K_I, self.n_dof, dtype, sign="nonnegative"))
        self.register_buffer("i_max", per_joint("i_max", i_max, self.n_dof, dtype, sign="nonnegative"))
        self.integral = torch.zeros(self.n_dof, dtype=dtype)

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ_sat of the PD law − K_I ∫z1 dt and diagnostics (diag.integral: the integral used); f is not used."""
        if not torch.jit.is_scripting():
            if self.validate:
                self.check_inputs(q, qd, q_r, qd_r, qdd_r, f)
        z1, ed, tau = self._pd(q, qd, q_r, qd_r)
        tau = tau - self.K_I * self.integral
        tau, clipped = self._saturate(tau)
        return tau, ControlDiag(z1, ed, qd_r, qdd_r, torch.zeros_like(tau), clipped,
                                integral=self.integral.expand_as(z1))

    @torch.jit.export
    def adapt(self, diag: ControlDiag, dt: float) -> None:
        """∫z1 += dt·z1, except where the torque is clipped and z1 would deepen the saturation."""
        z1, clipped = diag.z1, diag.tau_clipped
        # the integral's torque is −K_I·∫z1: integrating z1 < 0 raises τ, so it winds up when the
        # upper limit clipped (clipped = τ − τ_sat > 0) and vice versa
        windup = ((clipped > 0) & (z1 < 0)) | ((clipped < 0) & (z1 > 0))
        step = torch.where(windup, torch.zeros_like(z1), z1 * dt)
        self.integral = torch.maximum(torch.minimum(self.integral + step, self.i_max), -self.i_max)

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """∫z1 ← 0 with shape (*batch_shape, n)."""
        self.integral = torch.zeros(list(batch_shape) + [self.n_dof], dtype=self.K.dtype, device=self.K.device)


class _Wrapper(ControlModule):
    """What both wrappers share: the inner controller and the nominal model, and ``adapt``, ``reset``
    and ``validate`` forwarded to the inner controller (a wrapper has no state of its own)."""

    __jit_unused_properties__ = ["validate"]  # eager-only switch; scripted forwards never validate

    def __init__(self, inner: ControlModule, model: DynamicModel) -> None:
        _check_inner(inner, type(self).__name__)
        super().__init__(inner.n_dof, inner.validate)
        self.inner = inner
        self.model = model

    @property
    def validate(self) -> bool:
        """The inner controller's input checks (setting it switches them)."""
        return self.inner.validate

    @validate.setter
    def validate(self, value: bool) -> None:
        if "inner" in self._modules:  # the base __init__ sets it before inner exists
            self.inner.validate = value

    def check_inputs(self, q, qd, q_r, qd_r, qdd_r, f) -> None:
        """The inner controller's checks."""
        self.inner.check_inputs(q, qd, q_r, qd_r, qdd_r, f)

    @torch.jit.export
    def adapt(self, diag: ControlDiag, dt: float) -> None:
        """The inner controller's adaptive step (the wrapper has no state)."""
        self.inner.adapt(diag, dt)

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """The inner controller's reset."""
        self.inner.reset(batch_shape)


class GravityCompensated(_Wrapper):
    """τ = inner(q, q̇, …) + Ĝ(q): the torque-mode Panda adds its own (nominal) gravity model to every
    commanded torque, so every controller compared on the simulated Panda gets the same Ĝ(q).

    ``inner`` is any :class:`~torch_hri.inner.contract.ControlModule`; this wrapper forwards
    ``adapt``, ``reset`` and ``validate`` and reports Ĝ(q) (*B, n) as ``diag.gravity``.
    """

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """inner τ + Ĝ(q) and inner diagnostics with diag.gravity = Ĝ(q): (*B, n)."""
        tau, diag = self.inner(q, qd, q_r, qd_r, qdd_r, f)
        g = self.model.gravity(q)
        return tau + g, diag_with(diag, gravity=g)


class NominalFeedforward(_Wrapper):
    """τ = inner(…) + M̂(q) q̈_r with the nominal mass matrix (an option of the double loop, not eq. 46):
    the reference acceleration steps of the held outer-loop input are then followed without a
    velocity transient. ``model`` is a DynamicModel; M̂(q) q̈_r (*B, n) is reported as ``diag.feedforward``.
    """

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """inner τ + M̂(q) q̈_r and inner diagnostics with diag.feedforward = M̂(q) q̈_r: (*B, n)."""
        tau, diag = self.inner(q, qd, q_r, qd_r, qdd_r, f)
        ff = (self.model.mass_matrix(q) @ qdd_r[..., None])[..., 0]
        return tau + ff, diag_with(diag, feedforward=ff)
