"""The robot-model contract that controllers depend on (injected, so tests can pass fakes).

Shapes: ``q, qd, qdd: (..., n)``; ``jacobian(q): (..., m, n)`` where ``m`` is the dimension of
the measured end-effector force ``f: (..., m)`` (2 for the planar arm, 3 or 6 for the Panda).
Joint torques from the force are ``J(q)^T f`` (eq. 1 convention: ``M q̈ + C q̇ + G = τ + Jᵀ f``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class KinematicModel(Protocol):
    """What the ABLF / adaptive-NN controllers need: the number of joints and the Jacobian."""

    n_dof: int
    force_dim: int

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """J(q): (..., force_dim, n_dof)."""
        ...


@runtime_checkable
class DynamicModel(KinematicModel, Protocol):
    """What model-based controllers (oracle eq. 44, computed torque, gravity compensation) need."""

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """M(q): (..., n, n), symmetric positive definite."""
        ...

    def coriolis(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """C(q, q̇): (..., n, n) with Ṁ − 2C skew-symmetric."""
        ...

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        """G(q): (..., n)."""
        ...
