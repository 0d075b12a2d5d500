"""ABLF + RBFNN with a bounded virtual control, for arms whose torques saturate.

Eq. 35–36 ask the joint velocity to follow α = q̇_r − T(z1), T_i = k_i (k_a,i + z1,i)(k_b,i − z1,i) z1,i.
With wide bounds (the joint limits) T reaches tens of rad/s for large initial errors, the law then
commands torques far beyond τ_max, and the saturated arm swings until the joint coupling carries a
joint across its bound (docs/panda.md). :class:`BoundedABLFController` keeps eq. 46 but saturates
the virtual control's correction per joint::

    T̄_i = sat_{t_i}(T_i) = max(−t_i, min(t_i, T_i)),   α = q̇_r − T̄,   α̇ = q̈_r − 1[|T_i| < t_i] Ṫ_i

so |α − q̇_r| ≤ t (choose t + max|q̇_r| below the joint velocity limit). The barrier argument is
unchanged where it matters: with ż1 = z2 − T̄ and c_i = z1,i/(κ_i² − z1,i²),

    V̇1 = Σ_i c_i ż1,i = −Σ_i c_i T̄_i + cᵀ z2,    c_i T̄_i ≥ 0 inside the bounds

because sat keeps the sign of T_i, which is the sign of z1,i inside (k_a + z1 > 0, k_b − z1 > 0); the
(z2ᵀ)⁺ terms of eq. 46 cancel cᵀz2 as before. What the bound cannot give is torque: if the torque
needed to keep z2 small exceeds τ_max, no law keeps the guarantee, and
:mod:`torch_hri.sim.feasibility` says for which starts a torque-feasible motion provably exists.

``freeze_above``: adaptation is switched off per joint while |z2,i| exceeds it (during saturated
transients the adaptive law would only integrate the saturation error into Ŵ): the law sees z2,i = 0
there (the gate ``adapt_z2``, which ``adapt`` and ``adapt_rate`` share, so the RK4 cross-check and the
benchmark's traced step freeze the same joints). With e-modification that stops Ŵ on those joints;
leakage that does not scale with |z2| (σ-modification, the low-frequency term κ(Ŵ − Ŵ_f)) keeps acting.

The saturation is the hook ``_shape_virtual_control`` on :func:`~torch_hri.inner.controllers.virtual_control`:
it takes T and Ṫ from it and returns α, α̇, z2 of the bounded law; everything else is eq. 46's code.
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

from ..robots.base import KinematicModel
from .barrier import AsymmetricBarrier
from .contract import ControlDiag
from .controllers import ABLFController, VirtualControl
from .rbf import RBFCompensator
from ..validation import per_joint

__all__ = ["BoundedABLFController"]


class BoundedABLFController(ABLFController):
    """Eq. 46 with the bounded virtual control of the module docstring.

    Args:
        t_max: t per joint [rad/s], scalar or (n,), > 0.
        freeze_above: |z2| [rad/s] above which a joint's weights are not adapted (None: always adapt).
        Others: as :class:`~torch_hri.inner.controllers.ABLFController`.
    """

    def __init__(self, robot: KinematicModel, barrier: AsymmetricBarrier, k_i=50.0, K2=3.0,
                 compensator: Optional[RBFCompensator] = None, pinv: str = "damped", eps: float = 1e-3,
                 t_max: float | Sequence[float] | Tensor = 1.0, freeze_above: Optional[float] = None,
                 torque_limit=None, validate: bool = True, dtype: torch.dtype = torch.float64,
                 gain_hold: Optional[Tensor] = None) -> None:
        super().__init__(robot, barrier, k_i, K2, compensator, pinv, eps, torque_limit, validate, dtype, gain_hold)
        self.register_buffer("t_max", per_joint("t_max", t_max, self.n_dof, dtype))
        if freeze_above is not None and not freeze_above > 0:
            raise ValueError(f"freeze_above: must be > 0 or None, got {freeze_above}")
        self.freeze_above = float("inf") if freeze_above is None else float(freeze_above)

    def _shape_virtual_control(self, vc: VirtualControl, qd: Tensor, qd_r: Tensor, qdd_r: Tensor) -> VirtualControl:
        """α = q̇_r − sat_t(T), α̇ = q̈_r − 1[|T| < t] Ṫ and z2 = q̇ − α, from eq. 35's T and Ṫ (module docstring)."""
        tm = self.t_max.to(qd.dtype)
        T, Tdot = vc.T, vc.T_dot
        inside = T.abs() < tm
        T = torch.maximum(torch.minimum(T, tm), -tm)
        Tdot = torch.where(inside, Tdot, torch.zeros_like(Tdot))
        alpha = qd_r - T
        alpha_dot = qdd_r - Tdot
        return VirtualControl(vc.z1, qd - alpha, alpha, alpha_dot, T, Tdot, vc.c, vc.s, vc.den, vc.kappa_2p, vc.gap)

    @torch.jit.export
    def adapt_z2(self, diag: ControlDiag) -> Tensor:
        """The adaptation gate: z2,i replaced by 0 on the joints where |z2,i| > ``freeze_above``
        (``adapt`` and ``adapt_rate`` both use it)."""
        return torch.where(diag.z2.abs() > self.freeze_above, torch.zeros_like(diag.z2), diag.z2)
