"""Batched damped-least-squares inverse kinematics within the joint limits, for any arm with
``fk_jacobian`` (Panda, SerialArm).

One iteration, with e = [p* − p; ½ Σ_k r_k x r*_k] (orientation error from the rotation columns;
position only when no rotation is given), J the matching rows of the TCP Jacobian (m, n)::

    Δq = Jᵀ(JJᵀ + λ²I)⁻¹ e + (I − J⁺J) k (q_posture − q),    q ← q + Δq

The null-space posture term resolves redundancy smoothly, so the solution is a smooth function of
the target (needed for consistent q̇_r, q̈_r of a task).

Joint limits: an active set (the clamping loop of a bounded least-squares step). When q + Δq leaves
[q_min, q_max] at joint i, that joint is clamped: its step is fixed to s_i = (the limit it crosses) − q_i,
its column is removed from J (J_F = J·diag(F), F the free joints), and the free joints solve what is
left of the task::

    Δq_F = J_Fᵀ(J_F J_Fᵀ + λ²I)⁻¹ (e − J s) + (diag(F) − J_F⁺J_F) k F∘(q_posture − q)

repeated until no free joint leaves its range (at most n rounds). This is the step of a bounded
least-squares problem min ‖e − JΔq‖² s.t. q_min ≤ q + Δq ≤ q_max restricted to the joints that stay
free; a joint that the task drives into a limit stays there, and the others still reach the target
(where plain clipping of the unconstrained step stalls: the clipped joint's share of the step is
lost every iteration). A row whose step stays inside the limits takes the plain step, unchanged
(bit for bit) from the unclamped iteration. Converged where max(‖e‖, ‖free null-space step‖) < tol.
"""

from __future__ import annotations

import dataclasses

import torch

from ..validation import check_finite, check_tensor

__all__ = ["IKResult", "dls_ik"]


@dataclasses.dataclass
class IKResult:
    """Batched damped-least-squares IK result. ``q: (B, n)``; per-batch ``converged: (B,)`` bool,
    ``residual: (B,)`` final error: max of the task-error norm (position m + orientation rad) and the
    norm of the pending null-space posture step; ``iterations`` run; ``task_error: (B,)`` the task-error
    norm alone (position m + orientation rad, no posture part) at ``q``."""

    q: torch.Tensor
    converged: torch.Tensor
    residual: torch.Tensor
    iterations: int
    task_error: torch.Tensor | None = None


def _pinv_rows(J: torch.Tensor, reg: float, eye: torch.Tensor) -> torch.Tensor:
    """Jᵀ(JJᵀ + reg·I)⁻¹: (..., n, m) for J: (..., m, n)."""
    return J.transpose(-1, -2) @ torch.linalg.inv(J @ J.transpose(-1, -2) + reg * eye)


def dls_ik(robot, pos: torch.Tensor, rot: torch.Tensor | None = None, q0: torch.Tensor | None = None, *,
           q_posture: torch.Tensor | None = None, damping: float = 1e-3, posture_gain: float = 0.8,
           max_iters: int = 200, tol: float = 1e-12, q_min: torch.Tensor | None = None,
           q_max: torch.Tensor | None = None) -> IKResult:
    """IK of ``robot`` (needs ``n_dof``, ``q_home``, ``q_min``, ``q_max`` and ``fk_jacobian(q) -> (p, R, J6)``).

    Args:
        pos: (B, 3) target TCP positions. rot: (B, 3, 3) target rotations or None (position only).
        q0: (B, n) initial guess (default home; clipped into the limits). q_posture: (n,) or (B, n)
            (default home). damping: λ of the damped step; posture_gain: k; tol: on the residual.
        q_min, q_max: (n,) the range the solution must stay in (default the robot's joint limits; a
            task passes them shrunk by a margin to keep q_r off the limits).

    Every iterate stays inside [q_min, q_max] (±inf limits: a continuous joint is never clamped).
    """
    n = robot.n_dof
    check_tensor("pos", pos, (3,))
    check_finite("pos", pos)
    if rot is not None:
        check_tensor("rot", rot, (3, 3))
        if rot.shape[:-2] != pos.shape[:-1]:
            raise ValueError(f"rot: expected shape {tuple(pos.shape[:-1]) + (3, 3)}, got {tuple(rot.shape)}")
    home = robot.q_home.to(pos)
    lo = (robot.q_min if q_min is None else torch.as_tensor(q_min)).to(pos)
    hi = (robot.q_max if q_max is None else torch.as_tensor(q_max)).to(pos)
    q = home.expand(pos.shape[:-1] + (n,)).clone() if q0 is None else check_tensor("q0", q0, (n,)).clone()
    q = torch.minimum(torch.maximum(q, lo), hi)
    qp = home if q_posture is None else q_posture.to(pos)
    eye_t = torch.eye(6 if rot is not None else 3, dtype=pos.dtype, device=pos.device)
    eye_n = torch.eye(n, dtype=pos.dtype, device=pos.device)
    it = 0
    err = torch.full(pos.shape[:-1], float("inf"), dtype=pos.dtype, device=pos.device)
    task = err.clone()
    for it in range(1, max_iters + 1):
        p, R, J6 = robot.fk_jacobian(q)
        e = pos - p
        J = J6
        if rot is not None:
            eo = 0.5 * torch.linalg.cross(R, rot, dim=-2).sum(-1)  # Σ_k r_k x r*_k over columns
            e = torch.cat([e, eo], -1)
        else:
            J = J6[..., :3, :]
        task = e.norm(dim=-1)
        # the null-space projector uses the (nearly) undamped pseudo-inverse: a damped one leaks
        # the posture pull into the task and stalls convergence at ~λ²·‖posture error‖
        N = eye_n - _pinv_rows(J, 1e-14, eye_t) @ J
        pull = posture_gain * (qp - q)
        dn = (N @ pull[..., None])[..., 0]
        dq = (J.transpose(-1, -2) @ torch.linalg.solve(J @ J.transpose(-1, -2) + damping**2 * eye_t, e[..., None]))[..., 0]
        plain = q + dq + dn  # the unclamped iterate, in this order (the rows that stay inside keep it bit for bit)
        step = dq + dn
        # the active set: joints whose step leaves the range are clamped at the limit they cross and
        # the free ones re-solve the rest of the task (rows that stay inside keep the plain step)
        clamped = torch.zeros_like(q, dtype=torch.bool)
        fixed = torch.zeros_like(q)
        for _ in range(n):
            nxt = torch.where(clamped.any(-1, keepdim=True), q + step, plain)
            below, above = nxt < lo, nxt > hi
            new = ~clamped & (below | above)
            if not bool(new.any()):
                break
            fixed = torch.where(new, torch.where(below, lo - q, hi - q), fixed)
            clamped = clamped | new
            F = (~clamped).to(q.dtype)
            Jf = J * F[..., None, :]
            ef = e - (J @ fixed[..., None])[..., 0]
            dqf = (Jf.transpose(-1, -2) @ torch.linalg.solve(Jf @ Jf.transpose(-1, -2) + damping**2 * eye_t,
                                                             ef[..., None]))[..., 0]
            Nf = torch.diag_embed(F) - _pinv_rows(Jf, 1e-14, eye_t) @ Jf
            dnf = (Nf @ (pull * F)[..., None])[..., 0]
            rows = clamped.any(-1, keepdim=True)
            step = torch.where(rows, torch.where(clamped, fixed, dqf + dnf), step)
            dn = torch.where(rows, dnf, dn)
        # converged only when the posture is settled too: otherwise the solution depends on the
        # initial guess and q_r(t) is not a smooth function of the target
        err = torch.maximum(task, dn.norm(dim=-1))
        if bool((err < tol).all()):
            break
        q = torch.minimum(torch.maximum(torch.where(clamped.any(-1, keepdim=True), q + step, plain), lo), hi)
    return IKResult(q=q, converged=err < max(tol, 1e-9), residual=err, iterations=it, task_error=task)
