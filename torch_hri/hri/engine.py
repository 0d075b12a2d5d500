"""The engines that step the demo's double loop: eager Python objects, or one compiled module.

:meth:`DoubleLoop.run <torch_hri.hri.double_loop.DoubleLoop.run>` owns the schedule (phases, episodes, the
phase-2 solve, the law switch), the logs, the checks and MuJoCo; everything else of a 1 ms step (the world's
forces on the TCP, the sensors, the force estimate, the outer loop, eq. 5, the IK, the ABLF + RBF law, the
saturation, the command path and the adaptation) is one call of an engine's ``step``:

- :class:`EagerEngine`: the library's objects (:class:`~torch_hri.hri.scenario.DemoScenario`,
  :class:`~torch_hri.hri.admittance.OPFBAdmittance`, :class:`~torch_hri.hri.reference.CartesianReference`,
  the contract controller, ...) called one after the other: about 450 small tensor ops through Python,
  2–3 ms a step on one core. Every feature of the demo runs on it (any arm, the force-bias calibration).
- :class:`CompiledEngine`: the same step as one :class:`~torch_hri.deploy.engine.DemoStepModule` (the modules
  ``torch_hri.deploy`` exports, checked against these objects in the tests) compiled ahead of time by AOTInductor
  (or ``torch.compile``, :data:`COMPILED_BACKENDS`): the ops fused into a few C++ loops, one call a step, about
  thirteen times faster than eager. The Panda only; the compiled code is cached on disk (:func:`compile_cache_dir`). Before the run it is checked against its eager
  twin over the first :data:`CHECK_STEPS` steps of the closed loop (:meth:`DoubleLoop.engine_check
  <torch_hri.hri.double_loop.DoubleLoop.engine_check>`), within :data:`CHECK_TOL_Q` rad and
  :data:`CHECK_TOL_TAU` N·m.

Both return a :class:`StepOut`; a compiled run and an eager run of the same config agree to round-off (the
docs give the whole-demo numbers, ``scripts/engine_bench.py``).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import os
import sys
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import torch

from .reference import CartesianReference

if TYPE_CHECKING:
    from .double_loop import DoubleLoop

__all__ = ["ENGINES", "COMPILED_BACKENDS", "StepOut", "EagerEngine", "CompiledEngine", "compile_cache_dir", "compiled_engine_refusal",
           "default_engine", "select_engine", "CHECK_STEPS", "CHECK_TOL_Q", "CHECK_TOL_TAU"]

#: what ``--engine`` accepts
ENGINES = ("eager", "compiled")
#: how the compiled engine compiles its module: AOTInductor (``torch.export`` + ``aoti_compile_and_package``: one
#: C++ call a step, no Python between the kernels) or ``torch.compile`` (Dynamo + Inductor with its C++ wrapper);
#: ``$TORCH_HRI_COMPILED_BACKEND`` chooses, AOTInductor by default (the faster here: docs/engine.md)
COMPILED_BACKENDS = ("aoti", "torch.compile")
#: the Inductor options of both backends: the batch-1 matrix products (FK chains, Jacobians) decomposed into
#: pointwise code fused into the kernels, instead of ~40 calls into ATen's bmm a step
INDUCTOR_OPTIONS = {"post_grad_fusion_options": {"decompose_mm_pass": {}}}
#: the law's buffers in the step module: overwritten from the step's input, so neither key nor digest reads them
_LAW_BUFFERS = frozenset(f"loop.outer.policy.{n}" for n in ("L_u", "L_y"))


def _hash_tensor(h, t: torch.Tensor) -> None:
    """Feed ``t``'s values (bools as bytes) to the hash ``h``."""
    t = t.detach().cpu().contiguous()
    h.update(t.numpy().tobytes() if t.dtype != torch.bool else t.to(torch.uint8).numpy().tobytes())


def _torch_compiled(module):
    """``module`` under ``torch.compile`` as the ``torch.compile`` backend runs it (static shapes, one graph)."""
    return torch.compile(module, dynamic=False, fullgraph=True, options={"cpp_wrapper": True, **INDUCTOR_OPTIONS})
#: the compiled step is checked against eager over this many inner steps (100 ms at 1 kHz) ...
CHECK_STEPS = 100
#: ... within these bounds on the plant's joint angles [rad] and the applied torque [N·m]
CHECK_TOL_Q, CHECK_TOL_TAU = 1e-9, 1e-6


@dataclasses.dataclass
class StepOut:
    """What one step of an engine gives the loop (robot 0 of batch 1; tensors (1, ·)).

    F_true: the force the world puts on the TCP (to the plant); R_tcp (1, 3, 3): the TCP's orientation (the
    plant's lever arm for F_true); F_raw: the force as measured (wrist sensor or
    joint-torque estimate); F: what the outer loop and the controller use (F_raw less the calibrated bias, if
    any); x, xd: the true TCP position from home and velocity; y (1, 3, 3): this step's outer output
    [ẋ, x, s1] per axis (at an outer sample; the eager engine gives None between them); u (1, 3): the held interaction input; x_r, xd_r: the virtual reference before this
    step's integration; q_r (1, n); z1 (1, n), margin (1,), inside (1,) of the barrier; nn_out (1, n);
    tau_cmd, tau (saturated), tau_sent, tau_applied (1, n); rate_clipped (1, n) bool or None (no command
    path); ok () bool: q_r strictly inside the shrunk joint limits and z1 inside the barrier, or None (the loop
    checks q_r and inside itself: the eager engine)."""

    F_true: torch.Tensor
    R_tcp: torch.Tensor
    F_raw: torch.Tensor
    F: torch.Tensor
    x: torch.Tensor
    xd: torch.Tensor
    y: Optional[torch.Tensor]
    u: torch.Tensor
    x_r: torch.Tensor
    xd_r: torch.Tensor
    q_r: torch.Tensor
    z1: torch.Tensor
    margin: torch.Tensor
    inside: torch.Tensor
    nn_out: torch.Tensor
    tau_cmd: torch.Tensor
    tau: torch.Tensor
    tau_sent: torch.Tensor
    tau_applied: torch.Tensor
    rate_clipped: Optional[torch.Tensor]
    ok: Optional[torch.Tensor] = None


class EagerEngine:
    """The step of the module docstring on the loop's own objects (its admittance, IK, controller, sensors)."""

    name = "eager"

    def __init__(self, loop: "DoubleLoop") -> None:
        self.loop = loop

    def start(self, q0: torch.Tensor) -> None:
        """At t = 0 (the plant at q0 (1, n), at rest; the loop's parts reset by ``run``)."""
        lp = self.loop
        lp.admittance.reset_history()  # a run starts with empty windows (a second run on the same loop too)
        p_home, R_home = lp.panda.fk(q0)
        self.p_home = p_home
        self.ik = CartesianReference(lp.panda, lp.cfg.ik, q0, R_home)
        self.x_r = torch.zeros(1, 3, dtype=torch.float64)
        self.xd_r, self.xd_prev, self.u = torch.zeros_like(self.x_r), torch.zeros_like(self.x_r), torch.zeros_like(self.x_r)

    def set_law(self, L: torch.Tensor) -> None:
        """The law (3, 1, 4N − 1) from the next outer sample on."""
        self.loop.admittance.set_law(L)

    def new_episode(self) -> None:
        """A new episode: the admittance forgets its windows."""
        self.loop.admittance.reset_history()

    def _tcp(self, q: torch.Tensor, qd: torch.Tensor):
        """TCP position from home, linear velocity (1, 3) and orientation (1, 3, 3) at q, q̇."""
        p, R, J6 = self.loop.panda.fk_jacobian(q)
        return p - self.p_home, (J6[..., :3, :] @ qd[..., None])[..., 0], R

    def step(self, k: int, q: torch.Tensor, qd: torch.Tensor, s: torch.Tensor, explore: Optional[torch.Tensor],
             human: float = 1.0) -> StepOut:
        """Step k at the true plant state q, q̇ (1, n), exosystem s (1, 3, 2); ``explore`` (3,) at an outer
        sample (the exploration, zeros outside the collect phase), None between outer samples; ``human`` the
        factor on the human's force (:meth:`DemoScenario.forces <torch_hri.hri.scenario.DemoScenario.forces>`)."""
        lp = self.loop
        o, dt, adm = lp.cfg.outer, lp.dt, lp.admittance
        x, xd, R_tcp = self._tcp(q, qd)
        xdd = (xd - self.xd_prev) / dt  # the previous step's TCP acceleration (MuJoCo: q̇⁺ = q̇ + dt q̈)
        self.xd_prev = xd
        F_true, F_meas = lp.scenario.forces(x, xd, xdd, s, human)
        x_m, xd_m = x, xd  # the TCP as the controller measures it (y of outer.output = measured)
        if lp.sensor is not None:  # the controller's view; the world above acts on the true state
            q, qd, F_meas = lp.sensor(q, qd, F_meas)
            if o.output == "measured":
                x_m, xd_m, _ = self._tcp(q, qd)
        if lp.force_estimate is not None:  # force hook: the estimate replaces the wrist reading
            F_meas = lp.force_estimate(q, qd)
        F_raw = F_meas
        if lp.force_bias is not None:  # the calibrated bias at the measured TCP offset
            F_meas = lp.force_bias(F_meas, lp.panda.fk(q)[0] - self.p_home)
        y = None  # read at outer samples only (the compiled module returns it every step, branch-free)
        if explore is not None:  # outer sample: y_k, then u_k held for h (zero-order hold)
            y = torch.stack([self.xd_r, self.x_r, s[..., 0]] if o.output == "reference" else [xd_m, x_m, s[..., 0]],
                            -1)
            self.u = adm.outer_step(y, explore[None])
        x_r_k, xd_r_k = self.x_r, self.xd_r
        self.x_r, self.xd_r, xdd_r = adm.admittance.step(self.x_r, self.xd_r, F_meas, self.u, dt)
        q_r, qd_r, qdd_r = self.ik.step(self.p_home + x_r_k, xd_r_k, xdd_r, dt)
        tau_cmd, diag = lp.controller(q, qd, q_r, qd_r, qdd_r, F_meas)
        tau, _ = lp.saturation(tau_cmd)
        sent, applied, clipped = lp.command(tau, qd) if lp.command is not None else (tau, tau, None)
        lp.controller.adapt(diag, dt)
        return StepOut(F_true, R_tcp, F_raw, F_meas, x, xd, y, self.u, x_r_k, xd_r_k, q_r, diag.z1, diag.margin, diag.inside,
                       diag.nn_out, tau_cmd, tau, sent, applied, clipped)

    def after_plant(self, applied: torch.Tensor) -> None:
        """After MuJoCo's step with ``applied``: the estimate's link-side torque sensors read what the links got."""
        lp = self.loop
        if lp.force_estimate is not None:
            lp.force_estimate.sense_torque(applied, lp.plant.joint_losses())

    def weight_norm(self) -> torch.Tensor:
        """‖Ŵ‖ per joint of the loop's network (what the logs record)."""
        return self.loop.compensator.weight_norm()

    def finish(self) -> None:
        """After the run: nothing to hand back (the loop's objects are the state)."""


def compile_cache_dir() -> Path:
    """Where the compiled engine's code is cached: ``$TORCH_HRI_CACHE_DIR``, else ``$XDG_CACHE_HOME/torch-hri``,
    else ``~/.cache/torch-hri``; Inductor's cache is its ``inductor/`` folder (``TORCHINDUCTOR_CACHE_DIR``, unless
    the user set that)."""
    root = os.environ.get("TORCH_HRI_CACHE_DIR")
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = str(Path(xdg) / "torch-hri") if xdg else str(Path.home() / ".cache" / "torch-hri")
    return Path(root).expanduser()


def compiled_engine_refusal(loop: "DoubleLoop") -> Optional[str]:
    """Why the compiled engine cannot run this loop (one line), or None when it can."""
    from ..robots.panda import Panda

    cfg = loop.cfg
    if not isinstance(loop.panda, Panda) or loop.panda.n_dof != 7:
        return f"the compiled engine carries the Panda's model only; {type(loop.panda).__name__} runs eager"
    if cfg.sensing.estimates_force and cfg.sensing.bias_calibration:
        return "sensing.bias_calibration: the compiled step does not carry the calibration; it runs eager"
    return None


class CompiledEngine:
    """The step of the module docstring as one compiled :class:`~torch_hri.deploy.engine.DemoStepModule`.

    Args:
        loop: the :class:`DoubleLoop` (its config, nominal Panda, plant and scenario; check
            :func:`compiled_engine_refusal` first).
        compile: False keeps the module eager (the twin the check compares with, and tests).
        quiet: no message while compiling.
        backend: one of :data:`COMPILED_BACKENDS`; None: ``$TORCH_HRI_COMPILED_BACKEND``, else ``aoti``.

    With ``aoti`` the package is built once per module into ``compile_cache_dir()/aoti/`` (keyed by
    :meth:`_package_key`) and loaded with the module's *live* tensors as its constants (``user_managed``): the ones the
    step writes (its state, the network's weights, the law's buffers) and a few it reads. The compiled step reads and
    writes those in place, so :meth:`start`'s reset, the law and the network's weights are the module's as with the
    eager twin. Every other tensor (the gains, the parameters, the models' constants) was folded into the program's
    code at the build: :meth:`start` checks a digest of them and rebuilds when one was edited since.
    """

    name = "compiled"

    def __init__(self, loop: "DoubleLoop", compile: bool = True, quiet: bool = False,
                 backend: Optional[str] = None) -> None:
        what = "backend"
        if backend is None:
            backend, what = os.environ.get("TORCH_HRI_COMPILED_BACKEND", "").strip() or "aoti", "TORCH_HRI_COMPILED_BACKEND"
        if backend not in COMPILED_BACKENDS:
            raise ValueError(f"{what}: expected one of {', '.join(COMPILED_BACKENDS)}, got {backend!r}")
        why = compiled_engine_refusal(loop)
        if why is not None:
            raise ValueError(f"engine: {why}")
        from ..deploy.controller import DeployedDoubleLoop
        from ..deploy.engine import DemoStepModule
        from ..deploy.force_estimate import build_force_estimate_module
        from ..robots.panda_module import PandaModule
        from ..sim.sensing import command_path

        self.loop = loop
        cfg, plant = loop.cfg, loop.plant
        pm = PandaModule(loop.panda)
        sensor, command, _ = command_path(cfg.sensing, plant, 7)
        estimate = build_force_estimate_module(cfg.sensing, loop.panda, plant, pm)
        deployed = DeployedDoubleLoop(cfg, panda=pm, dt=loop.dt, sensor=sensor, command=command,
                                      force_estimate=estimate)
        self.module = DemoStepModule(deployed, cfg, loop.scenario.human.cfg.noise_std, loop.barrier.lower,
                                     loop.barrier.upper)
        self.eager_twin = copy.deepcopy(self.module)  # before any compile: the check's reference
        self.compile_s = 0.0
        self.compiled = compile
        self.backend = backend if compile else None
        self.quiet = quiet
        self.package: Optional[Path] = None  # the AOTInductor package used (aoti)
        self._warm = False  # compiled and called once: later torch.compile calls may skip Dynamo's guards (_call)
        self._live: set = set()  # the AOTInductor program's user-managed constants (names in the module)
        self._frozen: Optional[str] = None  # the digest of the tensors its code holds (_frozen_digest)
        self._fn = self.module
        self.cache = compile_cache_dir() / ("aoti" if backend == "aoti" else "inductor")
        if compile:
            cache = compile_cache_dir() / "inductor"
            os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(cache))
            if backend == "torch.compile":
                self.cache = Path(os.environ["TORCHINDUCTOR_CACHE_DIR"])
                self._fn = _torch_compiled(self.module)
        # the compiled step's inputs, one tensor each, filled in place: a guard of the compiled code fails (and
        # it recompiles) on another stride, or when two inputs are the same tensor object
        f64 = dict(dtype=torch.float64)
        self._in = {"q": torch.zeros(1, 7, **f64), "qd": torch.zeros(1, 7, **f64),
                    "k": torch.zeros((), dtype=torch.int64), "s": torch.zeros(1, 3, 2, **f64),
                    "e": torch.zeros(1, 3, **f64), "n": torch.zeros(1, 3, **f64),
                    "tau": torch.zeros(1, 7, **f64), "loss": torch.zeros(1, 7, **f64), "h": torch.ones((), **f64)}
        self._in["L_u"], self._in["L_y"] = self.module.law_inputs(loop.admittance.L)

    def __deepcopy__(self, memo) -> "CompiledEngine":
        """A copy with its own module and, once compiled, its own program on the copy's tensors (a plain deep copy
        would share the AOTInductor program, which writes the original's tensors)."""
        other = copy.copy(self)
        memo[id(self)] = other
        other.loop = memo.get(id(self.loop), self.loop)  # a copy of the loop (being made) or this one's
        other.module = copy.deepcopy(self.module, memo)
        other.eager_twin = copy.deepcopy(self.eager_twin, memo)
        other._in = {k: v.clone() for k, v in self._in.items()}
        if not self.compiled:
            other._fn = other.module
        elif self.backend == "aoti" and self.package is not None:
            other._fn = other._load_package(self.package)
        elif self.backend == "torch.compile":
            other._fn = _torch_compiled(other.module)
            other._warm, other.compile_s = False, 0.0
        return other

    def twin(self) -> "CompiledEngine":
        """An engine on the uncompiled twin of this module (same numbers up to the compiler's round-off)."""
        other = copy.copy(self)
        other.module = other._fn = copy.deepcopy(self.eager_twin)
        other._in = {k: v.clone() for k, v in self._in.items()}
        other.compiled = other._warm = False
        other.backend, other.package = None, None
        other.name = "compiled (eager twin)"
        return other

    def prepare(self) -> None:
        """Compile now (at the Panda's home, at rest), if not done yet: what :meth:`start` does on its first call.
        :func:`select_engine` calls it on its own, so that a failed compile is told apart from a failing run."""
        if self.compiled and self.compile_s == 0.0:
            with torch.no_grad():
                self.start(self.loop.panda.q_home[None].to(torch.float64))

    def start(self, q0: torch.Tensor) -> None:
        """At t = 0: compile on the first call (outside the timed loop), then every state of the module reset and the loop's current law loaded."""
        if self.compiled and self.compile_s == 0.0:  # compile now (the first call), outside the timed loop
            t0 = time.perf_counter()
            if self.backend == "aoti":
                self._fn = self._load_aoti(q0)
            else:
                if not self.quiet:
                    print(f"engine: compiling the double loop's step with torch.compile (cached in {self.cache}; "
                          f"the first time about a minute)", file=sys.stderr, flush=True)
                gen = self.loop.scenario.generator
                g_state = gen.get_state()  # the warm-up call draws the human's noise: the run must not lose it
                with torch.no_grad():
                    self._call(0, q0, torch.zeros_like(q0), torch.zeros(1, 3, 2, dtype=torch.float64), None)
                gen.set_state(g_state)
            self.compile_s = time.perf_counter() - t0
            self._warm = True
        elif self.backend == "aoti" and self._frozen_digest() != self._frozen:
            # a gain, a parameter or the network's fixed part edited since the build: the program's code holds the
            # old values, so it is built (or fetched from the cache) again for the module as it is now
            self._fn = self._load_aoti(q0)
        self.module.reset()
        self.set_law(self.loop.admittance.L)
        for name in ("tau", "loss"):
            self._in[name].zero_()

    def _inputs(self) -> tuple:
        x = self._in
        return (x["q"], x["qd"], x["k"], x["s"], x["e"], x["n"], x["tau"], x["loss"], x["h"], x["L_u"], x["L_y"])

    def _load_aoti(self, q0: torch.Tensor):
        """The module as an AOTInductor program: built into the cache unless there already (under a lock, into a
        temporary file renamed into place), loaded with the module's live tensors as its user-managed constants.
        A cached package that does not load (truncated, foreign) is removed and built again once. Raises on an
        export or compile failure (select_engine then runs eager)."""
        self.module.reset()
        self.module.set_law(self.loop.admittance.L)
        self._in["q"].copy_(q0)
        with warnings.catch_warnings():  # torch's own pytree deprecation notice inside export and the packager
            warnings.filterwarnings("ignore", message=r".*LeafSpec.*", category=FutureWarning)
            ep = torch.export.export(self.module, self._inputs())
            path = self.cache / f"step-{self._package_key(ep)}.pt2"
            for attempt in (0, 1):
                self._build_package(ep, path)
                try:
                    return self._load_package(path)
                except Exception:  # noqa: BLE001 (a damaged or foreign cache file: rebuild it once)
                    if attempt:
                        raise
                    path.unlink(missing_ok=True)

    def _state(self) -> dict:
        state = dict(self.module.named_parameters(remove_duplicate=False))
        state.update(self.module.named_buffers(remove_duplicate=False))
        return state

    def _package_key(self, ep) -> str:
        """The cache key: torch's version, the CPU's vector ISA and the C++ compiler the kernels are built for, the
        options, the exported graph's code, and every tensor's name, dtype, shape and value (Inductor folds the
        tensors the step only reads into the code). The law's buffers count by shape only: the step overwrites
        them from its input."""
        from torch._inductor import cpp_builder
        from torch._inductor.cpu_vec_isa import pick_vec_isa

        h = hashlib.sha256()
        cxx = cpp_builder.get_cpp_compiler()
        h.update(f"{torch.__version__}|{pick_vec_isa()}|{cxx}|{cpp_builder.get_compiler_version_info(cxx)}|"
                 f"{INDUCTOR_OPTIONS}|".encode())
        h.update(ep.graph_module.code.encode())
        tensors = dict(self._state())
        tensors.update({f"constant:{k}": v for k, v in ep.constants.items() if isinstance(v, torch.Tensor)})
        for name in sorted(tensors):
            t = tensors[name]
            h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
            if name not in _LAW_BUFFERS:
                _hash_tensor(h, t)
        return h.hexdigest()[:32]

    def _build_package(self, ep, path: Path) -> None:
        """Compile ``ep`` into ``path`` unless it is there; one process builds, others wait on the lock."""
        import fcntl
        import tempfile

        if path.is_file():
            return
        self.cache.mkdir(parents=True, exist_ok=True)
        with open(path.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if path.is_file():  # another process built it while this one waited
                return
            if not self.quiet:
                print(f"engine: compiling the double loop's step with AOTInductor into {path} (once; about two "
                      f"minutes on two cores)", file=sys.stderr, flush=True)
            fd, tmp = tempfile.mkstemp(dir=self.cache, prefix=f".{path.stem}.", suffix=".pt2")
            os.close(fd)
            try:
                torch._inductor.aoti_compile_and_package(ep, package_path=tmp, inductor_configs=INDUCTOR_OPTIONS)
                os.replace(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)

    def _load_package(self, path: Path):
        program = torch._inductor.aoti_load_package(str(path))
        state = self._state()
        fqns = program.get_constant_fqns()
        missing = [f for f in fqns if f not in state]
        if missing:
            raise RuntimeError(f"the AOTInductor program {path.name} wants constants the module lacks: {missing[:3]}")
        program.load_constants({f: state[f] for f in fqns}, check_full_update=True, user_managed=True)
        self.package = path
        # what the program folded into its code: a change to these tensors later would not reach it (start checks)
        self._live = set(fqns)
        self._frozen = self._frozen_digest()
        return program

    def _frozen_digest(self) -> str:
        """A digest of the tensors the program took as constants of its code (all but its live ones)."""
        h = hashlib.sha256()
        for name, t in sorted(self._state().items()):
            if name not in self._live and name not in _LAW_BUFFERS:
                h.update(name.encode())
                _hash_tensor(h, t)
        return h.hexdigest()

    def set_law(self, L: torch.Tensor) -> None:
        """The law (3, 1, 4N − 1) from the next outer sample on, in the module and in the loop's admittance."""
        self.loop.admittance.set_law(L)  # the loop's record of the law (checkpoint, replays)
        self.module.set_law(L)
        L_u, L_y = self.module.law_inputs(L)
        self._in["L_u"].copy_(L_u)
        self._in["L_y"].copy_(L_y)

    def new_episode(self) -> None:
        """Nothing: the module clears its windows at a segment boundary itself (from k)."""

    def _call(self, k: int, q, qd, s, explore, human: float = 1.0):
        scen, x = self.loop.scenario, self._in
        if scen.human.cfg.noise_std > 0:  # the draw DemoScenario.forces makes (SimulatedHuman.force)
            x["n"].copy_(torch.randn((1, 3), dtype=torch.float64, generator=scen.generator))
        if explore is None:
            x["e"].zero_()
        else:
            x["e"].copy_(explore[None])
        x["q"].copy_(q)
        x["qd"].copy_(qd)
        x["k"].fill_(k)
        x["s"].copy_(s)
        x["h"].fill_(human)
        if not self._warm or self.backend != "torch.compile":
            # the eager twin, the AOTInductor program, or torch.compile's first call (it compiles: no stance may
            # skip its guards)
            return self._fn(*self._inputs())
        # Dynamo's guards re-check every buffer and submodule of the module on each call (a fifth of the call).
        # Skipping them is sound only because nothing they guard changes after the first call: the inputs are
        # the same preallocated tensors every step, the state tensors are written in place, no Python attribute
        # of the module is ever reassigned, and the grad mode is the loop's (no_grad). With one compiled graph
        # the stance runs it without any check, so a change to any of those would go unnoticed: do not make
        # one. The first-100-steps check runs through this same path.
        with torch.compiler.set_stance("default", skip_guard_eval_unsafe=True):
            return self._fn(*self._inputs())

    def step(self, k: int, q: torch.Tensor, qd: torch.Tensor, s: torch.Tensor, explore: Optional[torch.Tensor],
             human: float = 1.0) -> StepOut:
        """Step k (:meth:`EagerEngine.step`'s arguments) through the compiled module."""
        (F_true, x, xd, R, applied, sent, clipped, tau, tau_cmd, F, y, u, x_r, xd_r, q_r, z1, margin, inside, nn_out,
         _, ok) = self._call(k, q, qd, s, explore, human)
        return StepOut(F_true, R, F, F, x, xd, y, u, x_r, xd_r, q_r, z1, margin, inside, nn_out, tau_cmd, tau, sent,
                       applied, clipped if self.loop.command is not None else None, ok)

    def after_plant(self, applied: torch.Tensor) -> None:
        """Keep the applied torque and the plant's losses for the estimate's reading at the next step."""
        self._in["tau"].copy_(applied)
        if self.module.loop.force_estimate is not None:
            self._in["loss"].copy_(self.loop.plant.joint_losses())

    def _compensator(self):
        return self.module.loop._compensators

    def weight_norm(self) -> torch.Tensor:
        """‖Ŵ‖ per joint of the module's network (what the logs record)."""
        return self._compensator().weight_norm()

    def finish(self) -> None:
        """Hand the network's weights back to the loop's compensator (its checkpoint and replays read them)."""
        src, dst = self._compensator(), self.loop.compensator
        for name in ("W", "W_f"):
            if getattr(dst, name, None) is not None and getattr(src, name, None) is not None:
                setattr(dst, name, getattr(src, name).detach().clone())


def default_engine() -> str:
    """The default of ``--engine``: ``$TORCH_HRI_ENGINE`` when it names one of :data:`ENGINES`, else ``compiled``."""
    name = os.environ.get("TORCH_HRI_ENGINE", "").strip()
    return name if name in ENGINES else "compiled"


def select_engine(loop: "DoubleLoop", name: str, quiet: bool = False) -> dict:
    """Put engine ``name`` on ``loop`` and, for ``compiled``, compile it and check it against its eager twin over the
    first :data:`CHECK_STEPS` steps (:meth:`DoubleLoop.engine_check`); a compiled step that fails the check is not
    used: the loop runs eager and the record says why. Prints one line per event unless ``quiet``. Returns what
    result.json keeps under ``engine``: ``{"requested", "used", "note", "compile_s", "cache_dir", "check", "backend",
    "package"}`` (backend: one of :data:`COMPILED_BACKENDS`; package: the AOTInductor package's file name in
    cache_dir)."""
    say = (lambda line: None) if quiet else (lambda line: print(line, file=sys.stderr, flush=True))  # noqa: E731
    note = loop.use_engine(name, quiet=quiet)
    if note is not None:
        say(f"engine: {note}")
    rec = {"requested": name, "used": loop.engine.name, "note": note, "compile_s": None, "cache_dir": None,
           "check": None, "backend": None, "package": None}
    if isinstance(loop.engine, CompiledEngine):
        eng = loop.engine
        try:
            eng.prepare()
        except Exception as e:  # noqa: BLE001 (no C++ toolchain, a compiler error: the run goes on eager)
            loop.use_engine("eager")
            why = f"the compile failed ({type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''}); the run is eager"
            say(f"engine: {why}")
            rec.update(used="eager", note=why)
            return rec
        check = loop.engine_check()  # a run that fails here fails eager too: its error is the run's
        rec.update(compile_s=eng.compile_s, cache_dir=str(eng.cache), check=check, backend=eng.backend,
                   package=None if eng.package is None else eng.package.name)
        verdict = "ok" if check["ok"] else "FAILED"
        say(f"engine: compiled ({eng.backend}) in {eng.compile_s:.1f} s; against eager over the first {check['steps']} steps: max |Δq| "
            f"{check['max_abs_dq']:.2g} rad, max |Δτ| {check['max_abs_dtau']:.2g} N·m ({verdict}; bounds "
            f"{CHECK_TOL_Q:g} rad, {CHECK_TOL_TAU:g} N·m)")
        if not check["ok"]:
            loop.use_engine("eager")
            rec.update(used="eager", note="the compiled step failed its check against eager; the run is eager")
            say("engine: the compiled step failed its check against eager; running eager")
    return rec
