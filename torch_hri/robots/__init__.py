"""Robot models: the paper's 2-DOF arm (torch) and the Franka Panda (pytorch-kinematics + MuJoCo)."""

from .base import DynamicModel, KinematicModel
from .panda import Panda
from .two_link import TwoLinkArm

__all__ = ["KinematicModel", "DynamicModel", "Panda", "TwoLinkArm"]
