"""The fixed tracking task: a TCP circle (radius 0.1 m, period 5 s) in the y–z plane through the
home TCP position, with the TCP orientation held at its home value, turned into joint references.

Cartesian reference (c = home TCP, ω = 2π/period)::

    x_d(t) = c + r [0, cos ωt, sin ωt],   ẋ_d = r ω [0, −sin ωt, cos ωt],   ẍ_d = −ω² (x_d − c)

Joint references: q_r(t) = IK(x_d(t), R_home) by batched damped least squares with a null-space
pull to the home posture, so q_r is a smooth function of t (the Panda's redundancy is resolved the
same way at every sample), within the joint limits shrunk by ``limit_margin`` (the IK's active set
clamps a joint at that bound and the others follow the circle: :func:`torch_hri.robots.ik.dls_ik`).
A joint the active set holds on the end of that range somewhere on the circle gives q_r(t) a corner where it
arrives and leaves (a spike of q̈_r: 163 rad/s² on MuJoCo Menagerie's so_arm100, whose wrist-pitch home is
0.09 rad from its limit, against ~1 rad/s² on every other arm). A redundant arm need not ride on it: its
null-space posture for that joint is moved into the range, to a quarter of the range from the end it touched
(then to mid-range), until no joint touches an end at :data:`POSTURE_SAMPLES` points of the circle
(:attr:`CircleTask.posture_moved`); arms whose circle keeps off the ends keep the home posture, bit for bit.
When a sample cannot be reached within those limits the reference is returned at once with
``converged`` false (no finite differences): the caller refuses the task naming the first such point
(``ik_task_error``). ``radius`` null: the tracking commands size the circle from the model first
(:mod:`torch_hri.tasks.placement`). q̇_r, q̈_r are 4th-order central differences of IK solutions at t ± h,
t ± 2h (h = 1 ms), then corrected so that the task-space part is exact: q̇_r += J⁺(ẋ_d − J q̇_r)
and q̈_r += J⁺(ẍ_d − J̇ q̇_r − J q̈_r) (ẋ_d, ẍ_d with zero angular parts). Tests check J q̇_r = ẋ_d
and J q̈_r + J̇ q̇_r = ẍ_d.

Disturbance (the paper's Sec. 4.1 force on the TCP): f(t) = [sin t + 1, cos t + 0.5, 0] N.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import torch

from ..robots.panda import Panda

__all__ = ["CircleTaskConfig", "CircleTask", "JointReference", "paper_disturbance", "ORIENTATION_SIGMA_MIN",
           "POSTURE_SAMPLES", "PIN_TOL", "POSTURE_STEPS"]

#: smallest singular value of the (6, n) TCP Jacobian (rows m/rad and rad/rad) at home below which the circle is
#: tracked in position only. Near a wrist singularity holding the orientation takes joint speeds ~ |ẋ_d| / σ_min:
#: MuJoCo Menagerie's Trossen vx300s and wx250s sit at σ_min = 0.017 and 0.014 at home, and their circles of 5 cm
#: (6 cm/s) asked forearm roll and wrist rotate for 6.5 and 8.2 rad/s through a near-alignment; the other
#: orientation-holding arms of Menagerie have 0.056 or more at home and 0.047 or more along their circles
ORIENTATION_SIGMA_MIN = 0.03
#: points of the circle at which the IK's solutions are checked for joints held on the end of their range
POSTURE_SAMPLES = 96
#: rad: a joint this close to the end of the IK's range is held there by the active set
PIN_TOL = 1e-9
#: the posture of a joint held on an end of its range moves to these fractions of the range from that end
POSTURE_STEPS = (0.25, 0.5)


@dataclasses.dataclass
class CircleTaskConfig:
    # m; null: placed and sized from the model by the tracking commands (torch_hri.tasks.placement)
    radius: Optional[float] = 0.1
    period: float = 5.0  # s
    fd_step: float = 1e-3  # s, step of the differences that give q̇_r, q̈_r
    # rad the IK keeps q_r inside the joint limits (per joint at most a quarter of its range); null: derived by
    # the tracking commands (the larger ablf.bound_margin + 0.02 rad); CircleTask alone reads null as 0
    limit_margin: Optional[float] = None


@dataclasses.dataclass
class JointReference:
    """``t: (T,)``; ``q_r, qd_r, qdd_r: (T, n)``; Cartesian ``x_d, xd_d, xdd_d: (T, 3)``;
    ``ik_residual: (T,)`` and ``converged`` (all samples solved); ``ik_task_error: (T,)`` the IK's task
    error alone (m + rad, no posture part; None when unknown). Not converged: q̇_r, q̈_r are zeros (the
    finite differences are skipped)."""

    t: torch.Tensor
    q_r: torch.Tensor
    qd_r: torch.Tensor
    qdd_r: torch.Tensor
    x_d: torch.Tensor
    xd_d: torch.Tensor
    xdd_d: torch.Tensor
    ik_residual: torch.Tensor
    converged: bool
    ik_task_error: Optional[torch.Tensor] = None


def paper_disturbance(t: torch.Tensor) -> torch.Tensor:
    """f(t) = [sin t + 1, cos t + 0.5, 0] N: ``t: (...)`` -> ``(..., 3)``."""
    return torch.stack([torch.sin(t) + 1.0, torch.cos(t) + 0.5, torch.zeros_like(t)], -1)


class CircleTask:
    """The TCP circle (Table II analogue) for an injected robot model (:class:`Panda` or any
    :class:`~torch_hri.robots.SerialArm`): radius ``cfg.radius`` in the world y-z plane around the
    home TCP position, holding the home orientation (position only for arms with fewer than 6 joints)."""

    def __init__(self, panda: Panda, cfg: CircleTaskConfig | None = None) -> None:
        self.panda = panda
        self.cfg = cfg or CircleTaskConfig()
        if self.cfg.radius is None:
            raise ValueError("task.radius: null (derived from the model) must be resolved before the task is built "
                             "(torch_hri.tasks.placement.place_circle), or give a radius in m")
        if not (self.cfg.radius > 0 and self.cfg.period > 0 and self.cfg.fd_step > 0):
            raise ValueError(f"CircleTaskConfig: radius, period, fd_step must be > 0, got {self.cfg}")
        m = self.cfg.limit_margin
        if m is not None and not (math.isfinite(m) and m >= 0):
            raise ValueError(f"task.limit_margin: must be a finite margin >= 0 rad (or null), got {m!r}")
        q_h = panda.q_home.to(torch.float64)
        p, R = panda.fk(q_h)
        self.centre = p
        self.rotation = R
        self.singular_at_home = False  # the 6-D Jacobian at home is rank deficient (holds_orientation)
        if getattr(panda, "n_dof", 7) >= 6 and hasattr(panda, "jacobian6"):
            self.singular_at_home = bool(torch.linalg.svdvals(panda.jacobian6(q_h))[-1] < ORIENTATION_SIGMA_MIN)
        self.q_min, self.q_max = self.ik_limits(panda, m or 0.0)
        # the null-space posture of the margined IK: home moved inside the range (so that the pull does not press
        # a joint whose home is near a limit), and off the end of the range where the circle pins a joint there
        self.posture = torch.minimum(torch.maximum(q_h, self.q_min), self.q_max)
        self.posture_moved: dict[int, float] = {}  # joint index -> posture [rad], the joints moved off an end
        # (sample, joint) pairs of the POSTURE_SAMPLES checked that still sit on an end of the range (q_r has corners);
        # None: not checked (no limit_margin, or the circle is out of reach)
        self.range_end_samples: int | None = None
        if m:
            self._settle_posture()

    def pinned_samples(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(lo, hi): (N, n) bool, the samples of ``q: (N, n)`` on the lower / upper end of the IK's range (within
        :data:`PIN_TOL`), on joints with both limits finite (a continuous joint has no end)."""
        finite = torch.isfinite(self.q_min) & torch.isfinite(self.q_max)
        return ((q - self.q_min) <= PIN_TOL) & finite, ((self.q_max - q) <= PIN_TOL) & finite

    def pinned(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(at_lo, at_hi): (n,) bool, the joints that ``q: (N, n)`` holds on the lower / upper end of the IK's
        range (within :data:`PIN_TOL`) at one sample or more; continuous joints never."""
        lo, hi = self.pinned_samples(q)
        return lo.any(0), hi.any(0)

    def _settle_posture(self) -> None:
        """Move the posture of the joints the circle holds on an end of their range (module docstring).

        Each pinned joint steps through :data:`POSTURE_STEPS` on its own (a joint first pinned in a later round
        starts at the first step); every candidate is solved again, and the posture kept is the one with the
        fewest pinned samples, the home posture unless a moved one strictly reduces them and converges."""
        t = torch.arange(POSTURE_SAMPLES, dtype=torch.float64) * (self.cfg.period / POSTURE_SAMPLES)
        width = self.q_max - self.q_min
        home = self.posture.clone()
        res = self._ik(t, None)
        if not bool(res.converged.all()):
            return  # out of reach: the caller refuses the circle with the IK's own error
        lo, hi = self.pinned_samples(res.q)
        best, best_count = home, int((lo | hi).sum())
        step = [0] * len(width)
        for _ in range(2 * len(POSTURE_STEPS)):
            at_lo, at_hi = lo.any(0), hi.any(0)
            pins = at_lo | at_hi
            if not bool(pins.any()):
                break
            posture = self.posture.clone()
            for i in torch.nonzero(pins).flatten().tolist():
                if step[i] >= len(POSTURE_STEPS):
                    continue
                frac = POSTURE_STEPS[step[i]]
                step[i] += 1
                if bool(at_lo[i]) and bool(at_hi[i]):
                    posture[i] = self.q_min[i] + 0.5 * width[i]
                elif bool(at_hi[i]):
                    posture[i] = self.q_max[i] - frac * width[i]
                else:
                    posture[i] = self.q_min[i] + frac * width[i]
            if torch.equal(posture, self.posture):
                break  # every pinned joint is at its last step
            self.posture = posture
            res = self._ik(t, None)
            if not bool(res.converged.all()):
                break
            lo, hi = self.pinned_samples(res.q)
            c = int((lo | hi).sum())
            if c < best_count:
                best, best_count = posture.clone(), c
        self.posture = best
        self.posture_moved = {i: float(best[i]) for i in range(len(width)) if bool(best[i] != home[i])}
        self.range_end_samples = best_count

    @staticmethod
    def ik_limits(robot, margin: float) -> tuple[torch.Tensor, torch.Tensor]:
        """The range the IK keeps q_r in: [q_min + m_i, q_max − m_i] with m_i = min(margin, ¼ (q_max − q_min)_i)
        (a narrow joint keeps half its range; a continuous joint, ±inf, is unbounded). Each (n,) float64."""
        lo, hi = robot.q_min.to(torch.float64), robot.q_max.to(torch.float64)
        if margin <= 0:
            return lo, hi
        width = hi - lo
        m = torch.where(torch.isfinite(width), torch.clamp(0.25 * width, max=margin), torch.full_like(width, margin))
        return lo + m, hi - m

    @property
    def omega(self) -> float:
        """Angular frequency ω = 2π / period of the circle [rad/s]."""
        return 2 * math.pi / self.cfg.period

    def cartesian(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x_d, ẋ_d, ẍ_d: each ``(..., 3)`` for ``t: (...)`` (float64)."""
        t = t.to(torch.float64)
        r, w = self.cfg.radius, self.omega
        z = torch.zeros_like(t)
        c, s = torch.cos(w * t), torch.sin(w * t)
        x = self.centre + r * torch.stack([z, c, s], -1)
        xd = r * w * torch.stack([z, -s, c], -1)
        xdd = -(w * w) * r * torch.stack([z, c, s], -1)
        return x, xd, xdd

    @property
    def holds_orientation(self) -> bool:
        """True when the arm has >= 6 joints and its TCP Jacobian (6, n) has full rank at home
        (σ_min >= :data:`ORIENTATION_SIGMA_MIN`): the TCP keeps its home orientation along the circle.
        An arm with fewer joints, or one whose home pose is a singularity (MuJoCo Menagerie's AgileX Piper:
        joint 5 at 0 aligns joints 4 and 6, σ_min = 0), tracks the position only: around a singular home the
        orientation is held only by turning the aligned joints through large angles within a few ms (the
        IK stalled at the circle's second sample); near one (σ_min below 0.03, e.g. Trossen's vx300s) it takes
        several rad/s of the aligned joints."""
        return getattr(self.panda, "n_dof", 7) >= 6 and not self.singular_at_home

    def _ik(self, t: torch.Tensor, q0: torch.Tensor | None):
        x, _, _ = self.cartesian(t)
        R = self.rotation.expand(t.shape + (3, 3)) if self.holds_orientation else None
        if not self.cfg.limit_margin:
            return self.panda.ik(x, R, q0)
        from ..robots.ik import dls_ik

        # the IK of Panda.ik / SerialArm.ik (dls_ik, same defaults) in the margined range, with the posture above
        return dls_ik(self.panda, x, R, q0, q_posture=self.posture, q_min=self.q_min, q_max=self.q_max)

    def joint_reference(self, t: torch.Tensor) -> JointReference:
        """Joint references at the times ``t: (T,)`` (float64)."""
        if not isinstance(t, torch.Tensor) or t.dim() != 1:
            raise ValueError(f"t: expected a 1-D tensor of times (T,), got {getattr(t, 'shape', type(t))}")
        t = t.to(torch.float64)
        h = self.cfg.fd_step
        res = self._ik(t, None)
        q = res.q
        x, xd, xdd = self.cartesian(t)
        if not bool(res.converged.all()):  # refused by the caller: the differences would be of a wrong q_r
            z = torch.zeros_like(q)
            return JointReference(t, q, z, z.clone(), x, xd, xdd, res.residual, False, res.task_error)
        qs = {k: self._ik(t + k * h, q).q for k in (-2, -1, 1, 2)}
        qd = (qs[-2] - 8 * qs[-1] + 8 * qs[1] - qs[2]) / (12 * h)
        qdd = (-qs[-2] + 16 * qs[-1] - 30 * q + 16 * qs[1] - qs[2]) / (12 * h * h)
        rows = 6 if self.holds_orientation else 3
        J = self.panda.jacobian6(q)[..., :rows, :]
        Jp = torch.linalg.pinv(J)
        zero3 = torch.zeros_like(xd)
        v = torch.cat([xd, zero3], -1)[..., :rows]
        qd = qd + (Jp @ (v - (J @ qd[..., None])[..., 0])[..., None])[..., 0]
        Jd = self.panda.jacobian_dot(q, qd)[..., :rows, :]
        a = torch.cat([xdd, zero3], -1)[..., :rows]
        qdd = qdd + (Jp @ (a - (Jd @ qd[..., None])[..., 0] - (J @ qdd[..., None])[..., 0])[..., None])[..., 0]
        return JointReference(t, q, qd, qdd, x, xd, xdd, res.residual, True, res.task_error)

    def disturbance(self, t: torch.Tensor) -> torch.Tensor:
        """The external force on the TCP, f(t) = [sin t + 1, cos t + 0.5, 0] N (:func:`paper_disturbance`).

        t: (...) time [s] -> (..., 3) force [N] in the world frame.
        """
        return paper_disturbance(t)
