"""Nominal computed torque (± a frozen residual network): the model-based baseline of the
generalisation study.

``NominalComputedTorque`` (controller contract of ``torch_hri.inner.contract``)::

    τ = −K (q − q_r) − D (q̇ − q̇_r) + τ̂_nom(q, q̇, q̈_r) + D̂ q̇ − Jᵀ f − ŴᵀS([q, q̇, q̇, q̈_r])

τ̂_nom is the nominal model's inverse dynamics (its ``rnea``: RNEA, rigid body + armature; a model
without one gives M̂(q) q̈_r + Ĉ(q, q̇) q̇ + Ĝ(q) from the DynamicModel protocol), D̂ the nominal file's
joint damping (zeros for a model without ``damping``), −Jᵀf the measured TCP force cancelled as in
eq. 46 (``force_compensation``); the last term is the frozen residual network (``residual=None``:
nominal_ct). The gains K, D are the PD baseline's, so the only difference between pd, nominal_ct and
nominal_ct_frozen_nn is the model.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import Tensor

from ..validation import check_finite, check_tensor, per_joint
from .contract import ControlDiag, ControlModule
from .rbf import RBFCompensator

__all__ = ["NominalComputedTorque"]



class NominalComputedTorque(ControlModule):
    """PD + the nominal model's inverse dynamics at the reference acceleration (module docstring).

    Args:
        model: the nominal Panda (``rnea``, ``damping``, ``jacobian``), or any DynamicModel.
        K, D: (n,) PD gains (the franka_ros values of the PD baseline on the Panda).
        residual: optional frozen RBFCompensator (input mode "paper") trained on the residual target.
        force_compensation: cancel the measured TCP force (−Jᵀf), as the ABLF law does.
        damping_compensation: add the nominal joint damping D̂ q̇ (the file's ``damping``).
        torque_limit: (n,) saturation (None: none).
    Shapes: ``q, qd, q_r, qd_r, qdd_r: (*B, n)``, ``f: (*B, m)`` -> ``tau: (*B, n)``.
    """

    def __init__(self, model, K, D, residual: Optional[RBFCompensator] = None, force_compensation: bool = True,
                 damping_compensation: bool = True, torque_limit=None, validate: bool = True,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__(int(model.n_dof), validate)
        self.model = model
        n = self.n_dof
        self.force_dim = int(model.force_dim)
        if residual is not None:
            if residual.n_dof != n:
                raise ValueError(f"residual: has {residual.n_dof} joints but the robot has {n}")
            if residual.inputs != "paper":
                raise ValueError(f"residual: expected input mode 'paper' (Z = [q, q̇, q̇, q̈_r]), got {residual.inputs!r}")
        self.residual = residual
        self.register_buffer("K", per_joint("K", K, n, dtype, sign="nonnegative"))
        self.register_buffer("D", per_joint("D", D, n, dtype, sign="nonnegative"))
        damping = getattr(model, "damping", None)
        self.register_buffer("damping", torch.as_tensor(damping, dtype=dtype).clone()
                             if damping_compensation and damping is not None else torch.zeros(n, dtype=dtype))
        self.register_buffer("torque_limit", torch.full((n,), float("inf"), dtype=dtype) if torque_limit is None
                             else per_joint("torque_limit", torque_limit, n, dtype, sign="nonnegative"))
        self.force_compensation = force_compensation

    def check_inputs(self, q, qd, q_r, qd_r, qdd_r, f) -> None:
        """(..., n) joint signals and (..., m) force of the controller's dtype, finite."""
        n = self.n_dof
        for name, x, w in (("q", q, n), ("qd", qd, n), ("q_r", q_r, n), ("qd_r", qd_r, n), ("qdd_r", qdd_r, n),
                           ("f", f, self.force_dim)):
            check_tensor(name, x, (w,), dtype=self.K.dtype)
            check_finite(name, x)

    def _inverse_dynamics(self, q: Tensor, qd: Tensor, qdd: Tensor) -> Tensor:
        """τ̂_nom = M̂ q̈ + Ĉ q̇ + Ĝ: (*B, n), by the model's RNEA when it has one (a static choice when scripted)."""
        if hasattr(self.model, "rnea"):
            return self.model.rnea(q, qd, qdd)
        else:
            Mq = (self.model.mass_matrix(q) @ qdd[..., None])[..., 0]
            return Mq + (self.model.coriolis(q, qd) @ qd[..., None])[..., 0] + self.model.gravity(q)

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """τ_sat of the law in the module docstring and diagnostics (diag.S: the residual network's basis): (*B, n)."""
        if not torch.jit.is_scripting():
            if self.validate:
                self.check_inputs(q, qd, q_r, qd_r, qdd_r, f)
        z1 = q - q_r
        ed = qd - qd_r
        tau = -self.K * z1 - self.D * ed + self._inverse_dynamics(q, qd, qdd_r) + self.damping * qd
        if self.force_compensation:
            tau = tau - (f.unsqueeze(-2) @ self.model.jacobian(q)).squeeze(-2)
        S: Optional[Tensor] = None
        if self.residual is not None:
            # the residual network's Z = [q, q̇, q̇, q̈_r]: α = q̇ and α̇ = q̈_r on this law
            nn_out, S = self.residual({"q": q, "qd": qd, "alpha": qd, "alpha_dot": qdd_r})
            tau = tau - nn_out
        else:
            nn_out = torch.zeros_like(tau)
        lim = self.torque_limit
        sat = torch.maximum(torch.minimum(tau, lim), -lim)
        return sat, ControlDiag(z1, ed, qd_r, qdd_r, nn_out, tau - sat, S=S)

    @torch.jit.export
    def adapt(self, diag: ControlDiag, dt: float) -> None:
        """Frozen: no adaptation."""

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """The residual network's Ŵ ← Ŵ0 (a :class:`PretrainedRBF` keeps its fitted weights)."""
        if self.residual is not None:
            self.residual.reset(batch_shape)
