"""The whole double loop of the demo as one deployable module: (q, q̇, measured TCP force, t) → joint torques.

:class:`~torch_hri.hri.double_loop.DoubleLoop` runs the loop in Python around eager objects; here the
same per-step computation is one ``nn.Module`` that ``torch.jit.script`` and ``torch.export`` accept
(float64 and float32), with every piece of state a buffer:

- the outer loop (:class:`AdmittanceLoop`): window histories of the last N−1 inputs and N outputs
  y = [ẋ_r, x_r, s1] per axis, the interaction law of eq. 32 (:class:`~torch_hri.outer.policy.OPFBPolicy`)
  updated every h = n_hold steps and held in between, and eq. 5 integrated every step
  (:class:`~torch_hri.hri.admittance.AdmittanceModel`); a new episode (every ``phases.segment``)
  clears the windows, as the demo does;
- the second-order closed-loop IK (:class:`CartesianReferenceModule`, the math of
  :class:`~torch_hri.hri.reference.CartesianReference`) with its state (q_r, q̇_r);
- the inner loop: the controller that :func:`~torch_hri.hri.builders.build_inner` builds, on the
  scriptable :class:`~torch_hri.robots.panda_module.PandaModule`, its RBF weights adapting every step
  (eq. 48), then the Panda's torque saturation.

The schedule is branch-free (``torch.where`` on the step index), so the exported graph has no
data-dependent control flow. The step index is k = round(t / dt); the exosystem state s(k) (the human's
target s1 enters y) comes from :class:`~torch_hri.deploy.scenario.Exosystem` with the scenario's seed.

Optional parts inside the step, in the demo's order (:meth:`~torch_hri.hri.double_loop.DoubleLoop.run`): the
joint sensor on the true (q, q̇, F), the joint-torque force estimate
(:class:`~torch_hri.deploy.force_estimate.JointTorqueForceEstimateModule`) replacing the force input by the
robot's own estimate from the measured (q, q̇), the command path on the saturated torque, and the estimate's
torque sensors reading what the command path applies.

Stateful: call once per inner step, in order, from t = 0. Shapes: q, q̇ (1, 7); F (1, 3); t () float64;
τ (1, 7).
"""

from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import torch
from torch import Tensor, nn

from ..hri.admittance import AdmittanceModel
from ..hri.builders import build_admittance, build_inner
from ..hri.config import HRIDemoConfig, IKConfig
from ..inner.saturation import TorqueSaturation
from ..outer.policy import OPFBPolicy
from ..robots.panda_module import PandaModule
from .scenario import Exosystem

__all__ = ["CartesianReferenceModule", "AdmittanceLoop", "DeployedDoubleLoop", "StateCommit", "spd_solve"]


def spd_solve(A: Tensor, rhs: Tensor) -> Tensor:
    """X = A⁻¹ rhs for symmetric positive definite A: (B, n, n), rhs: (B, n, k), by a Cholesky factorisation
    written out entry by entry (A = L Lᵀ, then L y = rhs and Lᵀ X = y).

    Only pointwise ops on (B,) and (B, k) slices: a compiler (AOTInductor) fuses them into a few loops,
    where ``torch.linalg.inv`` has no C shim and goes through the slow proxy executor (~50 µs per call).
    """
    n = A.shape[-1]
    L: List[List[Tensor]] = []
    for j in range(n):
        row: List[Tensor] = []
        for k in range(j):
            acc = A[:, j, k]
            for m in range(k):
                acc = acc - row[m] * L[k][m]
            row.append(acc / L[k][k])
        acc = A[:, j, j]
        for m in range(j):
            acc = acc - row[m] * row[m]
        row.append(torch.sqrt(acc))
        L.append(row)
    y: List[Tensor] = []
    for i in range(n):
        acc = rhs[:, i, :]
        for m in range(i):
            acc = acc - L[i][m].unsqueeze(-1) * y[m]
        y.append(acc / L[i][i].unsqueeze(-1))
    x: List[Tensor] = [y[0]] * n
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for m in range(i + 1, n):
            acc = acc - L[m][i].unsqueeze(-1) * x[m]
        x[i] = acc / L[i][i].unsqueeze(-1)
    return torch.stack(x, -2)


class CartesianReferenceModule(nn.Module):
    """Scriptable second-order closed-loop IK, the law of :class:`~torch_hri.hri.reference.CartesianReference`::

        q̈_r = J⁺(a* + k_d (v* − J q̇_r) + k_p e − J̇ q̇_r) + (I − J⁺J)(k_n (q_home − q_r) − d_n q̇_r)

    with J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ and the state (q_r, q̇_r) as buffers (B, 7), advanced by semi-implicit Euler.

    Args:
        panda: the :class:`PandaModule`.
        cfg: the IK gains.
        q0: (B, 7) initial state.
        rotation: (B, 3, 3) orientation held (the home TCP rotation).
    """

    def __init__(self, panda: PandaModule, cfg: IKConfig, q0: Tensor, rotation: Tensor) -> None:
        super().__init__()
        self.panda = panda
        self.kp, self.kd, self.damping = float(cfg.kp), float(cfg.kd), float(cfg.damping)
        self.posture_gain, self.posture_damping = float(cfg.posture_gain), float(cfg.posture_damping)
        self.register_buffer("q0", q0.detach().clone())
        self.register_buffer("q", q0.detach().clone())
        self.register_buffer("qd", torch.zeros_like(q0))
        self.register_buffer("rotation", rotation.detach().clone())
        self.register_buffer("eye6", torch.eye(6, dtype=q0.dtype))
        self.register_buffer("eye7", torch.eye(7, dtype=q0.dtype))

    @torch.jit.export
    def reset(self) -> None:
        """q_r ← q0, q̇_r ← 0."""
        self.q.copy_(self.q0)
        self.qd.zero_()

    @torch.jit.export
    def law(self, q: Tensor, qd: Tensor, x: Tensor, xd: Tensor, xdd: Tensor) -> Tensor:
        """q̈_r (B, 7) at the IK state (q, q̇) for TCP targets x, ẋ, ẍ (B, 3)."""
        p, R, J = self.panda.fk_jacobian(q)
        e = torch.cat([x - p, 0.5 * torch.linalg.cross(R, self.rotation.expand_as(R), dim=-2).sum(-1)], -1)
        Jd_qd = (self.panda.jacobian_dot(q, qd) @ qd[..., None])[..., 0]
        Jqd = (J @ qd[..., None])[..., 0]
        zero = torch.zeros_like(x)
        a = torch.cat([xdd, zero], -1) + self.kd * (torch.cat([xd, zero], -1) - Jqd) + self.kp * e - Jd_qd
        Jt = J.transpose(-1, -2)
        A = J @ Jt + self.damping ** 2 * self.eye6
        if not torch.jit.is_scripting() and torch.compiler.is_compiling():
            # torch.export / torch.compile graphs: the fusable Cholesky solve, J⁺ = (A⁻¹ J)ᵀ (A symmetric);
            # equal to the inverse below to round-off (eager and TorchScript keep the inverse)
            Jp = spd_solve(A, J.reshape(A.shape[:-2].numel(), 6, 7)).reshape(J.shape).transpose(-1, -2)
        else:
            Jp = Jt @ torch.linalg.inv(A)
        null = self.eye7 - Jp @ J
        q_home = self.panda.q_home
        return (Jp @ a[..., None])[..., 0] + (null @ (self.posture_gain * (q_home - q)
                                                      - self.posture_damping * qd)[..., None])[..., 0]

    def forward(self, x: Tensor, xd: Tensor, xdd: Tensor, dt: float) -> Tuple[Tensor, Tensor, Tensor]:
        """(q_r, q̇_r, q̈_r) at this sample for TCP targets x, ẋ, ẍ (B, 3); then advance the state."""
        q = self.q.clone()
        qd = self.qd.clone()
        qdd = self.law(q, qd, x, xd, xdd)
        qd_new = qd + dt * qdd
        self.qd.copy_(qd_new)
        self.q.copy_(q + dt * qd_new)
        return q, qd, qdd


class AdmittanceLoop(nn.Module):
    """The outer loop of :class:`~torch_hri.hri.admittance.OPFBAdmittance` as a branch-free, stateful module.

    ``forward(y, F, outer, new_episode, explore, dt) -> (x_r, ẋ_r, ẍ_r, u)`` per inner step: when
    ``new_episode`` (bool ()) the windows are cleared first; when ``outer`` (bool ()) y (B, 3, 3) is
    pushed, u = law(w) + explore once N outputs were seen (else u = explore) and pushed, otherwise the
    held u is kept; then eq. 5 advances (x_r, ẋ_r) with the force F (B, 3). The returned x_r, ẋ_r are the
    values *before* this step's integration (what the IK tracks now), ẍ_r the acceleration integrated.

    Args:
        L: (3, 1, 4N − 1) the law per axis. N: window length. admittance: the eq. 5 model. batch: B.
    """

    def __init__(self, L: Tensor, N: int, admittance: AdmittanceModel, batch: int = 1) -> None:
        super().__init__()
        dtype = L.dtype
        self.N = int(N)
        self.policy = OPFBPolicy(L.detach().clone(), 1, 3, N, validate=False)
        self.admittance = admittance
        self.register_buffer("u_hist", torch.zeros(batch, 3, N - 1, dtype=dtype))
        self.register_buffer("y_hist", torch.zeros(batch, 3, N, 3, dtype=dtype))
        self.register_buffer("n_outputs", torch.zeros((), dtype=torch.int64))
        self.register_buffer("u", torch.zeros(batch, 3, dtype=dtype))
        self.register_buffer("x_r", torch.zeros(batch, 3, dtype=dtype))
        self.register_buffer("xd_r", torch.zeros(batch, 3, dtype=dtype))

    @torch.jit.export
    def reset(self) -> None:
        """Windows, held input and the admittance state back to zero."""
        for b in (self.u_hist, self.y_hist, self.n_outputs, self.u, self.x_r, self.xd_r):
            b.zero_()

    def forward(self, y: Tensor, F: Tensor, outer: Tensor, new_episode: Tensor, explore: Tensor,
                dt: float) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """One inner step (class docstring): (x_r, ẋ_r, ẍ_r, u), each (B, 3)."""
        if torch.jit.is_scripting():
            # an interpreted graph pays per op: between outer samples only eq. 5 runs (an exported
            # graph keeps the branch-free form below, which gives the same numbers)
            if not bool(outer) and not bool(new_episode):
                return self._integrate(F, self.u, dt)
        keep = torch.logical_not(new_episode)
        u_hist = torch.where(keep, self.u_hist, torch.zeros_like(self.u_hist))
        y_hist = torch.where(keep, self.y_hist, torch.zeros_like(self.y_hist))
        n_out = torch.where(keep, self.n_outputs, torch.zeros_like(self.n_outputs))
        y_new = torch.cat([y[:, :, None], y_hist[:, :, :-1]], 2)
        n_new = n_out + 1
        law = self.policy(u_hist, y_new.reshape(y_new.shape[0], 3, -1))[..., 0]
        u_new = torch.where(n_new >= self.N, law, torch.zeros_like(law)) + explore
        u_hist_new = torch.cat([u_new[:, :, None], u_hist[:, :, :-1]], 2)
        u = torch.where(outer, u_new, self.u)
        self.u_hist.copy_(torch.where(outer, u_hist_new, u_hist))
        self.y_hist.copy_(torch.where(outer, y_new, y_hist))
        self.n_outputs.copy_(torch.where(outer, n_new, n_out))
        self.u.copy_(u)
        return self._integrate(F, u, dt)

    def _integrate(self, F: Tensor, u: Tensor, dt: float) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """Eq. 5 over one step with the held u: (x_r, ẋ_r before the step, ẍ_r, u)."""
        x_r, xd_r = self.x_r.clone(), self.xd_r.clone()
        x_new, xd_new, xdd_r = self.admittance.step(x_r, xd_r, F, u, dt)
        self.x_r.copy_(x_new)
        self.xd_r.copy_(xd_new)
        return x_r, xd_r, xdd_r, u


class StateCommit:
    """Makes ``controller.adapt`` exportable: the contract's controllers may *rebind* state tensors
    (``self.W = W_new``, ``self.integral = …``), which TorchScript compiles but ``torch.export`` does not
    record. ``StateCommit(module)`` turns the plain tensor attributes of every submodule into buffers;
    ``snapshot()`` before and ``commit(snap)`` after the adaptive step put each rebound buffer back and
    copy the new value into it in place, a mutation ``torch.export`` keeps. Eager-only helper (never
    compiled): the scripted module rebinds directly."""

    def __init__(self, module: nn.Module) -> None:
        self.modules: List[nn.Module] = []
        for m in module.modules():
            for name, v in list(vars(m).items()):
                if isinstance(v, torch.Tensor) and not isinstance(v, nn.Parameter) and not name.startswith("_"):
                    delattr(m, name)
                    m.register_buffer(name, v)
            self.modules.append(m)

    def snapshot(self) -> List[Dict[str, Optional[Tensor]]]:
        """The buffer objects of every submodule, in order."""
        return [dict(m._buffers) for m in self.modules]

    def commit(self, snap: List[Dict[str, Optional[Tensor]]]) -> None:
        """Write rebound buffers back in place (the shapes must not change)."""
        for m, before in zip(self.modules, snap):
            for name, old in before.items():
                new = m._buffers.get(name)
                if old is not None and new is not None and new is not old:
                    m._buffers[name] = old
                    old.copy_(new)


class DeployedDoubleLoop(nn.Module):
    """The demo's double loop, one robot, as one module (module docstring).

    Args:
        cfg: the demo config (outer, admittance, inner, ik, phases, seed).
        L: (3, 1, 4N − 1) the interaction law (the learned one of a checkpoint), or None for the
            demo's behaviour law (greedy for P̄0).
        W: (…, 7, 1, 16) initial RBF weights (a checkpoint's), or None for Ŵ(0) = 0.
        panda: the :class:`PandaModule` (default: the nominal ``assets/panda.xml`` Panda).
        dt: the inner-loop step [s] (the plant's timestep).
        explore_scale: the exploration e_k = Σ_{ω=1}^{10} (scale/ω) sin(k_o ω) added to u at outer sample
            k_o (the collect phase's); 0 (default) is the apply phase.
        sensor: optional measurement model applied to (q, q̇, F) first, ``sensor(q, qd, f, k) -> (q_m, qd_m,
            f_m)`` with k the step index (:class:`~torch_hri.sim.sensing.JointSensor`); None: the inputs are
            used as measured.
        command: optional command path applied to the saturated torque last, ``command(tau, qd_m) -> (sent,
            applied, rate_clipped)`` (:class:`~torch_hri.sim.sensing.CommandPath`: velocity guard, torque-rate
            limiter, delay); the module returns ``applied``. None: the saturated torque.
        force_estimate: optional TCP force estimate from joint-torque sensors
            (:class:`~torch_hri.deploy.force_estimate.JointTorqueForceEstimateModule`, on the same ``panda``):
            ``force_estimate(q_m, qd_m) -> F`` replaces the force input for the outer loop and the controller
            (the input F is then ignored), and ``force_estimate.sense_torque(applied, k)`` reads the torque
            that leaves the step. None: F (after the sensor) is the measured force.

    ``forward(q, qd, F, t) -> tau`` (1, 7). ``reset()`` returns every state to t = 0 with the initial weights.
    The optional parts are reset to batch (1,) here and run inside the scripted / exported step; their
    randomness must come from tensor state (as :mod:`torch_hri.prng`) for C++ to draw the same numbers.
    """

    def __init__(self, cfg: HRIDemoConfig, L: Optional[Tensor] = None, W: Optional[Tensor] = None,
                 panda: Optional[PandaModule] = None, dt: float = 1e-3, explore_scale: float = 0.0,
                 sensor: Optional[nn.Module] = None, command: Optional[nn.Module] = None,
                 force_estimate: Optional[nn.Module] = None) -> None:
        super().__init__()
        dtype = torch.float64
        self.panda = panda if panda is not None else PandaModule()
        self.dt = float(dt)
        o = cfg.outer
        self.n_hold = int(round(o.h / dt))
        self.n_segment = int(round(cfg.phases.segment / dt))
        self.explore_scale = float(explore_scale)
        if self.explore_scale != 0.0 and o.exploration != "paper":
            # the deployed step draws Sec. 4.2's series only; an exported collect phase with another
            # exploration would not be the demo's
            raise ValueError(f"explore_scale: the deployed loop explores with outer.exploration = 'paper' only, "
                             f"the config has {o.exploration!r}; export the apply phase (explore_scale = 0)")
        self.use_measured = o.output == "measured"
        adm = build_admittance(cfg, batch=1, dtype=dtype)
        law = adm.L if L is None else L.detach().to(dtype)
        self.outer = AdmittanceLoop(law, o.N, adm.admittance, batch=1)
        self.controller, _, comp, _ = build_inner(cfg, self.panda, dt=self.dt)
        self.controller.reset([1])
        if W is not None:
            comp.W = W.detach().clone().to(dtype).reshape(comp.W.shape)
        self.register_buffer("W0", comp.W.detach().clone())
        self.saturation = TorqueSaturation(self.panda.torque_limit, 7)
        q0 = self.panda.q_home.reshape(1, 7)
        p_home, R_home = self.panda.fk(q0)
        self.register_buffer("p_home", p_home)
        self.ik = CartesianReferenceModule(self.panda, cfg.ik, q0, R_home)
        self.exo = Exosystem(cfg, dt, dtype)
        self.register_buffer("omega", torch.arange(1, 11, dtype=dtype))
        self.sensor = sensor
        self.command = command
        self.force_estimate = force_estimate
        for part in (sensor, command, force_estimate):
            if part is not None:
                part.reset([1])
        self._commit = StateCommit(self)  # eager / torch.export only (TorchScript rebinds directly)
        self.__dict__["_compensators"] = comp  # eager reference for reset(), not a second registration

    @torch.jit.unused
    def _committed_step(self, q: Tensor, qd: Tensor, F: Tensor, t: Tensor) -> Tensor:
        """:meth:`step` with every rebound state tensor written back in place (eager and torch.export)."""
        snap = self._commit.snapshot()
        # the output may alias a state tensor that is about to be overwritten in place (a delay line
        # returns its held value): copy it first
        with self.panda.shared_frames():  # one FK pass per distinct q in the traced graph
            tau = self.step(q, qd, F, t).clone()
        self._commit.commit(snap)
        return tau

    @torch.jit.unused
    def reset(self) -> None:
        """Every state back to t = 0: windows, admittance, IK, network weights Ŵ ← the initial ones, the sensor's
        noise stream and last sample, the command path's limiter and delay line, the force estimate's observer,
        filter and torque-noise stream (eager only: a deployed program starts from a freshly loaded module)."""
        self.outer.reset()
        self.ik.reset()
        snap = self._commit.snapshot()
        self.controller.reset([1])
        for part in (self.sensor, self.command, self.force_estimate):
            if part is not None:
                part.reset([1])
        self._compensators.W = self.W0.clone()
        self._commit.commit(snap)

    def forward(self, q: Tensor, qd: Tensor, F: Tensor, t: Tensor) -> Tensor:
        """τ (1, 7) for q, q̇ (1, 7), the measured TCP force F (1, 3) and the time t () [s]. Without a sensor q, q̇
        are the measured ones; with one (``sensor=``) they are the true ones, which it measures. With a
        ``force_estimate`` F is ignored: the force is estimated inside from the joint torques."""
        if torch.jit.is_scripting():
            return self.step(q, qd, F, t)
        else:
            return self._committed_step(q, qd, F, t)

    def step(self, q: Tensor, qd: Tensor, F: Tensor, t: Tensor) -> Tensor:
        """One inner step (module docstring); the state is rebound or updated in place."""
        k = torch.round(t.to(torch.float64) / self.dt).to(torch.int64)
        s = self.exo(k).to(q.dtype)
        if self.explore_scale != 0.0:
            k_outer = torch.div(k, self.n_hold, rounding_mode="floor").to(q.dtype)
            omega = self.omega.to(q.dtype)
            explore = (self.explore_scale / omega * torch.sin(k_outer * omega)).sum().expand(1, 3)
        else:
            explore = torch.zeros(1, 3, dtype=q.dtype, device=q.device)
        out = self.loop_step(q, qd, F, k, s, explore)
        tau = out[0]
        force_estimate = self.force_estimate
        if force_estimate is not None:
            # the joint-torque sensors read what the joints get this sample; the draw index is the input's k,
            # not the estimate's own counter (AOTInductor would freeze that, as for the sensor above)
            force_estimate.sense_torque(tau, k)
        return tau

    def loop_step(self, q: Tensor, qd: Tensor, F: Tensor, k: Tensor, s: Tensor,
                  explore: Tensor) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor,
                                            Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The step of :meth:`step` at step index k (int64 ()) with the exosystem state s (1, 3, 2) and the
        exploration (1, 3) given (added to u at an outer sample), and without the estimate's torque reading
        (the caller's: :meth:`step` reads the applied torque, the demo's compiled engine the link-side one).

        Returns (τ applied (1, 7), τ sent (1, 7), rate-clipped (1, 7) bool, τ saturated (1, 7), τ commanded
        (1, 7), F measured (1, 3), y (1, 3, 3) = [ẋ, x, s1] per axis (this step's outer output), u (1, 3) held,
        x_r, ẋ_r (1, 3) before this step's integration, q_r (1, 7), z1 (1, 7), barrier margin (1,), inside
        (1,) bool, network output (1, 7), measured q (1, 7)); without a command path sent = applied = saturated
        and rate-clipped is all false."""
        sensor = self.sensor
        if sensor is not None:
            # the sample index comes from the input t: a counter advanced from its own buffer alone would be
            # folded into a constant by AOTInductor (docs/deploy.md)
            q, qd, F = sensor(q, qd, F, k)
        force_estimate = self.force_estimate
        if force_estimate is not None:
            # a Panda has no wrist sensor: what the outer loop and the controller see is the estimate from the
            # measured joint state (DoubleLoop.run's order), whatever F came in
            F = force_estimate(q, qd)
        outer = torch.remainder(k, self.n_hold) == 0
        new_episode = torch.logical_and(torch.remainder(k, self.n_segment) == 0, k > 0)
        if self.use_measured:
            p, _, J6 = self.panda.fk_jacobian(q)
            x = p - self.p_home
            xd = (J6[..., :3, :] @ qd[..., None])[..., 0]
            y = torch.stack([xd, x, s[..., 0]], -1)
        else:
            y = torch.stack([self.outer.xd_r, self.outer.x_r, s[..., 0]], -1)
        x_r, xd_r, xdd_r, u = self.outer(y, F, outer, new_episode, explore, self.dt)
        q_r, qd_r, qdd_r = self.ik(self.p_home + x_r, xd_r, xdd_r, self.dt)
        tau_cmd, diag = self.controller(q, qd, q_r, qd_r, qdd_r, F)
        tau_sat, _ = self.saturation(tau_cmd)
        tau, sent, clipped = tau_sat, tau_sat, torch.zeros_like(tau_sat, dtype=torch.bool)
        command = self.command
        if command is not None:
            sent, tau, clipped = command(tau_sat, qd)
        self.controller.adapt(diag, self.dt)
        margin, inside = diag.margin, diag.inside
        if margin is None:  # a controller without a barrier: nothing to leave
            margin = torch.full(tau.shape[:-1], float("inf"), dtype=tau.dtype, device=tau.device)
        if inside is None:
            inside = torch.ones(tau.shape[:-1], dtype=torch.bool, device=tau.device)
        return (tau, sent, clipped, tau_sat, tau_cmd, F, y, u, x_r, xd_r, q_r, diag.z1, margin, inside, diag.nn_out, q)
