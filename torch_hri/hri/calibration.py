"""A no-contact calibration of the joint-torque force estimate's pose-dependent bias (``sensing.bias_calibration``).

The estimate subtracts the *nominal* model's torques, so wherever the plant differs (link masses, the sensors'
offsets) it reads a bias that depends on the pose: ``e(q) = pinv(Jᵀ)(Ĝ(q) − G(q) − o)`` at rest. Around the
demo's small workspace it is affine in the TCP offset Δx from home, and its slope S is a spring the outer loop
cannot tell from the environment's: learned through it, the law is optimal for a contact stiffness off by S.

Before the person takes the robot, nothing touching, the inner loop holds the TCP at P = 7 poses (home and
Δx = ±d along x, y, z; d = ``sensing.calibration_offset``), each reached along a half-cosine in ``MOVE_S`` and
held ``HOLD_S``; the estimate and the measured TCP offset are averaged over the last ``AVERAGE_S`` of each hold.
Least squares per axis on the P poses gives

    F̂(Δx) ≈ e0 + S Δx,        e0: (3,) [N],  S: (3, 3) [N/m]

and from then on the outer loop and the controller use F̂ − (e0 + S Δx_m), Δx_m the TCP offset from the
measured q. A real Franka user does the same when taring the load; the correction is only as good as the
bias is static (the dynamic part of the model mismatch, M̂ − M times q̈, is not in it).
"""

from __future__ import annotations

import dataclasses
import math

import torch

__all__ = ["ForceBias", "calibration_targets", "fit_force_bias", "MOVE_S", "HOLD_S", "AVERAGE_S"]

#: seconds to move between poses, to hold each, and the tail of the hold that is averaged
MOVE_S, HOLD_S, AVERAGE_S = 0.4, 0.4, 0.2


@dataclasses.dataclass
class ForceBias:
    """e(Δx) = offset + gain Δx: offset (3,) [N], gain (3, 3) [N/m]; poses (P, 3) the held TCP offsets [m],
    readings (P, 3) the averaged estimates [N], residual_rms_N the fit's rms residual per axis (3,),
    duration_s the calibration's simulated time."""

    offset: torch.Tensor
    gain: torch.Tensor
    poses: torch.Tensor
    readings: torch.Tensor
    residual_rms_N: torch.Tensor
    duration_s: float

    def __call__(self, F: torch.Tensor, dx: torch.Tensor) -> torch.Tensor:
        """The corrected force F − e(Δx): F, Δx (B, 3) → (B, 3)."""
        return F - (self.offset.to(F) + dx @ self.gain.to(F).transpose(-1, -2))

    def summary(self) -> dict:
        """result.json's ``force_sensor.calibration`` entry."""
        return {"offset_N": self.offset.tolist(), "gain_N_per_m": self.gain.tolist(),
                "poses_m": self.poses.tolist(), "residual_rms_N": self.residual_rms_N.tolist(),
                "duration_s": self.duration_s}


def calibration_targets(d: float, dt: float) -> tuple[torch.Tensor, list[tuple[int, int]]]:
    """The TCP offset to hold at every inner step, (S, 3), and per pose the [start, end) step range averaged."""
    poses = [torch.zeros(3, dtype=torch.float64)]
    for a in range(3):
        for sgn in (1.0, -1.0):
            p = torch.zeros(3, dtype=torch.float64)
            p[a] = sgn * d
            poses.append(p)
    poses.append(torch.zeros(3, dtype=torch.float64))  # back home, so the run starts where it always does
    n_move, n_hold, n_avg = (round(v / dt) for v in (MOVE_S, HOLD_S, AVERAGE_S))
    out, windows, prev = [], [], poses[0]
    for i, p in enumerate(poses):
        for j in range(n_move if i else 0):
            w = 0.5 - 0.5 * math.cos(math.pi * (j + 1) / n_move)
            out.append(prev + w * (p - prev))
        start = len(out)
        out += [p] * n_hold
        if i < len(poses) - 1:  # the last hold only settles the return
            windows.append((start + n_hold - n_avg, start + n_hold))
        prev = p
    return torch.stack(out), windows


def fit_force_bias(dx: torch.Tensor, F: torch.Tensor, duration_s: float) -> ForceBias:
    """Least squares F ≈ e0 + S dx over the P averaged poses: dx, F (P, 3). Raises ValueError for fewer than
    4 poses or poses that do not span the three axes (the fit would not fix S)."""
    if dx.shape != F.shape or dx.dim() != 2 or dx.shape[-1] != 3:
        raise ValueError(f"dx, F: expected two (P, 3) tensors, got {tuple(dx.shape)} and {tuple(F.shape)}")
    A = torch.cat([torch.ones(dx.shape[0], 1, dtype=dx.dtype), dx], -1)        # (P, 4)
    if dx.shape[0] < 4 or int(torch.linalg.matrix_rank(A)) < 4:
        raise ValueError("calibration: the held poses do not span the three axes; the bias slope is not determined")
    coef = torch.linalg.lstsq(A, F).solution                                    # (4, 3)
    res = F - A @ coef
    return ForceBias(coef[0].clone(), coef[1:].T.contiguous(), dx.clone(), F.clone(),
                     res.pow(2).mean(0).sqrt(), duration_s)
