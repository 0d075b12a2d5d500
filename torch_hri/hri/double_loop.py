"""The double loop of Fig. 1 on the simulated Panda, in the three phases of Fig. 16.

Per Cartesian axis (x, y, z, coordinates relative to the home TCP) the outer loop sees the
interaction model of Sec. 3.2 (docs/paper_notes.md §1.1): ξ = [ẋ, x, s1, s2], y = [ẋ, x, s1], with
s1 the desired trajectory x_d = G1 s1 of the human and s2 the environment position x_e = G2 s2
(:class:`~torch_hri.hri.scenario.DemoScenario`). The force sensor measures F = F_env + F_h (+ noise);
the outer loop (``OPFBAdmittance``) turns F into the virtual reference x_r by eq. 5,
M_d ẍ_r + C_d ẋ_r + u = F, with u the interaction law (eq. 32) updated every h and held in between.
Inverse kinematics turns x_r into q_r, q̇_r, q̈_r (:class:`~torch_hri.hri.reference.CartesianReference`)
and the inner loop is the ABLF + RBFNN law (eq. 46) with the eq. 39 bounds a margin inside the joint
limits, gravity compensation and the nominal feed-forward (:func:`~torch_hri.hri.builders.build_inner`);
torques are saturated at the Panda's limits. With ``sensing.enabled`` the controller and the outer loop see
the measured q, q̇ and force of :class:`~torch_hri.sim.sensing.JointSensor` and the saturated torque goes
through the :class:`~torch_hri.sim.sensing.CommandPath` (libfranka's low-pass, rate limiter and clip, the
velocity guard, the one-sample delay) before it reaches the plant; the physics (contact, human) acts on the
true state.

Phases (:class:`~torch_hri.hri.schedule.PhaseSchedule`): ``collect`` (behaviour law greedy for P̄0 plus
the sum-of-sines exploration, one episode per segment), ``learn`` (the batched OPFB solve over the
3 axes, :func:`~torch_hri.hri.outer_learning.learn_interaction_law`, while the robot keeps the
behaviour law without exploration), ``apply`` (the learned law).

The modules of this package, one job each: ``config`` (typed config, validation), ``scenario``
(environment, human, exosystem), ``schedule`` (phases, episodes), ``reference`` (IK), ``builders``
(admittance and inner loop from the config), ``outer_learning`` (phase 2), ``summary`` (metrics),
``checkpoint`` (save / load), ``replay`` (held-out episodes replayed under fixed laws, through this loop's
``run(replay=…)``), and this module, the loop itself.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import threading
import time
from types import SimpleNamespace
from typing import TYPE_CHECKING, Callable, Optional

import torch

from ..inner.baselines import NominalFeedforward
from ..inner import TorqueSaturation
from ..outer.bellman import greedy_gain
from ..outer.metrics import recover_K
from ..outer.windows import window_maps
from ..robots.panda import Panda
from ..sim.mujoco_plant import MujocoPlant
from ..sim.force_estimate import ForceErrorStats, build_force_estimate
from ..sim.sensing import command_metrics, command_path
from .admittance import AXES, impedance_from_gain
from .builders import build_admittance, build_inner
from .calibration import ForceBias, calibration_targets, fit_force_bias
from .identification import ModelIdentification, identify_model
from .checkpoint import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from .live import LiveHooks
from .engine import (CHECK_STEPS, CHECK_TOL_Q, CHECK_TOL_TAU, ENGINES, CompiledEngine, EagerEngine,
                     compiled_engine_refusal)
from .config import (AdmittanceConfig, ContactConfig, HRIDemoConfig, HumanModelConfig, IKConfig, InnerLoopConfig,
                     METHODS, OuterLoopConfig, OutputConfig, PHASES, PhaseConfig, PlantConfig, resolved_gamma,
                     validate_config, validate_learning)
from .outer_learning import LearnedLaw, learn_interaction_law, true_outer_model
from .reference import CartesianReference
from .scenario import DemoScenario
from .schedule import EpisodeRecorder, PhaseSchedule
from .summary import summarize_run

if TYPE_CHECKING:
    from .replay import ReplayPlan

# the names this module has always exported stay importable from it
__all__ = [
    "PhaseConfig", "OuterLoopConfig", "AdmittanceConfig", "ContactConfig", "HumanModelConfig", "InnerLoopConfig",
    "IKConfig", "PlantConfig", "OutputConfig", "HRIDemoConfig", "validate_config", "true_outer_model",
    "resolved_gamma", "CartesianReference", "build_inner", "build_admittance", "DoubleLoop", "DoubleLoopResult",
    "learn_interaction_law", "save_checkpoint", "load_checkpoint", "CHECKPOINT_FORMAT", "METHODS", "PHASES",
    "NominalFeedforward", "LearnedLaw",
]

_LOG_KEYS = ("t", "phase", "F", "F_true", "u", "x", "xd", "x_r", "xd_r", "x_d", "x_e", "q", "q_r", "z1", "k_a", "k_b", "tau",
             "margin", "w_norm", "nn_out", "saturated")


@dataclasses.dataclass
class DoubleLoopResult:
    """Logs every ``log_every`` inner steps (S samples, robot 0): t (S,), phase (S,) 0/1/2,
    F (S, 3) measured force, F_true (S, 3) the force on the TCP, u (S, 3), x / x_r / x_d / x_e (S, 3) [m, from home], q, q_r, z1,
    k_a, k_b, tau (S, 7), margin (S,), w_norm (S,), nn_out (S, 7). Outer samples: u_outer,
    y_outer, cost_outer (K, 3) and phase_outer (K,). ``learned`` is the phase-2 result;
    ``metrics`` summary numbers (with sensing on, ``metrics["command"]``: the
    :data:`~torch_hri.sim.sensing.COMMAND_METRIC_DEFINITIONS` of every step); ``timing`` wall-clock seconds."""

    logs: dict
    learned: Optional[LearnedLaw]
    metrics: dict
    timing: dict


@contextlib.contextmanager
def _restore_gc(enabled: bool):
    """Re-enable the garbage collector on the way out (an exception too) if it was on before."""
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class DoubleLoop:
    """Fig. 1 on the simulated Panda, run through the phases of Fig. 16. Components are injected or
    built from the config; ``run()`` returns a :class:`DoubleLoopResult`.

    The plant is the perturbed MuJoCo Panda (its dynamics unknown to the controller); the controller
    uses the nominal :class:`Panda` for kinematics, Jᵀf, gravity and the feed-forward only.
    """

    def __init__(self, cfg: HRIDemoConfig, panda: Panda | None = None, plant: MujocoPlant | None = None) -> None:
        self.cfg = cfg
        # the config and what the outer loop needs of the collect phase, before anything is built
        validate_learning(cfg, plant.dt if plant is not None else 1e-3)  # MujocoPlant's default model: 1 ms
        self.panda = panda if panda is not None else Panda(build_chain=False)
        if plant is None:
            plant = MujocoPlant(1, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed)
        if plant.batch_size != 1:
            raise ValueError(f"plant: the demo runs one robot, got batch_size = {plant.batch_size}")
        self.plant = plant
        self.dt = plant.dt
        validate_config(cfg, self.dt)
        # identification.enabled: the links' parameters fitted to the robot's own joint-torque data, nothing
        # touching, before anything is built on the nominal model (torch_hri.hri.identification)
        self.identification: Optional[ModelIdentification] = None
        if cfg.identification.enabled:
            self.identification = identify_model(cfg, self.panda, plant)
            self.panda = self.identification.model
        self.controller, self.ablf, self.compensator, self.barrier = build_inner(cfg, self.panda, dt=self.dt)
        self.saturation = TorqueSaturation(self.panda.torque_limit, self.panda.n_dof)
        self.admittance = build_admittance(cfg)
        self._behaviour_L = self.admittance.L.clone()  # the collect phase's law, greedy for P̄0
        self.sensor, self.command, self.command_limits = command_path(cfg.sensing, plant, self.panda.n_dof)
        # sensing.force_source = joint_torque_estimate: the robot's own TCP force estimate (else None)
        self.force_estimate = build_force_estimate(cfg.sensing, self.panda, plant)
        # sensing.bias_calibration: the estimate's pose-dependent bias, fitted before the run (torch_hri.hri.calibration)
        self.force_bias: Optional[ForceBias] = None
        self.calibration_wall_s = 0.0
        self.scenario = DemoScenario(cfg, self.dt)
        self.schedule = PhaseSchedule.from_config(cfg, self.dt)
        self.learned: Optional[LearnedLaw] = None
        self.engine = EagerEngine(self)

    def use_engine(self, name: str, quiet: bool = False) -> Optional[str]:
        """Step the loop with engine ``name`` of :data:`~torch_hri.hri.engine.ENGINES` from the next :meth:`run`
        on. ``compiled`` falls back to eager where it cannot run this loop: the one-line reason is returned
        (None otherwise). ``quiet``: no message while it compiles."""
        if name not in ENGINES:
            raise ValueError(f"engine: expected one of {', '.join(ENGINES)}, got {name!r}")
        if name == "eager":
            self.engine = EagerEngine(self)
            return None
        why = compiled_engine_refusal(self)
        if why is not None:
            self.engine = EagerEngine(self)
            return why
        self.engine = CompiledEngine(self, quiet=quiet)
        return None

    def engine_check(self, steps: int = CHECK_STEPS) -> Optional[dict]:
        """The compiled engine against its eager twin over the first ``steps`` inner steps of the closed loop
        (both from t = 0, the same plant and scenario): ``{"steps", "max_abs_dq", "max_abs_dtau", "tol_q",
        "tol_tau", "ok"}`` [rad, N·m], or None with the eager engine. The loop is left as before: a fresh
        scenario, the plant and every part reset by the next :meth:`run`. Fewer steps where the collect
        phase is shorter (the check stops before any learning)."""
        eng = self.engine
        if not isinstance(eng, CompiledEngine):
            return None
        n = min(int(steps), self.schedule.n_collect)
        traces = []
        try:
            for e in (eng.twin(), eng):
                self.scenario = DemoScenario(self.cfg, self.dt)
                tr: dict = {}
                if n > 0:
                    self.run(engine=e, max_steps=n, trace=tr)
                traces.append(tr)
        finally:  # a fresh scenario (noise stream from its seed) for the run that follows, whatever happened here
            self.scenario = DemoScenario(self.cfg, self.dt)
        dq = float((traces[0]["q"] - traces[1]["q"]).abs().max()) if n > 0 else 0.0
        dtau = float((traces[0]["tau"] - traces[1]["tau"]).abs().max()) if n > 0 else 0.0
        return {"steps": n, "max_abs_dq": dq, "max_abs_dtau": dtau, "tol_q": CHECK_TOL_Q, "tol_tau": CHECK_TOL_TAU,
                "ok": bool(n > 0 and dq <= CHECK_TOL_Q and dtau <= CHECK_TOL_TAU)}

    def forces(self, x: torch.Tensor, xd: torch.Tensor, xdd: torch.Tensor, s: torch.Tensor):
        """(true, measured) TCP force (B, 3); see :meth:`DemoScenario.forces`."""
        return self.scenario.forces(x, xd, xdd, s)

    def run(self, *, progress: bool = False, writer=None,
            on_learned: Callable[[LearnedLaw], None] | None = None,
            replay: "ReplayPlan | None" = None, engine=None, max_steps: int | None = None,
            trace: dict | None = None, live: LiveHooks | None = None) -> DoubleLoopResult:
        """Simulate the whole schedule and return the logs, the learned law and the summary.

        ``writer``: a TensorBoard ``SummaryWriter``; scalars are logged every ``output.tb_every``
        steps with the simulated time in milliseconds as the step, and the learned damping and
        stiffness per OPFB iteration (at step t_solve [ms] + iteration, :meth:`_opfb_logger`). ``on_learned`` is
        called with the phase-2 result.
        ``replay``: a :class:`~torch_hri.hri.replay.ReplayPlan` (use :func:`~torch_hri.hri.replay.replay_laws`):
        instead of the schedule, run its episodes (one per ``phases.segment``, s(0) given) under its fixed law
        from the first step, no exploration, no learning, the human's noise stream restarted from its seed;
        every sample is logged as phase 2.
        ``engine``: what steps the loop (:mod:`torch_hri.hri.engine`): None uses :attr:`engine` (set by
        :meth:`use_engine`; an :class:`~torch_hri.hri.engine.EagerEngine` by default).
        ``max_steps``: stop after this many steps, before any learning (the engine check's short runs);
        ``trace``: a dict that gets the true q and the applied τ of every step, ``{"q": (S, n), "tau": (S, n)}``.
        ``live``: a person in the loop (:class:`~torch_hri.hri.live.LiveHooks`: the held anchor as the human's
        target, the solve in the background, new cycles, an early stop); None: the batch demo.
        Raises RuntimeError when q_r leaves the shrunk joint limits or z1 leaves the barrier.
        """
        cfg, o, sch, dt = self.cfg, self.cfg.outer, self.schedule, self.dt
        eng = self.engine if engine is None else engine
        if replay is not None:  # replay hook (torch_hri.hri.replay): its episodes only, all in the apply phase
            sch = dataclasses.replace(sch, n_collect=0, n_learn=0, n_apply=len(replay.s0) * sch.n_segment)
        n_steps = sch.total if max_steps is None else min(sch.total, int(max_steps))
        if max_steps is not None and n_steps > sch.n_collect and replay is None:
            raise ValueError(f"max_steps: a short run stops before the learning at step {sch.n_collect}, got {max_steps}")
        panda, plant, scen = self.panda, self.plant, self.scenario
        if self.force_estimate is not None and cfg.sensing.bias_calibration and self.force_bias is None:
            # nothing touching yet; a replay after the run reuses the run's fit, one on a fresh loop makes its own
            t_cal = time.perf_counter()
            self.force_bias = self._calibrate_force_bias()
            self.calibration_wall_s = time.perf_counter() - t_cal
        Qm = torch.tensor([[o.Q1, 0.0, 0.0], [0.0, o.Q2, -o.Q2 * o.G1], [0.0, -o.G1 * o.Q2, o.G1 ** 2 * o.Q2]],
                          dtype=torch.float64)
        st = plant.reset(panda.q_home[None].to(torch.float64), torch.zeros(1, panda.n_dof, dtype=torch.float64))
        self.controller.reset((1,))
        for part in (self.sensor, self.command):
            if part is not None:
                part.reset([1])
        if self.force_estimate is not None:
            self.force_estimate.reset()
        force_error = ForceErrorStats()  # the raw measured force against F_true over the collect phase
        corrected_error = ForceErrorStats()  # ... and after the calibration's correction, what the loop uses
        err_raw: list = []
        err_corr: list = []

        def flush_errors() -> None:
            for stats, buf in ((force_error, err_raw), (corrected_error, err_corr)):
                if buf:
                    stats.add(torch.cat(buf))
                    buf.clear()
        if replay is None and max_steps is None:
            # a run starts from the behaviour law with nothing learned (a second run on this loop too)
            self.learned = None
            self.admittance.set_law(self._behaviour_L)
        s = scen.new_segment(0, sch.collect_segments) if replay is None else replay.start(self)
        eng.start(st.q.clone())  # after the replay's law is set: an engine takes the law the loop holds
        episodes = EpisodeRecorder()
        logs = {k: [] for k in _LOG_KEYS}
        outer = {k: [] for k in ("u", "y", "s", "cost", "phase")}
        command_log = {k: [] for k in ("tau_cmd", "qd", "rate_clipped", "tau_applied")}  # every step, sensing on
        k_outer, t_solve = 0, 0.0
        lo, hi = self.barrier.lower, self.barrier.upper
        no_explore = torch.zeros(3, dtype=torch.float64)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_steps, desc="double loop", unit="step", mininterval=1.0)
        live = live if live is not None else LiveHooks()
        live.start(self, panda.fk(st.q)[0])

        def learned(ll: LearnedLaw) -> None:
            if on_learned is not None:
                on_learned(ll)
            live.on_learned(ll)

        solve_error: list = []  # an exception of the background solve, raised on this thread

        def solve_in_background(episodes: EpisodeRecorder) -> None:
            try:
                self._learn(episodes, writer, learned)
            except BaseException as e:  # noqa: BLE001 (re-raised in the loop's thread)
                solve_error.append(e)
        behaviour_L = self._behaviour_L  # a new live cycle starts from it
        solver: Optional[threading.Thread] = None
        switched, stopped = False, False

        t_start = time.perf_counter()
        step_s = []  # wall time of each whole 1 ms step, the phase-2 solve taken out
        k, k0, k_end = 0, 0, n_steps  # k0: the current cycle's first step (a live session may start new ones)
        # Python's cyclic garbage collector off for the loop, as in a real-time loop: its full passes walk every
        # logged tensor (the logs grow to ~10^5 objects in the 50 s demo) and cost 15-20 % of the step on average
        # and its worst stalls; the loop makes no reference cycles (refcounting frees its temporaries)
        gc_was_enabled = gc.isenabled()
        gc.disable()
        with torch.no_grad(), _restore_gc(gc_was_enabled):  # MuJoCo is not differentiable: no graph is needed
            while k < k_end:
                t_step = time.perf_counter()
                kc = k - k0
                phase = sch.phase(kc)
                if kc == sch.n_collect and replay is None:  # end of collection: learn (phase 2) on the recorded episodes
                    episodes.end_episode()
                    if live.background_solve:  # the loop goes on (with the behaviour law) while it solves
                        solver = threading.Thread(target=solve_in_background, args=(episodes,), daemon=True,
                                                  name="opfb-solve")
                        solver.start()
                    else:
                        t_solve = self._learn(episodes, writer, learned)
                        t_step += t_solve
                if replay is None and not switched and kc >= sch.n_collect + sch.n_learn:
                    if solve_error:  # the background solve failed: the same error as a foreground one
                        raise solve_error[0]
                    solved = self.learned is not None and (solver is None or not solver.is_alive())
                    if live.may_switch(k, kc == sch.n_collect + sch.n_learn, solved):
                        # an axis whose solve did not converge keeps the behaviour law (reported, not hidden)
                        ok = self.learned.result.converged & torch.isfinite(self.learned.result.L).flatten(1).all(-1)
                        eng.set_law(torch.where(ok[:, None, None], self.learned.result.L, behaviour_L))
                        switched = True
                        live.on_switch(k)
                if k % sch.n_segment == 0 and k > 0:  # a new episode: new human target and environment position
                    if phase == 0:
                        episodes.end_episode()
                    if replay is None and live.restart_requested(k):  # a live session's new cycle, from here
                        if solver is not None:
                            solver.join()
                        k0, kc, phase, k_outer, switched, solver = k, 0, 0, 0, False, None
                        k_end = k + sch.total
                        self.learned = None
                        episodes = EpisodeRecorder()
                        eng.set_law(behaviour_L)
                        live.on_restart(k)
                        if bar is not None:
                            bar.total = k_end
                    if replay is not None:  # replay hook: the plan's next held-out episode (no draw from the noise stream)
                        s = replay.segment(k // sch.n_segment)
                    else:
                        s = scen.new_segment(kc // sch.n_segment, sch.collect_segments) if phase == 0 else scen.new_segment()
                    eng.new_episode()
                outer_sample = k % sch.n_hold == 0
                explore = None
                if outer_sample:
                    explore = scen.exploration(k_outer) if phase == 0 else no_explore
                s_k, human = live.human(k, s)
                out = eng.step(k, st.q, st.qd, s_k, explore, human)
                if phase == 0:  # pooled in blocks: one add per 1000 samples instead of five small ops a step
                    err_raw.append(out.F_raw - out.F_true)
                    if self.force_bias is not None:
                        err_corr.append(out.F - out.F_true)
                    if len(err_raw) >= 1000:
                        flush_errors()
                if outer_sample:  # outer sample: y_k and the u_k held for h
                    y, u = out.y, out.u
                    for name, v in (("u", u[0]), ("y", y[0]), ("s", s_k[0].clone()), ("phase", phase),
                                    ("cost", (y[0] @ Qm * y[0]).sum(-1) + o.R * u[0] ** 2)):
                        outer[name].append(v)  # s: the true exosystem states, for checks only
                    if phase == 0:
                        episodes.add(u[0][:, None], y[0])
                    k_outer += 1
                q_r = out.q_r
                # one sync a step for both checks (the compiled engine folds them into its graph: out.ok)
                if out.ok is not None:
                    bad = not bool(out.ok)
                else:
                    bad = bool(((q_r <= lo) | (q_r >= hi)).any() | ~out.inside.all())
                if bad:
                    outside = (q_r <= lo) | (q_r >= hi)
                    if bool(outside.any()):
                        j = int(outside.nonzero()[0, 1])
                        raise RuntimeError(f"t = {k * dt:.3f} s: the joint reference q_r of joint {j + 1} left the "
                                           f"joint limits shrunk by inner.bound_margin, so the eq. 39 barrier is "
                                           f"empty; reduce outer.s1_scale / outer.s2_scale or the forces")
                    raise RuntimeError(f"t = {k * dt:.3f} s: the tracking error left the ABLF barrier "
                                       f"(margin {float(out.margin.min()):.3g} rad); the law is undefined there")
                if k % cfg.output.log_every == 0:
                    ka, kb = self.barrier.bounds(q_r)
                    for name, v in (("t", torch.tensor(k * dt)), ("phase", torch.tensor(phase)), ("F", out.F[0]),
                                    ("F_true", out.F_true[0]),
                                    ("u", out.u[0]), ("x", out.x[0]), ("xd", out.xd[0]), ("x_r", out.x_r[0]),
                                    ("xd_r", out.xd_r[0]), ("x_d", o.G1 * s_k[0, :, 0]),
                                    ("x_e", o.G2 * s_k[0, :, 1]), ("q", st.q[0]), ("q_r", q_r[0]), ("z1", out.z1[0]),
                                    ("k_a", ka[0]), ("k_b", kb[0]), ("tau", out.tau[0]), ("margin", out.margin[0]),
                                    ("w_norm", eng.weight_norm().reshape(-1)[0]),
                                    ("nn_out", out.nn_out[0]), ("saturated", (out.tau_cmd != out.tau)[0])):
                        logs[name].append(v)
                if writer is not None and k % cfg.output.tb_every == 0:
                    self._log_step(writer, k, out, eng.weight_norm())
                if trace is not None:
                    trace.setdefault("q", []).append(st.q[0].clone())
                    trace.setdefault("tau", []).append(out.tau_applied[0].clone())
                qd_true = st.qd
                with live.physics_lock():
                    st = plant.step(out.tau_applied, out.F_true, tcp_rotation=out.R_tcp)
                eng.after_plant(out.tau_applied)
                if self.command is not None:
                    for name, v in (("tau_cmd", out.tau_sent), ("qd", qd_true), ("rate_clipped", out.rate_clipped),
                                    ("tau_applied", out.tau_applied)):
                        command_log[name].append(v)
                s = scen.advance(s)
                step_s.append(time.perf_counter() - t_step)
                live.after_step(k, phase, out)
                k += 1
                if bar is not None:
                    bar.update(1)
                if live.stop_requested():
                    stopped = k < k_end
                    break
        flush_errors()
        if bar is not None:
            bar.close()
        if solver is not None:
            solver.join()  # a session that ends while it solves keeps what it learned
        if solve_error:
            raise solve_error[0]
        n_steps = k
        eng.finish()
        if trace is not None:
            trace.update({k: torch.stack(v) for k, v in trace.items()})
        if self.learned is None and replay is None and max_steps is None and not stopped:
            # no learn/apply phase configured: learn on what was collected
            episodes.end_episode()
            t_solve = self._learn(episodes, writer, learned)
        wall = time.perf_counter() - t_start
        L = {k: torch.stack(v) for k, v in logs.items()}
        L.update({f"{k}_outer": (torch.stack(v) if k != "phase" else torch.tensor(v)) for k, v in outer.items()})
        metrics = summarize_run(L, panda.q_min, panda.q_max)
        metrics["force_sensor"] = {"source": cfg.sensing.force_source if cfg.sensing.enabled else "wrist_ft",
                                   **force_error.summary()}
        if self.force_bias is not None:
            metrics["force_sensor"]["calibration"] = self.force_bias.summary()
            metrics["force_sensor"]["corrected"] = corrected_error.summary()
        if self.identification is not None:
            metrics["model_identification"] = self.identification.summary()
        n_explore = sum(1 for p in outer["phase"] if p == 0)  # the collect phase's outer samples, k = 0, 1, ...
        e_all = torch.stack([scen.exploration(j) for j in range(n_explore)]) if n_explore else None
        metrics["exploration_rms_N"] = None if e_all is None else e_all.pow(2).mean(0).sqrt().tolist()  # per axis
        metrics["exploration_peak_N"] = None if e_all is None else e_all.abs().amax(0).tolist()
        if self.command is not None and command_log["tau_cmd"]:  # the command stream the robot's interface receives
            log = SimpleNamespace(**{k: torch.stack(v) for k, v in command_log.items()})
            metrics["command"] = command_metrics(log, dt, self.command_limits)
            # what the motors got: the limiter's promise, |Δτ| ≤ ρ dt (the first sample has no predecessor)
            metrics["command"]["max_applied_torque_rate"] = (
                (log.tau_applied[1:] - log.tau_applied[:-1]).abs().reshape(-1, panda.n_dof).amax(0) / dt).tolist()
        cal = self.force_bias.duration_s if self.force_bias is not None and replay is None else 0.0
        step_us = sorted(v * 1e6 for v in step_s)
        pct = lambda q: step_us[min(len(step_us) - 1, int(q * len(step_us)))] if step_us else None  # noqa: E731
        return DoubleLoopResult(L, self.learned, metrics,
                                {"loop_s": wall, "solve_s": t_solve, "sim_s": n_steps * dt, "steps": n_steps,
                                 "steps_s": sum(step_s), "step_us": {"p50": pct(0.5), "p99": pct(0.99)},
                                 "calibration_sim_s": cal, "calibration_wall_s": self.calibration_wall_s if cal else 0.0,
                                 "engine": eng.name, "stopped_early": stopped})

    def _actuate(self, tau: torch.Tensor, qd_m: torch.Tensor, wrench: torch.Tensor | None = None):
        """The saturated torque (1, n) through the command path (if any, on the measured q̇) to the plant, under the
        TCP ``wrench``; then the estimate's link-side torque sensors read what the links got. Returns (plant state,
        sent, applied, rate_clipped), the last None without a command path."""
        sent, applied, clipped = self.command(tau, qd_m) if self.command is not None else (tau, tau, None)
        st = self.plant.step(applied, wrench)
        if self.force_estimate is not None:
            self.force_estimate.sense_torque(applied, self.plant.joint_losses())
        return st, sent, applied, clipped

    def _calibrate_force_bias(self) -> ForceBias:
        """Hold the TCP at the calibration poses with nothing touching and fit the estimate's bias
        (:mod:`torch_hri.hri.calibration`); the same inner loop, sensors and command path as :meth:`run`, which
        afterwards starts from home at rest with every part reset, as it always does."""
        panda, plant = self.panda, self.plant
        targets, windows = calibration_targets(self.cfg.sensing.calibration_offset, self.dt)
        st = plant.reset(panda.q_home[None].to(torch.float64), torch.zeros(1, panda.n_dof, dtype=torch.float64))
        self.controller.reset((1,))
        for part in (self.sensor, self.command):
            if part is not None:
                part.reset([1])
        self.force_estimate.reset()
        p_home, R_home = panda.fk(st.q)
        ik = CartesianReference(panda, self.cfg.ik, st.q.clone(), R_home)
        zero = torch.zeros(1, 3, dtype=torch.float64)
        F_log, x_log = [], []
        with torch.no_grad():
            for k in range(targets.shape[0]):
                q, qd = st.q, st.qd
                if self.sensor is not None:
                    q, qd, _ = self.sensor(q, qd, zero)
                F_hat = self.force_estimate(q, qd)
                F_log.append(F_hat[0])
                x_log.append(panda.fk(q)[0][0] - p_home[0])
                q_r, qd_r, qdd_r = ik.step(p_home + targets[k][None], zero, zero, self.dt)
                tau_cmd, diag = self.controller(q, qd, q_r, qd_r, qdd_r, F_hat)
                if not bool(diag.inside.all()):
                    raise RuntimeError(f"force-bias calibration, t = {k * self.dt:.3f} s: the tracking error left "
                                       f"the ABLF barrier; lower sensing.calibration_offset")
                st = self._actuate(self.saturation(tau_cmd)[0], qd)[0]
                self.controller.adapt(diag, self.dt)
        F_all, x_all = torch.stack(F_log), torch.stack(x_log)
        F_p = torch.stack([F_all[a:b].mean(0) for a, b in windows])
        x_p = torch.stack([x_all[a:b].mean(0) for a, b in windows])
        return fit_force_bias(x_p, F_p, targets.shape[0] * self.dt)

    def _log_step(self, writer, k: int, out, w: torch.Tensor) -> None:
        ms = int(round(k * self.dt * 1000))  # the TensorBoard step is the simulated time in ms
        dx = out.x - out.x_r
        for tag, v in (("inner/barrier_margin", out.margin[0]), ("inner/max_abs_z1", out.z1.abs().max()),
                       ("inner/nn_weight_norm", w.max()), ("inner/nn_out_max", out.nn_out.abs().max())):
            writer.add_scalar(tag, float(v), ms)
        for a, name in enumerate(AXES):
            writer.add_scalar(f"force/measured_{name}", float(out.F[0, a]), ms)
            writer.add_scalar(f"outer/u_{name}", float(out.u[0, a]), ms)
            writer.add_scalar(f"outer/x_minus_x_r_{name}", float(dx[0, a]), ms)

    def _learn(self, episodes: EpisodeRecorder, writer, on_learned) -> float:
        """Phase 2 on the recorded episodes; sets ``self.learned`` and returns the solve's wall time."""
        u, y = episodes.windows()  # (3, E, T, 1), (3, E, T, 3)
        t0 = time.perf_counter()
        self.learned = learn_interaction_law(u, y, self.cfg, callback=self._opfb_logger(writer))
        t_solve = time.perf_counter() - t0
        if on_learned is not None:
            on_learned(self.learned)
        return t_solve

    def _opfb_logger(self, writer, step0: int | None = None) -> Callable[[int, dict], None] | None:
        """Per-iteration TensorBoard scalars of the OPFB solve (``opfb/*``), or None without a writer.

        Iteration j is logged at step ``step0 + j``: ``step0`` (default: the end of the collect phase, where
        :meth:`run` solves, also when no learn phase follows) is the simulated time of the solve in ms, the
        unit of every other tag's step, so the solver's curve sits at the learn phase on the shared time
        axis, one step (1 ms) per iteration (VI logs every 5th; indirect has one point, j = 0).
        """
        if writer is None:
            return None
        if step0 is None:
            step0 = int(round(self.schedule.n_collect * self.dt * 1000))
        o = self.cfg.outer
        model = true_outer_model(self.cfg)
        maps = window_maps(model.A, model.B, model.C, o.N)
        g = torch.full((3,), resolved_gamma(o), dtype=torch.float64)

        def log(j: int, stats: dict) -> None:
            if j % 5:  # every 5th iteration: VI runs hundreds
                return
            # the learned impedance of this iterate: K recovered from P̄ (docs/paper_notes.md §1.6)
            imp = impedance_from_gain(recover_K(greedy_gain(stats["Pbar"], model.R, g, 1), maps)[0])
            step = step0 + j
            for a, name in enumerate(AXES):
                writer.add_scalar(f"opfb/dPbar_{name}", float(stats["dP"][a]), step)
                writer.add_scalar(f"opfb/bellman_residual_{name}", float(stats["residual"][a]), step)
                writer.add_scalar(f"opfb/p0_{name}", float(stats["Pbar"][a, 0, 0]), step)
                writer.add_scalar(f"opfb/rank_{name}", float(stats["rank"][a]), step)
                writer.add_scalar(f"opfb/damping_{name}", float(imp.damping[a]), step)
                writer.add_scalar(f"opfb/stiffness_{name}", float(imp.stiffness[a]), step)

        return log
