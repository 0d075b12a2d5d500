"""The Table II comparison engine for any arm: PD vs PID vs adaptive NN vs ABLF + NN (and any
registered controller) on a perturbed MuJoCo plant.

``torch-hri panda tracking`` (:mod:`torch_hri.experiments.panda_tracking`) runs it on the closed-form
Panda, ``torch-hri tracking --robot FILE`` (:mod:`torch_hri.experiments.tracking`) on any arm's file.

The task (torch_hri.tasks.circle): a TCP circle of ``task.radius`` (0.1 m on the Panda; null: placed
and sized from the model, torch_hri.tasks.placement), period 5 s, in the y–z plane through the home
TCP, turned into joint references by an IK that keeps q_r ``task.limit_margin`` inside the limits, with the paper's disturbance
f(t) = [sin t + 1, cos t + 0.5, 0] N acting on the TCP (and measured exactly by the controllers that
use it). The plant is the arm's MuJoCo file with ±20 % link masses/inertias, extra joint damping and
Coulomb friction (seeded); every controller gets the nominal gravity compensation the real robot
adds in torque mode and the same torque limits (87/12 N·m on the Panda, applied by the plant).

Writes ``DIR/result.json`` ({"controllers": {name: metrics}}, the metrics defined in
torch_hri.sim.closed_loop), ``DIR/config.yaml``, PNGs like the paper's Figs 9–13 and TensorBoard
logs under ``DIR/tb``. ``result["collisions"]`` lists the contacts between the arm's bodies at home and
along the task (:func:`check_collisions`); ``sim.collisions: false`` switches contacts off in the plant.

A controller that fails (it raises, e.g. refusing a measured error outside its barrier, returns a
non-finite torque, or the plant diverges under it: :class:`ControllerFailed`) stops only itself: its
entry is ``{"failed": true, "error", "cause", "error_type", "t_failed_s", "wall_time_s"}`` in place of the
metrics (every successful entry has ``"failed": false``), ``result["failed"]`` lists the dotted paths
of the failed entries (``"controllers.ablf_nn"``, ``"other_settings.controllers.ablf_nn"``,
``"ablations.ablf_no_nn"``), the other controllers run and are reported as usual, and
:func:`run_experiment` returns :data:`torch_hri.cli.EXIT_PARTIAL` (3) instead of 0.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from pathlib import Path
from typing import Optional, Sequence

import torch
import yaml

from torch_hri.cli import EXIT_PARTIAL, print_warnings
from torch_hri.inner.baselines import FRANKA_D, FRANKA_K
from torch_hri.config import OutputSection, to_dict
from torch_hri.inner import AsymmetricBarrier
from torch_hri.inner.builtin_controllers import make_barrier
from torch_hri.inner.registry import (ControllerContext, build_controller, check_controller, load_plugins,
                                      options_field, plugins_field, resolve_controllers)
from torch_hri.runs import prepare_run_dir, provenance
from torch_hri.io import atomic_write_json, atomic_write_text
from torch_hri.robots.panda import Panda
from torch_hri.robots.perturb import PlantSection
from torch_hri.sim import MujocoPlant
from torch_hri.sim.contacts import contacts_at, set_contacts
from torch_hri.sim.disturbance import LinkDisturbance, LinkDisturbanceSection
from torch_hri.sim.sensing import COMMAND_METRIC_DEFINITIONS, SensingSection, command_metrics, command_path
from torch_hri.tasks import CircleTask, CircleTaskConfig, JointReference, paper_disturbance, run_tracking, tracking_metrics
from torch_hri.tasks.placement import place_circle
from torch_hri.experiments.plotting import pyplot, save_figure
from torch_hri.validation import check_seed

#: the default comparison (any registered name may be listed: torch_hri.inner.registry)
CONTROLLERS = ("pd", "pid", "adaptive_nn", "ablf_nn")

#: rad between the IK's range for q_r and the barrier's margined limits (task.limit_margin derived = the larger
#: ablf.bound_margin + this): q_r may touch the IK's range, the barrier of eq. 39 must stay non-empty there
LIMIT_CLEARANCE = 0.02

#: a joint this far [rad] outside its range ends the controller's run as diverged: the plant's limit
#: constraint lets a loaded joint past its limit by far less, so only a blown-up simulation gets there
LIMIT_EXCESS_DIVERGED = 0.5


class ControllerFailed(RuntimeError):
    """One controller's run stopped before ``sim.t_final``: the controller raised (e.g. it refused a
    measured error outside its barrier, or its network weights became non-finite), it returned a
    non-finite torque, or the plant diverged under it (:class:`~torch_hri.sim.SimulationDiverged`).

    Attributes: ``name`` the controller; ``cause`` the one-line message of the original error
    (chained as ``__cause__``); ``error_type`` its class name; ``t_failed_s`` the simulated time
    t_k = k·dt of the step that failed (k steps had completed); ``wall_time_s`` the seconds it ran.
    """

    def __init__(self, name: str, cause: str, error_type: str, t_failed_s: float, wall_time_s: float):
        super().__init__(f"controller '{name}' failed at t = {t_failed_s:.4f} s: {cause}")
        self.name, self.cause, self.error_type = name, cause, error_type
        self.t_failed_s, self.wall_time_s = t_failed_s, wall_time_s

    def record(self) -> dict:
        """The controller's result.json entry: ``{"failed": true, "error" (one line "ErrorType: cause"), "cause",
        "error_type", "t_failed_s", "wall_time_s"}``."""
        return {"failed": True, "error": f"{self.error_type}: {self.cause}", "cause": self.cause,
                "error_type": self.error_type, "t_failed_s": self.t_failed_s, "wall_time_s": self.wall_time_s}

# ------------------------------------------------------------------------------------------ config


@dataclasses.dataclass
class SimConfig(PlantSection):
    """``sim:`` the perturbed plant (keys of :class:`PlantSection`) and the run's horizon and start."""

    t_final: float = 5.0  # s (one period of the circle)
    z1_0: Optional[list[float]] = None  # initial error q(0) − q_r(0) per joint [rad] (null: zeros)
    start_on_reference_velocity: bool = True  # q̇(0) = q̇_r(0); false: start at rest
    disturbance_scale: float = 1.0  # multiplies the paper's f(t)
    # simulate the contacts of the arm's own geoms (false: MuJoCo's mjDSBL_CONTACT on the plant; --no-collisions);
    # either way result.json lists the contacts at home and along the task (torch_hri.sim.contacts)
    collisions: bool = True
    # a force/torque pulse on one link that no sensor measures (torch_hri.sim.disturbance); body null: none
    link_disturbance: LinkDisturbanceSection = dataclasses.field(default_factory=LinkDisturbanceSection)


@dataclasses.dataclass
class PDConfig:
    """franka_ros joint-impedance example gains (the PD baseline of every Panda comparison)."""

    K: Optional[list[float]] = dataclasses.field(default_factory=lambda: list(FRANKA_K))  # N·m/rad; null: from the model
    D: Optional[list[float]] = dataclasses.field(default_factory=lambda: list(FRANKA_D))  # N·m·s/rad; null: from the model


@dataclasses.dataclass
class PIDConfig:
    # K_I = 10 K: best of the sweep K_I = κ K, κ ∈ {2, …, 18} (docs/panda.md)
    K_I: Optional[list[float]] = dataclasses.field(default_factory=lambda: [10.0 * k for k in FRANKA_K])
    i_max: float = 0.05  # rad·s clamp on |∫z1|


@dataclasses.dataclass
class NNConfig:
    """Per-joint RBF networks on [q_i, q̇_i, α_i, α̇_i] (16 corner nodes each, Γ_i = gamma·I_16)."""

    layout: str = "per_joint"  # per_joint (one network per joint) or single
    centres: str = "corners"  # corners of [−1, 1]^4 or grid
    grid_points: int = 3  # points per input of centres = grid
    variance: float = 1.5  # width of the Gaussian nodes
    gamma: float = 200.0  # adaptation gain Γ_i = gamma·I (eq. 48)
    sigma: float = 0.02  # leakage σ of eq. 48
    leakage: str = "e"  # e (e-modification), sigma (σ-modification) or none
    normalise: bool = True  # centres in [−1, 1] after scaling each input by its operating range
    # floors of the per-signal scales (q, q̇, α, α̇): a joint that hardly moves must not blow up its inputs
    scale_floor: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.1, 0.1, 0.5])
    adaptation: str = "standard"  # standard or low_frequency (torch_hri.inner.rbf): κ = lf_gain, λ = lf_bandwidth
    lf_gain: float = 1.0  # κ of the low-frequency law
    lf_bandwidth: float = 2.0  # rad/s, λ of the low-frequency law


#: ablf.gain_schedule modes (ABLFConfig)
GAIN_SCHEDULES = ("paper", "home")


@dataclasses.dataclass
class ABLFConfig:
    # per-joint gains; null: derived from the robot model at the control period (torch_hri.inner.defaults)
    k_i: Optional[list[float]] = None
    K2: Optional[list[float]] = None  # N·m·s/rad, gain on z2 (eq. 46); null: derived
    # bounds = "constant" only (an error with "joint_limits"): k_a, k_b [rad] per joint, e.g. the paper's Sec. 5
    # [1.2, 1.2, 1.5, 2.0, 2.0, 2.0, 1.8] / [2.0, 2.0, 2.0, 3.0, 2.0, 2.6, 1.5] (k_a printed negative,
    # docs/paper_notes.md); null: the distance from the reference to the margined joint limits
    k_a: Optional[list[float]] = None  # rad, lower bound of z1 for bounds = "constant"; null: from the joint limits
    k_b: Optional[list[float]] = None  # rad, upper bound of z1, see k_a
    # "joint_limits": eq. 39 time-varying k_a = q_r − (q_min + margin), k_b = (q_max − margin) − q_r;
    # "constant": the k_a, k_b above, each shrunk so that q_r ± bound stays inside the limits along the task
    bounds: str = "joint_limits"
    bound_margin: float = 0.05  # rad kept between the barrier and the joint limits
    # a continuous joint (a hinge without a range) has no limits for eq. 39: its barrier keeps the constant bound
    # -continuous_bound < z1 < continuous_bound around the reference (null: derived, torch_hri.inner.defaults)
    continuous_bound: Optional[float] = None  # rad, constant barrier bound of a joint without limits; null: derived
    # bounded virtual control |α − q̇_r| <= t_max [rad/s] (scalar or per joint; null: eq. 35 unbounded) and
    # no adaptation while |z2| > freeze_above [rad/s] (null: always), torch_hri.inner.bounded_ablf
    t_max: Optional[float | list[float]] = None  # rad/s
    freeze_above: Optional[float] = None  # rad/s: no adaptation while |z2| > freeze_above; null: always
    pinv: str = "damped"  # damped ((z2ᵀ)⁺ = z2/(‖z2‖² + ε²)), exact or substitute
    eps: float = 1e-3  # ε of the damped (z2ᵀ)⁺
    # "paper": k_i constant (eq. 35 as printed), so the linear gain k_i k_a k_b follows eq. 39's bounds along the
    # task; "home": the linear gain held at its value at home, k_i(t) = k_i k_a(q_h) k_b(q_h) / (k_a(t) k_b(t))
    # (torch_hri.inner.controllers.virtual_control): the gain the stability check and the comparator were given
    gain_schedule: str = "paper"


@dataclasses.dataclass
class AdaptiveNNConfig:
    # per-joint gains; null: derived from the robot model at the control period (torch_hri.inner.defaults)
    k: Optional[list[float]] = None
    K2: Optional[list[float]] = None  # N·m·s/rad; null: derived


@dataclasses.dataclass
class LearnedSettings:
    """One set of learned-controller settings (the paper's Sec. 5 or our tuned ones)."""

    ablf: ABLFConfig = dataclasses.field(default_factory=ABLFConfig)
    adaptive_nn: AdaptiveNNConfig = dataclasses.field(default_factory=AdaptiveNNConfig)
    nn: NNConfig = dataclasses.field(default_factory=NNConfig)


@dataclasses.dataclass
class OutputConfig(OutputSection):
    """``output:`` the shared keys and ``tb_every``."""

    tb_every: int = 10  # steps between TensorBoard points


@dataclasses.dataclass
class PandaTrackingConfig:
    settings: str = "tuned"  # which LearnedSettings drive adaptive_nn / ablf_nn: "tuned" or "paper"
    also_run_other_settings: bool = True  # report the other settings under "other_settings"
    ablations: bool = True  # also run ablf_nn without its network ("ablf_no_nn"), reported under "ablations"
    controllers: list[str] = dataclasses.field(default_factory=lambda: list(CONTROLLERS))  # registered names, run in order
    controller_options: dict = options_field()  # {name: {key: value}} (torch_hri.inner.registry)
    plugins: list[str] = plugins_field()  # plugin files defining controllers (--plugin FILE.py)
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    task: CircleTaskConfig = dataclasses.field(default_factory=CircleTaskConfig)
    pd: PDConfig = dataclasses.field(default_factory=PDConfig)
    pid: PIDConfig = dataclasses.field(default_factory=PIDConfig)
    paper: LearnedSettings = dataclasses.field(default_factory=LearnedSettings)
    tuned: LearnedSettings = dataclasses.field(default_factory=LearnedSettings)
    sensing: SensingSection = dataclasses.field(default_factory=SensingSection)
    output: OutputConfig = dataclasses.field(default_factory=OutputConfig)

    def validate(self) -> None:
        """Raise ValueError for settings other than "tuned"/"paper", an unknown controller, ``sim.t_final`` <= 0,
        a bad ``ablf.bounds`` / negative ``ablf.bound_margin`` in either
        settings block (called by :func:`main`)."""
        if self.settings not in ("tuned", "paper"):
            raise ValueError(f"settings: expected 'tuned' or 'paper', got {self.settings!r}")
        load_plugins(self.plugins)
        resolve_controllers(self.controllers, "arm", self.controller_options)
        if not (math.isfinite(self.sim.t_final) and self.sim.t_final > 0):
            raise ValueError(f"sim.t_final: must be a finite time > 0, got {self.sim.t_final}")
        check_seed("sim.seed", self.sim.seed)
        r, lm = self.task.radius, self.task.limit_margin
        if r is not None and not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
            raise ValueError(f"task.radius: must be a finite radius > 0 m (or null: sized from the model), got {r!r}")
        if lm is not None and not (isinstance(lm, (int, float)) and math.isfinite(lm) and lm >= 0):
            raise ValueError(f"task.limit_margin: must be a finite margin >= 0 rad (or null: derived), got {lm!r}")
        self.sensing.validate()
        self.sim.link_disturbance.validate()
        for name in ("paper", "tuned"):
            s = getattr(self, name)
            if s.ablf.bounds not in ("joint_limits", "constant"):
                raise ValueError(f"{name}.ablf.bounds: expected 'joint_limits' or 'constant', got {s.ablf.bounds!r}")
            if s.ablf.gain_schedule not in GAIN_SCHEDULES:
                raise ValueError(f"{name}.ablf.gain_schedule: expected one of {list(GAIN_SCHEDULES)}, got "
                                 f"{s.ablf.gain_schedule!r}")
            if not s.ablf.bound_margin >= 0:
                raise ValueError(f"{name}.ablf.bound_margin: must be >= 0, got {s.ablf.bound_margin}")
            cb = s.ablf.continuous_bound
            if cb is not None and not (isinstance(cb, (int, float)) and math.isfinite(cb) and cb > 0):
                raise ValueError(f"{name}.ablf.continuous_bound: must be a finite bound > 0 rad (or null: derived), "
                                 f"got {cb!r}")
            if s.ablf.freeze_above is not None and s.ablf.t_max is None:
                raise ValueError(f"{name}.ablf.freeze_above: unused without {name}.ablf.t_max (the adaptation gate "
                                 f"belongs to the bounded virtual control); set {name}.ablf.t_max or remove it")
            if s.ablf.bounds == "joint_limits" and (s.ablf.k_a is not None or s.ablf.k_b is not None):
                raise ValueError(f"{name}.ablf.k_a, {name}.ablf.k_b: unused with {name}.ablf.bounds = joint_limits "
                                 f"(the bounds of eq. 39 come from the joint limits); remove them (null) or set "
                                 f"{name}.ablf.bounds: constant")


# ------------------------------------------------------------------------------------------ building


#: every per-joint key of the config: null means "derive from the robot model" (torch_hri.inner.defaults)
PER_JOINT_KEYS = ("sim.z1_0", "pd.K", "pd.D", "pid.K_I", "{s}.ablf.k_i", "{s}.ablf.K2", "{s}.ablf.k_a", "{s}.ablf.k_b",
                  "{s}.adaptive_nn.k", "{s}.adaptive_nn.K2")


def robot_agnostic_config() -> PandaTrackingConfig:
    """The default config for an arm we know nothing about: the shipped ``configs/panda_tracking.yaml``
    (its horizon, task, sensing, network and adaptation settings) with every per-joint value null,
    i.e. derived from the model by :func:`resolve_config` (gains, ``sim.z1_0``) or by the sensing
    section (``sensing.torque_limit``, ``sensing.velocity_limit``: the model's limits)."""
    from torch_hri.config import load_config
    from torch_hri.resources import config_path

    cfg = load_config(PandaTrackingConfig, config_path("panda_tracking.yaml"))
    for key in PER_JOINT_KEYS + ("sensing.torque_limit", "sensing.velocity_limit"):
        for block in (("paper", "tuned") if "{s}" in key else ("",)):
            *path, leaf = key.format(s=block).split(".")
            obj = cfg
            for part in path:
                obj = getattr(obj, part)
            setattr(obj, leaf, None)
    cfg.task.radius = None  # the circle placed and sized from the model (torch_hri.tasks.placement)
    # no bounded virtual control: the Panda's 1 rad/s (for saturating starts far from q_r) is not idle on an arm
    # whose tracking error reaches t_max / g (g = k_i k_a k_b ~ 50-200 1/s: 5-20 mrad), and the comparator has no
    # such bound; on MuJoCo Menagerie's UR5e it made ablf_nn 3.0x less accurate than adaptive_nn (2.20e-2 against
    # 7.41e-3 rad), unbounded the two agree (7.39e-3). The runs start on the reference (sim.z1_0 = 0). The
    # adaptation gate belongs to the bounded law, so it goes with it.
    cfg.tuned.ablf.t_max = None
    cfg.tuned.ablf.freeze_above = None
    return cfg


def resolve_config(cfg: PandaTrackingConfig, robot, dt: float) -> tuple[PandaTrackingConfig, dict]:
    """A copy of ``cfg`` with every null per-joint value replaced by its model-derived default
    (:func:`torch_hri.inner.defaults.derive_gains` at the control period ``dt``), and a record of what
    was derived (``{key: values}``). The two learned laws of each settings block share their linearised gains
    near z1 = 0: one K2 and one stiffness, ``ablf.K2`` · ``ablf.k_i`` · k_a k_b at home (the eq. 39 bounds,
    :func:`~torch_hri.inner.defaults.home_bounds`) = 1 + ``adaptive_nn.K2`` · ``adaptive_nn.k`` (the comparator's
    −z1 term is the 1); where one of a pair is set and the other null, the null one follows the set one, and
    where both are null both come from :func:`~torch_hri.inner.defaults.z1_gain` and
    :func:`~torch_hri.inner.defaults.comparator_gain`. Explicit values must have ``robot.n_dof`` entries. Every
    controller's gains are then checked on the arm's own linearised loop (:func:`check_gain_stability`):
    derived gains that fail are scaled down (the record holds the values used), explicit ones only
    reported; ``derived["stability"]`` is that check's record.

    Raises:
        ValueError: a per-joint list of the wrong length (naming the key).
    """
    from torch_hri.inner.defaults import derive_continuous_bound, derive_gains, home_bounds

    cfg = copy.deepcopy(cfg)
    n = robot.n_dof
    g = None
    derived: dict = {}

    def fill(obj, leaf: str, key: str, value, note: str | None = None) -> None:
        cur = getattr(obj, leaf)
        if cur is None:
            vals = [float(v) for v in (value() if callable(value) else value)]
            setattr(obj, leaf, vals)
            derived[key] = note or [float(f"{v:.6g}") for v in vals]
        elif len(cur) != n:
            raise ValueError(f"{key}: expected {n} values (one per joint of the robot), got {len(cur)}")

    def follow(src, src_leaf: str, src_key: str, dst, dst_leaf: str, dst_key: str, convert) -> None:
        # a null gain of the matched pair takes convert(the other's explicit value)
        if getattr(src, src_leaf) is not None and getattr(dst, dst_leaf) is None:
            fill(src, src_leaf, src_key, [])  # only checks the explicit list's length
            fill(dst, dst_leaf, dst_key, convert(getattr(src, src_leaf)))

    def gains(margin: float, cb: float | None = None):
        nonlocal g
        if g is None or g[0] != (margin, cb):
            g = ((margin, cb), derive_gains(robot, dt, bound_margin=margin, continuous_bound=cb))
        return g[1]

    # a continuous joint (±inf limits) gets a constant barrier bound: derived per settings block when null
    continuous = bool((~(torch.isfinite(robot.q_min) & torch.isfinite(robot.q_max))).any())
    for name in ("tuned", "paper"):
        ab = getattr(cfg, name).ablf
        if continuous and ab.continuous_bound is None:
            ab.continuous_bound = derive_continuous_bound(robot, ab.bound_margin)
            derived[f"{name}.ablf.continuous_bound"] = float(f"{ab.continuous_bound:.6g}")
    fill(cfg.sim, "z1_0", "sim.z1_0", [0.0] * n)
    if cfg.task.limit_margin is None:  # q_r kept clear of the barrier margins of both settings blocks
        cfg.task.limit_margin = max(cfg.tuned.ablf.bound_margin, cfg.paper.ablf.bound_margin) + LIMIT_CLEARANCE
        derived["task.limit_margin"] = float(f"{cfg.task.limit_margin:.6g}")
    if cfg.task.radius is None:  # the circle placed and sized from the model (torch_hri.tasks.placement)
        placement = place_circle(robot, cfg.task)
        cfg.task.radius = placement.radius
        derived["task.radius"] = float(f"{placement.radius:.6g}")
        derived["task.placement"] = placement.describe()
    m0, c0 = cfg.tuned.ablf.bound_margin, cfg.tuned.ablf.continuous_bound
    fill(cfg.pd, "K", "pd.K", lambda: gains(m0, c0).K.tolist())
    fill(cfg.pd, "D", "pd.D", lambda: gains(m0, c0).D.tolist())
    fill(cfg.pid, "K_I", "pid.K_I", lambda: gains(m0, c0).K_I.tolist())
    for name in ("paper", "tuned"):
        st = getattr(cfg, name)
        ab, an = st.ablf, st.adaptive_nn
        mg, cg = ab.bound_margin, ab.continuous_bound
        # the two learned laws share their gains near z1 = 0 (torch_hri.inner.defaults): the ABLF's k_i k_a k_b at
        # home = the comparator's k, the same K2; a null one of a pair follows the other's explicit value
        ka, kb = home_bounds(robot, mg, cg)
        kakb = (ka * kb).tolist()
        ki, k, K2a, K2n = (f"{name}.ablf.k_i", f"{name}.adaptive_nn.k", f"{name}.ablf.K2", f"{name}.adaptive_nn.K2")
        follow(ab, "K2", K2a, an, "K2", K2n, list)
        follow(an, "K2", K2n, ab, "K2", K2a, list)
        fill(ab, "K2", f"{name}.ablf.K2", lambda: gains(mg, cg).K2.tolist())
        fill(an, "K2", f"{name}.adaptive_nn.K2", lambda: gains(mg, cg).K2.tolist())
        # the same linearised stiffness: K2a k_i k_a k_b = 1 + K2n k (the comparator's −z1 term is the 1), with
        # comparator_gain's floor k >= g/2
        to_k = lambda v: [max((a * x * p - 1.0) / b, 0.5 * x * p)  # noqa: E731
                          for x, p, a, b in zip(v, kakb, ab.K2, an.K2)]
        follow(ab, "k_i", ki, an, "k", k, to_k)
        follow(an, "k", k, ab, "k_i", ki, lambda v: [(1.0 + b * x) / (a * p)
                                                      for x, p, a, b in zip(v, kakb, ab.K2, an.K2)])
        fill(ab, "k_i", f"{name}.ablf.k_i", lambda: gains(mg, cg).k_i.tolist())
        # both were null: the comparator's k from the derived k_i and the K2s resolved above (an explicit K2 included)
        follow(ab, "k_i", ki, an, "k", k, to_k)
        if ab.bounds == "constant":  # with joint-limit bounds k_a, k_b stay null: they are not used
            limits = "the distance from the reference to the margined joint limits along the task"
            fill(ab, "k_a", f"{name}.ablf.k_a", [math.inf] * n, limits)
            fill(ab, "k_b", f"{name}.ablf.k_b", [math.inf] * n, limits)
        fill(an, "k", f"{name}.adaptive_nn.k", lambda: gains(mg, cg).k.tolist())
    derived["stability"] = check_gain_stability(cfg, robot, dt, derived)
    return cfg, derived


#: the config keys of each controller the stability check covers (torch_hri.inner.stability)
_STABILITY_KEYS = {"pd": {"K": "pd.K", "D": "pd.D"}, "pid": {"K": "pd.K", "D": "pd.D", "K_I": "pid.K_I"},
                   "ablf": {"k_i": "{s}.ablf.k_i", "K2": "{s}.ablf.K2"},
                   "adaptive_nn": {"k": "{s}.adaptive_nn.k", "K2": "{s}.adaptive_nn.K2"}}


def check_gain_stability(cfg: PandaTrackingConfig, robot, dt: float, derived: dict) -> dict:
    """Check the gains of a resolved ``cfg`` on ``robot``'s own linearised closed loop at home and scale the
    derived ones that fail (:func:`torch_hri.inner.stability.stable_gains`), in place: ``cfg``'s values and
    ``derived``'s record of them. A controller with a config-set key (a key not in ``derived``; for pid:
    ``pid.K_I``) is only checked. The ABLF and the adaptive NN of a settings block are slowed together (one
    scale, the smaller: their matched gains near z1 = 0 stay matched; ``tied`` in their records). The
    loop's lag is ``cfg.sensing``'s: the one-sample command delay and the torque low-pass when on (none
    when sensing is off); the ABLF is linearised about the eq. 39 bounds at home (with ``bounds:
    constant`` the joint-limit distances, which the constant bounds never exceed).

    Returns the result.json record ``{"rho_max", "mass_margin", "loop": {...}, "controllers": {name:
    {rho, rho_light, rho_rule, scale, rho_after, rho_light_after, passed, explicit, tied}}}``, names ``pd``,
    ``pid``, ``tuned.ablf``, ``tuned.adaptive_nn``, ``paper.ablf``, ``paper.adaptive_nn``.
    """
    from torch_hri.inner.defaults import home_bounds
    from torch_hri.inner.stability import MASS_MARGIN, rho_max_for, stable_gains

    sens = cfg.sensing
    delay = 1 if sens.enabled and sens.command_delay else 0
    cutoff = sens.torque_cutoff_hz if sens.enabled else None
    loop = {"dt_s": dt, "delay_steps": delay, "torque_cutoff_hz": cutoff,
            "plant": "M(q_home) of the controllers' model with the file's joint damping, zero-order hold"}
    groups = [(None, ("pd", "pid"))] + [(s, ("ablf", "adaptive_nn")) for s in ("tuned", "paper")]
    controllers: dict = {}
    for block, kinds in groups:
        names = {kind if block is None else f"{block}.{kind}": kind for kind in kinds}
        keys = {name: {g: k.format(s=block) for g, k in _STABILITY_KEYS[kind].items()} for name, kind in names.items()}

        def value(key: str):
            obj = cfg
            *path, leaf = key.split(".")
            for part in path:
                obj = getattr(obj, part)
            return obj, leaf

        gains = {name: {g: getattr(*value(k)) for g, k in ks.items()} for name, ks in keys.items()}
        own = {name: [k for k in ks.values() if name != "pid" or k == "pid.K_I"] for name, ks in keys.items()}
        explicit = [name for name, ks in own.items() if any(k not in derived for k in ks)]
        ka = kb = None
        pinv = "damped"
        if block is not None:
            ab = getattr(cfg, block).ablf
            ka, kb = home_bounds(robot, ab.bound_margin, ab.continuous_bound)
            pinv = ab.pinv
        tied = [] if block is None else [list(names)]  # the matched learned pair is slowed together
        out, rec = stable_gains(robot, dt, gains, k_a=ka, k_b=kb, explicit=explicit, delay_steps=delay,
                                cutoff_hz=cutoff, pinv=pinv, tied=tied)
        for name, ks in keys.items():
            if rec[name]["explicit"]:
                continue
            for g, k in ks.items():
                if k in derived and (name != "pid" or k == "pid.K_I"):
                    vals = [float(v) for v in out[name][g].tolist()]
                    setattr(*value(k), vals)
                    derived[k] = [float(f"{v:.6g}") for v in vals]
        controllers.update(rec)
    return {"rho_max": float(f"{rho_max_for(dt):.6g}"), "mass_margin": MASS_MARGIN, "loop": loop,
            "controllers": controllers}


_REF_CACHE: dict = {}


def _joint_name(robot, i: int) -> str:
    """The name of arm joint ``i`` (``robot.joint_names`` where the model has them, else ``joint{i}``)."""
    names = getattr(robot, "joint_names", None)
    return str(names[i]) if names is not None and i < len(names) else f"joint{i}"


def make_reference(panda, task_cfg: CircleTaskConfig, t_final: float, dt: float) -> JointReference:
    """Joint references on the plant's grid t_k = k·dt, k < t_final/dt (cached per process and robot model).

    ``panda``: any robot model with ``fk``/``ik``/``jacobian6``/``jacobian_dot`` (Panda, SerialArm)."""
    T = int(round(t_final / dt))
    if task_cfg.radius is None:  # a caller that did not resolve the config: place the circle here
        task_cfg = dataclasses.replace(task_cfg, radius=place_circle(panda, task_cfg).radius)
    # the closed-form Panda of one file is one model whatever the instance; any other robot is keyed on
    # itself (the cache holds it, so its id cannot be recycled)
    who = ("Panda", panda.xml, panda.site) if type(panda).__name__ == "Panda" else ("robot", id(panda))
    key = who + (task_cfg.radius, task_cfg.period, task_cfg.fd_step, task_cfg.limit_margin, T, dt)
    hit = _REF_CACHE.get(key)
    if hit is not None and (who[0] == "Panda" or hit[0] is panda):
        return hit[1]
    t = torch.arange(T, dtype=torch.float64) * dt
    ref = CircleTask(panda, task_cfg).joint_reference(t)
    if not ref.converged:
        err = ref.ik_task_error if ref.ik_task_error is not None else ref.ik_residual
        bad = torch.nonzero(ref.ik_residual >= 1e-9)
        k = int(bad[0]) if bad.numel() else int(torch.argmax(ref.ik_residual))
        x = [round(float(v), 4) for v in ref.x_d[k]]
        raise RuntimeError(f"task: the IK did not converge along the circle: point {k} of {T} (t = {float(ref.t[k]):.4g} s, "
                           f"x_d = {x} m) is out of reach within the joint limits shrunk by task.limit_margin = "
                           f"{task_cfg.limit_margin or 0.0:g} rad (task error {float(err[k]):.3g}, max over the circle "
                           f"{float(err.max()):.3g}); shrink task.radius (null: sized from the model) or move the home pose")
    _REF_CACHE[key] = (panda, ref)
    return ref


def build_controllers(cfg: PandaTrackingConfig, panda, ref: JointReference, settings: LearnedSettings,
                      names: Sequence[str] | None = None, validate: bool = True) -> tuple[dict, AsymmetricBarrier]:
    """Controllers by name (resolved through :mod:`torch_hri.inner.registry`) and the barrier of ``settings``.

    ``panda``: the controllers' robot model (Panda or any SerialArm); ``cfg`` and ``settings`` must be
    resolved for it (:func:`resolve_config`: no null per-joint values). The shipped controllers output
    the final torque before the plant's saturation (the learned ones with nominal gravity added); a
    plugin controller gets ``(panda, controller_options.<name>)`` and is run as it is. The config's
    ``plugins`` are loaded first (a no-op when already loaded), so worker processes build the same set.
    """
    load_plugins(cfg.plugins)
    names = list(cfg.controllers if names is None else names)
    options = resolve_controllers(names, "arm", cfg.controller_options, check_unused=False)
    ctx = controller_context(cfg, panda, ref, settings, validate)
    return {name: build_controller(name, ctx, options[name]) for name in names}, ctx.barrier


def controller_context(cfg: PandaTrackingConfig, panda, ref: JointReference, settings: LearnedSettings,
                       validate: bool = True) -> ControllerContext:
    """The arm dialect's :class:`~torch_hri.inner.registry.ControllerContext`: the robot model, the
    resolved config and settings block, the task's reference, the barrier of ``settings`` and the
    reference's sample period."""
    barrier = make_barrier(panda, settings.ablf, ref)
    return ControllerContext(robot=panda, dialect="arm", config=cfg, settings=settings, reference=ref, barrier=barrier,
                             dt=float(ref.t[1] - ref.t[0]) if ref.t.shape[0] > 1 else 1e-3, validate=validate)


def check_controllers(cfg: PandaTrackingConfig, panda, ref: JointReference, names: Sequence[str]) -> None:
    """Build each plugin controller of ``names`` and run it for one step (its constructor's checks and
    the contract, :func:`torch_hri.inner.registry.check_controller`) before a command writes anything."""
    options = resolve_controllers(list(names), "arm", cfg.controller_options, check_unused=False)
    ctx = controller_context(cfg, panda, ref, getattr(cfg, cfg.settings))
    for name, opts in options.items():
        check_controller(name, ctx, opts)


def make_plant(cfg: PandaTrackingConfig, batch: int = 1, seed: int | None = None,
               kinematics=None) -> MujocoPlant:
    """The perturbed plant of ``cfg.sim``; pass the controllers' robot model as ``kinematics`` to share FK
    (its file is the plant's model: ``assets/panda.xml`` for a default Panda, the arm's file for a SerialArm)."""
    s = cfg.sim
    src = {}
    if kinematics is not None:
        # a file path lets MuJoCo resolve meshes and includes next to it; Panda keeps only its text
        path = getattr(kinematics, "path", None)
        src = ({"path": path, "no_meshes": getattr(kinematics, "no_meshes", False)} if path is not None
               else {"xml": kinematics.xml})
    return MujocoPlant(batch, **src, perturbation=s.perturbation(), seed=s.seed if seed is None else seed,
                       kinematics=kinematics)


def link_disturbance(cfg: PandaTrackingConfig, plant: MujocoPlant) -> LinkDisturbance | None:
    """The ``sim.link_disturbance`` pulse on ``plant``'s model (None when ``body`` is null); ValueError
    naming the key (and listing the model's bodies) for an unknown body or a bad value."""
    return cfg.sim.link_disturbance.build(plant.nominal_model)


def disturbance_fn(scale: float | torch.Tensor = 1.0):
    """f(t, q, q̇) = scale · [sin t + 1, cos t + 0.5, 0] N; ``scale`` scalar or (B, 1) per robot."""

    def f(tk: float, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        base = paper_disturbance(torch.tensor(tk, dtype=q.dtype)).expand(q.shape[0], 3)
        return base * scale

    return f


# ------------------------------------------------------------------------------------------ running


def run_one(name: str, controller, plant: MujocoPlant, ref: JointReference, barrier: AsymmetricBarrier,
            cfg: PandaTrackingConfig, writer=None, tag: str | None = None):
    """Simulate one controller on the circle task and compute its metrics.

    Starts at q(0) = q_r(0) + ``sim.z1_0`` and q̇(0) = q̇_r(0) (or rest, if
    ``sim.start_on_reference_velocity`` is false), with the paper's TCP disturbance scaled by
    ``sim.disturbance_scale`` (measured by the controllers) and, if ``sim.link_disturbance`` names a
    body, that link bump (on the plant only, :mod:`torch_hri.sim.disturbance`). Every ``output.tb_every`` steps, logs max |z1|, the barrier margin and the
    network's ‖S‖, max|ŴᵀS|, ‖Ŵ‖ to ``writer`` under ``tag`` (default ``name``).

    Returns:
        (log, metrics): the :class:`~torch_hri.sim.closed_loop.TrackingLog` and the
        :func:`~torch_hri.sim.closed_loop.tracking_metrics` dict plus ``smoothness`` (mean |dτ/dt| [N·m/s]),
        ``wall_time_s`` and the command metrics of :func:`torch_hri.sim.sensing.command_metrics`
        (``max_torque_rate``, ``p99_torque_rate``, ``torque_rate_violations``,
        ``velocity_limit_violations``, ...) of the command before the rate limiter, and ``failed: false``.
        The controller sees what ``cfg.sensing`` measures and its torque goes through the ``cfg.sensing``
        command path.

    Raises:
        ControllerFailed: the rollout stopped at the first failing step (the controller raised or
            returned a non-finite τ, the plant diverged, or a joint went more than
            :data:`LIMIT_EXCESS_DIVERGED` outside its range); the original error is its ``__cause__``.
    """
    dt = plant.dtype
    n = ref.q_r.shape[-1]
    z1_0 = torch.zeros(n, dtype=dt) if cfg.sim.z1_0 is None else torch.tensor(cfg.sim.z1_0, dtype=dt)
    q0 = ref.q_r[0].to(dt) + z1_0
    qd0 = ref.qd_r[0].to(dt) if cfg.sim.start_on_reference_velocity else torch.zeros(n, dtype=dt)
    tb_every = max(1, cfg.output.tb_every)
    tag = tag or name

    comps = controller.compensators()
    done = 0  # completed steps: a failure happens in step `done`, at t = done·dt

    def on_step(k: int, diag) -> None:
        nonlocal done
        done = k + 1
        if writer is None or k % tb_every:
            return
        writer.add_scalar(f"{tag}/abs_error_max", float(diag.z1.abs().max()), k)
        if diag.margin is not None:
            writer.add_scalar(f"{tag}/barrier_margin", float(diag.margin.min()), k)
        if diag.S is not None:
            writer.add_scalar(f"{tag}/S_norm", float(diag.S.norm(dim=-1).max()), k)
            writer.add_scalar(f"{tag}/nn_out_max", float(diag.nn_out.abs().max()), k)
            if comps:  # a plugin may report a basis S without an RBFCompensator
                writer.add_scalar(f"{tag}/W_norm", float(comps[0].weight_norm().max()), k)

    sensor, command, limits = command_path(cfg.sensing, plant, ref.q_r.shape[-1])
    t0 = time.perf_counter()
    try:
        log = run_tracking(controller, plant, ref, disturbance_fn(cfg.sim.disturbance_scale),
                           bounds_fn=lambda q_r: barrier.bounds(q_r), q0=q0, qd0=qd0, on_step=on_step,
                           progress=cfg.output.progress, desc=tag, sensor=sensor, command=command,
                           max_limit_excess=LIMIT_EXCESS_DIVERGED, body_wrench=link_disturbance(cfg, plant))
    except Exception as e:  # noqa: BLE001 - whatever broke this controller's run is its failure, recorded by name
        msg = str(e).strip().splitlines()
        raise ControllerFailed(name, msg[0] if msg else type(e).__name__, type(e).__name__, done * plant.dt,
                               time.perf_counter() - t0) from e
    m = tracking_metrics(log, plant.q_min, plant.q_max)
    m.update(command_metrics(log, plant.dt, limits))
    m["smoothness"] = float((log.tau[1:] - log.tau[:-1]).abs().mean() / plant.dt)  # mean |dτ/dt|, N·m/s
    m["wall_time_s"] = log.wall_time
    m["failed"] = False
    return log, m


def run_guarded(name: str, controller, plant: MujocoPlant, ref: JointReference, barrier: AsymmetricBarrier,
                cfg: PandaTrackingConfig, writer=None, tag: str | None = None):
    """:func:`run_one`, with a failure turned into its record: returns ``(log, metrics)``, or
    ``(None, ControllerFailed.record())`` after printing ``NAME FAILED at t = … s: cause``."""
    try:
        return run_one(name, controller, plant, ref, barrier, cfg, writer, tag)
    except ControllerFailed as e:
        print(f"{tag or name:12s} FAILED at t = {e.t_failed_s:.4f} s: {e.error_type}: {e.cause}", flush=True)
        return None, e.record()


def _plots(out: Path, logs: dict, ref: JointReference, panda: Panda, metrics: dict) -> list[str]:
    """Figs 9–13 of the controllers that ran to the end (``logs`` holds only those; failed entries of
    ``metrics`` are skipped); no figures when none did."""
    metrics = {k: m for k, m in metrics.items() if not m.get("failed") and k in logs}
    if not logs:
        return []
    plt = pyplot()

    files = []
    n = ref.q_r.shape[-1]
    t = ref.t[: next(iter(logs.values())).t.shape[0]].numpy()
    # Fig. 9: TCP trajectory in the y–z plane
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(ref.x_d[:, 1], ref.x_d[:, 2], "k--", lw=1, label="reference")
    for name, log in logs.items():
        p, _ = panda.fk(log.q[:, 0])
        ax.plot(p[:, 1], p[:, 2], lw=1, label=name)
    ax.set_xlabel("y [m]"), ax.set_ylabel("z [m]"), ax.set_aspect("equal"), ax.legend(), ax.set_title("TCP trajectory (Fig. 9)")
    files.append(_save(fig, out / "fig09_tcp_trajectory.png"))
    # Fig. 10: joint tracking errors
    fig, axs = plt.subplots(n, 1, figsize=(8, 12), sharex=True)
    for j in range(n):
        for name, log in logs.items():
            axs[j].plot(t, log.z1[:, 0, j], lw=0.8, label=name)
        axs[j].axhline(0.0, color="g", lw=0.5)
        axs[j].set_ylabel(f"z1,{j + 1} [rad]")
    axs[0].legend(ncol=4, fontsize=7), axs[-1].set_xlabel("t [s]"), fig.suptitle("Joint tracking errors (Fig. 10)")
    files.append(_save(fig, out / "fig10_joint_errors.png"))
    # Fig. 11: average error per controller
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = list(metrics)
    ax.bar(names, [metrics[n]["average_error"] for n in names], color="tab:blue")
    ax.set_ylabel("average |e| [rad]"), ax.set_title("Average error (Fig. 11)")
    files.append(_save(fig, out / "fig11_average_error.png"))
    # Fig. 12: smoothness (mean |dτ/dt|)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(names, [metrics[n]["smoothness"] for n in names], color="tab:orange")
    ax.set_ylabel("mean |dτ/dt| [N·m/s]"), ax.set_title("Torque smoothness (Fig. 12 analogue)")
    files.append(_save(fig, out / "fig12_smoothness.png"))
    # Fig. 13: input torques of the learned controller
    key = "ablf_nn" if "ablf_nn" in logs else names[-1]
    fig, axs = plt.subplots(n, 1, figsize=(8, 12), sharex=True)
    for j in range(n):
        axs[j].plot(t, logs[key].tau[:, 0, j], lw=0.8)
        axs[j].set_ylabel(f"τ{j + 1} [N·m]")
    axs[-1].set_xlabel("t [s]"), fig.suptitle(f"Input torques, {key} (Fig. 13)")
    files.append(_save(fig, out / "fig13_torques.png"))
    # the joint errors with their (time-varying) bounds, for the learned controller
    fig, axs = plt.subplots(n, 1, figsize=(8, 12), sharex=True)
    for j in range(n):
        lg = logs[key]
        axs[j].plot(t, lg.z1[:, 0, j], lw=0.8, label="z1")
        axs[j].plot(t, -lg.k_a[:, 0, j], "r--", lw=0.6, label="−k_a")
        axs[j].plot(t, lg.k_b[:, 0, j], "r--", lw=0.6, label="k_b")
        axs[j].set_ylabel(f"joint {j + 1} [rad]")
    axs[0].legend(ncol=3, fontsize=7), axs[-1].set_xlabel("t [s]"), fig.suptitle(f"Errors and barrier bounds, {key}")
    files.append(_save(fig, out / "errors_with_bounds.png"))
    return files


#: the barrier scenario figure compares these two (same gains near z1 = 0, same network), when both ran
BARRIER_PAIR = ("ablf_nn", "adaptive_nn")


def _barrier_scenario_plot(out: Path, logs: dict, bump: LinkDisturbance, t_final: float) -> list[str]:
    """``barrier_scenario.png``: the joint errors as fractions of their bounds, ρ = z1/k_b (z1 > 0) and
    z1/k_a (z1 < 0), with the band ±1, for the ABLF + NN and the barrier-free adaptive NN (the
    controllers of :data:`BARRIER_PAIR` that ran; else every one that ran) around the link bump, on the
    joints that come closest to a bound (at most four). No figure when none ran."""
    names = [n for n in BARRIER_PAIR if n in logs] or list(logs)
    if not names:
        return []
    plt = pyplot()
    lg0 = logs[names[0]]
    t = lg0.t.numpy()
    t0 = max(0.0, bump.t_start - 0.1)
    t1 = min(t_final, bump.t_start + bump.duration + 0.6)
    win = (t >= t0) & (t <= t1)
    rho = {n: torch.where(logs[n].z1 > 0, logs[n].z1 / logs[n].k_b, logs[n].z1 / logs[n].k_a)[:, 0].numpy()
           for n in names}  # (T, n) signed fractions of the bound
    peak = sum(abs(r[win]).max(0) for r in rho.values())
    joints = sorted(sorted(range(peak.shape[0]), key=lambda j: -peak[j])[:4])
    fig, axs = plt.subplots(len(joints), 1, figsize=(8, 2.2 * len(joints) + 0.8), sharex=True, squeeze=False)
    styles = {"ablf_nn": dict(color="tab:blue", lw=1.2, label="ablf_nn (barrier)"),
              "adaptive_nn": dict(color="tab:orange", lw=1.2, ls="--", label="adaptive_nn (no barrier)")}
    for ax, j in zip(axs[:, 0], joints):
        ax.axhspan(-1, 1, color="0.92", zorder=0)
        ax.axhline(1, color="r", lw=0.8), ax.axhline(-1, color="r", lw=0.8)
        ax.axvspan(bump.t_start, bump.t_start + bump.duration, color="tab:red", alpha=0.12, lw=0)
        for n in names:
            ax.plot(t[win], rho[n][win, j], **styles.get(n, dict(lw=1, label=n)))
        ax.set_ylabel(f"joint {j + 1}\nz1 / bound")
    axs[0, 0].legend(fontsize=8, loc="lower left")
    axs[-1, 0].set_xlabel("t [s]")
    F = bump.peak[:3].tolist()
    fig.suptitle(f"Joint errors as fractions of their bounds (±1 = −k_a, k_b); {bump.shape} bump on {bump.body}, "
                 f"F = {F} N for {1e3 * bump.duration:g} ms (shaded)", fontsize=9)
    return [_save(fig, out / "barrier_scenario.png")]


def _save(fig, path: Path) -> str:
    return save_figure(fig, path, dpi=110)


def _table(metrics: dict) -> str:
    rows = ["| controller | average error [rad] | error variance [rad²] | max |e| [rad] | bounds held | joint-limit violations | torque saturation |",
            "|---|---|---|---|---|---|---|"]
    for name, m in metrics.items():
        if m.get("failed"):
            cause = f"{m['error_type']}: {m['cause']}".replace("|", "/")
            cause = cause if len(cause) <= 100 else cause[:99] + "…"
            rows.append(f"| {name} | **failed** at t = {m['t_failed_s']:.4f} s ({cause}) | — | — | — | — | — |")
            continue
        rows.append(f"| {name} | {m['average_error']:.3e} | {m['error_variance']:.3e} | {max(m['max_abs_error']):.5f} | "
                    f"{m['bounds_held']} | {m['joint_limit_violations']} | {m['torque_saturation_fraction']:.4f} |")
    return "\n".join(rows)


def _check_reference(cfg: PandaTrackingConfig, robot, ref: JointReference) -> None:
    """Raise ValueError (naming the joint) when q_r leaves the joint limits shrunk by a settings
    block's ``ablf.bound_margin``: the barrier of eq. 39 would be empty there."""
    for name in ("tuned", "paper"):
        m = getattr(cfg, name).ablf.bound_margin
        lo, hi = robot.q_min + m, robot.q_max - m
        bad = ((ref.q_r <= lo) | (ref.q_r >= hi)).any(0)
        if bool(bad.any()):
            j = int(torch.nonzero(bad)[0])
            jn = robot.joint_names[j] if hasattr(robot, "joint_names") else f"{j + 1}"
            raise ValueError(f"task: the reference of joint '{jn}' reaches within {name}.ablf.bound_margin = {m} rad "
                             f"of its limits [{float(robot.q_min[j]):.4f}, {float(robot.q_max[j]):.4f}] "
                             f"(q_r in [{float(ref.q_r[:, j].min()):.4f}, {float(ref.q_r[:, j].max()):.4f}]); "
                             f"move the home pose or shrink task.radius")


def _check_builds(cfg: PandaTrackingConfig, panda, ref: JointReference) -> None:
    """Build, and drop, every controller :func:`run_experiment` will run (the main settings block's,
    the other block's learned ones if ``also_run_other_settings``, the ``ablf_no_nn`` ablation), so a
    setting a constructor rejects is an error before ``--out`` is created or cleared."""
    build_controllers(cfg, panda, ref, getattr(cfg, cfg.settings))
    learned = [n for n in cfg.controllers if n in ("adaptive_nn", "ablf_nn")]
    if cfg.also_run_other_settings and learned:
        build_controllers(cfg, panda, ref, getattr(cfg, "paper" if cfg.settings == "tuned" else "tuned"), learned)
    if cfg.ablations and "ablf_nn" in cfg.controllers:
        build_controllers(cfg, panda, ref, getattr(cfg, cfg.settings), ["ablf_no_nn"])


def run_experiment(cfg: PandaTrackingConfig, panda, out_arg, overwrite: bool, label: str,
                   robot_info: dict | None = None) -> int:
    """The Table II comparison on the perturbed MuJoCo plant of ``panda``'s file (any arm).

    ``cfg`` may hold null per-joint values (derived from the model, :func:`resolve_config`; the
    resolved config is what config.yaml records). ``out_arg``/``overwrite``: the run directory
    rules of :func:`torch_hri.runs.prepare_run_dir`. ``robot_info``: extra result.json ``robot`` keys.

    Returns:
        The exit status: 0, or :data:`torch_hri.cli.EXIT_PARTIAL` (3) when a controller failed
        (:class:`ControllerFailed`): result.json is written with the failure recorded by name
        (``result["failed"]``) and the other controllers' results, and one ``warning:`` line per
        failed controller goes to stderr.
    """
    plant = make_plant(cfg, kinematics=panda)
    try:
        cfg, derived = resolve_config(cfg, panda, plant.dt)
        ref = make_reference(panda, cfg.task, cfg.sim.t_final, plant.dt)
        _check_reference(cfg, panda, ref)
        command_path(cfg.sensing, plant, panda.n_dof)  # the sensing section's per-joint lists, checked now
        bump = link_disturbance(cfg, plant)  # its body name against the model, before --out
        check_controllers(cfg, panda, ref, cfg.controllers)  # a plugin's constructor and one step, before --out
        _check_builds(cfg, panda, ref)  # and every constructor of the run (the shipped ones' too), before --out
        collisions = check_collisions(panda, plant, ref)
        set_contacts(list(plant.models) + [plant.nominal_model], cfg.sim.collisions)
    except (ValueError, RuntimeError):
        plant.close()
        raise
    out = prepare_run_dir(out_arg, overwrite, command=label)
    prov = provenance(to_dict(cfg), label)
    atomic_write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False), out / "config.yaml")
    writer = None
    if cfg.output.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"))
    main_settings = getattr(cfg, cfg.settings)
    ctrls, barrier = build_controllers(cfg, panda, ref, main_settings)
    metrics, logs = {}, {}
    for name, c in ctrls.items():
        log, m = run_guarded(name, c, plant, ref, barrier, cfg, writer)
        metrics[name] = m
        if log is None:  # failed: recorded by name, the comparison goes on
            continue
        logs[name] = log
        print(f"{name:12s} average error {m['average_error']:.3e} rad  variance {m['error_variance']:.3e}  "
              f"bounds held {m['bounds_held']}  limit violations {m['joint_limit_violations']}  "
              f"saturation {m['torque_saturation_fraction']:.4f}", flush=True)
    other = {}
    other_name = "paper" if cfg.settings == "tuned" else "tuned"
    learned = [n for n in cfg.controllers if n in ("adaptive_nn", "ablf_nn")]
    if cfg.also_run_other_settings and learned:
        octrls, obarrier = build_controllers(cfg, panda, ref, getattr(cfg, other_name), learned)
        for name, c in octrls.items():
            log, m = run_guarded(name, c, plant, ref, obarrier, cfg, writer, tag=f"{other_name}/{name}")
            other[name] = m
            if log is not None:
                print(f"{name:12s} ({other_name} settings) average error {m['average_error']:.3e} rad  "
                      f"bounds held {m['bounds_held']}", flush=True)
    ablations = {}
    if cfg.ablations and "ablf_nn" in cfg.controllers:
        actrls, abarrier = build_controllers(cfg, panda, ref, main_settings, ["ablf_no_nn"])
        log, m = run_guarded("ablf_no_nn", actrls["ablf_no_nn"], plant, ref, abarrier, cfg, writer)
        ablations["ablf_no_nn"] = m
        if log is not None:
            print(f"{'ablf_no_nn':12s} (ablation: same ABLF, no network) average error {m['average_error']:.3e} rad",
                  flush=True)
    if writer is not None:
        writer.close()
    plant.close()
    task = CircleTask(panda, cfg.task)
    result = {
        "controllers": metrics,
        "settings": cfg.settings,
        "provenance": prov,
        "other_settings": {"name": other_name, "controllers": other} if other else {},
        "ablations": ablations,
        "robot": {"model": getattr(panda, "path", None) or "assets/panda.xml", "class": type(panda).__name__,
                  "n_dof": panda.n_dof, "tcp": panda.site, "derived_defaults": derived, **(robot_info or {})},
        "task": {"radius_m": cfg.task.radius, "centre_m": [float(v) for v in task.centre],
                 "orientation": ("held at home" if task.holds_orientation else
                                 "free: the home pose is singular (6-D TCP Jacobian rank deficient)"
                                 if task.singular_at_home else f"free: {panda.n_dof} joints track the position only"),
                 "limit_margin_rad": cfg.task.limit_margin,
                 # the IK's null-space posture of the joints the circle held on an end of their range (else home)
                 "posture_moved_rad": {_joint_name(panda, i): float(f"{v:.6g}") for i, v in task.posture_moved.items()},
                 # (sample, joint) pairs of the 96 checked still on an end of the IK's range: q_r has corners there
                 # (null: not checked, without task.limit_margin)
                 "range_end_samples": task.range_end_samples,
                 "placement": derived.get("task.placement", "task.radius from the config"),
                 "period_s": cfg.task.period, "t_final_s": cfg.sim.t_final,
                 "dt_s": plant.dt, "disturbance": "f(t) = [sin t + 1, cos t + 0.5, 0] N",
                 "link_disturbance": None if bump is None else bump.describe()},
        "collisions": collisions,
        "plant": {"perturbed": cfg.sim.perturb, "seed": cfg.sim.seed, "collisions": cfg.sim.collisions,
                  "mass_scale": plant.perturbations[0].mass_scale.tolist(),
                  "extra_damping": plant.perturbations[0].extra_damping.tolist(),
                  "frictionloss": plant.perturbations[0].frictionloss.tolist()},
        "definitions": {
            "average_error": "mean over samples and joints of |q - q_r| (rad)",
            "error_variance": "mean over joints of the population variance over time of q_j - q_r,j (rad^2)",
            "max_abs_error": "per joint max over time of |q - q_r| (rad)",
            "bounds_held": "-k_a(t) < q - q_r < k_b(t) at every sample, bounds of the ablf_nn barrier",
            "joint_limit_violations": "number of (sample, joint) with q outside the joint range",
            "min_margin": "min over samples and joints of min(z1 + k_a, k_b - z1) (rad), bounds of the ablf_nn barrier; "
                          "< 0: outside",
            "bound_violations": "number of (sample, joint) with z1 = q - q_r outside (-k_a, k_b), bounds of the "
                                "ablf_nn barrier",
            "max_bound_fraction": "max over samples and joints of z1/k_b (z1 > 0) or -z1/k_a (z1 < 0); > 1: outside",
            "torque_saturation_fraction": "fraction of (sample, joint) with |tau_cmd| above the torque limit",
            **COMMAND_METRIC_DEFINITIONS,
            "failed": "true: the controller's run stopped before t_final (it raised, returned a non-finite torque, "
                      "or the plant diverged); its entry then holds cause, error_type, t_failed_s, wall_time_s "
                      "instead of the metrics",
            "t_failed_s": "simulated time t_k = k dt of the step that failed (k steps completed)",
            "error": "of a failed entry: one line, 'ErrorType: cause'",
            "stability": "robot.derived_defaults.stability: each controller's gains on the arm's own linearised, "
                         "sampled loop at rest at home (torch_hri.inner.stability): rho the spectral radius, "
                         "rho_light on a plant mass_margin times as heavy, rho_rule with M(q_home) replaced by its "
                         "diagonal (what the per-joint rules assume); derived gains with rho or rho_light above "
                         "rho_max are slowed (stiffness x scale, damping x sqrt(scale); pid: K_I x K_I_scale) to "
                         "rho_after, rho_light_after; explicit (config-set) gains are only reported",
            "collisions": "contacts (distance < 0) between the arm's bodies at rest at home and at "
                          f"{COLLISION_SAMPLES} samples of q_r along the task, per body pair: max penetration (m) and "
                          "max normal force (N, mj_contactForce); listed whether or not the plant simulates them "
                          "(plant.collisions, sim.collisions / --no-collisions)",
        },
        "sensing": to_dict(cfg.sensing),
    }
    failed = _failed_paths(result)
    result["failed"] = failed
    if _ran(metrics, "pd") and _ran(metrics, "ablf_nn"):  # the ratio exists only between two finished runs
        result["ablf_over_pd"] = metrics["ablf_nn"]["average_error"] / metrics["pd"]["average_error"]
    atomic_write_json(result, out / "result.json")
    if cfg.output.plots:
        result["figures"] = _plots(out, logs, ref, panda, metrics)
        if bump is not None:
            result["figures"] += _barrier_scenario_plot(out, logs, bump, cfg.sim.t_final)
        atomic_write_json(result, out / "result.json")
    print(_table(metrics))
    print(f"wrote {out / 'result.json'}")
    lines = []
    for path in failed:  # one line each, after the table, so the last lines say what is missing
        name = path.rsplit(".", 1)[1]
        m, where = ((other[name], f" ({other_name} settings)") if path.startswith("other_settings.")
                    else (ablations[name], "") if path.startswith("ablations.") else (metrics[name], ""))
        lines.append(f"controller '{name}'{where} failed at t = {m['t_failed_s']:.4f} s: {m['error_type']}: "
                     f"{m['cause']}; recorded as {path} in result.json, the other controllers' results are kept")
    lines += collision_warnings(collisions, cfg.sim.collisions)
    print_warnings(lines)
    return EXIT_PARTIAL if failed else 0


#: poses of q_r (evenly spaced over the run) checked for contacts, besides home
COLLISION_SAMPLES = 50


def check_collisions(robot, plant: MujocoPlant, ref: JointReference) -> list[dict]:
    """Contacts of the plant's nominal model (:func:`torch_hri.sim.contacts.contacts_at`) at home
    (``where: "home"``) and at :data:`COLLISION_SAMPLES` poses of ``ref.q_r`` (``where: "task"``)."""
    home = robot.q_home.to(torch.float64).numpy()[None]
    T = ref.q_r.shape[0]
    idx = torch.linspace(0, T - 1, min(COLLISION_SAMPLES, T)).round().long().unique()
    spec = plant.spec
    return (contacts_at(plant.nominal_model, spec, home, "home")
            + contacts_at(plant.nominal_model, spec, ref.q_r[idx].to(torch.float64).numpy(), "task"))


def collision_warnings(collisions: list[dict], simulated: bool) -> list[str]:
    """One line per contact record: the bodies, where, penetration and force, and whether it is simulated."""
    how = ("simulated: the controllers meet these contact forces (sim.collisions: false or --no-collisions "
           "switches contacts off)") if simulated else "not simulated (sim.collisions: false)"
    lines = []
    for c in collisions:
        where = "home" if c["where"] == "home" else f"{c['samples']} of the sampled task poses"
        lines.append(f"contact between bodies '{c['bodies'][0]}' and '{c['bodies'][1]}' at {where}: penetration "
                     f"{1e3 * c['max_penetration_m']:.3g} mm, normal force {c['max_force_N']:.3g} N; {how}")
    return lines


def _ran(metrics: dict, name: str) -> bool:
    """Whether ``name`` was run and finished (its entry holds metrics, not a failure record)."""
    return name in metrics and not metrics[name].get("failed")


def _failed_paths(result: dict) -> list[str]:
    """Dotted result.json paths of the failed entries, in run order: ``controllers.NAME``,
    ``other_settings.controllers.NAME``, ``ablations.NAME``."""
    groups = (("controllers", result["controllers"]),
              ("other_settings.controllers", (result["other_settings"] or {}).get("controllers", {})),
              ("ablations", result["ablations"]))
    return [f"{g}.{name}" for g, entries in groups for name, m in entries.items() if m.get("failed")]

