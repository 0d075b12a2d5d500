"""Serial kinematic chains from a compiled MuJoCo model: a URDF writer and a float64 pytorch-kinematics chain.

Why not pytorch-kinematics' own MJCF parser: it breaks under mujoco 4 (its joint-type map is keyed by
mujoco enums, which are no longer numpy ints) and builds every offset in float32 (positions agree
with MuJoCo only to ~2e-8 m). Both functions here read the *compiled* :class:`mujoco.MjModel`
(``body_pos``/``body_quat``, ``jnt_pos``/``jnt_axis``, ...), so includes, defaults, ``childclass``,
angle units and ``autolimits`` are already resolved by MuJoCo itself.

- :func:`urdf_from_mujoco` writes a URDF string of the chain world -> ``tip`` (numbers in ``repr``
  precision, i.e. they round-trip to the same float64).
- :func:`serial_chain_from_mujoco` builds a :class:`pytorch_kinematics.SerialChain` through that URDF
  (names, joint types, limits) and then sets every joint offset and axis from the exact float64
  numbers, because pytorch-kinematics' URDF parser also converts origins to float32. FK and the
  Jacobian then agree with MuJoCo to round-off (~1e-15).

How a MuJoCo body maps to URDF links (MuJoCo composes, per body, the fixed pose in its parent and then
each of its joints in order, each a rotation about ``jnt_axis`` through ``jnt_pos`` by
``q - qpos0``)::

    T_parent_body(q) = T(body_pos, body_quat) · Π_k [Tr(p_k) · R(a_k, q_k − q0_k) · Tr(−p_k)]

A URDF link frame sits at its joint, so the link of a body with hinges is the body frame shifted by
the last joint's ``jnt_pos``; everything attached to the body (inertial, child bodies, the tip site)
is written relative to that shifted frame, and ``qpos0`` (MJCF ``ref``) is folded into the joint
origin as R(a, −q0) (it commutes with R(a, q)), so the URDF joint variable *is* MuJoCo's ``qpos``.
A body with several hinges gets one massless intermediate link per extra joint. Welded bodies (no
joint) become ``fixed`` joints; welded bodies hanging off the chain are kept as fixed links (so
the URDF carries their mass); branches that contain joints are left out, or, given a ``frozen`` qpos
(a gripper held at its home), kept as fixed links at their pose at that qpos.

Supported joints: hinge (``revolute``, or ``continuous`` when MuJoCo leaves it unlimited). Free,
ball and slide joints on the chain raise a one-line ``ValueError``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import torch

from .arm_spec import actuator_torque_bound

__all__ = ["urdf_from_mujoco", "serial_chain_from_mujoco", "chain_like", "rpy_from_matrix", "matrix_from_rpy"]

_JOINT_KIND = {
    int(mujoco.mjtJoint.mjJNT_FREE): "free",
    int(mujoco.mjtJoint.mjJNT_BALL): "ball",
    int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
    int(mujoco.mjtJoint.mjJNT_HINGE): "hinge",
}
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_TRN_JOINT = int(mujoco.mjtTrn.mjTRN_JOINT)
# mujoco 4 enums are not ints (and `enum == np.int32` is False), so every comparison here is
# between plain Python ints: int(m.jnt_type[j]) == _HINGE.


# ----------------------------------------------------------------------------- small math helpers
def _quat_mat(quat) -> np.ndarray:
    """(4,) wxyz quaternion -> (3, 3) rotation matrix (MuJoCo's own conversion, float64)."""
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=np.float64))
    return out.reshape(3, 3)


def _pose(pos, rot=None) -> np.ndarray:
    """(4, 4) homogeneous transform from a (3,) position and a (3, 3) rotation (default identity)."""
    T = np.eye(4)
    if rot is not None:
        T[:3, :3] = rot
    T[:3, 3] = pos
    return T


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def matrix_from_rpy(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> (3, 3) rotation R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """(3, 3) rotation -> URDF (roll, pitch, yaw), the inverse of :func:`matrix_from_rpy`.

    Robust at and near gimbal lock (pitch = ±π/2): yaw and pitch come from the first column, roll
    from what is left after undoing them, so ``matrix_from_rpy(rpy_from_matrix(R))`` reproduces R to
    round-off for every rotation (an independent atan2 per angle does not, near the lock).
    """
    R = np.asarray(R, dtype=np.float64)
    yaw = math.atan2(R[1, 0], R[0, 0])
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    cy, sy = math.cos(yaw), math.sin(yaw)
    # Rx(roll) = Ry(pitch)ᵀ Rz(yaw)ᵀ R; its (1, 1) and (2, 1) entries are cos/sin roll and need only the yaw part
    roll = math.atan2(sy * R[0, 2] - cy * R[1, 2], cy * R[1, 1] - sy * R[0, 1])
    return roll, pitch, yaw


def _num(x: float) -> str:
    """A float as the shortest text that round-trips to the same float64 (repr), ±0 as '0'."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write a non-finite number ({x}) to URDF")
    return "0" if x == 0.0 else repr(x)


def _vec(v) -> str:
    return " ".join(_num(x) for x in v)


# ----------------------------------------------------------------------------- chain description
@dataclasses.dataclass
class _Link:
    """One URDF link and the joint that attaches it to its parent (exact float64 numbers).

    ``origin: (4, 4)`` pose of the joint frame in the parent link frame; ``axis: (3,)`` unit joint
    axis in the joint frame; ``limits`` (lower, upper) in rad or None; ``effort`` N·m or None when
    the model gives none; ``inertial`` (mass, com (3,), inertia (3, 3) about the COM) in this link's
    frame, or None for a massless link.
    """

    name: str
    parent: str | None
    joint: str | None
    joint_type: str  # "fixed" | "revolute" | "continuous" ("fixed" with parent None for the root)
    origin: np.ndarray
    axis: np.ndarray | None = None
    limits: tuple[float, float] | None = None
    effort: float | None = None
    inertial: tuple[float, np.ndarray, np.ndarray] | None = None
    damping: float = 0.0  # N·m·s/rad (MuJoCo dof_damping)
    friction: float = 0.0  # N·m (MuJoCo dof_frictionloss)


def _name(m: mujoco.MjModel, obj, i: int, fallback: str) -> str:
    n = mujoco.mj_id2name(m, obj, i)
    return n if n else f"{fallback}{i}"


def _joint_effort(m: mujoco.MjModel, j: int) -> float | None:
    """Symmetric torque bound (N·m) on hinge ``j`` from its actuators, or None when unbounded/unknown.

    Per joint-transmission actuator: |gear| · the force bound, where the force bound is the smaller
    magnitude of ``forcerange`` (when force-limited) and, for a plain motor (fixed gain, no bias),
    |gain| times the smaller magnitude of ``ctrlrange`` (when control-limited); the bounds of several
    actuators on one joint add. A joint-level ``actuatorfrcrange`` caps the total.
    """
    total, any_act = 0.0, False
    for a in range(m.nu):
        if int(m.actuator_trntype[a]) != _TRN_JOINT or int(m.actuator_trnid[a, 0]) != j:
            continue
        any_act = True
        bound = actuator_torque_bound(m, a)
        if bound is None:
            total = math.inf
            continue
        total += bound
    if m.jnt_actfrclimited[j]:
        cap = float(np.min(np.abs(m.jnt_actfrcrange[j])))
        total = cap if not any_act else min(total, cap)
        any_act = True
    return total if any_act and math.isfinite(total) else None


def _inertial(m: mujoco.MjModel, b: int, T_link_body: np.ndarray):
    """Body ``b``'s (mass, com (3,), inertia about the COM (3, 3)) in the frame ``T_link_body`` maps from."""
    mass = float(m.body_mass[b])
    if mass <= 0.0:
        return None
    R = T_link_body[:3, :3] @ _quat_mat(m.body_iquat[b])
    com = T_link_body[:3, :3] @ np.asarray(m.body_ipos[b], dtype=np.float64) + T_link_body[:3, 3]
    I = R @ np.diag(np.asarray(m.body_inertia[b], dtype=np.float64)) @ R.T
    return mass, com, 0.5 * (I + I.T)


def _resolve_tip(m: mujoco.MjModel, tip: str | None) -> tuple[int, int]:
    """(body id, site id or -1) of the chain's end; a site name wins over a body name."""
    if tip is None:
        if m.nbody < 2:
            raise ValueError("the MuJoCo model has no bodies besides the world")
        return m.nbody - 1, -1
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, tip)
    if sid >= 0:
        return int(m.site_bodyid[sid]), sid
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, tip)
    if bid >= 0:
        return bid, -1
    raise ValueError(f"tip '{tip}' is neither a site nor a body of the MuJoCo model")


def _describe(m: mujoco.MjModel, tip: str | None, frozen: np.ndarray | None = None) -> tuple[list[_Link], str, str]:
    """The chain world -> tip as a list of links (parents first), the root link name and the end link name.

    ``frozen: (nq,)``: a full ``qpos`` at which the branches off the chain that carry joints (a gripper's
    fingers) are frozen and kept as fixed links, each body at its pose in its parent at that ``qpos``
    (so their mass rides on the chain link they hang on); None: such branches are left out."""
    tip_body, tip_site = _resolve_tip(m, tip)
    rel = None
    if frozen is not None:
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(frozen, dtype=np.float64)
        mujoco.mj_kinematics(m, d)
        world = [_pose(d.xpos[b], np.asarray(d.xmat[b]).reshape(3, 3)) for b in range(m.nbody)]
        # T_parent_body(frozen) = T_world_parent⁻¹ · T_world_body (depends only on the branch's own joints)
        rel = {b: np.linalg.inv(world[int(m.body_parentid[b])]) @ world[b] for b in range(1, m.nbody)}
    path = []
    b = tip_body
    while b != 0:
        path.append(b)
        b = int(m.body_parentid[b])
    path.reverse()
    on_path = set(path)

    for b in path:  # refuse what a URDF serial chain cannot say, before writing anything
        for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b]) + int(m.body_jntnum[b])):
            kind = _JOINT_KIND.get(int(m.jnt_type[j]), "unknown")
            if kind != "hinge":
                raise ValueError(
                    f"joint '{_name(m, mujoco.mjtObj.mjOBJ_JOINT, j, 'joint')}' (body "
                    f"'{_name(m, mujoco.mjtObj.mjOBJ_BODY, b, 'body')}') is a {kind} joint; only hinge "
                    f"joints (URDF revolute/continuous) and welded bodies (fixed) are supported")

    used_links: set[str] = set()
    used_joints: set[str] = {_name(m, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in range(m.njnt)}

    def unique(name: str, used: set[str]) -> str:
        out, k = name, 1
        while out in used:
            out, k = f"{name}_{k}", k + 1
        used.add(out)
        return out

    root = unique(_name(m, mujoco.mjtObj.mjOBJ_BODY, 0, "body") or "world", used_links)
    links = [_Link(root, None, None, "fixed", np.eye(4))]
    # per body already written: (its URDF link name, T_link_body = Tr(-p_last)), to hang children on
    written = {0: (root, np.eye(4))}

    def add_body(b: int, freeze: bool = False) -> None:
        parent_link, T_pl_pb = written[int(m.body_parentid[b])]
        bname = _name(m, mujoco.mjtObj.mjOBJ_BODY, b, "body")
        # pose of b's (pre-joint) frame in the parent *link* frame
        T = T_pl_pb @ _pose(m.body_pos[b], _quat_mat(m.body_quat[b]))
        jadr, jnum = int(m.body_jntadr[b]), int(m.body_jntnum[b])
        prev, p_prev = parent_link, None
        if freeze and jnum > 0:  # a held part: its joints frozen at `frozen`, the body welded at that pose
            T, jnum = T_pl_pb @ rel[b], 0
        if jnum == 0:
            name = unique(bname, used_links)
            links.append(_Link(name, prev, unique(f"{name}_fixed", used_joints), "fixed", T,
                               inertial=_inertial(m, b, np.eye(4))))
            written[b] = (name, np.eye(4))
            return
        for k, j in enumerate(range(jadr, jadr + jnum)):
            p = np.asarray(m.jnt_pos[j], dtype=np.float64)
            a = np.asarray(m.jnt_axis[j], dtype=np.float64)
            a = a / np.linalg.norm(a)
            q0 = float(m.qpos0[m.jnt_qposadr[j]])
            origin = (T if k == 0 else _pose(-p_prev)) @ _pose(p, _axis_angle(a, -q0) if q0 != 0.0 else None)
            last = k == jnum - 1
            jname = _name(m, mujoco.mjtObj.mjOBJ_JOINT, j, "joint")
            name = unique(bname if last else f"{bname}_{jname}", used_links)
            limited = bool(m.jnt_limited[j])
            links.append(_Link(
                name, prev, jname, "revolute" if limited else "continuous", origin, axis=a,
                limits=(float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])) if limited else None,
                effort=_joint_effort(m, j),
                inertial=_inertial(m, b, _pose(-p)) if last else None,
                damping=float(m.dof_damping[m.jnt_dofadr[j]]), friction=float(m.dof_frictionloss[m.jnt_dofadr[j]])))
            prev, p_prev = name, p
        written[b] = (prev, _pose(-p_prev))

    def add_welded_subtree(b: int) -> None:
        for c in range(b + 1, m.nbody):  # MuJoCo numbers bodies depth-first: children have larger ids
            if int(m.body_parentid[c]) == b and c not in on_path and (rel is not None or _subtree_welded(m, c)):
                add_body(c, freeze=rel is not None)
                add_welded_subtree(c)

    for b in path:
        add_body(b)
    for b in path:
        add_welded_subtree(b)

    end_link, T_link_body = written[tip_body]
    if tip_site < 0 and not np.allclose(T_link_body, np.eye(4), rtol=0.0, atol=0.0):
        # a body tip is the body's origin; its link frame sits at its last joint's anchor (jnt_pos)
        oname = unique(f"{_name(m, mujoco.mjtObj.mjOBJ_BODY, tip_body, 'body')}_origin", used_links)
        links.append(_Link(oname, end_link, unique(f"{oname}_fixed", used_joints), "fixed", T_link_body))
        end_link = oname
    if tip_site >= 0:
        sname = unique(_name(m, mujoco.mjtObj.mjOBJ_SITE, tip_site, "site"), used_links)
        links.append(_Link(sname, end_link, unique(f"{sname}_fixed", used_joints), "fixed",
                           T_link_body @ _pose(m.site_pos[tip_site], _quat_mat(m.site_quat[tip_site]))))
        end_link = sname
    return links, root, end_link


def _subtree_welded(m: mujoco.MjModel, b: int) -> bool:
    """True when body ``b`` and all its descendants have no joints."""
    if m.body_jntnum[b] > 0:
        return False
    return all(_subtree_welded(m, c) for c in range(b + 1, m.nbody) if int(m.body_parentid[c]) == b)


def _model_name(m: mujoco.MjModel) -> str:
    names = bytes(m.names)
    return names[: names.find(b"\0")].decode() if names and names[0] != 0 else "mujoco_model"


# ----------------------------------------------------------------------------- public functions
def urdf_from_mujoco(model: mujoco.MjModel, tip: str | None = None, *, velocity: float = 0.0,
                     robot_name: str | None = None, frozen: np.ndarray | None = None) -> str:
    """URDF text of the serial chain world -> ``tip`` of a compiled MuJoCo model.

    Args:
        model: the compiled model (``mujoco.MjModel``); read, never modified.
        tip: a site name (a fixed child link named after the site is added at ``site_pos``/``site_quat``),
            or a body name; None: the last body (MuJoCo numbers bodies depth-first, so that is the end
            of the last-declared branch).
        velocity: the ``<limit velocity>`` written for every revolute joint (URDF requires one and
            MuJoCo has no joint velocity limit; 0 is the customary "unspecified").
        robot_name: ``<robot name>``; default the MuJoCo model name.
        frozen: (nq,) a full ``qpos``: the branches off the chain that carry joints (a gripper's
            fingers) are written as fixed links frozen at it (their mass rides on the chain); None:
            they are left out (only welded side bodies are kept).

    Returns:
        URDF XML text. Links are named after MuJoCo bodies (the world body is the root link), joints
        after MuJoCo joints (welded bodies get ``<body>_fixed``). Joint origins, axes, limits and
        inertials are written with ``repr`` precision, so a float64 parser recovers MuJoCo's numbers
        to round-off. Inertials: mass, COM origin (rpy 0) and the full 3x3 tensor about the COM in
        the link axes (MuJoCo's principal inertia rotated by ``body_iquat``). ``effort`` comes from the
        joint's actuators (see :func:`_joint_effort`; 0 when the model bounds none). ``<dynamics>``
        carries ``dof_damping`` and ``dof_frictionloss``; MuJoCo's ``armature`` (rotor inertia added
        to the diagonal of M) has no URDF field and is not written.

    Raises:
        ValueError: ``tip`` not found, or a free/ball/slide joint on the chain (one line, naming it).
    """
    links, _, _ = _describe(model, tip, frozen)
    robot = ET.Element("robot", name=robot_name or _model_name(model))
    note = (f" written by torch_hri.robots.urdf.urdf_from_mujoco from the compiled MuJoCo model "
            f"(mujoco {mujoco.__version__}); tip: {tip!r} ")
    robot.append(ET.Comment(note.replace("--", "- -")))  # '--' may not appear inside an XML comment
    for lk in links:
        if lk.parent is not None:
            jt = ET.SubElement(robot, "joint", name=lk.joint, type=lk.joint_type)
            ET.SubElement(jt, "parent", link=lk.parent)
            ET.SubElement(jt, "child", link=lk.name)
            ET.SubElement(jt, "origin", xyz=_vec(lk.origin[:3, 3]), rpy=_vec(rpy_from_matrix(lk.origin[:3, :3])))
            if lk.joint_type != "fixed":
                ET.SubElement(jt, "axis", xyz=_vec(lk.axis))
                effort = _num(lk.effort) if lk.effort is not None else "0"
                if lk.limits is not None:
                    ET.SubElement(jt, "limit", lower=_num(lk.limits[0]), upper=_num(lk.limits[1]),
                                  effort=effort, velocity=_num(velocity))
                elif lk.effort is not None:
                    ET.SubElement(jt, "limit", effort=effort, velocity=_num(velocity))
                if lk.damping or lk.friction:
                    ET.SubElement(jt, "dynamics", damping=_num(lk.damping), friction=_num(lk.friction))
        link = ET.SubElement(robot, "link", name=lk.name)
        if lk.inertial is not None:
            mass, com, I = lk.inertial
            inr = ET.SubElement(link, "inertial")
            ET.SubElement(inr, "origin", xyz=_vec(com), rpy="0 0 0")
            ET.SubElement(inr, "mass", value=_num(mass))
            ET.SubElement(inr, "inertia", ixx=_num(I[0, 0]), ixy=_num(I[0, 1]), ixz=_num(I[0, 2]),
                          iyy=_num(I[1, 1]), iyz=_num(I[1, 2]), izz=_num(I[2, 2]))
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def chain_like(chain, cache: dict, q: torch.Tensor):
    """``chain`` (float64 CPU) converted to q's dtype/device, cached in ``cache``: the reference chain
    itself is never converted, so a float32 call cannot round its offsets for later float64 calls."""
    key = (q.dtype, q.device)
    if key == (torch.float64, torch.device("cpu")):
        return chain
    c = cache.get(key)
    if c is None:
        c = cache[key] = copy.deepcopy(chain).to(dtype=q.dtype, device=q.device)
    return c


def serial_chain_from_mujoco(model: mujoco.MjModel, tip: str | None = None, *, dtype: torch.dtype = torch.float64,
                             device: torch.device | str = "cpu"):
    """A :class:`pytorch_kinematics.SerialChain` world -> ``tip`` with MuJoCo's exact offsets.

    Built with ``pk.build_serial_chain_from_urdf(urdf_from_mujoco(model, tip), <tip link>)``, which
    gives the frames, joint names/types, order and limits. That parser turns every origin (and axis)
    into float32, so the offsets and axes are then replaced by the float64 numbers the URDF was
    written from, and the chain's cached tensors are rebuilt; a writer/parser disagreement beyond
    float32 round-off raises RuntimeError. Unbounded efforts and (MuJoCo has none) velocity limits
    are None, i.e. ±inf in ``get_joint_*_limits``.

    Args:
        model, tip: as in :func:`urdf_from_mujoco` (``tip`` may name a site or a body).
        dtype, device: of the returned chain (computed in float64, then converted).

    Returns:
        The serial chain; ``chain.forward_kinematics(q: (B, n))`` gives the tip pose in the world
        frame, ``chain.jacobian(q) -> (B, 6, n)`` the geometric Jacobian [linear; angular] in world
        axes at the tip (what ``mj_jacSite`` returns); joint order = MuJoCo's ``qpos`` order along the chain.
    """
    import pytorch_kinematics as pk

    links, root_link, end_link = _describe(model, tip)
    parsed = pk.build_serial_chain_from_urdf(urdf_from_mujoco(model, tip), end_link)
    by_name = {lk.name: lk for lk in links}
    f64 = dict(dtype=torch.float64, device="cpu")
    for name in parsed.get_frame_names(exclude_fixed=False):  # the frames root -> tip (a serial chain)
        if name == root_link:
            continue
        f, lk = parsed.find_frame(name), by_name.get(name)
        if lk is None:
            raise RuntimeError(f"serial_chain_from_mujoco: the parsed URDF has an unexpected frame '{name}'")
        exact = torch.tensor(lk.origin, **f64)
        # float32 parse of the same text: agreement to float32 round-off (scaled by the offset's size)
        tol = 1e-6 * (1.0 + float(exact.abs().max()))
        if f.joint.offset is None or not torch.allclose(f.joint.offset.get_matrix()[0].double(), exact, rtol=0, atol=tol):
            raise RuntimeError(f"serial_chain_from_mujoco: the URDF origin of '{name}' does not match the MuJoCo model")
        f.joint.offset = pk.Transform3d(matrix=exact)
        f.link.offset = None
        if lk.joint_type != "fixed":
            f.joint.axis = torch.tensor(lk.axis, **f64)
            f.joint.limits = lk.limits
            f.joint.effort_limits = (-lk.effort, lk.effort) if lk.effort is not None else None
            f.joint.velocity_limits = None
        else:
            f.joint.axis = f.joint.axis.to(**f64)
    root = parsed.find_frame(root_link)  # SerialChain reset its joint: it is the world origin
    root.joint = root.joint.to(**f64)
    chain = pk.SerialChain(pk.Chain(root, dtype=torch.float64), end_link, dtype=torch.float64)
    return chain.to(dtype=dtype, device=device)
