"""Where the default tracking circle goes on an arm we know nothing about: placed and sized from the model.

The circle (:class:`~torch_hri.tasks.circle.CircleTask`: world y-z plane, home orientation held on
arms with >= 6 joints) stays centred at the home TCP c = p(q_home). Its radius starts at

    r_0 = min(RADIUS_CAP, REACH_FRACTION · reach),   reach = Σ_i ‖o_{i+1} − o_i‖ + ‖p_tcp − o_n‖

(o_i the joint anchors at home: the length of the kinematic chain from the first joint to the TCP,
an upper bound of how far the TCP gets from the first joint), so an arm of a metre or more keeps the
paper's 0.1 m and a small arm gets a circle in proportion. The circle is then checked at
``N_POINTS`` samples x_k = c + r [0, cos θ_k, sin θ_k], θ_k = 2πk/N, solved by the task's own IK
(within the joint limits shrunk by ``task.limit_margin``, from home, as the reference is solved):

- reachable: the IK converges at every sample (task error < 1e-9);
- off the limits: every joint at least ``limit_margin`` from its limits, and none held on the end of the IK's
  range there (continuous joints excepted), after the task moved the posture of such joints into the range
  (:attr:`~torch_hri.tasks.circle.CircleTask.posture_moved`): a joint held there gives q_r(t) a corner;
- away from singularities: σ_min(J_p(q_k)) >= SIGMA_FRACTION · reach, the smallest singular value of
  the (3, n) position Jacobian [m/rad] (near 0 the joint velocities of the circle blow up), and where the
  circle holds the orientation σ_min(J(q_k)) of the (6, n) Jacobian >= ORIENTATION_SIGMA_MIN as at home.

A failing circle is shrunk, r ← SHRINK · r, down to MIN_FRACTION · r_0; when none passes the task is
refused in one line naming the last check that failed. The chosen centre and radius (and the
checks' values) are recorded in result.json ``task.placement``.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from .circle import ORIENTATION_SIGMA_MIN, CircleTask, CircleTaskConfig

__all__ = ["CirclePlacement", "arm_reach", "check_circle", "place_circle",
           "RADIUS_CAP", "REACH_FRACTION", "SIGMA_FRACTION", "SHRINK", "MIN_FRACTION", "N_POINTS"]

RADIUS_CAP = 0.1  #: m, the paper's circle: the largest radius placed
REACH_FRACTION = 0.15  #: r_0 = min(RADIUS_CAP, REACH_FRACTION · reach)
SIGMA_FRACTION = 0.05  #: required σ_min(J_p) / reach at every sample (0.17–0.28 at home for our arms)
SHRINK = 0.7  #: radius factor per failed try
MIN_FRACTION = 0.05  #: smallest radius tried, as a fraction of r_0
N_POINTS = 24  #: samples of the circle checked


@dataclasses.dataclass
class CirclePlacement:
    """The circle chosen: ``centre: (3,)`` [m] (the home TCP), ``radius`` [m], the arm's ``reach`` [m],
    the checks at the chosen radius (``min_limit_distance`` [rad], inf without limited joints;
    ``min_sigma`` [m/rad]; ``max_task_error`` [m + rad]), every radius ``tried`` (largest first) and
    ``posture_moved`` ({joint index: posture [rad]}: the IK's null-space posture moved off an end of the range)."""

    centre: torch.Tensor
    radius: float
    reach: float
    min_limit_distance: float
    min_sigma: float
    max_task_error: float
    tried: list[float]
    posture_moved: dict = dataclasses.field(default_factory=dict)

    def describe(self) -> dict:
        """The result.json record (JSON types)."""
        r6 = lambda v: float(f"{v:.6g}") if math.isfinite(v) else None  # noqa: E731
        return {"centre_m": [r6(float(v)) for v in self.centre], "radius_m": r6(self.radius),
                "reach_m": r6(self.reach), "min_limit_distance_rad": r6(self.min_limit_distance),
                "min_sigma_position_jacobian_m": r6(self.min_sigma), "max_ik_task_error": self.max_task_error,
                "radii_tried_m": [r6(r) for r in self.tried],
                "posture_moved_rad": {str(i): r6(v) for i, v in sorted(self.posture_moved.items())},
                "rule": f"r0 = min({RADIUS_CAP} m, {REACH_FRACTION} reach), times {SHRINK} until the IK within the "
                        f"margined limits solves {N_POINTS} samples, none holding a joint on the end of its range, with "
                        f"sigma_min(J_p) >= {SIGMA_FRACTION} reach"}


def arm_reach(robot) -> float:
    """Length of the chain from the first joint anchor to the TCP at home [m] (needs ``joint_frames``)."""
    q = robot.q_home.to(torch.float64)
    anchors = robot.joint_frames(q)[..., :3, 3]
    p, _ = robot.fk(q)
    pts = torch.cat([anchors, p[None]], 0)
    return float((pts[1:] - pts[:-1]).norm(dim=-1).sum())


def check_circle(robot, cfg: CircleTaskConfig, radius: float, reach: float) -> tuple[str | None, dict]:
    """Check the circle of ``radius`` (the other keys of ``cfg``) at :data:`N_POINTS` samples.

    Returns ``(reason, stats)``: reason None when it passes, else one phrase naming the sample and the
    check; stats ``{"min_limit_distance", "min_sigma", "max_task_error", "posture_moved"}`` over the samples."""
    c = dataclasses.replace(cfg, radius=radius)
    task = CircleTask(robot, c)
    t = torch.arange(N_POINTS, dtype=torch.float64) * (c.period / N_POINTS)
    res = task._ik(t, None)
    err = res.task_error if res.task_error is not None else res.residual
    q = res.q
    finite = torch.isfinite(robot.q_min) & torch.isfinite(robot.q_max)
    dist = torch.minimum(q - robot.q_min.to(q), robot.q_max.to(q) - q)[:, finite]
    d_min = float(dist.min()) if dist.numel() else math.inf
    J6 = robot.jacobian6(q)
    sig = torch.linalg.svdvals(J6[..., :3, :])[..., -1]  # (N,) smallest singular value
    sig6 = torch.linalg.svdvals(J6)[..., -1] if task.holds_orientation else None
    stats = {"min_limit_distance": d_min, "min_sigma": float(sig.min()), "max_task_error": float(err.max()),
             "posture_moved": dict(task.posture_moved)}
    x, _, _ = task.cartesian(t)
    where = lambda k: f"sample {k} (x_d = {[round(float(v), 4) for v in x[k]]} m)"  # noqa: E731
    if not bool(res.converged.all()):
        k = int(torch.argmax(err))
        return f"{where(k)} out of reach within the limits (IK task error {float(err[k]):.3g})", stats
    margin = cfg.limit_margin or 0.0
    if dist.numel() and d_min < margin - 1e-9:  # a joint narrower than 4 margins: the IK's range reaches closer
        k = int(torch.argmin(dist.min(-1).values))
        return f"{where(k)} {d_min:.3g} rad from a joint limit (< task.limit_margin {margin:g})", stats
    at_lo, at_hi = task.pinned(q)
    if bool((at_lo | at_hi).any()):  # the IK's range ends margin inside the limits: the active set holds it there
        j = int(torch.nonzero(at_lo | at_hi)[0])
        k = int(torch.argmin(torch.minimum(q[:, j] - task.q_min[j], task.q_max[j] - q[:, j])))
        return (f"{where(k)} holds joint {j} on the end of its range (task.limit_margin {margin:g} rad from its "
                f"limit; q_r would have a corner there)"), stats
    need = SIGMA_FRACTION * reach
    if float(sig.min()) < need:
        k = int(torch.argmin(sig))
        return (f"{where(k)} near a singularity (sigma_min(J_p) = {float(sig[k]):.3g} m/rad < {SIGMA_FRACTION} reach "
                f"= {need:.3g})"), stats
    if sig6 is not None and float(sig6.min()) < ORIENTATION_SIGMA_MIN:
        k = int(torch.argmin(sig6))
        return (f"{where(k)} near a singularity of the orientation (sigma_min(J) = {float(sig6[k]):.3g} < "
                f"{ORIENTATION_SIGMA_MIN})"), stats
    return None, stats


def place_circle(robot, cfg: CircleTaskConfig) -> CirclePlacement:
    """The largest circle from r_0 down (factor :data:`SHRINK`) that passes :func:`check_circle`.

    Raises:
        ValueError: one line: no radius down to MIN_FRACTION · r_0 passes, naming the last failure.
    """
    reach = arm_reach(robot)
    r = r0 = min(RADIUS_CAP, REACH_FRACTION * reach)
    tried: list[float] = []
    reason = None
    while r >= MIN_FRACTION * r0 - 1e-15:
        tried.append(r)
        reason, stats = check_circle(robot, cfg, r, reach)
        if reason is None:
            p, _ = robot.fk(robot.q_home.to(torch.float64))
            return CirclePlacement(p, r, reach, stats["min_limit_distance"], stats["min_sigma"],
                                   stats["max_task_error"], tried, stats["posture_moved"])
        r *= SHRINK
    raise ValueError(f"task: no circle around the home TCP fits this arm (radius {tried[0]:.3g} m down to "
                     f"{tried[-1]:.3g} m tried): at {tried[-1]:.3g} m {reason}; move the home pose (keyframe "
                     f"'home') or set task.radius")
