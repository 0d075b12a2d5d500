"""Contacts of an arm's own geoms at given poses, and switching them off in a plant.

A file as its maker ships it may have link geoms that touch or overlap (a collision mesh drawn
generously, a home pose folded onto itself): MuJoCo then pushes the links apart with contact forces
the controllers do not model, and a tracking comparison measures those instead of the controllers.
:func:`contacts_at` reports such contacts: for each pose q_k (arm joints; held joints at home) the
model is put at rest there (``qpos`` from :meth:`~torch_hri.robots.arm_spec.ArmSpec.full_qpos`,
``qvel = 0``, the held actuators at their home controls, arm torques 0) and ``mj_forward`` runs
MuJoCo's own collision and constraint pipeline; every contact with distance d < 0 counts, with

    penetration = −d  [m],   force = |f_n|  [N]  (normal force of ``mj_contactForce`` at that instant)

grouped per pair of bodies (the contact exclusions of the file and MuJoCo's parent-child filter
apply as in the simulation). :func:`set_contacts` sets ``mjDSBL_CONTACT`` on a plant's models
(``sim.collisions: false``, ``--no-collisions``).
"""

from __future__ import annotations

from typing import Iterable

import mujoco
import numpy as np

__all__ = ["contacts_at", "set_contacts", "contacts_enabled"]


def contacts_at(model: mujoco.MjModel, spec, qs: np.ndarray, where: str) -> list[dict]:
    """Contacts at the arm poses ``qs: (K, n)`` of ``model`` (``spec`` its ArmSpec), one record per body pair:
    ``{"bodies": [a, b], "where": where, "max_penetration_m", "max_force_N", "samples"}`` (``samples``:
    how many of the K poses have it), sorted by penetration, largest first. ``model`` is not modified
    (contacts are detected even where the model has them switched off: the report says what the
    file's geometry does)."""
    m = model
    flags = m.opt.disableflags
    m.opt.disableflags = flags & ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    try:
        d = mujoco.MjData(m)
        ctrl = np.nan_to_num(np.asarray(spec.held_ctrl, dtype=np.float64), nan=0.0) if spec.held_ctrl is not None else 0.0
        f6 = np.zeros(6)
        pairs: dict[tuple[str, str], dict] = {}
        for q in np.atleast_2d(np.asarray(qs, dtype=np.float64)):
            d.qpos[:] = spec.full_qpos(q)
            d.qvel[:] = 0.0
            d.ctrl[:] = ctrl
            mujoco.mj_forward(m, d)
            seen = set()
            for i in range(d.ncon):
                c = d.contact[i]
                if c.dist >= 0:
                    continue
                a, b = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or f"body{int(m.geom_bodyid[g])}"
                        for g in (c.geom1, c.geom2))
                key = tuple(sorted((a, b)))
                mujoco.mj_contactForce(m, d, i, f6)
                rec = pairs.setdefault(key, {"bodies": list(key), "where": where, "max_penetration_m": 0.0,
                                             "max_force_N": 0.0, "samples": 0})
                rec["max_penetration_m"] = max(rec["max_penetration_m"], float(-c.dist))
                rec["max_force_N"] = max(rec["max_force_N"], float(abs(f6[0])))
                if key not in seen:
                    rec["samples"] += 1
                    seen.add(key)
    finally:
        m.opt.disableflags = flags
    return sorted(pairs.values(), key=lambda r: -r["max_penetration_m"])


def set_contacts(models: Iterable[mujoco.MjModel], enabled: bool) -> None:
    """Switch contacts on or off (``opt.disableflags`` bit ``mjDSBL_CONTACT``) in each model, in place."""
    bit = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    for m in models:
        m.opt.disableflags = (m.opt.disableflags & ~bit) if enabled else (m.opt.disableflags | bit)


def contacts_enabled(model: mujoco.MjModel) -> bool:
    """Whether ``model`` simulates contacts (its ``mjDSBL_CONTACT`` bit is clear)."""
    return not (model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT))
