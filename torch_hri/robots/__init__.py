"""Robot models: the paper's 2-DOF arm (torch) and the Franka Panda (pytorch-kinematics + MuJoCo)."""

from .base import DynamicModel, KinematicModel

__all__ = ["KinematicModel", "DynamicModel"]
