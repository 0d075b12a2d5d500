"""Cartesian virtual reference to joint references: the second-order closed-loop IK of the demo."""

from __future__ import annotations

import torch

from ..robots.panda import Panda
from .config import IKConfig

__all__ = ["CartesianReference"]


class CartesianReference:
    """Inverse kinematics for the virtual reference: x_r(t) -> q_r, q̇_r, q̈_r, mutually consistent.

    A second-order closed-loop IK whose state (q_r, q̇_r) is integrated with the same q̈_r it
    reports (semi-implicit Euler: q̇_r⁺ = q̇_r + dt q̈_r, q_r⁺ = q_r + dt q̇_r⁺), so q̇_r is exactly the
    integral of q̈_r and q_r of q̇_r — the ABLF's α̇ (analytic, docs/paper_notes.md §2.3) sees no differencing
    noise. The TCP pose error obeys ë + k_d ė + k_p e = 0 (orientation held at the home rotation),
    the redundant degree of freedom is pulled to the home posture in the null space:

        q̈_r = J⁺(a* + k_d (v* − J q̇_r) + k_p e − J̇ q̇_r) + (I − J⁺J)(k_n (q_home − q_r) − d_n q̇_r)

    with a* = [ẍ*; 0], v* = [ẋ*; 0], J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹. Shapes: targets (B, 3), state (B, n).

    An arm with fewer than 6 joints cannot hold the orientation while following x_r: the task is cut to the
    position rows (e, J, a* of the first 3 rows), as the tracking circle does (:class:`~torch_hri.tasks.circle.
    CircleTask`); the posture term keeps whatever redundancy is left. The 6-row law is unchanged for n >= 6.
    """

    def __init__(self, panda: Panda, cfg: IKConfig, q0: torch.Tensor, rotation: torch.Tensor) -> None:
        self.panda, self.cfg = panda, cfg
        self.q = q0.clone()
        self.qd = torch.zeros_like(q0)
        self.rotation = rotation
        self.q_home = panda.q_home.to(q0)
        self.rows = 6 if q0.shape[-1] >= 6 else 3  # the task's rows: the pose, or the position only
        self._eye6 = torch.eye(self.rows, dtype=q0.dtype)
        self._eye_n = torch.eye(q0.shape[-1], dtype=q0.dtype)

    def step(self, x: torch.Tensor, xd: torch.Tensor, xdd: torch.Tensor, dt: float):
        """(q_r, q̇_r, q̈_r) at the current sample for TCP targets x, ẋ, ẍ (B, 3); then advance the state."""
        c = self.cfg
        q, qd = self.q, self.qd
        p, R, J = self.panda.fk_jacobian(q)
        e = torch.cat([x - p, 0.5 * torch.linalg.cross(R, self.rotation.expand_as(R), dim=-2).sum(-1)], -1)
        Jd_qd = (self.panda.jacobian_dot(q, qd) @ qd[..., None])[..., 0]
        Jqd = (J @ qd[..., None])[..., 0]
        zero = torch.zeros_like(x)
        a = torch.cat([xdd, zero], -1) + c.kd * (torch.cat([xd, zero], -1) - Jqd) + c.kp * e - Jd_qd
        if self.rows == 3:
            a, J = a[..., :3], J[..., :3, :]
        Jt = J.transpose(-1, -2)
        Jp = Jt @ torch.linalg.inv(J @ Jt + c.damping ** 2 * self._eye6)
        null = self._eye_n - Jp @ J
        qdd = (Jp @ a[..., None])[..., 0] + (null @ (c.posture_gain * (self.q_home - q) - c.posture_damping * qd)[..., None])[..., 0]
        self.qd = qd + dt * qdd
        self.q = q + dt * self.qd
        return q, qd, qdd
