"""``SerialArm``: any fixed-base serial arm of hinge joints, from its MJCF or URDF file.

Implements the ``KinematicModel`` / ``DynamicModel`` protocols of :mod:`torch_hri.robots.base` (and
everything else the controllers, tasks and plant use from :class:`~torch_hri.robots.Panda`: ``fk``,
``fk_jacobian``, ``jacobian6``, ``jacobian_dot``, ``mass_matrix``, ``gravity``, ``bias``, ``rnea``,
``coriolis``, ``ik``, ``q_home``, ``q_min``/``q_max``, ``torque_limit``, ``velocity_limit``).

- The file is compiled by MuJoCo itself (MJCF; URDF through MuJoCo's URDF compiler with
  ``fusestatic`` off and the geometry stripped), checked by :func:`~torch_hri.robots.arm_spec.arm_spec`
  (one-line refusals) and never executed or unpickled.
- Kinematics through pytorch-kinematics: one batched ``forward_kinematics(end_only=False)`` pass of
  the chain :func:`~torch_hri.robots.urdf.serial_chain_from_mujoco` builds from the compiled model
  (through a generated URDF with float64 offsets; pk's own MJCF parser is not used) gives the world
  frame of every moving link and of the TCP; the Jacobian, J̇ and all dynamics follow from those
  frames (:mod:`torch_hri.robots.rigid_body`). The pass is memoised on the q tensor
  (:mod:`torch_hri.memo`), so G(q), Jᵀf and M(q) of one control step share it.
- Dynamics from the parsed inertials: each moving link with its welded descendants merged in
  (exact: they move rigidly together), MuJoCo's ``armature`` on the diagonal of M. Joint damping is
  not part of the rigid-body terms (MuJoCo's ``qfrc_bias`` excludes it too) and is exposed as
  :attr:`SerialArm.damping`.
- Held parts (a gripper: the joints off the chain world -> TCP, :mod:`torch_hri.robots.arm_spec`)
  are frozen at their home ``qpos`` and merged into the link they hang on, so M(q), G(q) are those
  of the arm joints with the held joints at home: MuJoCo's ``mj_fullM`` / ``qfrc_bias`` restricted
  to the arm dofs at that ``qpos`` (what a held, motionless gripper loads the arm with).
- Mesh files: :func:`compile_mjcf_file` drops the geoms of missing *visual* meshes with a warning
  (``no_meshes=True``: every mesh geom), and refuses a missing mesh that gives a body its inertia.

:class:`~torch_hri.robots.Panda` stays the fast specialised implementation (closed-form FK) of the
same protocols; for ``assets/panda.xml`` the two agree to round-off.

Shapes: ``q, qd, qdd: (..., n)``; any leading batch shape, float32 or float64, CPU or GPU.
"""

from __future__ import annotations

import copy
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import torch

from ..memo import memo
from ..validation import check_tensor
from . import rigid_body as rb
from .arm_spec import ArmSpec, arm_spec
from .ik import IKResult, dls_ik
from .urdf import _describe, chain_like, serial_chain_from_mujoco

__all__ = ["SerialArm", "load_arm_model", "compile_mjcf_file"]


def _read_text(path: Path) -> str:
    if path.is_dir():
        raise ValueError(f"robot model file '{path}' is a directory; expected an MJCF (.xml) or URDF (.urdf) file")
    if not path.is_file():
        raise FileNotFoundError(f"robot model file '{path}' does not exist")
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise ValueError(f"robot model file '{path}' is not UTF-8 text (expected MJCF or URDF XML)") from None


def _urdf_for_mujoco(text: str, source: str) -> tuple[str, dict[str, float], dict[str, float]]:
    """The URDF with geometry removed and MuJoCo's compiler told to keep every link, plus the
    ``effort`` and ``velocity`` limits per joint name (MuJoCo does not import them as actuators)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"{source}: not valid XML ({e})") from None
    if root.tag != "robot":
        raise ValueError(f"{source}: a URDF file must have <robot> as its root, got <{root.tag}>")
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    for el in root.findall("mujoco"):
        root.remove(el)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", discardvisual="true", balanceinertia="false")
    effort, velocity = {}, {}
    for j in root.iter("joint"):
        lim = j.find("limit")
        if lim is not None and j.get("type") in ("revolute", "continuous"):
            for store, key in ((effort, "effort"), (velocity, "velocity")):
                v = lim.get(key)
                if v is not None and float(v) > 0:
                    store[j.get("name")] = float(v)
    return ET.tostring(root, encoding="unicode"), effort, velocity


def _first_line(e: Exception) -> str:
    msg = str(e).strip().splitlines()
    return msg[0] if msg else type(e).__name__


def _mesh_file(p: Path, spec: "mujoco.MjSpec", file: str) -> Path:
    """Where MuJoCo looks for a mesh ``file``: absolute as it is, else under the model file's folder
    joined with the compiler's ``meshdir`` (``strippath`` keeps only the file name)."""
    f = Path(file)
    if spec.strippath:
        f = Path(f.name)
    if f.is_absolute():
        return f
    return p.parent / (spec.meshdir or "") / f


def _carries_inertia(spec: "mujoco.MjSpec", geom) -> bool:
    """Whether a geom gives its body inertia (the rule for dropping a geom whose mesh is missing).

    No, for a *visual* geom: on the world body, or ``contype = conaffinity = 0``, or ``group >= 2``
    (MuJoCo Menagerie's visual class), or on a body with an explicit ``<inertial>`` (unless the
    compiler's ``inertiafromgeom="true"`` overrides it). MuJoCo itself would still count the mass of a
    non-colliding geom with a nonzero density; Menagerie's visual geoms carry none (their bodies
    have an ``<inertial>`` or the visual class sets no density), which is the case this rule is for."""
    body = geom.parent
    if body is None or body.name == "world" or body is spec.worldbody:
        return False
    from_geom = int(spec.compiler.inertiafromgeom) == int(mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE)
    if getattr(body, "explicitinertial", False) and not from_geom:
        return False
    if geom.contype == 0 and geom.conaffinity == 0:
        return False
    return geom.group < 2


def compile_mjcf_file(path: str | Path, *, no_meshes: bool = False, warn: bool = True) -> mujoco.MjModel:
    """Compile an MJCF file from its path (includes and meshes next to it resolve), handling missing meshes.

    When every mesh file is there (and ``no_meshes`` is false) this is ``MjModel.from_xml_path``. A
    missing mesh whose geoms carry no inertia (:func:`_carries_inertia`: visual geoms) is dropped with
    its geoms (``mujoco.MjSpec``; a primitive geom sized from the mesh, ``type="capsule" mesh="…"``, too), with one ``warnings.warn`` line naming the files; ``no_meshes=True``
    drops every mesh and mesh geom deliberately (no warning; a body whose inertia came only from its
    meshes then fails to compile, one line). ``warn=False``: no warning (the caller compiled the same
    file before and warned already, e.g. the plant of the controllers' model).

    Raises:
        ValueError: one line naming the file: a missing mesh that gives a body its inertia (naming the
            mesh files, the geom and its body), or what MuJoCo cannot compile.
    """
    p = Path(path)
    try:
        spec = mujoco.MjSpec.from_file(str(p))
    except ValueError as e:
        raise ValueError(f"{p}: MuJoCo cannot compile the model: {_first_line(e)}") from None
    missing = {mesh.name: mesh.file for mesh in spec.meshes
               if mesh.file and not _mesh_file(p, spec, mesh.file).is_file()}
    if not missing and not no_meshes:
        try:
            return mujoco.MjModel.from_xml_path(str(p))
        except ValueError as e:
            raise ValueError(f"{p}: MuJoCo cannot compile the model: {_first_line(e)}") from None
    mesh_type = int(mujoco.mjtGeom.mjGEOM_MESH)
    drop_meshes = list(spec.meshes) if no_meshes else [mesh for mesh in spec.meshes if mesh.name in missing]
    names = {mesh.name for mesh in drop_meshes}
    # a primitive that names a mesh is sized from it (MuJoCo fits the capsule or box to the mesh): without the
    # mesh it cannot compile, so it goes with the mesh geoms, under the same inertia rule
    geoms = [g for g in spec.geoms if (int(g.type) == mesh_type or g.meshname in names)
             and (no_meshes or g.meshname in names)]
    if not no_meshes:
        heavy = [g for g in geoms if _carries_inertia(spec, g)]
        if heavy:
            g = heavy[0]
            files = sorted({missing[h.meshname] for h in heavy})
            raise ValueError(f"{p}: mesh file(s) {', '.join(files)} not found, and geom '{g.name or g.meshname}' "
                             f"of body '{g.parent.name}' that uses one gives its body inertia (it collides, group < 2, "
                             f"and the body has no <inertial>); add the files, or give the body an <inertial>")
        if warn:
            files = ", ".join(sorted(missing.values()))
            warnings.warn(f"{p}: mesh file(s) {files} not found; dropped the {len(geoms)} visual geom(s) that use "
                          f"them (they carry no inertia)", stacklevel=1)
    for g in geoms:
        spec.delete(g)
    for mesh in drop_meshes:
        spec.delete(mesh)
    try:
        return spec.compile()
    except ValueError as e:
        what = "without its meshes" if no_meshes else "without its missing meshes"
        raise ValueError(f"{p}: MuJoCo cannot compile the model {what}: {_first_line(e)}") from None


def load_arm_model(path: str | Path, *,
                   no_meshes: bool = False) -> tuple[mujoco.MjModel, str, dict[str, float], dict[str, float]]:
    """Compile an arm file: ``(model, kind, urdf_effort, urdf_velocity)``; ``kind`` is "mjcf" or "urdf".

    MJCF is compiled from its path by :func:`compile_mjcf_file` (so meshes and includes next to it
    resolve; missing visual meshes are dropped with a warning, ``no_meshes``: every mesh); URDF from
    its text with geometry removed. Raises one-line FileNotFoundError / ValueError naming the file.
    """
    p = Path(path)
    text = _read_text(p)
    head = text.lstrip()[:2000]
    is_urdf = p.suffix.lower() == ".urdf" or ("<robot" in head and "<mujoco" not in head)
    if not is_urdf:
        return compile_mjcf_file(p, no_meshes=no_meshes), "mjcf", {}, {}
    try:
        urdf, effort, velocity = _urdf_for_mujoco(text, str(p))
        return mujoco.MjModel.from_xml_string(urdf), "urdf", effort, velocity
    except ValueError as e:
        raise ValueError(f"{p}: MuJoCo cannot compile the model: {_first_line(e)}") from None


class SerialArm:
    """A serial arm of n hinge joints from a compiled MuJoCo model (implements ``DynamicModel``).

    Build with :meth:`from_file` (MJCF or URDF) or :meth:`from_model`.

    Args:
        model: the compiled model (copied; the caller's is never modified).
        spec: its :class:`~torch_hri.robots.arm_spec.ArmSpec` (checked conventions, limits, TCP).
        force_dim: 3 (translational TCP force, J = linear rows) or 6 (wrench, J = (6, n)).
        xml: the MJCF text it came from, when known (the plant checks it shares the controllers' model).
    """

    def __init__(self, model: mujoco.MjModel, spec: ArmSpec, *, force_dim: int = 3, xml: str | None = None,
                 path: str | None = None, no_meshes: bool = False) -> None:
        if force_dim not in (3, 6):
            raise ValueError(f"force_dim: expected 3 or 6, got {force_dim}")
        self.model = copy.deepcopy(model)
        self.spec = spec
        self.xml = xml
        self.path = path
        self.no_meshes = no_meshes  # the file was compiled without its meshes (the plant compiles it the same way)
        self.n_dof = spec.n_dof
        self.force_dim = force_dim
        self.site = spec.tcp
        self.joint_names = list(spec.joint_names)
        m = self.model
        self.chain = serial_chain_from_mujoco(m, spec.tcp)
        # held parts (a gripper) frozen at home ride on the link they hang on
        links, _, end_link = _describe(m, spec.tcp, spec.qpos_home if spec.held_joints else None)
        moving = [lk for lk in links if lk.joint_type != "fixed"]
        if [lk.joint for lk in moving] != self.joint_names:
            raise ValueError(f"{spec.source}: the chain's joints {[lk.joint for lk in moving]} are not the "
                             f"model's joints {self.joint_names} in order")
        self._link_names = [lk.name for lk in moving]
        self._tcp_link = end_link
        # every link's inertial merged into its nearest moving ancestor (in that link's frame)
        by_name = {lk.name: lk for lk in links}
        parts: dict[str, list] = {lk.name: [] for lk in moving}
        for lk in links:
            if lk.inertial is None:
                continue
            T = np.eye(4)
            a = lk
            while a.joint_type == "fixed" and a.parent is not None:
                T = a.origin @ T
                a = by_name[a.parent]
            if a.joint_type == "fixed":  # welded to the world: never moves, no dynamics
                continue
            mass, com, I = lk.inertial
            R = T[:3, :3]
            parts[a.name].append((mass, R @ com + T[:3, 3], R @ I @ R.T))
        merged = [rb.merge_inertials(parts[lk.name]) for lk in moving]
        self._mass = np.array([x[0] for x in merged])
        self._com = np.stack([x[1] for x in merged])
        self._inertia = np.stack([x[2] for x in merged])
        self._axis = np.stack([np.asarray(lk.axis, dtype=np.float64) for lk in moving])
        dofs = list(spec.dof_adr) if spec.dof_adr else list(range(self.n_dof))
        self._armature = np.array(m.dof_armature, dtype=np.float64)[dofs]
        self._gravity = np.array(m.opt.gravity, dtype=np.float64)
        self.damping = torch.tensor(np.array(m.dof_damping, dtype=np.float64)[dofs])
        self.q_min = torch.tensor(spec.q_min)
        self.q_max = torch.tensor(spec.q_max)
        self.q_home = torch.tensor(spec.q_home)
        self.torque_limit = torch.tensor(spec.torque_limit)
        self.velocity_limit = torch.tensor(spec.velocity_limit)
        self._cache: dict = {}
        self._chains: dict = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_file(cls, path: str | Path, *, tcp: str | None = None, force_dim: int = 3,
                  no_meshes: bool = False) -> "SerialArm":
        """Any arm from its MJCF (``.xml``) or URDF (``.urdf``) file; see :mod:`torch_hri.robots.arm_spec`
        for what the file must contain and the TCP / home / limit conventions. ``no_meshes``: compile the
        MJCF without its mesh geoms (:func:`compile_mjcf_file`)."""
        model, kind, effort, velocity = load_arm_model(path, no_meshes=no_meshes)
        src = str(path)
        if kind == "urdf":
            # the efforts of the arm joints (the chain to the TCP); a gripper's joints need none
            spec = arm_spec(model, src, tcp=tcp, torque_limit=effort,
                            velocity_limit=velocity if velocity else None)
            return cls(model, spec, force_dim=force_dim, path=src)
        spec = arm_spec(model, src, tcp=tcp)
        return cls(model, spec, force_dim=force_dim, xml=Path(path).read_text(), path=src, no_meshes=no_meshes)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, *, tcp: str | None = None, force_dim: int = 3,
                   source: str = "<model>", xml: str | None = None) -> "SerialArm":
        """From an already compiled MJCF model (with actuators)."""
        return cls(model, arm_spec(model, source, tcp=tcp), force_dim=force_dim, xml=xml)

    # ------------------------------------------------------------------ constants
    def _const(self, like: torch.Tensor) -> rb.Inertials:
        key = (like.dtype, like.device)
        c = self._cache.get(key)
        if c is None:
            t = lambda a: torch.as_tensor(a, dtype=like.dtype, device=like.device)  # noqa: E731
            c = self._cache[key] = rb.Inertials(
                mass=t(self._mass), com=t(self._com), inertia=t(self._inertia), armature=t(self._armature),
                gravity=t(self._gravity), axis=t(self._axis), mask=t(np.tril(np.ones((self.n_dof, self.n_dof)))))
        return c

    def _chain_like(self, q: torch.Tensor):
        return chain_like(self.chain, self._chains, q)

    def _check_q(self, name: str, q: torch.Tensor) -> torch.Tensor:
        return check_tensor(name, q, (self.n_dof,))

    # ------------------------------------------------------------------ kinematics
    def _frames(self, q: torch.Tensor) -> torch.Tensor:
        """World poses of the n moving links and the TCP: (..., n + 1, 4, 4) (memoised on ``q``)."""
        self._check_q("q", q)
        return memo(self, "frames", (q,), lambda: self._chain_frames(q), check_values=False)

    def _chain_frames(self, q: torch.Tensor) -> torch.Tensor:
        ret = self._chain_like(q).forward_kinematics(q.reshape(-1, self.n_dof), end_only=False)
        names = self._link_names + [self._tcp_link]
        return torch.stack([ret[k].get_matrix() for k in names], 1).reshape(q.shape[:-1] + (self.n_dof + 1, 4, 4))

    def joint_frames(self, q: torch.Tensor) -> torch.Tensor:
        """World poses of the n moving links (frame at the joint anchor, after its rotation): (..., n, 4, 4)."""
        return self._frames(q)[..., : self.n_dof, :, :]

    def fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (..., 3) and rotation (..., 3, 3) in the world frame."""
        T = self._frames(q)[..., self.n_dof, :, :]
        return T[..., :3, 3], T[..., :3, :3]

    def jacobian6(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric TCP Jacobian (..., 6, n): rows 0-2 linear, 3-5 angular (MuJoCo's [jacp; jacr])."""
        F = self._frames(q)
        return rb.jacobian6(F[..., : self.n_dof, :, :], F[..., self.n_dof, :, :], self._const(q).axis)

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(position (..., 3), rotation (..., 3, 3), J (..., 6, n)) from one FK pass."""
        F = self._frames(q)
        T = F[..., self.n_dof, :, :]
        return T[..., :3, 3], T[..., :3, :3], rb.jacobian6(F[..., : self.n_dof, :, :], T, self._const(q).axis)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """J(q) for the measured force: (..., force_dim, n)."""
        J = self.jacobian6(q)
        return J[..., :3, :] if self.force_dim == 3 else J

    def jacobian_transpose_times(self, q: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """J(q)ᵀ f: (..., n) for a TCP force f: (..., 3) (or a wrench (..., 6) when force_dim = 6)."""
        check_tensor("f", f, (self.force_dim,))
        return (self.jacobian(q).transpose(-1, -2) @ f[..., None])[..., 0]

    def jacobian_dot(self, q: torch.Tensor, qd: torch.Tensor, method: str = "analytic") -> torch.Tensor:
        """J̇(q, q̇): (..., 6, n); ``"analytic"`` (:func:`~torch_hri.robots.rigid_body.jacobian_dot`) or
        ``"jvp"`` (forward-mode AD of :meth:`jacobian6`, the reference)."""
        check_tensor("qd", qd, (self.n_dof,))
        if method == "jvp":
            return torch.func.jvp(self.jacobian6, (q,), (qd,))[1]
        if method != "analytic":
            raise ValueError(f"method: expected 'analytic' or 'jvp', got {method!r}")
        F = self._frames(q)
        return rb.jacobian_dot(F[..., : self.n_dof, :, :], F[..., self.n_dof, :, :], self._const(q).axis, qd)

    def tcp_velocity(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """TCP twist [v; ω] = J q̇: (..., 6)."""
        return (self.jacobian6(q) @ qd[..., None])[..., 0]

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """M(q): (..., n, n), symmetric positive definite, armature included."""
        return rb.mass_matrix(self.joint_frames(q), self._const(q))

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        """G(q): (..., n)."""
        return rb.gravity(self.joint_frames(q), self._const(q))

    def rnea(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, *, gravity: bool = True) -> torch.Tensor:
        """τ = M(q)q̈ + C(q, q̇)q̇ + G(q) by recursive Newton-Euler: (..., n)."""
        check_tensor("qd", qd, (self.n_dof,))
        check_tensor("qdd", qdd, (self.n_dof,))
        return rb.rnea(self.joint_frames(q), self._const(q), qd, qdd, with_gravity=gravity)

    def bias(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """C(q, q̇)q̇ + G(q) (MuJoCo's qfrc_bias): (..., n)."""
        return self.rnea(q, qd, torch.zeros_like(qd))

    def inverse_dynamics(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor) -> torch.Tensor:
        """τ = M q̈ + C q̇ + G (rigid body + armature, no damping): (..., n)."""
        return self.rnea(q, qd, qdd)

    def coriolis(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """C(q, q̇): (..., n, n) with Ṁ − 2C skew and C q̇ = bias − G."""
        check_tensor("qd", qd, (self.n_dof,))
        self._check_q("q", q)
        return rb.coriolis(lambda qq: self._chain_frames(qq)[..., : self.n_dof, :, :], self._const(q), q, qd)

    # ------------------------------------------------------------------ IK
    def ik(self, pos: torch.Tensor, rot: torch.Tensor | None = None, q0: torch.Tensor | None = None, *,
           q_posture: torch.Tensor | None = None, damping: float = 1e-3, posture_gain: float = 0.8,
           max_iters: int = 200, tol: float = 1e-12) -> IKResult:
        """Batched damped-least-squares IK of the TCP pose (:func:`torch_hri.robots.ik.dls_ik`).

        pos: (B, 3); rot: (B, 3, 3) or None; q0: (B, n) initial guess (default home)."""
        return dls_ik(self, pos, rot, q0, q_posture=q_posture, damping=damping, posture_gain=posture_gain,
                      max_iters=max_iters, tol=tol)

    def __repr__(self) -> str:
        return f"SerialArm({self.spec.source!r}, n_dof={self.n_dof}, tcp={self.site!r}, force_dim={self.force_dim})"

