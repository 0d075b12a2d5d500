"""Plant-only model perturbation: the simulated Panda differs from the controller's nominal model.

Each moving body's mass is scaled by a seeded factor s ~ U[mass_scale] and its rotational inertia
by the same factor (a uniformly denser/lighter link: COM unchanged, inertia stays physically
consistent). Joint damping gets a seeded extra term and Coulomb friction (MuJoCo ``frictionloss``)
is added. The nominal :class:`~torch_hri.robots.panda.Panda` always reads the unperturbed file.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Sequence

import mujoco
import numpy as np

__all__ = ["PerturbationConfig", "PlantSection", "Perturbation", "perturb_model"]


@dataclasses.dataclass
class PlantSection:
    """The ``plant``-like config section every Panda experiment shares (one definition for all).

    Keys: ``perturb`` (draw a perturbed plant at all), ``seed`` (the draw), ``mass_scale``,
    ``extra_damping``, ``frictionloss`` (the ranges of :class:`PerturbationConfig`). Experiments
    subclass it where their section holds more keys (``sim.t_final``, ``plant.disturbance_scale``).
    """

    perturb: bool = True  # false: the plant is the nominal model
    seed: int = 0  # the perturbation draw
    mass_scale: tuple[float, float] = (0.8, 1.2)  # [low, high] of the link mass and inertia factors
    extra_damping: tuple[float, float] = (0.0, 0.5)  # N·m·s/rad, [low, high] of the joint damping added, plant only
    frictionloss: tuple[float, float] = (0.0, 0.3)  # N·m, [low, high] of the Coulomb friction added, plant only

    def perturbation(self) -> "PerturbationConfig | None":
        """The :class:`PerturbationConfig` of this section, or None when ``perturb`` is false."""
        if not self.perturb:
            return None
        return PerturbationConfig(mass_scale=tuple(self.mass_scale), extra_damping=tuple(self.extra_damping),
                                  frictionloss=tuple(self.frictionloss))


@dataclasses.dataclass
class PerturbationConfig:
    """Ranges of the plant perturbation (defaults: ±20 % link masses, extra damping and friction)."""

    mass_scale: tuple[float, float] = (0.8, 1.2)
    extra_damping: tuple[float, float] = (0.0, 0.5)  # N·m·s/rad added to each joint's damping
    frictionloss: tuple[float, float] = (0.0, 0.3)  # N·m Coulomb friction per joint
    enabled: bool = True

    def validate(self) -> None:
        """Raise ValueError unless every range is finite with lo <= hi, mass scales are > 0 and the
        damping and friction ranges are >= 0 (called by :func:`perturb_model` before drawing)."""
        for name in ("mass_scale", "extra_damping", "frictionloss"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
                raise ValueError(f"perturbation.{name}: expected a range [lo, hi] with lo <= hi, got {[lo, hi]}")
        if self.mass_scale[0] <= 0:
            raise ValueError(f"perturbation.mass_scale: must be > 0, got {list(self.mass_scale)}")
        if self.extra_damping[0] < 0 or self.frictionloss[0] < 0:
            raise ValueError("perturbation.extra_damping / frictionloss: must be >= 0")


@dataclasses.dataclass
class Perturbation:
    """What was drawn for one robot: per-body mass scale (nbody,), per-joint extra damping and friction (n,)
    (the perturbed dofs, an arm's joints)."""

    mass_scale: np.ndarray
    extra_damping: np.ndarray
    frictionloss: np.ndarray


def perturb_model(
    model: mujoco.MjModel, cfg: PerturbationConfig, rng: np.random.Generator, dofs: Sequence[int] | None = None
) -> tuple[mujoco.MjModel, Perturbation]:
    """Return a perturbed copy of ``model`` (the input is left untouched) and what was drawn.

    ``dofs``: the dofs that get extra damping and friction (an arm's joints, not its held gripper's,
    whose hold the file defines); None: every dof. ``extra_damping``/``frictionloss`` are in that order."""
    cfg.validate()
    m = copy.deepcopy(model)
    dofs = list(range(m.nv)) if dofs is None else [int(i) for i in dofs]
    scale = np.ones(m.nbody)
    damp = np.zeros(len(dofs))
    fric = np.zeros(len(dofs))
    if cfg.enabled:
        moving = np.array([b for b in range(1, m.nbody) if _has_joint_above(m, b)])
        scale[moving] = rng.uniform(*cfg.mass_scale, size=len(moving))
        damp = rng.uniform(*cfg.extra_damping, size=len(dofs))
        fric = rng.uniform(*cfg.frictionloss, size=len(dofs))
        m.body_mass[:] = m.body_mass * scale
        m.body_inertia[:] = m.body_inertia * scale[:, None]
        m.dof_damping[dofs] = m.dof_damping[dofs] + damp
        m.dof_frictionloss[dofs] = m.dof_frictionloss[dofs] + fric
        # derived constants (subtree masses, constraint inverse weights) follow the new inertials
        mujoco.mj_setConst(m, mujoco.MjData(m))
    return m, Perturbation(mass_scale=scale, extra_damping=damp, frictionloss=fric)


def _has_joint_above(m: mujoco.MjModel, b: int) -> bool:
    while b != 0:
        if m.body_jntnum[b] > 0:
            return True
        b = int(m.body_parentid[b])
    return False
