"""The Franka Emika Panda: kinematics and nominal rigid-body dynamics in batched torch.

One description, no drift: everything here is built from the MJCF text of ``assets/panda.xml``,
the same file :class:`torch_hri.sim.MujocoPlant` simulates.

- :attr:`Panda.chain` is the pytorch-kinematics serial chain (world -> ``tcp`` site, float64 CPU) built
  by :func:`torch_hri.robots.urdf.serial_chain_from_mujoco` from MuJoCo's compiled model of that text
  (through a generated URDF, with float64 offsets; pk's own MJCF parser is not used: it breaks under
  mujoco 4 and rounds offsets to float32); it is the reference implementation (and is what tests
  compare against MuJoCo).
- The hot path uses our own analytic batched FK / Jacobian (:meth:`Panda.fk`, :meth:`Panda.jacobian`)
  read from MuJoCo's *compiled* model of the same text (float64 offsets, no float32 parser round-off):
  every joint is a hinge about its body's local z axis at the body origin, so a joint transform is a
  fixed 4x4 times Rz(q_i) and the geometric Jacobian column i is [z_i x (p - p_i); z_i].
- J̇ in closed form from the same FK pass (default), or as the directional derivative of J along q̇
  (``torch.func.jvp``, the reference); both exact and differentiable.
- Dynamics (the controller's *nominal* model; the plant is perturbed separately):
  M(q) from the body COM Jacobians (composite form of CRBA), G(q) in closed form, the bias
  C(q, q̇)q̇ + G(q) and inverse dynamics by a batched recursive Newton-Euler pass, and a Coriolis
  matrix C(q, q̇) = Σ_i m_i J_viᵀ J̇_vi + J_ωiᵀ (I_i J̇_ωi + [ω_i]x I_i J_ωi) for which Ṁ − 2C is
  skew-symmetric and C q̇ equals the RNEA Coriolis/centrifugal torque. Armature (rotor inertia) is
  part of M; joint damping is *not* part of the rigid-body terms (MuJoCo's qfrc_bias excludes it too)
  and is exposed separately as :attr:`Panda.damping`.

Shapes: ``q, qd, qdd: (..., 7)``; all methods accept any leading batch shape, float32 or float64,
CPU or GPU (constants are cached per dtype/device).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import torch

from ..memo import memo
from ..resources import asset_path
from ..validation import check_tensor
from .ik import IKResult, dls_ik
from .urdf import chain_like, serial_chain_from_mujoco

__all__ = ["Panda", "IKResult", "DEFAULT_MJCF", "load_mjcf_text", "PANDA_HOME"]

DEFAULT_MJCF = asset_path("panda.xml")
PANDA_HOME = (0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853)


def load_mjcf_text(path: str | Path | None = None) -> str:
    """Read an MJCF file, with a clear error when it is missing."""
    p = Path(path) if path is not None else DEFAULT_MJCF
    if not p.is_file():
        raise FileNotFoundError(f"MJCF model file '{p}' does not exist")
    return p.read_text()


def compile_mjcf(xml: str, source: str = "<string>") -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:  # mujoco raises ValueError with the XML error text
        raise ValueError(f"invalid MJCF model ({source}): {str(e).splitlines()[0]}") from None


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, dtype=np.float64))
    return out.reshape(3, 3)


class Panda:
    """Franka Panda kinematic + nominal dynamic model (implements ``DynamicModel``, force_dim 3).

    Args:
        xml: MJCF text; default the text of ``assets/panda.xml``.
        path: MJCF file to read instead of ``xml``.
        site: the end-effector site (default ``"tcp"``).
        force_dim: 3 (translational TCP force, J = linear rows) or 6 (full wrench, J = (6, 7)).
        build_chain: also build the pytorch-kinematics chain (reference; ~0.1 s plus importing pytorch-kinematics).
        kinematics: which code computes the FK pass behind every kinematic and dynamic quantity:
            ``"closed_form"`` (default) — our batched product of the 7 joint transforms, about ten
            small tensor ops; ``"pytorch_kinematics"`` — the pytorch-kinematics chain (the design
            card's path, implies ``build_chain``), which also gives :meth:`jacobian6`. Both agree to
            round-off (1e-15); the closed form stays the default because the chain's generic
            traversal costs several times more per call at batch 1 (see docs/panda.md).
    """

    KINEMATICS = ("closed_form", "pytorch_kinematics")

    n_dof = 7

    def __init__(
        self,
        xml: str | None = None,
        *,
        path: str | Path | None = None,
        site: str = "tcp",
        force_dim: int = 3,
        build_chain: bool = True,
        kinematics: str = "closed_form",
    ) -> None:
        if xml is not None and path is not None:
            raise ValueError("Panda: give either xml or path, not both")
        if force_dim not in (3, 6):
            raise ValueError(f"force_dim: expected 3 or 6, got {force_dim}")
        if kinematics not in self.KINEMATICS:
            raise ValueError(f"kinematics: expected one of {list(self.KINEMATICS)}, got {kinematics!r}")
        self.kinematics = kinematics
        build_chain = build_chain or kinematics == "pytorch_kinematics"
        source = str(path if path is not None else (DEFAULT_MJCF if xml is None else "<string>"))
        self.xml = xml if xml is not None else load_mjcf_text(path)
        self.model = compile_mjcf(self.xml, source)
        self.force_dim = force_dim
        self.site = site
        self._parse(self.model, site)
        self._cache: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}
        self.chain = None
        if build_chain:
            # through a URDF written from the compiled model, offsets set in float64 (works with mujoco
            # 3 and 4; pk's own MJCF parser breaks under mujoco 4 and rounds offsets to float32)
            self.chain = serial_chain_from_mujoco(self.model, site)
        self._chains: dict[tuple[torch.dtype, torch.device], object] = {}

    # ------------------------------------------------------------------ parsing
    def _parse(self, m: mujoco.MjModel, site: str) -> None:
        if m.nq != 7 or m.nv != 7 or m.njnt != 7:
            raise ValueError(f"Panda model must have 7 hinge joints, got njnt={m.njnt}, nq={m.nq}")
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            raise ValueError(f"site '{site}' not found in the MJCF model")
        joint_bodies = []
        for j in range(7):
            if int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):  # ints: mujoco 4 enums are not
                raise ValueError(f"joint {j}: only hinge joints are supported")
            if not np.allclose(m.jnt_axis[j], [0, 0, 1]) or not np.allclose(m.jnt_pos[j], 0):
                raise ValueError(f"joint {j}: the fast kinematics needs hinges about local z at the body origin")
            joint_bodies.append(int(m.jnt_bodyid[j]))
        for a, b in zip(joint_bodies[:-1], joint_bodies[1:]):
            if m.body_parentid[b] != a:
                raise ValueError("the Panda model must be a serial chain (each joint body the child of the previous)")

        def body_T(b: int) -> np.ndarray:
            T = np.eye(4)
            T[:3, :3] = _quat_to_mat(m.body_quat[b])
            T[:3, 3] = m.body_pos[b]
            return T

        # World -> parent of joint body 1 (fixed bodies above the first joint).
        T_base = np.eye(4)
        chain_up = []
        b = int(m.body_parentid[joint_bodies[0]])
        while b != 0:
            chain_up.append(b)
            b = int(m.body_parentid[b])
        for b in reversed(chain_up):
            T_base = T_base @ body_T(b)
        self._T_base = T_base
        self._T_joint = np.stack([body_T(b) for b in joint_bodies])  # (7, 4, 4), before Rz(q_i)

        # Fixed tail: last joint body -> site (through any welded bodies such as the hand).
        site_body = int(m.site_bodyid[sid])
        tail = []
        b = site_body
        while b != joint_bodies[-1]:
            if b == 0 or m.body_jntnum[b] != 0:
                raise ValueError(f"site '{site}' must hang off the last joint body through fixed bodies")
            tail.append(b)
            b = int(m.body_parentid[b])
        T_tail = np.eye(4)
        for b in reversed(tail):
            T_tail = T_tail @ body_T(b)
        T_site = np.eye(4)
        T_site[:3, :3] = _quat_to_mat(m.site_quat[sid])
        T_site[:3, 3] = m.site_pos[sid]
        self._T_tail = T_tail @ T_site
        self._site_body = site_body
        self._T_sitebody_in_last = T_tail  # last joint body -> site body

        # Inertials per joint body, with fixed descendants (the hand) merged in: exact, because a
        # welded body moves rigidly with its parent.
        moving = [set() for _ in range(7)]
        for b in range(1, m.nbody):
            a = b
            while a != 0 and a not in joint_bodies:
                a = int(m.body_parentid[a])
            if a != 0:
                moving[joint_bodies.index(a)].add(b)
        mass, com, inertia = [], [], []
        for k, jb in enumerate(joint_bodies):
            parts = []
            for b in moving[k]:
                # pose of body b in the joint body's frame (b is jb or a fixed descendant)
                T = np.eye(4)
                a = b
                while a != jb:
                    T = body_T(a) @ T
                    a = int(m.body_parentid[a])
                R_i = T[:3, :3] @ _quat_to_mat(m.body_iquat[b])
                parts.append((m.body_mass[b], T[:3, :3] @ m.body_ipos[b] + T[:3, 3], R_i @ np.diag(m.body_inertia[b]) @ R_i.T))
            mt = sum(p[0] for p in parts)
            c = sum(p[0] * p[1] for p in parts) / mt
            I = np.zeros((3, 3))
            for mi, ci, Ii in parts:
                d = ci - c
                I += Ii + mi * (d @ d * np.eye(3) - np.outer(d, d))
            mass.append(mt)
            com.append(c)
            inertia.append(I)
        self._mass = np.array(mass)
        self._com = np.stack(com)  # (7, 3) in joint-body frames
        self._inertia = np.stack(inertia)  # (7, 3, 3) about the COM, joint-body frames
        self._armature = np.array(m.dof_armature)
        self.damping = torch.tensor(np.array(m.dof_damping))
        self._gravity = np.array(m.opt.gravity)
        self.joint_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(7)]
        self.joint_bodies = joint_bodies
        self.q_min = torch.tensor(np.array(m.jnt_range[:, 0]))
        self.q_max = torch.tensor(np.array(m.jnt_range[:, 1]))
        tl = np.full(7, np.inf)
        for a in range(m.nu):
            if int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT) and m.actuator_ctrllimited[a]:
                tl[m.actuator_trnid[a, 0]] = min(abs(m.actuator_ctrlrange[a, 0]), abs(m.actuator_ctrlrange[a, 1])) * abs(m.actuator_gear[a, 0])
        self.torque_limit = torch.tensor(tl)
        # joint velocity limits [rad/s]: the file's `velocity_limit` custom numeric (MJCF has no such field)
        vid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, "velocity_limit")
        self.velocity_limit = (torch.tensor(np.array(m.numeric_data[m.numeric_adr[vid]: m.numeric_adr[vid] + 7]))
                               if vid >= 0 and int(m.numeric_size[vid]) == 7 else None)
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        self.q_home = torch.tensor(np.array(m.key_qpos[key]) if key >= 0 else np.array(PANDA_HOME))

    def _const(self, like: torch.Tensor) -> dict[str, torch.Tensor]:
        key = (like.dtype, like.device)
        c = self._cache.get(key)
        if c is None:
            t = lambda a: torch.as_tensor(a, dtype=like.dtype, device=like.device)  # noqa: E731
            TJ = self._T_joint
            # R_fixed @ Rz(q) = cos(q) * A + sin(q) * S + Z, split once so the batched FK is 3 fused ops.
            A = np.zeros_like(TJ)
            S = np.zeros_like(TJ)
            Z = np.zeros_like(TJ)
            A[:, :3, 0] = TJ[:, :3, 0]
            A[:, :3, 1] = TJ[:, :3, 1]
            S[:, :3, 0] = TJ[:, :3, 1]
            S[:, :3, 1] = -TJ[:, :3, 0]
            Z[:, :3, 2] = TJ[:, :3, 2]
            Z[:, :3, 3] = TJ[:, :3, 3]
            Z[:, 3, 3] = 1.0
            # fold the fixed base pose into joint 1 (linear in cos/sin): one product fewer in the chain
            A[0], S[0], Z[0] = self._T_base @ A[0], self._T_base @ S[0], self._T_base @ Z[0]
            mg = self._mass[:, None] * self._gravity  # (7, 3) weight of each body
            upper = np.triu(np.ones((7, 7)))
            com_h = np.concatenate([self._com, np.ones((7, 1))], -1)  # (7, 4) homogeneous local COMs
            c = {
                "ASZ": t(np.concatenate([A, S, Z], axis=-2)),  # (7, 12, 4)
                "mg": t(mg), "msum": t(upper @ mg), "com_h": t(com_h[:, None, :]),
                "A": t(A), "S": t(S), "Z": t(Z), "T_base": t(self._T_base), "T_tail": t(self._T_tail),
                "mass": t(self._mass), "com": t(self._com), "inertia": t(self._inertia),
                "armature": t(self._armature), "gravity": t(self._gravity),
                "mask": t(np.tril(np.ones((7, 7)))),  # [body i, joint j] = 1 if j <= i
                "upper": t(np.triu(np.ones((7, 7)))),  # [joint j, body i] = 1 if i >= j (suffix sums)
            }
            self._cache[key] = c
        return c

    def _check_q(self, name: str, q: torch.Tensor) -> torch.Tensor:
        return check_tensor(name, q, (7,))

    # ------------------------------------------------------------------ kinematics
    def joint_frames(self, q: torch.Tensor) -> torch.Tensor:
        """World poses of the 7 joint bodies (after their joint rotation): (..., 7, 4, 4).

        The FK pass is memoised (:mod:`torch_hri.memo`) on the *same* tensor object ``q``, unmodified:
        a control step asks for G(q), Jᵀ(q)f and M(q) at the same q (and the plant for its lever arm),
        and FK is most of the cost of each. The memo steps aside under autograd, tracing,
        ``torch.compile``/``torch.export`` and functorch transforms.
        """
        return self._frames(q)[..., :7, :, :]

    def _frames(self, q: torch.Tensor) -> torch.Tensor:
        """The 7 joint-body poses and the TCP pose: (..., 8, 4, 4), memoised as described in joint_frames."""
        self._check_q("q", q)
        return memo(self, "frames", (q,), lambda: self._joint_frames(q), check_values=False)

    def _joint_frames(self, q: torch.Tensor) -> torch.Tensor:
        if self.kinematics == "pytorch_kinematics":
            return self._chain_frames(q)
        c = self._const(q)
        batch = q.shape[:-1]
        qf = q.reshape(-1, 7, 1, 1)
        cq, sq = torch.cos(qf), torch.sin(qf)
        if qf.shape[0] > 8:
            # batched: T_i = T_{i−1}(cos A_i + sin S_i + Z_i) = [cos T_{i−1} | sin T_{i−1} | T_{i−1}] [A_i; S_i; Z_i],
            # one (4N × 12)(12 × 4) GEMM with a shared right factor: ~1.5x cheaper than N tiny
            # 4×4 products in a bmm
            T = cq[:, 0] * c["A"][0] + sq[:, 0] * c["S"][0] + c["Z"][0]
            frames = [T]
            for i in range(1, 7):
                T = torch.cat([cq[:, i] * T, sq[:, i] * T, T], dim=-1) @ c["ASZ"][i]
                frames.append(T)
            frames.append(T @ c["T_tail"])
        else:
            local = cq * c["A"] + sq * c["S"] + c["Z"]  # (N, 7, 4, 4), T_base folded into the first
            # the chain as plain 3-D bmm calls: a broadcasting 4-D matmul costs several dispatches each
            T = local[:, 0]
            frames = [T]
            for i in range(1, 7):
                T = torch.bmm(T, local[:, i])
                frames.append(T)
            frames.append(torch.bmm(T, c["T_tail"].expand(qf.shape[0], 4, 4)))
        return torch.stack(frames, dim=1).reshape(batch + (8, 4, 4))

    def _chain_frames(self, q: torch.Tensor) -> torch.Tensor:
        """The same (..., 8, 4, 4) frames from pytorch-kinematics: the 7 joint links and the TCP."""
        chain = self._chain_like(q)
        names = chain.get_frame_names(exclude_fixed=True) + [chain.get_frame_names(exclude_fixed=False)[-1]]
        ret = chain.forward_kinematics(q.reshape(-1, 7), end_only=False)
        return torch.stack([ret[n].get_matrix() for n in names], 1).reshape(q.shape[:-1] + (8, 4, 4))

    def _tcp_pose(self, q: torch.Tensor) -> torch.Tensor:
        """TCP pose in the world: (..., 4, 4) (from the cached FK pass)."""
        return self._frames(q)[..., 7, :, :]

    def fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (..., 3) and rotation matrix (..., 3, 3) in the world (= chain root) frame."""
        T = self._tcp_pose(q)
        return T[..., :3, 3], T[..., :3, :3]

    def _jacobian_from_frames(self, frames: torch.Tensor, T_tcp: torch.Tensor) -> torch.Tensor:
        z = frames[..., :3, 2]  # (..., 7, 3) joint axes in world
        p = frames[..., :3, 3]  # (..., 7, 3) joint anchors
        pe = T_tcp[..., None, :3, 3]
        jv = torch.linalg.cross(z, pe - p, dim=-1)
        return torch.cat([jv, z], dim=-1).transpose(-1, -2)  # (..., 6, 7)

    def jacobian6(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric TCP Jacobian (..., 6, 7): rows 0-2 linear, 3-5 angular (MuJoCo's [jacp; jacr]).

        With ``kinematics="pytorch_kinematics"`` it is the chain's own ``jacobian``."""
        if self.kinematics == "pytorch_kinematics":
            self._check_q("q", q)
            return self._chain_like(q).jacobian(q.reshape(-1, 7)).reshape(q.shape[:-1] + (6, 7))
        frames = self._frames(q)
        return self._jacobian_from_frames(frames[..., :7, :, :], frames[..., 7, :, :])

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(position (..., 3), rotation (..., 3, 3), J (..., 6, 7)) sharing one FK pass (hot path)."""
        frames = self._frames(q)
        T_tcp = frames[..., 7, :, :]
        return T_tcp[..., :3, 3], T_tcp[..., :3, :3], self._jacobian_from_frames(frames[..., :7, :, :], T_tcp)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """J(q) for the measured force: (..., force_dim, 7) (translational rows when force_dim = 3)."""
        J = self.jacobian6(q)
        return J[..., :3, :] if self.force_dim == 3 else J

    def jacobian_transpose_times(self, q: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """J(q)ᵀ f: (..., 7) for a TCP force f: (..., 3) (or wrench (..., 6) when force_dim = 6).

        Column i of the linear rows is z_i x (p − p_i), so (J_vᵀ f)_i = z_i · ((p − p_i) x f): no J is built.
        """
        check_tensor("f", f, (self.force_dim,))
        frames = self._frames(q)
        z = frames[..., :7, :3, 2]
        p = frames[..., :7, :3, 3]
        pe = frames[..., 7:, :3, 3]  # (..., 1, 3)
        fl = f[..., None, :3]
        tau = (z * torch.linalg.cross(pe - p, fl.expand(p.shape), dim=-1)).sum(-1)
        if self.force_dim == 6:
            tau = tau + (z * f[..., None, 3:]).sum(-1)
        return tau

    def jacobian_dot(self, q: torch.Tensor, qd: torch.Tensor, method: str = "analytic") -> torch.Tensor:
        """J̇(q, q̇) = dJ/dt along q̇: (..., 6, 7).

        ``method="jvp"``: forward-mode AD of :meth:`jacobian6` (``torch.func.jvp``), the reference.
        ``method="analytic"`` (default, one FK pass, ~10 ops): with ω_i = Σ_{k≤i} z_k q̇_k,
        ż_i = ω_i x z_i, ṗ_i = Σ_{k<i} z_k q̇_k x (p_i − p_k) and ṗ_e = J_v q̇,
        J̇_v,i = ż_i x (p_e − p_i) + z_i x (ṗ_e − ṗ_i), J̇_ω,i = ż_i. Both are tested against mj_jacDot.
        """
        check_tensor("qd", qd, (7,))
        if method == "jvp":
            return torch.func.jvp(self.jacobian6, (q,), (qd,))[1]
        if method != "analytic":
            raise ValueError(f"method: expected 'analytic' or 'jvp', got {method!r}")
        frames = self._frames(q)
        z = frames[..., :7, :3, 2]
        p = frames[..., :7, :3, 3]
        pe = frames[..., 7, :3, 3]
        cross = lambda a, b: torch.linalg.cross(a, b, dim=-1)  # noqa: E731
        zq = z * qd[..., None]  # (..., 7, 3) joint angular-velocity contributions
        w = torch.cumsum(zq, dim=-2)  # ω_i, inclusive
        zd = cross(w, z)
        czp = cross(zq, p)
        W_ex = w - zq  # Σ_{k<i} z_k q̇_k
        C_ex = torch.cumsum(czp, dim=-2) - czp
        pd_i = cross(W_ex, p) - C_ex  # Σ_{k<i} zq_k x (p_i − p_k)
        ve = cross(w[..., -1, :], pe) - czp.sum(-2)  # Σ_k zq_k x (p_e − p_k)
        jv = cross(zd, pe[..., None, :] - p) + cross(z, ve[..., None, :] - pd_i)
        return torch.cat([jv, zd], dim=-1).transpose(-1, -2)

    def tcp_velocity(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """TCP twist [v; ω] = J q̇: (..., 6)."""
        return (self.jacobian6(q) @ qd[..., None])[..., 0]

    def fk_chain(self, q: torch.Tensor) -> torch.Tensor:
        """Reference TCP pose from pytorch-kinematics: (..., 4, 4)."""
        return self._chain_like(q).forward_kinematics(q).get_matrix()

    def jacobian_chain(self, q: torch.Tensor) -> torch.Tensor:
        """Reference TCP Jacobian from pytorch-kinematics: (B, 6, 7)."""
        return self._chain_like(q).jacobian(q)

    def _chain_like(self, q: torch.Tensor):
        """The chain in q's dtype/device: a cached converted copy, so :attr:`chain` stays float64 CPU (a
        float32 call must not round the reference's offsets for later float64 calls)."""
        self._require_chain()
        return chain_like(self.chain, self._chains, q)

    def _require_chain(self) -> None:
        if self.chain is None:
            raise RuntimeError("Panda was built with build_chain=False; the pytorch-kinematics chain is unavailable")

    # ------------------------------------------------------------------ dynamics
    def _com_kinematics(self, q: torch.Tensor):
        """World COMs (..., 7, 3), COM Jacobians J_v (..., 7, 3, 7), J_ω (..., 7, 3, 7), world inertias."""
        c = self._const(q)
        frames = self.joint_frames(q)
        R = frames[..., :3, :3]
        p = frames[..., :3, 3]
        z = frames[..., :3, 2]
        com = p + (R @ c["com"][..., None])[..., 0]  # (..., 7, 3)
        # column j of body i's COM Jacobian: z_j x (c_i - p_j) for j <= i
        d = com[..., :, None, :] - p[..., None, :, :]  # (..., 7i, 7j, 3)
        jv = torch.linalg.cross(z[..., None, :, :].expand_as(d), d, dim=-1) * c["mask"][..., None]
        jw = z[..., None, :, :] * c["mask"][..., None]
        I_w = R @ c["inertia"] @ R.transpose(-1, -2)
        return com, jv.transpose(-1, -2), jw.transpose(-1, -2), I_w

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """M(q) = Σ_i m_i J_viᵀJ_vi + J_ωiᵀ I_i J_ωi + diag(armature): (..., 7, 7)."""
        c = self._const(q)
        _, jv, jw, I_w = self._com_kinematics(q)
        M = torch.einsum("...i,...ikj,...ikl->...jl", c["mass"].expand(q.shape[:-1] + (7,)), jv, jv)
        M = M + (jw.transpose(-1, -2) @ I_w @ jw).sum(-3)
        return M + torch.diag_embed(c["armature"].expand_as(q))

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        """G(q) = −Σ_i m_i J_viᵀ g: (..., 7) (the torque that holds the arm still)."""
        c = self._const(q)
        frames = self._frames(q)[..., :7, :3, :]  # (..., 7, 3, 4) = [R | p]
        p, z = frames[..., 3], frames[..., 2]
        mg, msum = c["mg"], c["msum"]  # (7, 3) weight of each body and its suffix sums Σ_{i>=j} m_i g
        # joint j carries bodies i >= j: G_j = −z_j · Σ_{i>=j} (c_i − p_j) x m_i g (suffix sums as one matmul).
        # Batched, einsum beats the broadcasting forms ~2-3x (they reduce over tiny strided dims);
        # for a few robots its own overhead is larger, hence the switch.
        if q.numel() > 56:
            com = torch.einsum("...jab,jb->...ja", frames, c["com_h"][:, 0, :])  # [R | p] [c_local; 1]
            mcsum = torch.einsum("ij,...jk->...ik", c["upper"], torch.linalg.cross(com, mg.expand_as(com), dim=-1))
        else:
            com = (frames * c["com_h"]).sum(-1)
            mcsum = c["upper"] @ torch.linalg.cross(com, mg.expand_as(com), dim=-1)
        moment = mcsum - torch.linalg.cross(p, msum.expand_as(p), dim=-1)
        return -(z * moment).sum(-1)

    def rnea(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, *, gravity: bool = True) -> torch.Tensor:
        """Recursive Newton-Euler inverse dynamics τ = M q̈ + C q̇ + G (incl. armature): (..., 7)."""
        check_tensor("qd", qd, (7,))
        check_tensor("qdd", qdd, (7,))
        c = self._const(q)
        frames = self.joint_frames(q)
        R, p, z = frames[..., :3, :3], frames[..., :3, 3], frames[..., :3, 2]
        r = (R @ c["com"][..., None])[..., 0]  # COM offsets in world
        I_w = R @ c["inertia"] @ R.transpose(-1, -2)
        cross = lambda a, b: torch.linalg.cross(a, b, dim=-1)  # noqa: E731
        shape = q.shape[:-1] + (3,)
        w = torch.zeros(shape, dtype=q.dtype, device=q.device)
        wd = torch.zeros_like(w)
        # base acceleration −g: the classic trick that puts gravity into every body's inertial force
        a = (-c["gravity"]).expand(shape) if gravity else torch.zeros_like(w)
        p_prev = c["T_base"][:3, 3].expand(shape)
        F, N = [], []
        for i in range(7):
            zi = z[..., i, :]
            dp = p[..., i, :] - p_prev
            a = a + cross(wd, dp) + cross(w, cross(w, dp))  # joint anchor acceleration (on the parent)
            w_new = w + zi * qd[..., i : i + 1]
            wd = wd + zi * qdd[..., i : i + 1] + cross(w, zi * qd[..., i : i + 1])
            w = w_new
            ri = r[..., i, :]
            ac = a + cross(wd, ri) + cross(w, cross(w, ri))
            Iw = (I_w[..., i, :, :] @ w[..., None])[..., 0]
            Iwd = (I_w[..., i, :, :] @ wd[..., None])[..., 0]
            Fi = c["mass"][i] * ac
            F.append(Fi)
            N.append(Iwd + cross(w, Iw) + cross(ri, Fi))  # moment about the joint anchor p_i
            p_prev = p[..., i, :]
        tau = []
        f = torch.zeros_like(w)
        n = torch.zeros_like(w)
        for i in reversed(range(7)):
            if i < 6:
                n = n + cross(p[..., i + 1, :] - p[..., i, :], f)
            f = f + F[i]
            n = n + N[i]
            tau.append((z[..., i, :] * n).sum(-1))
        tau = torch.stack(tau[::-1], dim=-1)
        return tau + c["armature"] * qdd

    def bias(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """C(q, q̇)q̇ + G(q) (MuJoCo's qfrc_bias): (..., 7)."""
        return self.rnea(q, qd, torch.zeros_like(qd))

    def inverse_dynamics(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor) -> torch.Tensor:
        """τ = M(q)q̈ + C(q, q̇)q̇ + G(q) (rigid body + armature, no damping): (..., 7)."""
        return self.rnea(q, qd, qdd)

    def coriolis(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """C(q, q̇): (..., 7, 7) with Ṁ − 2C skew and C q̇ = bias − G."""
        check_tensor("qd", qd, (7,))
        c = self._const(q)

        def com_jac(qq):
            _, jv, jw, _ = self._com_kinematics(qq)
            return jv, jw

        (jv, jw), (jvd, jwd) = torch.func.jvp(com_jac, (q,), (qd,))
        _, _, _, I_w = self._com_kinematics(q)
        w = (jw @ qd[..., None, :, None])[..., 0]  # (..., 7, 3) body angular velocities
        wx = torch.zeros(w.shape + (3,), dtype=q.dtype, device=q.device)
        wx = torch.stack(
            [
                torch.stack([torch.zeros_like(w[..., 0]), -w[..., 2], w[..., 1]], -1),
                torch.stack([w[..., 2], torch.zeros_like(w[..., 0]), -w[..., 0]], -1),
                torch.stack([-w[..., 1], w[..., 0], torch.zeros_like(w[..., 0])], -1),
            ],
            -2,
        )
        Cv = torch.einsum("...i,...ikj,...ikl->...jl", c["mass"].expand(q.shape[:-1] + (7,)), jv, jvd)
        Cw = (jw.transpose(-1, -2) @ (I_w @ jwd + wx @ I_w @ jw)).sum(-3)
        return Cv + Cw

    # ------------------------------------------------------------------ IK
    def ik(
        self,
        pos: torch.Tensor,
        rot: torch.Tensor | None = None,
        q0: torch.Tensor | None = None,
        *,
        q_posture: torch.Tensor | None = None,
        damping: float = 1e-3,
        posture_gain: float = 0.8,
        max_iters: int = 200,
        tol: float = 1e-12,
    ) -> IKResult:
        """Batched damped-least-squares IK for the TCP pose (:func:`torch_hri.robots.ik.dls_ik`).

        The null-space posture term resolves the Panda's one redundant degree of freedom smoothly,
        so the solution is a smooth function of the target (needed for consistent q̇_r, q̈_r).

        Args:
            pos: (B, 3) target TCP positions. rot: (B, 3, 3) target rotations or None (position only).
            q0: (B, 7) initial guess (default home). q_posture: (7,) or (B, 7) (default home).
        """
        return dls_ik(self, pos, rot, q0, q_posture=q_posture, damping=damping, posture_gain=posture_gain,
                      max_iters=max_iters, tol=tol)

    def __repr__(self) -> str:
        return f"Panda(site={self.site!r}, force_dim={self.force_dim}, chain={'yes' if self.chain is not None else 'no'})"
