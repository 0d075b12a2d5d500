"""Fixed benchmark tasks (the Panda TCP circle of issue 4) turned into joint references."""

from .circle import CircleTask, CircleTaskConfig, JointReference, paper_disturbance
from .runner import TrackingLog, run_tracking, tracking_metrics

__all__ = ["CircleTask", "CircleTaskConfig", "JointReference", "paper_disturbance", "TrackingLog", "run_tracking", "tracking_metrics"]
