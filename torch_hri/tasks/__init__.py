"""Fixed benchmark tasks turned into joint references: the Panda TCP circle (issue 4) and the
joint-space multi-sine training / held-out motions (issue 5)."""

from .circle import CircleTask, CircleTaskConfig, JointReference, paper_disturbance
from .runner import TrackingLog, run_tracking, tracking_metrics
from .sinusoid import SinusoidConfig, SinusoidTask

__all__ = [
    "CircleTask", "CircleTaskConfig", "JointReference", "paper_disturbance", "TrackingLog", "run_tracking",
    "tracking_metrics", "SinusoidConfig", "SinusoidTask",
]
