"""Simulated human and environment for pHRI experiments (both unknown to the controller)."""

from .environment import EnvironmentConfig, EnvironmentContact
from .human import HumanConfig, SimulatedHuman

__all__ = ["HumanConfig", "SimulatedHuman", "EnvironmentConfig", "EnvironmentContact"]
