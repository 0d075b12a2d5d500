"""What a robot-arm file must say before torch-hri drives it, read from the compiled MuJoCo model.

:func:`arm_spec` checks a compiled :class:`mujoco.MjModel` (from MJCF, or from URDF through MuJoCo's
own URDF compiler) and returns an :class:`ArmSpec`: the arm joints and the held joints, ranges,
torque and velocity limits, the home pose and the TCP. A file the library cannot drive is refused
with one line saying what it lacks, before anything is built.

**The arm is the chain from the world to the TCP.** The TCP is chosen first (below); the *arm
joints* are the joints of the bodies on the kinematic path world -> TCP body, in ``qpos`` order.
Every other joint is a *held joint* (a gripper's finger slides, its linkage hinges): it stays in the
simulated plant and is held at its home position, by its own position-servo actuator (the
actuator's control held at the value that makes its force zero at home: ctrl = home position for a
``<position>`` servo, the keyframe's 255 for Menagerie's tendon-driven Panda hand), by an equality
constraint coupling it to such a joint, or else *locked* (the plant welds it: its range becomes
[home, home] with a stiff ``solref``, see :mod:`torch_hri.sim.mujoco_plant`). Its mass rides on the
chain: the arm's dynamics model (:class:`~torch_hri.robots.SerialArm`) carries the held parts,
frozen at home, as part of the link they hang on; the controllers, the barrier and every tensor
see the arm joints only (``q: (B, n_arm)``).

Refused, in one line naming the file and the joint or actuator:

- a free or ball joint anywhere (a fixed-base arm; a held joint is a hinge or a slide);
- a joint on the chain that is not a hinge (a slide joint on the chain: a linear axis);
- a held joint that does not hang off the chain (a second mechanism attached to the world);
- an active joint equality constraint on an arm joint (the arm joints must follow the torques);
- an arm joint without exactly one stateless joint actuator (no activation dynamics) with a finite
  nonzero gear and gain (an actuator with gear 0 or gain 0 transmits nothing) -- unless
  ``torque_limit`` is given (a URDF's ``effort``); another actuator whose transmission (a tendon,
  a site) moves an arm joint.

A hinge on the chain with no range (``limited="false"``, a *continuous* joint) is accepted and
listed in ``continuous_joints``; its limits are ±inf (joint-limit violations are counted on
limited joints only, and the tracking barrier keeps a constant bound around the reference there).

Conventions for a file we have not seen (the same everywhere in torch-hri):

- TCP: the site ``tcp`` argument names (a body name is accepted too); else the first site whose
  name matches :data:`TCP_SITE_NAMES` in order: ``tcp``, ``attachment_site`` (MuJoCo Menagerie's),
  ``link_tcp`` or a name ending in ``_tcp``, a name containing ``grip`` or ``pinch``
  (case-insensitive; a site on a body moved by a finger joint -- a slide, or a hinge named ``*jaw*``,
  ``*finger*`` or ``*grip*``, :data:`FINGER_JOINT_NAMES` -- is skipped for the pattern rules); else the
  *flange*: the origin of the last body of the arm (:func:`flange_body`). The
  choice reads site names and the body tree only, never the arm joints (which follow from it);
- home pose: the keyframe named ``home``, else the middle of the joint ranges (0 for a continuous
  joint); held joints: the keyframe's value, else ``qpos0`` clipped into their range;
- torque limits: from the actuators (symmetric: the smaller magnitude of each range): ``forcerange``,
  or ``ctrlrange`` × gain × gear for a plain motor, or the joint's ``actuatorfrcrange``. A file that
  bounds no joint torque (MuJoCo Menagerie's position servos have a position ``ctrlrange`` and often
  no ``forcerange``) gets an *estimate* from its own model, flagged ``torque_limit_source =
  "estimated"``: τ_i = max(e_i, 0.1 max_j e_j), e_i = 2 (max_q |G_i(q)| + f_i), with the gravity torque
  G taken by MuJoCo at 1024 seeded configurations in the arm joints' ranges ([-π, π] for a
  continuous joint; held joints at home) and f_i the joint's dry friction (``frictionloss``) -- twice
  what holding the arm against gravity and breaking its friction away needs, and at least a tenth of
  the largest (wrist joints carry little weight). Without f a wrist's estimate can sit barely above
  its own friction: MuJoCo Menagerie's Unitree Z1 (1 N·m on every joint) got 2.55 N·m, and its
  wrist pitch saturated on 46 % of the samples. Position and velocity servos on
  the arm joints (``biastype="affine"``, e.g. Menagerie's ``<position>``) are replaced by torque
  motors in the plant; ``replaced_servos`` lists them;
- joint velocity limits: a ``<custom><numeric name="velocity_limit" data="..."/></custom>`` entry
  of the MJCF (n values, rad/s, arm joints; MJCF has no joint velocity field), else the
  ``velocity_limit`` argument (a URDF's ``<limit velocity>``), else :data:`DEFAULT_VELOCITY_LIMIT` for
  every joint (flagged by ``velocity_limit_source = "default"``).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from typing import Mapping, Sequence

import mujoco
import numpy as np

__all__ = ["ArmSpec", "arm_spec", "actuator_torque_bound", "flange_body", "DEFAULT_VELOCITY_LIMIT",
           "TCP_SITE_NAMES", "HELD_MODES"]

#: rad/s used for every joint when the file gives no velocity limit (a conservative value below the
#: published limits of the Panda, 2.175-2.61 rad/s, and of UR e-series arms, π rad/s)
DEFAULT_VELOCITY_LIMIT = 2.0

#: site names tried, tier by tier, when no TCP is named (the first site, in MuJoCo's order, matching any
#: of a tier's ``|``-separated names wins): exact names, or (with ``*``) case-insensitive :mod:`fnmatch`
#: patterns, which skip sites on bodies moved by a finger joint (a gripper's finger pads)
TCP_SITE_NAMES = ("tcp", "attachment_site", "link_tcp|*_tcp", "*grip*|*pinch*")
#: a hinge whose name matches (case-insensitive) moves a finger, like a slide: the flange stops above it and it is
#: held (the single moving jaw of so_arm100's "Jaw", the low-cost arm's "gripper"), so a file without a TCP site
#: does not get a jaw as its TCP
FINGER_JOINT_NAMES = "*jaw*|*finger*|*grip*"

#: how a held joint keeps its home position: by its own position-servo actuator, by an equality
#: constraint (to a servo-held joint, or to a constant), or locked by the plant
HELD_MODES = ("actuator", "equality", "locked")

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_KIND = {int(mujoco.mjtJoint.mjJNT_FREE): "free", int(mujoco.mjtJoint.mjJNT_BALL): "ball",
         _SLIDE: "slide", _HINGE: "hinge"}
_TRN_JOINT = int(mujoco.mjtTrn.mjTRN_JOINT)
_TRN_JOINTINPARENT = int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)
_TRN_NAME = {int(v): v.name[len("mjTRN_"):].lower() for v in mujoco.mjtTrn.__members__.values()}
_GAIN_FIXED = int(mujoco.mjtGain.mjGAIN_FIXED)
_GAIN_AFFINE = int(mujoco.mjtGain.mjGAIN_AFFINE)
_BIAS_NONE = int(mujoco.mjtBias.mjBIAS_NONE)
_BIAS_AFFINE = int(mujoco.mjtBias.mjBIAS_AFFINE)
_DYN_NONE = int(mujoco.mjtDyn.mjDYN_NONE)
_DYN_FILTER = (int(mujoco.mjtDyn.mjDYN_FILTER), int(mujoco.mjtDyn.mjDYN_FILTEREXACT))
_DYN_INTEGRATOR = int(mujoco.mjtDyn.mjDYN_INTEGRATOR)
_EQ_JOINT = int(mujoco.mjtEq.mjEQ_JOINT)
_EQ_TENDON = int(mujoco.mjtEq.mjEQ_TENDON)
_EQ_BODIES = (int(mujoco.mjtEq.mjEQ_CONNECT), int(mujoco.mjtEq.mjEQ_WELD))
_OBJ_SITE = int(mujoco.mjtObj.mjOBJ_SITE)
_WRAP_JOINT = int(mujoco.mjtWrap.mjWRAP_JOINT)


@dataclasses.dataclass(frozen=True)
class ArmSpec:
    """The facts of one arm file. Arm-joint arrays are ``(n,)`` float64 in chain (= ``qpos``) order.

    ``joint_names`` = ``arm_joints``: the n arm joints (the chain world -> TCP); ``actuator_ids``: the
    actuator driving each (-1 when the torque limit came from the caller, e.g. a URDF); ``tcp``: the
    site or body name used as TCP and ``tcp_kind`` (``"site"`` or ``"body"``); ``tcp_body``: the
    MuJoCo body the TCP hangs on; ``home_source``: ``"keyframe"`` or ``"mid_range"``;
    ``velocity_limit_source``: ``"file"``, ``"argument"`` or ``"default"``; ``torque_limit_source``:
    ``"file"``, ``"argument"`` or ``"estimated"`` (the file bounds no torque; see the module docstring).
    ``q_min``/``q_max`` are ±inf on the ``continuous_joints``.

    The rest of the model: ``held_joints`` (every other joint, MuJoCo order) with ``held_modes``
    (one of :data:`HELD_MODES` each); ``replaced_servos``: the arm's actuators that the file defines as
    position/velocity servos (the plant drives them as torque motors); ``joint_ids``, ``qpos_adr``,
    ``dof_adr``: the arm joints' MuJoCo joint ids (``held_joint_ids``: the held joints') and their
    ``qpos``/``qvel`` addresses;
    ``qpos_home: (nq,)``: the full home ``qpos`` (arm and held joints); ``held_ctrl: (nu,)``: the
    control each held actuator is held at (NaN at the arm's actuators); ``held_act: (na,)``: the
    activation state it starts from (a filtered servo's = its control).
    """

    source: str
    n_dof: int
    joint_names: tuple[str, ...]
    actuator_ids: tuple[int, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    torque_limit: np.ndarray
    velocity_limit: np.ndarray
    velocity_limit_source: str
    q_home: np.ndarray
    home_source: str
    tcp: str
    tcp_kind: str
    tcp_body: int
    torque_limit_source: str = "file"
    arm_joints: tuple[str, ...] = ()
    held_joints: tuple[str, ...] = ()
    held_modes: tuple[str, ...] = ()
    continuous_joints: tuple[str, ...] = ()
    replaced_servos: tuple[str, ...] = ()
    joint_ids: tuple[int, ...] = ()
    held_joint_ids: tuple[int, ...] = ()
    qpos_adr: tuple[int, ...] = ()
    dof_adr: tuple[int, ...] = ()
    qpos_home: np.ndarray | None = None
    held_ctrl: np.ndarray | None = None
    held_act: np.ndarray | None = None

    def full_qpos(self, q_arm) -> np.ndarray:
        """The model's ``qpos: (nq,)`` with the arm joints at ``q_arm: (n,)`` and the held joints at home."""
        out = np.array(self.qpos_home, dtype=np.float64)
        out[list(self.qpos_adr)] = np.asarray(q_arm, dtype=np.float64)
        return out


def _name(m: mujoco.MjModel, obj, i: int, fallback: str) -> str:
    n = mujoco.mj_id2name(m, obj, i)
    return n if n else f"{fallback}{i}"


def _jname(m: mujoco.MjModel, j: int) -> str:
    return _name(m, mujoco.mjtObj.mjOBJ_JOINT, j, "joint")


def _aname(m: mujoco.MjModel, a: int) -> str:
    return _name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a, "actuator")


def actuator_torque_bound(m: mujoco.MjModel, a: int) -> float | None:
    """|gear| × actuator ``a``'s force bound, or None when the model bounds nothing: the smaller
    magnitude of ``forcerange`` (when force-limited) and, for a plain motor (fixed gain, no bias),
    |gain| times the smaller magnitude of ``ctrlrange`` (when control-limited)."""
    bounds = []
    if m.actuator_forcelimited[a]:
        bounds.append(float(np.min(np.abs(m.actuator_forcerange[a]))))
    if (m.actuator_ctrllimited[a] and int(m.actuator_gaintype[a]) == _GAIN_FIXED
            and int(m.actuator_biastype[a]) == _BIAS_NONE):
        bounds.append(abs(float(m.actuator_gainprm[a, 0])) * float(np.min(np.abs(m.actuator_ctrlrange[a]))))
    if not bounds:
        return None
    return abs(float(m.actuator_gear[a, 0])) * min(bounds)


def _check_transmission(m: mujoco.MjModel, a: int, source: str, joint: str) -> None:
    """Refuse an actuator that transmits nothing: a zero or non-finite gear (joint torque = gear × actuator
    force), or a zero or non-finite gain (force = gain × control for the fixed-gain motors and servos).

    The plant drives every joint as a torque motor at the limit the file gives (|gear| × gain × ctrlrange
    for a motor), so such a file would otherwise "track" with an actuator that cannot move the joint."""
    act = _aname(m, a)
    gear = float(m.actuator_gear[a, 0])
    if not math.isfinite(gear) or gear == 0.0:
        raise ValueError(f"{source}: actuator '{act}' of joint '{joint}' has gear {gear:g}; a joint actuator "
                         f"needs a finite, nonzero gear (joint torque = gear × actuator force)")
    gains = np.asarray(m.actuator_gainprm[a, :3], dtype=np.float64)
    fixed = int(m.actuator_gaintype[a]) == _GAIN_FIXED
    if not np.all(np.isfinite(gains)) or (fixed and gains[0] == 0.0) or (not fixed and not np.any(gains)):
        found = f"{gains[0]:g}" if fixed else str(gains.tolist())
        raise ValueError(f"{source}: actuator '{act}' of joint '{joint}' has gain {found}; it needs a finite, "
                         f"nonzero gain (actuator force = gain × control)")


# ------------------------------------------------------------------------------------------ the body tree
def _children(m: mujoco.MjModel) -> list[list[int]]:
    """children[b]: the bodies whose parent is b, in id order."""
    out: list[list[int]] = [[] for _ in range(m.nbody)]
    for b in range(1, m.nbody):
        out[int(m.body_parentid[b])].append(b)
    return out


def _body_joints(m: mujoco.MjModel, b: int) -> range:
    return range(int(m.body_jntadr[b]), int(m.body_jntadr[b]) + int(m.body_jntnum[b]))


def _is_finger_joint(m: mujoco.MjModel, j: int) -> bool:
    """A slide joint, or a joint named like a gripper's (:data:`FINGER_JOINT_NAMES`: a jaw's hinge)."""
    return int(m.jnt_type[j]) == _SLIDE or _match(_jname(m, j), FINGER_JOINT_NAMES)


def _slide_moved(m: mujoco.MjModel) -> np.ndarray:
    """(nbody,) bool: the body or one of its ancestors has a finger joint (:func:`_is_finger_joint`: a slide,
    or a hinge named ``*jaw*``, ``*finger*``, ``*grip*``); MuJoCo numbers parents first."""
    out = np.zeros(m.nbody, dtype=bool)
    for b in range(1, m.nbody):
        out[b] = out[int(m.body_parentid[b])] or any(_is_finger_joint(m, j) for j in _body_joints(m, b))
    return out


def flange_body(m: mujoco.MjModel, source: str = "<model>") -> int:
    """The last body of the arm, found from the body tree alone (no TCP, no arm joints needed).

    From the world, take the child (not moved by a finger joint: a slide, or a hinge named like a jaw,
    :data:`FINGER_JOINT_NAMES`) whose subtree holds the most hinge
    joints; then go down while the body has exactly one child (not moved by a finger joint) whose
    subtree holds joints, or, when none does, exactly one child at all (a welded flange). It stops
    where the chain branches: at a gripper's base, whose fingers are two or more jointed children,
    or whose fingers are moved by finger joints (a single moving jaw included). So it is never a finger body.

    Raises:
        ValueError: no hinge joint hangs off the world outside slide-moved bodies (one line).
    """
    kids = _children(m)
    slid = _slide_moved(m)
    nj = np.array([int(m.body_jntnum[b]) for b in range(m.nbody)])
    nh = np.array([sum(int(m.jnt_type[j]) == _HINGE for j in _body_joints(m, b)) for b in range(m.nbody)])
    for b in range(m.nbody - 1, 0, -1):  # children have larger ids: accumulate the subtrees bottom-up
        nj[int(m.body_parentid[b])] += nj[b]
        nh[int(m.body_parentid[b])] += nh[b]
    roots = [c for c in kids[0] if not slid[c] and nh[c] > 0]
    if not roots:
        slides = [j for j in range(m.njnt) if int(m.jnt_type[j]) == _SLIDE]
        if slides:
            raise ValueError(f"{source}: joint '{_jname(m, slides[0])}' is a slide joint and no chain of hinge "
                             f"joints hangs off the world; only hinge joints are supported on the arm")
        raise ValueError(f"{source}: no chain of hinge joints hangs off the world; an arm needs hinge joints")
    b = max(roots, key=lambda c: nh[c])  # the first of the largest
    while True:
        free = [c for c in kids[b] if not slid[c]]
        jointed = [c for c in free if nj[c] > 0]
        if len(jointed) == 1:
            b = jointed[0]
        elif not jointed and len(kids[b]) == 1 and free:
            b = free[0]
        else:
            return b


def _match(name: str, pattern: str) -> bool:
    """``name`` is one of ``pattern``'s ``|``-separated names (a ``*`` one: case-insensitive fnmatch)."""
    return any(fnmatch.fnmatchcase(name.lower(), p) if "*" in p else name == p for p in pattern.split("|"))


def _resolve_tcp(m: mujoco.MjModel, tcp: str | None, source: str) -> tuple[str, str, int]:
    """(name, "site" | "body", body id) of the TCP: the argument, else :data:`TCP_SITE_NAMES`, else the flange."""
    if tcp is not None:
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, tcp)
        if sid >= 0:
            return tcp, "site", int(m.site_bodyid[sid])
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, tcp)
        if bid > 0:
            return tcp, "body", bid
        raise ValueError(f"{source}: --tcp '{tcp}' is neither a site nor a body of the model")
    if m.nbody < 2:
        raise ValueError(f"{source}: the model has no bodies besides the world")
    slid = _slide_moved(m)
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, s) or "" for s in range(m.nsite)]
    for pattern in TCP_SITE_NAMES:
        for s, name in enumerate(names):
            body = int(m.site_bodyid[s])
            # a pattern may hit a finger's pad ("left_grip"): only exact names may sit on a slide-moved body
            if name and _match(name, pattern) and not (slid[body] and not any(
                    name == p for p in pattern.split("|") if "*" not in p)):
                return name, "site", body
    b = flange_body(m, source)
    return _name(m, mujoco.mjtObj.mjOBJ_BODY, b, "body"), "body", b


def _custom_numeric(m: mujoco.MjModel, name: str) -> np.ndarray | None:
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if i < 0:
        return None
    adr, size = int(m.numeric_adr[i]), int(m.numeric_size[i])
    return np.array(m.numeric_data[adr: adr + size], dtype=np.float64)


def _per_joint(name: str, value, names: Sequence[str], source: str) -> np.ndarray:
    """``value`` (n values, or {joint name: value}) as (n,) float64 in the order of ``names``."""
    if isinstance(value, Mapping):
        missing = [j for j in names if j not in value]
        if missing:
            raise ValueError(f"{source}: {name}: no value for arm joint '{missing[0]}' (a URDF's <limit "
                             f"{'effort' if name == 'torque_limit' else 'velocity'}>)")
        return np.array([float(value[j]) for j in names], dtype=np.float64)
    return np.asarray(value, dtype=np.float64).reshape(-1)


# ------------------------------------------------------------------------------------------ the checks
def arm_spec(model: mujoco.MjModel, source: str = "<model>", *, tcp: str | None = None,
             torque_limit: Sequence[float] | Mapping[str, float] | None = None,
             velocity_limit: Sequence[float] | Mapping[str, float] | None = None) -> ArmSpec:
    """Check ``model`` is a drivable serial arm (with held parts) and collect its :class:`ArmSpec`.

    Args:
        model: the compiled model (read, never modified). source: the file name used in errors.
        tcp: site (or body) name of the TCP; None: the conventions of the module docstring.
        torque_limit: (n,) N·m for the arm joints, or {joint name: N·m} (a URDF's efforts, which may
            name held joints too), used instead of the actuators' bounds (a URDF has no actuators).
        velocity_limit: (n,) rad/s or {joint name: rad/s}, used when the file has no
            ``velocity_limit`` custom numeric.

    Raises:
        ValueError: one line naming ``source`` and what the file lacks.
    """
    m = model
    if m.njnt < 1:
        raise ValueError(f"{source}: the model has no joints; an arm needs hinge joints")
    for j in range(m.njnt):
        kind = _KIND.get(int(m.jnt_type[j]), "unknown")
        if kind not in ("hinge", "slide"):
            raise ValueError(f"{source}: joint '{_jname(m, j)}' is a {kind} joint; only hinge joints are supported "
                             f"(a fixed-base serial arm; hinge or slide joints may move parts that hang off it)")
    tcp_name, tcp_kind, tcp_body = _resolve_tcp(m, tcp, source)
    path, b = [], tcp_body  # the bodies world -> TCP, base first
    while b != 0:
        path.append(b)
        b = int(m.body_parentid[b])
    path.reverse()
    on_path = set(path)
    chain = [j for body in path for j in _body_joints(m, body)]
    for j in chain:
        kind = _KIND[int(m.jnt_type[j])]
        if kind != "hinge":
            raise ValueError(f"{source}: joint '{_jname(m, j)}' is a {kind} joint on the chain from the world to the "
                             f"TCP '{tcp_name}'; only hinge joints are supported on the arm (slide joints only on "
                             f"parts that hang off it, e.g. a gripper's fingers)")
    if not chain:
        raise ValueError(f"{source}: the chain from the world to the TCP '{tcp_name}' has no joints; an arm needs "
                         f"hinge joints")
    if chain != sorted(chain):
        raise ValueError(f"{source}: the joints are not declared in chain order from the base to the TCP")
    n = len(chain)
    names = tuple(_jname(m, j) for j in chain)
    in_chain = set(chain)
    held = [j for j in range(m.njnt) if j not in in_chain]
    for j in held:
        b = int(m.body_parentid[int(m.jnt_bodyid[j])])
        while b != 0 and b not in on_path:
            b = int(m.body_parentid[b])
        if b == 0:
            raise ValueError(f"{source}: joint '{_jname(m, j)}' is not on the chain from the world to the TCP "
                             f"'{tcp_name}' and does not hang off it; only one serial arm, with the parts it "
                             f"carries (a gripper), is supported")
    active = np.asarray(m.eq_active0 if hasattr(m, "eq_active0") else m.eq_active, dtype=bool)
    for e in range(m.neq):
        if active[e] and int(m.eq_type[e]) == _EQ_JOINT:
            hit = [int(o) for o in (m.eq_obj1id[e], m.eq_obj2id[e]) if int(o) in in_chain]
            if hit:
                eq = _name(m, mujoco.mjtObj.mjOBJ_EQUALITY, e, "equality")
                raise ValueError(f"{source}: equality constraint '{eq}' couples arm joint '{_jname(m, hit[0])}'; "
                                 f"the arm joints must be free to follow the torque command")

    # ranges (±inf on continuous joints) and the home pose, arm and held joints
    qadr = tuple(int(m.jnt_qposadr[j]) for j in chain)
    vadr = tuple(int(m.jnt_dofadr[j]) for j in chain)
    limited = np.array([bool(m.jnt_limited[j]) for j in chain])
    lo = np.where(limited, [float(m.jnt_range[j, 0]) for j in chain], -math.inf)
    hi = np.where(limited, [float(m.jnt_range[j, 1]) for j in chain], math.inf)
    bad = [names[i] for i in range(n) if limited[i] and not lo[i] < hi[i]]
    if bad:
        raise ValueError(f"{source}: joint '{bad[0]}' has an empty range")
    continuous = tuple(names[i] for i in range(n) if not limited[i])
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    if key >= 0:
        qpos_home, hsrc = np.array(m.key_qpos[key], dtype=np.float64), "keyframe"
        home = qpos_home[list(qadr)]
        out = [names[i] for i in range(n) if not lo[i] <= home[i] <= hi[i]]
        if out:
            raise ValueError(f"{source}: the 'home' keyframe puts joint '{out[0]}' outside its range")
    else:
        qpos_home, hsrc = np.array(m.qpos0, dtype=np.float64), "mid_range"
        home = np.where(limited, 0.5 * (np.where(limited, lo, 0.0) + np.where(limited, hi, 0.0)), 0.0)
        qpos_home[list(qadr)] = home
        for j in held:  # a held joint starts where the model was written (qpos0), inside its range
            if m.jnt_limited[j]:
                a = int(m.jnt_qposadr[j])
                qpos_home[a] = min(max(qpos_home[a], float(m.jnt_range[j, 0])), float(m.jnt_range[j, 1]))
    d = mujoco.MjData(m)
    d.qpos[:] = qpos_home
    mujoco.mj_forward(m, d)  # actuator lengths and moments at home
    moment = np.zeros((m.nu, m.nv))
    if m.nu:
        mujoco.mju_sparse2dense(moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind)

    # actuators: one joint actuator per arm joint; any other must leave the arm alone (a held part's)
    index = {j: i for i, j in enumerate(chain)}
    act_of: list[list[int]] = [[] for _ in range(n)]
    held_acts = []
    for a in range(m.nu):
        trn = int(m.actuator_trntype[a])
        if trn in (_TRN_JOINT, _TRN_JOINTINPARENT) and int(m.actuator_trnid[a, 0]) in index:
            act_of[index[int(m.actuator_trnid[a, 0])]].append(a)
            continue
        moved = [names[i] for i in range(n) if moment[a, vadr[i]] != 0.0]
        if moved:
            raise ValueError(f"{source}: actuator '{_aname(m, a)}' moves arm joint '{moved[0]}' through a "
                             f"{_TRN_NAME.get(trn, 'non-joint')} transmission; only joint actuators may drive the "
                             f"arm joints")
        held_acts.append(a)
    replaced: tuple[str, ...] = ()
    if torque_limit is not None:
        tl = _per_joint("torque_limit", torque_limit, names, source)
        if tl.shape != (n,) or not np.all(np.isfinite(tl)) or np.any(tl <= 0):
            shown = dict(torque_limit) if isinstance(torque_limit, Mapping) else np.asarray(torque_limit).tolist()
            raise ValueError(f"torque_limit: expected {n} finite values > 0, got {shown}")
        acts = (-1,) * n
        tsrc = "argument"
    else:
        tsrc = "file"
        tl = np.zeros(n)
        unbounded = []
        for i in range(n):
            if not act_of[i]:
                raise ValueError(f"{source}: joint '{names[i]}' has no actuator; every joint needs one "
                                 f"(a motor or general actuator with a force or control range)")
            if len(act_of[i]) > 1:
                raise ValueError(f"{source}: joint '{names[i]}' has {len(act_of[i])} actuators; expected one")
            a = act_of[i][0]
            if int(m.actuator_actnum[a]) > 0:
                # its force is gain × activation state, which a torque command cannot drive
                raise ValueError(f"{source}: the actuator of joint '{names[i]}' has activation dynamics "
                                 f"(dyntype filter/integrator/muscle); torque control needs a stateless motor, "
                                 f"position or general actuator")
            _check_transmission(m, a, source, names[i])
            bound = actuator_torque_bound(m, a)
            if m.jnt_actfrclimited[chain[i]]:
                cap = float(np.min(np.abs(m.jnt_actfrcrange[chain[i]])))
                bound = cap if bound is None else min(bound, cap)
            if bound is None or not math.isfinite(bound) or bound <= 0:
                unbounded.append(i)
            else:
                tl[i] = bound
        acts = tuple(act_of[i][0] for i in range(n))
        replaced = tuple(_aname(m, a) for a in acts if int(m.actuator_biastype[a]) != _BIAS_NONE
                         or int(m.actuator_gaintype[a]) != _GAIN_FIXED)
        if len(unbounded) == n:
            tl, tsrc = _estimated_torque_limit(m, qadr, vadr, lo, hi, qpos_home), "estimated"
        elif unbounded:
            raise ValueError(f"{source}: the actuator of joint '{names[unbounded[0]]}' has no torque bound while "
                             f"others have one; give it a forcerange (or a ctrlrange on a motor)")

    if isinstance(velocity_limit, Mapping) and not all(j in velocity_limit for j in names):
        velocity_limit = None  # a URDF that gives no velocity for some arm joint: the default for all
    vl = _custom_numeric(m, "velocity_limit")
    vsrc = "file"
    if vl is None:
        if velocity_limit is not None:
            vl, vsrc = _per_joint("velocity_limit", velocity_limit, names, source), "argument"
        else:
            vl, vsrc = np.full(n, DEFAULT_VELOCITY_LIMIT), "default"
    if vl.shape != (n,) or not np.all(np.isfinite(vl)) or np.any(vl <= 0):
        raise ValueError(f"{source}: velocity_limit: expected {n} finite values > 0 rad/s, got {vl.tolist()}")

    modes, held_ctrl, held_act = _held(m, d, held, held_acts, moment, qpos_home)
    return ArmSpec(source=source, n_dof=n, joint_names=names, actuator_ids=acts,
                   q_min=lo, q_max=hi, torque_limit=tl, velocity_limit=vl, velocity_limit_source=vsrc,
                   q_home=np.array(home, dtype=np.float64), home_source=hsrc, tcp=tcp_name, tcp_kind=tcp_kind,
                   tcp_body=tcp_body, torque_limit_source=tsrc, arm_joints=names,
                   held_joints=tuple(_jname(m, j) for j in held), held_modes=modes, continuous_joints=continuous,
                   replaced_servos=replaced, joint_ids=tuple(chain), held_joint_ids=tuple(held),
                   qpos_adr=qadr, dof_adr=vadr,
                   qpos_home=qpos_home, held_ctrl=held_ctrl, held_act=held_act)


def _is_position_servo(m: mujoco.MjModel, a: int) -> bool:
    """Force = gain·u + b0 + b1·length + b2·velocity with b1 != 0: it pulls its length back to a set point."""
    return int(m.actuator_biastype[a]) == _BIAS_AFFINE and float(m.actuator_biasprm[a, 1]) != 0.0


def _held(m: mujoco.MjModel, d: mujoco.MjData, held: list[int], held_acts: list[int], moment: np.ndarray,
          qpos_home: np.ndarray) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """How each held joint keeps its home position (:data:`HELD_MODES`), the held actuators' controls (nu,)
    and their activations (na,), from ``d`` at ``qpos_home`` (lengths and ``moment: (nu, nv)``).

    A position servo's control is its zero-force set point at home: with force = g(L)·u + b0 + b1·L
    (g = gainprm0 + gainprm1·L for an affine gain), u* = −(b0 + b1·L_home)/g(L_home), clipped to its
    ``ctrlrange`` (for ``<position>``: u* = the joint's home position; a filtered servo also starts
    with activation u*; an integrating one, whose activation is the set point, gets u = 0 and
    activation u*). Any other held actuator is held at u = 0 (clipped to its range) and holds nothing.
    A held joint is ``"actuator"``-held when a servo's moment on it is nonzero, ``"equality"``-held
    when an active equality constraint pins it to a constant or couples it (joint, tendon, connect or
    weld equalities, through the joints that move the bodies) to a servo-held joint, else ``"locked"``.
    """
    held_ctrl = np.full(m.nu, np.nan)
    held_act = np.array(d.act, dtype=np.float64)
    holding = []
    for a in held_acts:
        lo_c, hi_c = (m.actuator_ctrlrange[a] if m.actuator_ctrllimited[a] else (-math.inf, math.inf))
        dyn = int(m.actuator_dyntype[a])
        L = float(d.actuator_length[a])
        g = float(m.actuator_gainprm[a, 0]) + (float(m.actuator_gainprm[a, 1]) * L
                                               if int(m.actuator_gaintype[a]) == _GAIN_AFFINE else 0.0)
        if _is_position_servo(m, a) and g != 0.0 and (dyn == _DYN_NONE or dyn in _DYN_FILTER or dyn == _DYN_INTEGRATOR):
            u = -(float(m.actuator_biasprm[a, 0]) + float(m.actuator_biasprm[a, 1]) * L) / g
            adr = int(m.actuator_actadr[a])
            if dyn == _DYN_INTEGRATOR:
                if m.actuator_actlimited[a]:
                    u = min(max(u, float(m.actuator_actrange[a, 0])), float(m.actuator_actrange[a, 1]))
                held_act[adr] = u
                held_ctrl[a] = min(max(0.0, lo_c), hi_c)
            else:
                held_ctrl[a] = min(max(u, lo_c), hi_c)
                if adr >= 0:
                    held_act[adr] = held_ctrl[a]
            holding.append(a)
        else:
            held_ctrl[a] = min(max(0.0, lo_c), hi_c)
    pos = {j: k for k, j in enumerate(held)}
    parent = list(range(len(held)))

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    def join(joints) -> None:
        ks = [pos[j] for j in joints if j in pos]
        for k in ks[1:]:
            parent[find(k)] = find(ks[0])

    def tendon_joints(t: int) -> list[int]:
        adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
        return [int(m.wrap_objid[w]) for w in range(adr, adr + num) if int(m.wrap_type[w]) == _WRAP_JOINT]

    def moving(b: int) -> list[int]:  # the held joints that move body b
        out = []
        while b != 0:
            out += [j for j in _body_joints(m, b) if j in pos]
            b = int(m.body_parentid[b])
        return out

    pinned = set()
    active = np.asarray(m.eq_active0 if hasattr(m, "eq_active0") else m.eq_active, dtype=bool)
    for e in range(m.neq):
        if not active[e]:
            continue
        t, o1, o2 = int(m.eq_type[e]), int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
        if t == _EQ_JOINT:
            if o2 < 0:
                pinned.add(o1)  # joint1 = polynomial of nothing: a constant
            join([o1, o2])
        elif t == _EQ_TENDON:
            join(tendon_joints(o1) + (tendon_joints(o2) if o2 >= 0 else []))
        elif t in _EQ_BODIES:
            objtype = int(m.eq_objtype[e]) if hasattr(m, "eq_objtype") else -1
            bodies = [int(m.site_bodyid[o]) if objtype == _OBJ_SITE else o for o in (o1, o2) if o >= 0]
            join([j for b in bodies for j in moving(b)])
    driven = {j for j in held if any(moment[a, int(m.jnt_dofadr[j])] != 0.0 for a in holding)}
    anchored = {find(pos[j]) for j in driven | (pinned & set(held))}
    modes = tuple("actuator" if j in driven else "equality" if find(pos[j]) in anchored else "locked" for j in held)
    return modes, held_ctrl, held_act


def _estimated_torque_limit(m: mujoco.MjModel, qadr, vadr, lo: np.ndarray, hi: np.ndarray, qpos_home: np.ndarray,
                            samples: int = 1024, seed: int = 0) -> np.ndarray:
    """τ_i = max(e_i, 0.1 max_j e_j), e_i = 2 (max_q |G_i(q)| + f_i), over ``samples`` seeded configurations of
    the arm joints in their ranges ([-π, π] where a joint has none), held joints at home (MuJoCo's
    ``qfrc_bias`` at q̇ = 0 on the arm dofs, on a copy of the model without gravity compensation); f_i the
    dof's ``frictionloss``."""
    import copy

    mm = copy.deepcopy(m)
    if hasattr(mm, "body_gravcomp"):
        mm.body_gravcomp[:] = 0.0
    d = mujoco.MjData(mm)
    rng = np.random.default_rng(seed)
    lo_s = np.where(np.isfinite(lo), lo, -math.pi)
    hi_s = np.where(np.isfinite(hi), hi, math.pi)
    g = np.zeros(len(qadr))
    for q in rng.uniform(lo_s, hi_s, size=(samples, len(qadr))):
        d.qpos[:] = qpos_home
        d.qpos[list(qadr)] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(mm, d)
        g = np.maximum(g, np.abs(d.qfrc_bias[list(vadr)]))
    est = 2.0 * (g + np.asarray(m.dof_frictionloss, dtype=float)[list(vadr)])
    top = float(est.max())
    if not top > 0:
        raise ValueError("the model bounds no joint torque and has no weight to estimate one from; give the "
                         "actuators a forcerange")
    return np.maximum(est, 0.1 * top)
