"""Joint-space baselines for the Panda: PD + nominal gravity compensation, and PID with anti-windup.

Both follow the inner-loop forward contract (``torch_hri.inner.controllers``)::

    tau, diag = controller(q, qd, q_r, qd_r, qdd_r, f)      # all (B, 7); f (B, m) is ignored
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

from typing import Dict, Sequence

import torch
from torch import nn

from .robots.base import DynamicModel
from .validation import check_finite, check_tensor

__all__ = ["PDGravity", "PIDGravity", "GravityCompensated", "FRANKA_K", "FRANKA_D"]

FRANKA_K = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
FRANKA_D = (50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0)


def _vec(name: str, x, n: int, dtype, positive: bool = True) -> torch.Tensor:
    t = torch.as_tensor(x, dtype=dtype).clone()
    if t.dim() == 0:
        t = t.expand(n).clone()
    if t.shape != (n,) or not bool(torch.isfinite(t).all()) or (positive and not bool((t >= 0).all())):
        raise ValueError(f"{name}: expected {n} finite values >= 0 (or a scalar), got {t.tolist()}")
    return t


class PDGravity(nn.Module):
    """τ = −K z1 − D (q̇ − q̇_r) + Ĝ(q), saturated at ``torque_limit``.

    Args:
        model: the nominal DynamicModel (gravity only is used).
        K, D: (7,) stiffness and damping (default franka_ros). torque_limit: (7,) or None.
        gravity_compensation: add Ĝ(q) (default True, as on the real robot).
    """

    def __init__(self, model: DynamicModel, K=FRANKA_K, D=FRANKA_D, torque_limit=None,
                 gravity_compensation: bool = True, validate: bool = True, dtype=torch.float64) -> None:
        super().__init__()
        self.model = model
        n = self.n_dof = int(model.n_dof)
        self.register_buffer("K", _vec("K", K, n, dtype))
        self.register_buffer("D", _vec("D", D, n, dtype))
        self.register_buffer("torque_limit", torch.full((n,), float("inf"), dtype=dtype) if torque_limit is None
                             else _vec("torque_limit", torque_limit, n, dtype))
        self.gravity_compensation = gravity_compensation
        self.validate = validate

    def _check(self, **xs: torch.Tensor) -> None:
        for name, x in xs.items():
            check_tensor(name, x, (self.n_dof,), dtype=self.K.dtype)
            check_finite(name, x)

    def _pd(self, q, qd, q_r, qd_r):
        z1 = q - q_r
        ed = qd - qd_r
        tau = -self.K * z1 - self.D * ed
        if self.gravity_compensation:
            tau = tau + self.model.gravity(q)
        return z1, ed, tau

    def _saturate(self, tau):
        lim = self.torque_limit
        sat = torch.maximum(torch.minimum(tau, lim), -lim)
        return sat, tau - sat  # the inner loop's TorqueSaturation convention: clipped = τ − τ_sat

    def forward(self, q, qd, q_r, qd_r, qdd_r, f) -> tuple[torch.Tensor, Dict[str, torch.Tensor]]:
        if self.validate:
            self._check(q=q, qd=qd, q_r=q_r, qd_r=qd_r, qdd_r=qdd_r)
        z1, ed, tau = self._pd(q, qd, q_r, qd_r)
        tau, clipped = self._saturate(tau)
        return tau, {"z1": z1, "z2": ed, "alpha": qd_r, "alpha_dot": qdd_r, "nn_out": torch.zeros_like(tau),
                     "tau_clipped": clipped}

    def adapt(self, diag: Dict[str, torch.Tensor], dt: float) -> None:
        """No internal state."""

    def reset(self, batch_shape: Sequence[int] = ()) -> None:
        """No internal state."""


class PIDGravity(PDGravity):
    """PD + gravity compensation − K_I ∫(q − q_r) dt with conditional integration and a clamp.

    Args:
        K_I: (7,) integral gains (N·m/(rad·s)). i_max: (7,) or scalar clamp on |∫z1| (rad·s).
        Other arguments as :class:`PDGravity`. The integral is per-robot state ``(*batch, 7)``.
    """

    def __init__(self, model: DynamicModel, K_I, K=FRANKA_K, D=FRANKA_D, i_max=0.05, torque_limit=None,
                 gravity_compensation: bool = True, validate: bool = True, dtype=torch.float64) -> None:
        super().__init__(model, K, D, torque_limit, gravity_compensation, validate, dtype)
        self.register_buffer("K_I", _vec("K_I", K_I, self.n_dof, dtype))
        self.register_buffer("i_max", _vec("i_max", i_max, self.n_dof, dtype))
        self.integral = torch.zeros(self.n_dof, dtype=dtype)

    def forward(self, q, qd, q_r, qd_r, qdd_r, f):
        if self.validate:
            self._check(q=q, qd=qd, q_r=q_r, qd_r=qd_r, qdd_r=qdd_r)
        z1, ed, tau = self._pd(q, qd, q_r, qd_r)
        tau = tau - self.K_I * self.integral
        tau, clipped = self._saturate(tau)
        return tau, {"z1": z1, "z2": ed, "alpha": qd_r, "alpha_dot": qdd_r, "nn_out": torch.zeros_like(tau),
                     "tau_clipped": clipped, "integral": self.integral.expand_as(z1)}

    def adapt(self, diag: Dict[str, torch.Tensor], dt: float) -> None:
        """∫z1 += dt·z1, except where the torque is clipped and z1 would deepen the saturation."""
        z1, clipped = diag["z1"], diag["tau_clipped"]
        # the integral's torque is −K_I·∫z1: integrating z1 < 0 raises τ, so it winds up when the
        # upper limit clipped (clipped = τ − τ_sat > 0) and vice versa
        windup = ((clipped > 0) & (z1 < 0)) | ((clipped < 0) & (z1 > 0))
        step = torch.where(windup, torch.zeros_like(z1), z1 * dt)
        self.integral = torch.maximum(torch.minimum(self.integral + step, self.i_max), -self.i_max)

    def reset(self, batch_shape: Sequence[int] = ()) -> None:
        self.integral = torch.zeros(tuple(batch_shape) + (self.n_dof,), dtype=self.K.dtype, device=self.K.device)


class GravityCompensated(nn.Module):
    """τ = inner(q, q̇, …) + Ĝ(q): the torque-mode Panda adds its own (nominal) gravity model to every
    commanded torque, so every controller compared on the simulated Panda gets the same Ĝ(q).

    ``inner`` keeps the forward/adapt/reset contract; this wrapper forwards ``adapt`` and ``reset``
    and adds ``"gravity"`` (B, 7) to the diagnostics.
    """

    def __init__(self, inner: nn.Module, model: DynamicModel) -> None:
        super().__init__()
        self.inner = inner
        self.model = model

    def forward(self, q, qd, q_r, qd_r, qdd_r, f):
        tau, diag = self.inner(q, qd, q_r, qd_r, qdd_r, f)
        g = self.model.gravity(q)
        diag["gravity"] = g
        return tau + g, diag

    def adapt(self, diag, dt: float) -> None:
        self.inner.adapt(diag, dt)

    def reset(self, batch_shape: Sequence[int] = ()) -> None:
        self.inner.reset(batch_shape)
