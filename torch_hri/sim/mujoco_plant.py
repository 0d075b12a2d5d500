"""``MujocoPlant``: B simulated arms (one MjModel + MjData each), stepped with torques and TCP wrenches.

Any arm file :func:`~torch_hri.robots.arm_spec.arm_spec` accepts (n hinge arm joints on the chain
world -> TCP, an actuator per arm joint; default ``assets/panda.xml``). Each arm actuator is turned
into a plain torque motor on the plant's copy of the model (gain 1, no bias, no activation dynamics,
control range = the joint's torque limit), so a file written for position servos (MuJoCo
Menagerie's) is driven by torque like the Panda; body gravity compensation (``gravcomp``) is switched
off, because the controllers compensate gravity themselves.

Held joints (a gripper's, every joint off the chain) stay in the model as the file has them and are
held at home: their actuators keep the file's definition with the control fixed at the spec's
``held_ctrl`` (a position servo's home set point), equality constraints act as written, and a held
joint with neither (``held_modes`` "locked") is welded: its range becomes [home, home] with
``solref = (2·timestep, 1)``, the stiffest time constant MuJoCo's solver keeps stable, so the joint-limit
constraint holds it on both sides (a finger of 0.1 kg sags ~2e-5 m under gravity). ``q, qd, tau`` are
the arm joints' (``(B, n)``), read from and written to their ``qpos``/``qvel``/actuator entries.

- Torques ``tau: (B, n)`` in joint order are saturated at the joint torque limits (Panda: 87/12 N·m)
  *here*, so every controller sees the same limits and the saturation is reported (``PlantState.saturated``).
- The external TCP wrench ``(B, 3)`` (force) or ``(B, 6)`` (force, torque) is applied through
  ``xfrc_applied`` of the site's body: force f at the COM plus the moment (p_tcp − p_com) x f, i.e.
  exactly a force acting at the TCP point (tests check it against ``mj_applyFT``).
- Batches of ``parallel_threshold`` robots or more are stepped by ``mujoco.rollout`` on a persistent
  C thread pool (the GIL is released for the whole batch); smaller batches by ``mj_step`` in a loop,
  which has less per-call overhead. Both paths give the same result.
- Divergence is an error, never silent garbage: NaN/inf or |q̇| above ``max_qvel`` in any robot, a
  MuJoCo warning (bad qacc, unstable qpos/qvel -- MuJoCo would otherwise silently reset that robot to
  qpos0), or a time jump raise :class:`SimulationDiverged` naming the robots; the plant's state is
  left at the last good step.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import operator
import os
from pathlib import Path

import mujoco
import numpy as np
import torch

from ..robots.arm_spec import arm_spec
from ..robots.panda import Panda, compile_mjcf, load_mjcf_text
from ..robots.perturb import Perturbation, PerturbationConfig, perturb_model
from ..validation import check_device, check_finite, check_tensor

try:  # the ufunc np.clip ends in, without the ~3 µs of its Python wrappers
    from numpy._core.umath import clip as _np_clip
except ImportError:  # numpy < 2
    _np_clip = np.clip

__all__ = ["MujocoPlant", "PlantState", "SimulationDiverged"]


class SimulationDiverged(RuntimeError):
    """The simulation produced NaN/inf, exploded, or MuJoCo reported an instability."""


@dataclasses.dataclass
class PlantState:
    """``t`` seconds; ``q, qd: (B, n)``; ``tau: (B, n)`` the torque actually applied after saturation;
    ``saturated: (B, n)`` bool, where |τ_cmd| exceeded the limit this step."""

    t: float
    q: torch.Tensor
    qd: torch.Tensor
    tau: torch.Tensor
    saturated: torch.Tensor


_S = mujoco.mjtState
_STATE_SPEC = int(_S.mjSTATE_TIME | _S.mjSTATE_QPOS | _S.mjSTATE_QVEL | _S.mjSTATE_ACT)
_CTRL_SPEC = int(_S.mjSTATE_CTRL | _S.mjSTATE_XFRC_APPLIED)
_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)


class MujocoPlant:
    """B robot arms in MuJoCo with torch state.

    Args:
        batch_size: number of robots B.
        path / xml: the MJCF (default ``assets/panda.xml``); a missing, invalid or undrivable file
            raises a one-line error. A path is compiled from the file (meshes and includes next to it resolve).
        perturbation: plant-only model error per robot (None: all robots nominal).
        seed: seeds the perturbation draws (robot b gets the b-th draw of ``default_rng(seed)``).
        n_threads: threads for the batched path (default: all cores).
        parallel_threshold: batches at least this large use ``mujoco.rollout``.
        dtype / device: of the returned torch tensors.
        max_qvel: |q̇| (rad/s) above which the simulation counts as diverged.
        site: where external wrenches act (default: the kinematics' TCP, else the conventions of
            :mod:`torch_hri.robots.arm_spec`: a site ``tcp``, ``attachment_site``, the last body).
        kinematics: the controllers' robot model of the same MJCF (:class:`Panda` or
            :class:`~torch_hri.robots.SerialArm`), used for the wrench lever arm (share the
            controller's instance so one FK per step serves both). Default: a :class:`Panda` for
            a Panda-like 7-joint file, else a :class:`~torch_hri.robots.SerialArm`.
        no_meshes: compile ``path`` without its mesh geoms
            (:func:`~torch_hri.robots.serial_arm.compile_mjcf_file`; a missing visual mesh is dropped
            with a warning either way).

    Closing: :meth:`close` (or leaving a ``with`` block) frees the plant's thread pool and ends its
    life; afterwards :meth:`step`, :meth:`reset`, :meth:`state`, :meth:`subset`,
    :meth:`tcp_wrench_to_xfrc` and the state properties ``t``, ``q``, ``qd`` raise a one-line
    RuntimeError naming the plant ("MujocoPlant (FILE, B robots) is closed; ..."); plain attributes
    (``dt``, ``models``, ``perturbations``, limits) stay readable. ``close`` itself is idempotent.
    """

    def __init__(
        self,
        batch_size: int = 1,
        *,
        path: str | Path | None = None,
        xml: str | None = None,
        perturbation: PerturbationConfig | None = None,
        seed: int = 0,
        n_threads: int | None = None,
        parallel_threshold: int = 8,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
        max_qvel: float = 50.0,
        site: str | None = None,
        kinematics=None,
        no_meshes: bool = False,
    ) -> None:
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: expected a positive integer, got {batch_size!r}")
        if xml is not None and path is not None:
            raise ValueError("MujocoPlant: give either xml or path, not both")
        if max_qvel <= 0:
            raise ValueError(f"max_qvel: must be > 0, got {max_qvel}")
        device = check_device("device", device)  # before the model is compiled: no CUDA is a one-line error
        source = str(path) if path is not None else "<default assets/panda.xml>" if xml is None else "<string>"
        self.xml = xml if xml is not None else load_mjcf_text(path)
        self.path = None if path is None else str(path)
        self._source = source
        self.no_meshes = bool(no_meshes)
        if path is not None:
            from ..robots.serial_arm import compile_mjcf_file

            try:
                # the controllers' model of this file compiled it (and warned of missing meshes) already
                seen = kinematics is not None and getattr(kinematics, "path", None) == str(path)
                base = compile_mjcf_file(path, no_meshes=no_meshes, warn=not seen)
            except ValueError as e:
                raise ValueError(f"invalid MJCF model ({source}): {str(e).strip().splitlines()[0]}") from None
        else:
            base = compile_mjcf(self.xml, source)
        if site is None and kinematics is not None:
            site = kinematics.site
        self.spec = arm_spec(base, source, tcp=site)
        n = self.n_dof = self.spec.n_dof
        base = _torque_driven(base, self.spec)
        self.nominal_model = base
        # kinematics are not perturbed, so the controller's nominal model may be shared (FK reuse)
        if kinematics is not None and kinematics.xml != self.xml:
            raise ValueError("kinematics: the robot model must be built from the same MJCF as the plant")
        if kinematics is not None and kinematics.n_dof != n:
            raise ValueError(f"kinematics: has {kinematics.n_dof} joints, the plant's model {n}")
        self.kin = kinematics if kinematics is not None else _default_kinematics(self.xml, base, self.spec)
        self.batch_size = batch_size
        self.dtype, self.device = dtype, torch.device(device)
        self.dt = float(base.opt.timestep)
        self.max_qvel = float(max_qvel)
        rng = np.random.default_rng(seed)
        self.models: list[mujoco.MjModel] = []
        self.perturbations: list[Perturbation] = []
        for _ in range(batch_size):
            if perturbation is None:
                self.models.append(base)
                self.perturbations.append(Perturbation(np.ones(base.nbody), np.zeros(n), np.zeros(n)))
            else:
                m, p = perturb_model(base, perturbation, rng, dofs=self.spec.dof_adr)
                self.models.append(m)
                self.perturbations.append(p)
        self.datas = [mujoco.MjData(m) for m in self.models]
        self.n_threads = max(1, min(n_threads or os.cpu_count() or 1, batch_size))
        self._use_rollout = batch_size >= parallel_threshold
        self._rollout = None
        self._closed = False
        if self._use_rollout:
            from mujoco import rollout

            self._rollout = rollout.Rollout(nthread=self.n_threads)
            self._thread_datas = [mujoco.MjData(base) for _ in range(self.n_threads)]
        # the arm joints' entries of the state vector [t, qpos (nq), qvel (nv), act (na)]
        self._qcols = 1 + np.array(self.spec.qpos_adr, dtype=np.int64)
        self._vcols = 1 + base.nq + np.array(self.spec.dof_adr, dtype=np.int64)
        self._vall = slice(1 + base.nq, 1 + base.nq + base.nv)
        self._dof_pos = np.full(base.nv, -1, dtype=np.int64)  # arm dof -> its column in q, -1 for held dofs
        self._dof_pos[list(self.spec.dof_adr)] = np.arange(n)
        self._dof_col = self._dof_pos.tolist()
        self._nstate = mujoco.mj_stateSize(base, _STATE_SPEC)
        self._nctrl = mujoco.mj_stateSize(base, _CTRL_SPEC)
        self._state = np.zeros((batch_size, self._nstate))
        self._ctrl = np.zeros((batch_size, 1, self._nctrl))
        self._out = np.zeros((batch_size, 1, self._nstate))
        # the one-robot, one-timestep path of step() and joint_losses() (the demo's 1 kHz loop), where Python and
        # numpy call overhead, not mj_step, was the cost; False sends every call down the general path
        self._lean = batch_size == 1 and not self._use_rollout
        self._native = dtype == torch.float64 and self.device.type == "cpu"  # tensors handed out without a copy
        self._qsel, self._vsel = _cols(self._qcols), _cols(self._vcols)
        self._new0 = np.empty(self._nstate)
        self._ctrl_act = self._ctrl[0, 0, : base.nu]
        self._lean_bound = None  # (MjData, its ctrl, its wrench body's xfrc_applied row, its warning counters)
        self._wrench_body = int(self.spec.tcp_body)
        self._extra_bodies: set[int] = set()  # bodies given a body_wrench by step (link disturbances)
        self._xfrc_off = base.nu + 6 * self._wrench_body
        # TCP minus the wrench body's COM is constant in the TCP frame (both are rigid with that body):
        # measured once at home, from the kinematics' own TCP and MuJoCo's COM
        d0 = mujoco.MjData(base)
        d0.qpos[:] = self.spec.full_qpos(self.kin.q_home.numpy())
        mujoco.mj_kinematics(base, d0)
        p_tcp, R_tcp = self.kin.fk(self.kin.q_home.to(torch.float64))
        self._lever_tcp = torch.tensor(R_tcp.numpy().T @ (p_tcp.numpy() - np.array(d0.xipos[self._wrench_body])))
        self._lever_np = self._lever_tcp.numpy()  # shares the tensor's memory
        self._ctrl_tcp = self._ctrl[0, 0, self._xfrc_off: self._xfrc_off + 6]
        # ctrl is in actuator order: arm joint j's torque goes to actuator _arm_act[j]; the held actuators
        # keep their home controls (constant, written once per step with the torques)
        self._arm_act = np.array(self.spec.actuator_ids, dtype=np.int64)
        self._ctrl_home = np.nan_to_num(np.array(self.spec.held_ctrl, dtype=np.float64), nan=0.0)
        self._lim_np = np.array(self.spec.torque_limit, dtype=np.float64)
        self._neg_lim = -self._lim_np
        self._arm_sel = _cols(self._arm_act)
        self.torque_limit = torch.tensor(self._lim_np, dtype=dtype, device=self.device)
        self.velocity_limit = torch.tensor(self.spec.velocity_limit, dtype=dtype, device=self.device)
        # ±inf on continuous joints: limit checks count limited joints only
        self.q_min = torch.tensor(np.array(self.spec.q_min), dtype=dtype, device=self.device)
        self.q_max = torch.tensor(np.array(self.spec.q_max), dtype=dtype, device=self.device)
        self._last_tau = torch.zeros(batch_size, n, dtype=dtype, device=self.device)
        self._last_sat = torch.zeros(batch_size, n, dtype=torch.bool, device=self.device)
        self._q_t = None
        self.reset()

    def subset(self, indices) -> "MujocoPlant":
        """A new plant of the robots ``indices`` of this one, with their drawn models (perturbations).

        Used to rerun single trials of a batch that failed (e.g. to find which robot diverged): the
        robots keep exactly the dynamics they had in the batch. The new plant is reset to home.
        """
        self._check_open("subset")
        idx = [int(i) for i in indices]
        if not idx or any(i < 0 or i >= self.batch_size for i in idx):
            raise ValueError(f"indices: expected robots in [0, {self.batch_size}), got {idx}")
        src = dict(path=self.path, no_meshes=self.no_meshes) if self.path is not None else dict(xml=self.xml)
        sub = MujocoPlant(len(idx), **src, n_threads=self.n_threads, parallel_threshold=len(idx) + 1,
                          dtype=self.dtype, device=self.device, max_qvel=self.max_qvel, site=self.kin.site,
                          kinematics=self.kin)
        sub.models = [self.models[i] for i in idx]
        sub.perturbations = [self.perturbations[i] for i in idx]
        sub.datas = [mujoco.MjData(m) for m in sub.models]
        sub.reset()
        return sub

    # ------------------------------------------------------------------ state
    @property
    def t(self) -> float:
        """Simulation time [s] since the last :meth:`reset` (the same for all B robots)."""
        self._check_open("t")
        return float(self._state[0, 0])

    @property
    def q(self) -> torch.Tensor:
        """(B, n) joint positions (a fresh tensor per state; float64 CPU plants hand out the same object
        until the next step, so kinematics caches keyed on it work)."""
        self._check_open("q")
        q = self._q_cpu()
        if self._native:
            return q
        return q.to(self.device, self.dtype)

    @property
    def qd(self) -> torch.Tensor:
        """(B, n) joint velocities."""
        self._check_open("qd")
        return self._tensor(self._take(self._vsel))

    def state(self) -> PlantState:
        """The current :class:`PlantState`: t [s], q, qd: (B, n), and the torque applied / saturation flags
        of the last :meth:`step`, tau: (B, n) [N·m], saturated: (B, n) bool (zeros after a reset)."""
        self._check_open("state")
        return PlantState(self.t, self.q, self.qd, self._last_tau, self._last_sat)

    def joint_losses(self) -> torch.Tensor:
        """(B, n) [N·m] the torque the joints' perturbation-only losses took in the last :meth:`step`: the
        friction-loss force MuJoCo applied to each arm dof (its constraint force) minus the added damping
        ``extra_damping ⊙ q̇`` at the new velocity (damping is implicit in ``implicitfast``). A link-side joint-torque
        sensor, which sits after the drive's friction (libfranka's ``tau_J`` is the "measured link-side joint
        torque"), reads τ_applied + joint_losses(); zeros after a reset. With ``step(n_steps > 1)`` it is the last
        substep's. Raises RuntimeError on the batched
        ``mujoco.rollout`` path, whose per-thread data do not keep each robot's constraint forces."""
        self._check_open("joint_losses")
        if self._use_rollout:
            raise RuntimeError("MujocoPlant.joint_losses: not available on the batched rollout path "
                               f"(batch_size {self.batch_size} >= parallel_threshold); use a smaller batch")
        n = self.n_dof
        out = np.zeros((self.batch_size, n))
        if self._stepped and self._lean:
            # the same sums in Python floats, in the same order (np.add.at adds row by row): a handful of rows
            # cost less as lists than as a dozen small numpy calls
            d = self.datas[0]
            k = d.nefc
            types = d.efc_type[:k].tolist()
            acc = [0.0] * n
            if _FRICTION_DOF in types:
                ids, force, col = d.efc_id[:k].tolist(), d.efc_force[:k].tolist(), self._dof_col
                for r, kind in enumerate(types):
                    if kind == _FRICTION_DOF and col[ids[r]] >= 0:  # a friction row's id is its dof
                        acc[col[ids[r]]] += force[r]
            damping = self.perturbations[0].extra_damping
            out[0] = acc
            out -= damping * self._state[0, self._vsel]
        elif self._stepped:
            # each robot's data still holds the constraint solve of its last step: the dofs' friction-loss rows
            # (joint-limit and contact rows are not losses of the drive)
            for b, d in enumerate(self.datas):
                ids = d.efc_id[:d.nefc]
                arm = self._dof_pos[np.clip(ids, 0, None)] >= 0  # the arm dofs' rows (not a held finger's)
                rows = np.nonzero((d.efc_type[:d.nefc] == _FRICTION_DOF) & arm)[0]
                np.add.at(out[b], self._dof_pos[ids[rows]], d.efc_force[rows])
            out -= np.stack([p.extra_damping for p in self.perturbations]) * self._state[:, self._vcols]
        return self._tensor(out)

    def reset(self, q0: torch.Tensor | None = None, qd0: torch.Tensor | None = None) -> PlantState:
        """Reset all robots to ``q0, qd0: (B, n) or (n,)`` (default: the ``home`` keyframe, at rest), t = 0.

        The held joints start at home, at rest, with the held actuators' activations at ``spec.held_act``."""
        self._check_open("reset")
        B, n = self.batch_size, self.n_dof
        q = self._to_batch("q0", q0, self.kin.q_home.numpy())
        qd = self._to_batch("qd0", qd0, np.zeros(n))
        lo, hi = self.q_min.cpu().numpy(), self.q_max.cpu().numpy()
        bad = np.nonzero(((q < lo) | (q > hi)).any(-1))[0]
        if len(bad):
            raise ValueError(f"q0: robots {bad[:8].tolist()} start outside the joint limits [{lo.round(4).tolist()}, {hi.round(4).tolist()}]")
        self._q_t = None
        for b in range(B):
            d = self.datas[b]
            mujoco.mj_resetData(self.models[b], d)
            d.qpos[:] = self.spec.full_qpos(q[b])
            d.qvel[:] = 0.0
            d.qvel[list(self.spec.dof_adr)] = qd[b]
            if d.act.size:
                d.act[:] = self.spec.held_act
            d.ctrl[:] = self._ctrl_home
            mujoco.mj_forward(self.models[b], d)
            mujoco.mj_getState(self.models[b], d, self._state[b], _STATE_SPEC)
        self._last_tau = torch.zeros(B, n, dtype=self.dtype, device=self.device)
        self._stepped = False  # joint_losses() reads the last step's constraint solve, zeros before one
        self._last_sat = torch.zeros(B, n, dtype=torch.bool, device=self.device)
        return self.state()

    def _to_batch(self, name: str, x, default: np.ndarray) -> np.ndarray:
        if x is None:
            return np.tile(default, (self.batch_size, 1))
        n = self.n_dof
        check_tensor(name, x, (n,))
        check_finite(name, x)
        x = x.detach().to("cpu", torch.float64).numpy()
        if x.ndim == 1:
            x = np.tile(x, (self.batch_size, 1))
        if x.shape != (self.batch_size, n):
            raise ValueError(f"{name}: expected shape ({self.batch_size}, {n}) or ({n},), got {tuple(x.shape)}")
        return x

    # ------------------------------------------------------------------ stepping
    def tcp_wrench_to_xfrc(self, q: torch.Tensor, wrench: torch.Tensor,
                           rotation: torch.Tensor | None = None) -> torch.Tensor:
        """Body wrench (B, 6) [force; moment about the body COM] equal to ``wrench`` acting at the TCP; ``rotation``
        (B, 3, 3): the TCP's orientation at q when the caller has it (else the kinematics' FK computes it)."""
        self._check_open("tcp_wrench_to_xfrc")
        R = self.kin.fk(q)[1] if rotation is None else rotation
        lever = R @ self._lever_tcp.to(q.dtype)  # (B, 3) TCP minus the wrench body's COM
        f = wrench[..., :3]
        moment = torch.linalg.cross(lever, f, dim=-1)
        if wrench.shape[-1] == 6:
            moment = moment + wrench[..., 3:]
        return torch.cat([f, moment], -1)

    def step(self, tau: torch.Tensor, wrench: torch.Tensor | None = None, n_steps: int = 1,
             body_wrench: dict | None = None, tcp_rotation: torch.Tensor | None = None) -> PlantState:
        """Advance all robots ``n_steps`` timesteps holding ``tau: (B, n)`` and ``wrench: (B, 3|6)`` (world frame).

        ``body_wrench``: ``{body_id: (B, 6)}``, extra world-frame [force; torque] on those bodies, the force
        at the body's centre of mass (MuJoCo's ``xfrc_applied`` as it is, e.g. a link bump of
        :mod:`torch_hri.sim.disturbance`), held over the steps; added to the TCP wrench on the same body.
        Nothing else sees it (no sensor, no controller). None: no extra wrench.
        ``tcp_rotation``: (B, 3, 3) the TCP's orientation at the current q, when the caller computed it already (the
        demo's engines do, for the TCP velocity); it saves the FK of the wrench's lever arm. One step only.
        One robot stepped once with float64 CPU tensors (the demo's 1 kHz loop) skips the batch bookkeeping:
        the same numbers to the bit, the same errors, at a few µs of Python around ``mj_step``.

        Raises ValueError for a wrong shape or NaN/inf ``tau`` / ``wrench`` / ``body_wrench`` or an unknown
        body index, RuntimeError if the plant is closed, :class:`SimulationDiverged` if a robot's state
        becomes non-finite or too fast."""
        if self._lean and n_steps.__class__ is int and n_steps == 1 and not self._closed and not self._use_rollout:
            st = self._step_lean(tau, wrench, body_wrench, tcp_rotation)
            if st is not None:
                return st
        return self._step_general(tau, wrench, n_steps, body_wrench, tcp_rotation)

    def _step_general(self, tau, wrench, n_steps, body_wrench, tcp_rotation) -> PlantState:
        """:meth:`step` for any batch, any inputs: the reference the one-robot path must equal bit for bit."""
        self._check_open("step")
        B, n = self.batch_size, self.n_dof
        check_tensor("tau", tau, (n,))
        if tau.shape != (B, n):
            raise ValueError(f"tau: expected shape ({B}, {n}), got {tuple(tau.shape)}")
        # checks and clipping in numpy: for (B, n) arrays that is far cheaper than torch's per-op overhead
        tau_np = tau.detach().to("cpu", torch.float64).numpy()
        if not np.isfinite(tau_np).all():
            raise ValueError("tau: contains NaN or inf")
        w_np = None
        if wrench is not None:
            check_tensor("wrench", wrench, (None,))
            if wrench.shape not in ((B, 3), (B, 6)):
                raise ValueError(f"wrench: expected shape ({B}, 3) or ({B}, 6), got {tuple(wrench.shape)}")
            w_np = wrench.detach().to("cpu", torch.float64)
            if not np.isfinite(w_np.numpy()).all():
                raise ValueError("wrench: contains NaN or inf")
        if not isinstance(n_steps, int) or n_steps < 1:
            raise ValueError(f"n_steps: expected a positive integer, got {n_steps!r}")
        if tcp_rotation is not None and (n_steps != 1 or tuple(tcp_rotation.shape) != (B, 3, 3)):
            raise ValueError(f"tcp_rotation: expected shape ({B}, 3, 3) and n_steps = 1 (the lever follows the "
                             f"state), got {tuple(tcp_rotation.shape)} with n_steps = {n_steps}")
        extra = self._body_wrench_np(body_wrench)
        sat = np.abs(tau_np) > self._lim_np
        tau_c = np.clip(tau_np, -self._lim_np, self._lim_np)
        self._ctrl[:, 0, : self.nominal_model.nu] = self._ctrl_home
        self._ctrl[:, 0, self._arm_act] = tau_c
        xs = slice(self._xfrc_off, self._xfrc_off + 6)
        if w_np is None:
            self._ctrl[:, 0, xs] = 0.0
        for k in range(n_steps):
            if w_np is not None:
                # the lever arm follows the state; the same q tensor a controller just used hits the
                # kinematics' FK cache when the plant and the controller share one Panda instance
                if tcp_rotation is None:
                    self._ctrl[:, 0, xs] = self.tcp_wrench_to_xfrc(self._q_cpu(), w_np).numpy()
                else:  # the same lever arm and moment in numpy: a few µs, where torch's small ops cost tens
                    R = tcp_rotation.detach().to("cpu", torch.float64).numpy()
                    f = w_np.numpy()
                    lever = R @ self._lever_tcp.to(torch.float64).numpy()
                    self._ctrl[:, 0, xs.start:xs.start + 3] = f[:, :3]
                    self._ctrl[:, 0, xs.start + 3:xs.stop] = np.cross(lever, f[:, :3]) + (f[:, 3:] if f.shape[1] == 6 else 0.0)
            if self._extra_bodies:
                self._apply_body_wrench(extra, xs, tcp_written=w_np is not None)
            new = self._advance()
            self._check(new)
            self._state[:] = new
            self._q_t = None
        self._last_tau = torch.from_numpy(tau_c).to(self.device, self.dtype)
        self._last_sat = torch.from_numpy(sat).to(self.device)
        self._stepped = True
        return self.state()

    def _step_lean(self, tau, wrench, body_wrench, tcp_rotation) -> PlantState | None:
        """:meth:`step` of one robot over one timestep at a few µs of overhead around ``mj_step``; None, with nothing
        changed, where ``tau: (1, n)``, ``wrench: (1, 3|6)`` or ``tcp_rotation: (1, 3, 3)`` is not a plain float64
        CPU tensor of that shape, or tau / wrench is not finite (the general path then converts it or raises
        its error). Every number is computed by the general path's operations (numpy's clip and cross
        formulas, the same matmul), so the state, torques and flags equal the general path's to the bit."""
        tau_np = _plain64(tau, ((1, self.n_dof),))
        if tau_np is None:
            return None
        total = sum(tau_np.tolist()[0])  # finite only if every entry is (an overflow just takes the general path)
        w = R = None
        if wrench is not None:
            w_np = _plain64(wrench, _WRENCH_SHAPES)
            if w_np is None:
                return None
            w = w_np.tolist()[0]
            total += sum(w)
        if not math.isfinite(total):
            return None
        if tcp_rotation is not None:
            R = _plain64(tcp_rotation, ((1, 3, 3),))
            if R is None:
                return None
        # the checks above are the general path's up to here: its body_wrench errors come next, as there
        extra = self._body_wrench_np(body_wrench)
        sat = np.abs(tau_np) > self._lim_np
        tau_c = _np_clip(tau_np, self._neg_lim, self._lim_np)
        ctrl, xfrc = self._ctrl_act, self._ctrl_tcp
        ctrl[:] = self._ctrl_home
        ctrl[self._arm_sel] = tau_c[0]
        if w is None:
            xfrc[:] = 0.0
        elif R is None:
            xfrc[:] = self.tcp_wrench_to_xfrc(self._q_cpu(), wrench).numpy()[0]
        else:
            l0, l1, l2 = (R @ self._lever_np)[0].tolist()
            f0, f1, f2 = w[:3]
            m0, m1, m2 = w[3:] if len(w) == 6 else (0.0, 0.0, 0.0)  # + 0.0 as the general path: -0.0 -> 0.0
            # np.cross's formula term by term (a separate product and difference each, no fused multiply-add)
            xfrc[:] = (f0, f1, f2, l1 * f2 - l2 * f1 + m0, l2 * f0 - l0 * f2 + m1, l0 * f1 - l1 * f0 + m2)
        if self._extra_bodies:
            self._apply_body_wrench(extra, slice(self._xfrc_off, self._xfrc_off + 6), tcp_written=w is not None)
        m, d = self.models[0], self.datas[0]
        bound = self._lean_bound
        if bound is None or bound[0] is not d:  # the plant's data were swapped (subset, dataset batches)
            bound = self._lean_bound = (d, d.ctrl, d.xfrc_applied[self._wrench_body], d.warning.number)
        _, d_ctrl, d_tcp, warnings = bound
        state = self._state[0]
        mujoco.mj_setState(m, d, state, _STATE_SPEC)
        d_ctrl[:] = ctrl
        d_tcp[:] = xfrc
        for bid in self._extra_bodies:
            d.xfrc_applied[bid] = self._ctrl[0, 0, m.nu + 6 * bid: m.nu + 6 * bid + 6]
        warnings[_BAD_WARNING_IDX] = 0
        mujoco.mj_step(m, d)
        warned = max(_bad_counts(warnings.tolist())) > 0
        new = self._new0
        mujoco.mj_getState(m, d, new, _STATE_SPEC)
        s = new.tolist()
        # _check's tests on Python floats (the same IEEE operations); anything doubtful is left to _check itself
        if (warned or not math.isfinite(sum(s)) or max(map(abs, s[self._vall])) > self.max_qvel
                or abs(s[0] - (float(state[0]) + self.dt)) > 1e-9):
            self._warned = [0] if warned else []
            self._check(new[None])
        self._warned = []
        state[:] = new
        self._q_t = q = torch.from_numpy(self._take(self._qsel))
        self._q_v = q._version
        if self._native:
            self._last_tau = torch.from_numpy(tau_c)
            self._last_sat = torch.from_numpy(sat)
            qd = torch.from_numpy(self._take(self._vsel))
        else:
            self._last_tau = torch.from_numpy(tau_c).to(self.device, self.dtype)
            self._last_sat = torch.from_numpy(sat).to(self.device)
            q = q.to(self.device, self.dtype)
            qd = self._tensor(self._take(self._vsel))
        self._stepped = True
        return PlantState(s[0], q, qd, self._last_tau, self._last_sat)

    def _body_wrench_np(self, body_wrench: dict | None) -> dict:
        """``body_wrench`` checked and as ``{body_id: (B, 6) float64 numpy}``; remembers every body ever
        given, so a later step without it clears its slice of ``xfrc_applied``."""
        if not body_wrench:
            return {}
        B, nbody = self.batch_size, self.nominal_model.nbody
        out = {}
        for bid, w in body_wrench.items():
            if not (isinstance(bid, (int, np.integer)) and 0 < int(bid) < nbody):
                raise ValueError(f"body_wrench: body index {bid!r} is not a body of the model (1 … {nbody - 1})")
            w = w.detach().to("cpu", torch.float64).numpy() if isinstance(w, torch.Tensor) else np.asarray(w, np.float64)
            w = np.broadcast_to(w, (B, 6)) if w.shape == (6,) else w
            if w.shape != (B, 6):
                raise ValueError(f"body_wrench[{bid}]: expected shape ({B}, 6) or (6,), got {tuple(w.shape)}")
            if not np.isfinite(w).all():
                raise ValueError(f"body_wrench[{bid}]: contains NaN or inf")
            out[int(bid)] = w
        self._extra_bodies |= set(out)
        return out

    def _apply_body_wrench(self, extra: dict, tcp_slice: slice, tcp_written: bool) -> None:
        """Write ``extra`` into the control buffer's ``xfrc_applied`` slices (zero for bodies not in it);
        on the TCP wrench's body it adds to the TCP wrench if one was written just before (``tcp_written``)."""
        for bid in self._extra_bodies:
            off = self.nominal_model.nu + 6 * bid
            sl = slice(off, off + 6)
            if sl != tcp_slice or not tcp_written:
                self._ctrl[:, 0, sl] = 0.0
            if bid in extra:
                self._ctrl[:, 0, sl] += extra[bid]

    def _q_cpu(self) -> torch.Tensor:
        """(B, n) float64 CPU joint positions of the current state, one tensor object per state."""
        if self._q_t is None or self._q_t._version != self._q_v:  # rebuilt if a caller edited it in place
            self._q_t = torch.from_numpy(self._take(self._qsel))
            self._q_v = self._q_t._version
        return self._q_t

    def _take(self, cols) -> np.ndarray:
        """(B, len) a fresh copy of the state's columns ``cols`` (a slice or an index array)."""
        return self._state[:, cols].copy() if isinstance(cols, slice) else self._state[:, cols]

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        """A fresh float64 array as a tensor of the plant's dtype and device (no copy where those are float64 CPU)."""
        return torch.from_numpy(x) if self._native else torch.as_tensor(x, dtype=self.dtype, device=self.device)

    def _advance(self) -> np.ndarray:
        if self._use_rollout:
            for d in self._thread_datas:
                _clear_warnings(d)
            self._rollout.rollout(
                self.models, self._thread_datas, self._state, self._ctrl,
                control_spec=_CTRL_SPEC, nstep=1, state=self._out, skip_checks=True,
            )
            self._warned = [b for b, d in enumerate(self._thread_datas) if _has_warning(d)]
            return self._out[:, 0].copy()
        new = np.empty_like(self._state)
        self._warned = []
        for b in range(self.batch_size):
            m, d = self.models[b], self.datas[b]
            mujoco.mj_setState(m, d, self._state[b], _STATE_SPEC)
            d.ctrl[:] = self._ctrl[b, 0, : m.nu]
            d.xfrc_applied[self._wrench_body] = self._ctrl[b, 0, self._xfrc_off : self._xfrc_off + 6]
            for bid in self._extra_bodies:  # link disturbances (body_wrench of step)
                d.xfrc_applied[bid] = self._ctrl[b, 0, m.nu + 6 * bid: m.nu + 6 * bid + 6]
            _clear_warnings(d)
            mujoco.mj_step(m, d)
            if _has_warning(d):
                self._warned.append(b)
            mujoco.mj_getState(m, d, new[b], _STATE_SPEC)
        return new

    def _check(self, new: np.ndarray) -> None:
        finite = np.isfinite(new).all(-1)
        fast = np.abs(new[:, self._vall]).max(-1) > self.max_qvel  # a held joint blowing up is divergence too
        jumped = np.abs(new[:, 0] - (self._state[:, 0] + self.dt)) > 1e-9
        bad = np.nonzero(~finite | fast | jumped)[0]
        if len(bad) or self._warned:
            where = f"robots {bad[:8].tolist()}" if len(bad) else (
                "a robot of the batch (MuJoCo warning in a rollout thread)" if self._use_rollout else f"robots {self._warned[:8]}")
            why = "NaN/inf state" if (~finite).any() else f"|qd| > {self.max_qvel} rad/s" if fast.any() else "MuJoCo instability warning (auto-reset)"
            raise SimulationDiverged(f"simulation diverged at t = {self.t:.4f} s in {where}: {why}")

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise RuntimeError(f"MujocoPlant.{what}: the plant ({self._source}, {self.batch_size} robots) is closed; "
                               f"build a new MujocoPlant")

    def close(self) -> None:
        """Free the thread pool of the batched ``mujoco.rollout`` path (if any) and end the plant's life:
        every later use raises RuntimeError (class docstring). Idempotent; called on ``with`` exit and by
        the finaliser."""
        self._closed = True
        rollout = getattr(self, "_rollout", None)  # a constructor that failed early has none
        if rollout is not None:
            rollout.close()
            self._rollout = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to free
            pass

    def __enter__(self) -> "MujocoPlant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _torque_driven(model: mujoco.MjModel, spec) -> mujoco.MjModel:
    """A copy of ``model`` whose arm actuators are plain torque motors at the joints' torque limits (the
    file's position/velocity servos, ``spec.replaced_servos``, included), whose ``"locked"`` held joints
    are welded at home (range [home, home], ``solref = (2·timestep, 1)``; the joint-limit constraint
    then holds them from both sides), without body gravity compensation (the controllers compensate
    gravity themselves). The held actuators and the equality constraints stay as the file has them."""
    m = copy.deepcopy(model)
    for j, mode in zip(spec.held_joint_ids, spec.held_modes):
        if mode == "locked":
            h = float(spec.qpos_home[int(m.jnt_qposadr[j])])
            m.jnt_limited[j] = 1
            m.jnt_range[j] = (h, h)
            m.jnt_margin[j] = 0.0
            m.jnt_solref[j] = (2.0 * m.opt.timestep, 1.0)
    for j, a in enumerate(spec.actuator_ids):
        m.actuator_dyntype[a] = int(mujoco.mjtDyn.mjDYN_NONE)
        m.actuator_gaintype[a] = int(mujoco.mjtGain.mjGAIN_FIXED)
        m.actuator_biastype[a] = int(mujoco.mjtBias.mjBIAS_NONE)
        m.actuator_gainprm[a, :] = 0.0
        m.actuator_gainprm[a, 0] = 1.0
        m.actuator_biasprm[a, :] = 0.0
        m.actuator_gear[a, :] = 0.0
        m.actuator_gear[a, 0] = 1.0
        m.actuator_ctrllimited[a] = 1
        m.actuator_ctrlrange[a] = (-spec.torque_limit[j], spec.torque_limit[j])
        m.actuator_forcelimited[a] = 0
    if hasattr(m, "body_gravcomp"):
        m.body_gravcomp[:] = 0.0
    return m


def _default_kinematics(xml: str, model: mujoco.MjModel, spec):
    """The fast :class:`Panda` for a Panda-like file (7 hinges about local z at the body origins, no
    ``ref`` offsets, the same home and torque limits as the file's spec), else a
    :class:`~torch_hri.robots.SerialArm` of the same model."""
    if spec.n_dof == 7 and model.nq == 7 and not np.any(np.asarray(model.qpos0)):
        try:
            p = Panda(xml, site=spec.tcp, build_chain=False)
        except ValueError:
            p = None
        # the closed form reads home and torque limits its own way: use it only where they agree
        if (p is not None and np.array_equal(p.q_home.numpy(), spec.q_home)
                and np.array_equal(p.torque_limit.numpy(), spec.torque_limit)):
            return p
    from ..robots.serial_arm import SerialArm

    arm = SerialArm(model, spec)
    arm.xml = xml
    return arm


_BAD_WARNINGS = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADCTRL)]
_BAD_WARNING_IDX = np.array(_BAD_WARNINGS)
_bad_counts = operator.itemgetter(*_BAD_WARNINGS)


def _cols(idx: np.ndarray):
    """``idx`` as the equal slice where it is a run of consecutive indices (a cheaper copy), else itself."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


_WRENCH_SHAPES = ((1, 3), (1, 6))


def _plain64(x, shapes: tuple) -> np.ndarray | None:
    """The numpy view of ``x`` where it is a plain float64 CPU tensor of one of ``shapes`` not requiring grad, else None."""
    if (x.__class__ is not torch.Tensor or x.dtype is not torch.float64 or x.shape not in shapes or x.requires_grad
            or x.layout is not torch.strided):
        return None
    try:
        return x.numpy() if x.is_cpu else None
    except (RuntimeError, TypeError):  # not viewable (e.g. a negative-bit view): the general path's conversion
        return None


def _clear_warnings(d: mujoco.MjData) -> None:
    for i in _BAD_WARNINGS:
        d.warning[i].number = 0


def _has_warning(d: mujoco.MjData) -> bool:
    return any(d.warning[i].number > 0 for i in _BAD_WARNINGS)
