"""Fixed benchmark tasks turned into joint references: the Panda TCP circle and the
joint-space multi-sine training / held-out motions."""

from .circle import CircleTask, CircleTaskConfig, JointReference, paper_disturbance
from ..sim.closed_loop import TrackingLog, run_tracking, tracking_metrics  # the MuJoCo closed loop, re-exported
from .sinusoid import SinusoidConfig, SinusoidTask

__all__ = [
    "CircleTask", "CircleTaskConfig", "JointReference", "paper_disturbance", "TrackingLog", "run_tracking",
    "tracking_metrics", "SinusoidConfig", "SinusoidTask",
]
