"""Typed config of the double-loop demo (``configs/hri_demo.yaml``) and its validation.

Every key is a field of :class:`HRIDemoConfig`; the CLI overrides them with ``--set section.key=value``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

from ..config import OutputSection
from ..outer.config import MAX_N, MEMORY_LIMIT_BYTES, opfb_memory_bytes
from ..outer.config import resolved_gamma  # the one γ resolution, re-exported for the demo's outer: section
from ..robots.perturb import PlantSection
from ..sim.force_estimate import FORCE_SOURCES
from ..sim.sensing import PerJoint, SensingSection
from ..validation import seed_problem

__all__ = [
    "PhaseConfig", "OuterLoopConfig", "AdmittanceConfig", "ContactConfig", "HumanModelConfig", "InnerLoopConfig",
    "IKConfig", "PlantConfig", "DemoSensingConfig", "IdentificationConfig", "OutputConfig", "HRIDemoConfig", "validate_config",
    "validate_learning", "resolved_gamma", "METHODS", "MIN_EPISODES",
    "PHASES",
]

METHODS = ("pi", "vi", "indirect")

#: ``outer.intercept`` (the indirect method's window predictor)
INTERCEPTS = ("none", "global", "episode")

#: ``outer.exploration``: Sec. 4.2's 1/ω sine series, or a band-limited multisine
EXPLORATIONS = ("paper", "multisine")

#: collect-phase episodes (one per ``phases.segment``, each with its own s1(0):s2(0) ratio) the outer loop
#: needs per method. With F1 = F2 the ratio s2/s1 is fixed along a trajectory, so one episode spans one
#: direction of (s1, s2): the linear window map of ``indirect`` needs two ratios, the quadratic value
#: function of VI/PI three (its (s1, s2) block has three unknowns; docs/paper_notes.md §1.7)
MIN_EPISODES = {"indirect": 2, "vi": 3, "pi": 3}
PHASES = ("collect", "learn", "apply")


def _f3(a: float, b: float, c: float):
    return dataclasses.field(default_factory=lambda: [a, b, c])


@dataclasses.dataclass
class PhaseConfig:
    collect: float = 10.0  # s, Fig. 16: 0–10 s data collection
    learn: float = 6.0  # s, behaviour law without exploration while the solver runs
    apply: float = 14.0  # s, the learned law
    segment: float = 2.0  # s per episode (the exosystems decay like e^{−t}; longer adds nothing, docs/paper_notes.md §1.7)
    # s of held-out episodes (a multiple of segment) replayed after the run under the initial, learned and
    # optimal laws each (torch_hri.hri.replay; ~3 s wall per replayed s and law, after the run, so no other
    # number changes); 0: off, so short runs stay short (docs/hri_demo.md "Does learning pay off?")
    replay: float = 0.0


@dataclasses.dataclass
class OuterLoopConfig:
    h: float = 0.01  # s, outer sample time (Sec. 5: 10 ms), a multiple of the 1 ms inner step
    N: int = 4  # window length: the last N outputs and N − 1 inputs
    discount_rate: Optional[float] = 0.5  # β [1/s], γ = exp(−β h) (docs/paper_notes.md §1.9); null: use gamma
    gamma: float = 0.3  # per-sample discount, only when discount_rate is null (the paper's myopic value)
    # indirect: identified window model + its DARE, consistent under the force noise; vi / pi: Bellman
    # regression, biased by noise (on simulated data PI's exact-fit step also amplifies model error)
    method: str = "indirect"
    # indirect only: a constant the window predictor may carry, y_k = A_w z̄ + c (docs/outer_loop.md, "Learning
    # through the force estimate"): "none"; "global" — one c per axis over all episodes, which absorbs a constant
    # force bias (a force estimate's offset) instead of letting it bias A_w; "episode" — one c per episode
    intercept: str = "none"
    tol: float = 1e-3  # stop when ‖P̄^{j+1} − P̄^j‖ < tol (vi / pi)
    max_iter: int = 3000  # iterations before giving up (vi / pi)
    # fit on the estimated consistent-window subspace (docs/paper_notes.md §1.10): the window vectors, scaled per
    # channel, are projected on their top n + m(N+1) = 8 principal directions before the Bellman sums;
    # null: the raw windows (every unidentifiable direction then fits the model error)
    subspace_rank: Optional[int] = 8
    norm: str = "fro"  # fro | max | spectral: the norm of the stopping rule
    P0: float = 0.01  # P̄0 = P0·ones: the behaviour law is greedy for it (Sec. 4.2)
    # SI units (m, m/s, N): Q2/R ~ (100 N/m)² makes a 1 cm error cost like 1 N of force; the
    # paper's 1, 0.3, 0.1 give a gain ~0.1, i.e. no interaction at all (docs/hri_demo.md)
    Q1: float = 100.0
    Q2: float = 1.0e4  # weight of the tracking error (x − x_d)² (SI units, see Q1)
    R: float = 1.0  # weight of u²
    F1: float = -1.0  # 1/s, human exosystem ṡ1 = F1 s1 (eq. 12)
    G1: float = 0.3  # the human's target x_d = G1 s1
    F2: float = -1.0  # 1/s, environment exosystem ṡ2 = F2 s2
    G2: float = 1.0  # the environment's position x_e = G2 s2
    # what y = [ẋ, x, s1] reads: "reference" — the admittance state (ẋ_r, x_r), which the TCP tracks
    # (the environment still enters only through the measured force F); "measured" — the TCP from
    # the joint encoders, which adds the inner loop's tracking transients to the model error
    output: str = "reference"
    # the exploration e_k added to u_k in the collect phase (docs/outer_loop.md, "Exploration"):
    # "paper" — Sec. 4.2's e_k = Σ_{ω=1}^{10} (scale/ω) sin(kω), k the outer sample index: ω = 1..10 rad per
    # sample puts nearly all of it at 11-48 Hz (at h = 10 ms), where the inner loop, the command path and a
    # force estimate no longer act like the 4-state model; "multisine" — explore_components sines, log-spaced
    # over explore_band_hz, Schroeder's phases (crest factor about 2.7 on log-spaced lines), rms = explore_scale
    exploration: str = "paper"
    explore_scale: float = 1.0  # N: paper: the amplitude scale of the 1/ω series; multisine: its rms
    explore_band_hz: list[float] = dataclasses.field(default_factory=lambda: [0.3, 6.0])  # Hz, multisine only
    explore_components: int = 10  # multisine only
    s1_scale: float = 0.1  # s1(0) ~ U(±s1_scale) per axis and segment (x_d = G1 s1, m)
    s2_scale: float = 0.05  # s2(0) ~ U(±s2_scale) (x_e = G2 s2, m)

    def ignored_keys(self) -> list[tuple[str, tuple[str, ...], str]]:
        """``gamma`` is unused while ``discount_rate`` is set (:func:`torch_hri.outer.config.resolved_gamma`);
        the band and the number of components only shape the multisine."""
        out = []
        if self.method != "indirect":
            out.append(("intercept", ("method",), "the method is not indirect"))
        if self.discount_rate is not None:
            out.append(("gamma", ("discount_rate",), "discount_rate is set (γ = exp(−β h))"))
        if self.exploration != "multisine":
            out += [(k, ("exploration",), "exploration is not multisine")
                    for k in ("explore_band_hz", "explore_components")]
        return out


@dataclasses.dataclass
class AdmittanceConfig:
    # M_d [kg]: the held u steps ẍ_r by Δu/M_d every h; the inner loop's velocity transients after
    # each step become a force error (C_e + D_h) ė that the 4-state model does not contain, and its
    # ratio to u falls like 1/M_d (docs/hri_demo.md: M_d = 2 gives 2-3x larger gain errors)
    mass: list[float] = _f3(5.0, 5.0, 5.0)
    damping: list[float] = _f3(30.0, 30.0, 30.0)  # C_d [N·s/m]


@dataclasses.dataclass
class ContactConfig:
    """Unknown environment per axis: Sec. 4.2's C_e = 10, G_e = 100 on every axis, and M_e = 0 (the
    paper's damping–stiffness environment, eq. 7). With M_e > 0 the contact force needs the TCP's
    acceleration, whose tracking jitter then enters the measured force (docs/hri_demo.md)."""

    M_e: list[float] = _f3(0.0, 0.0, 0.0)  # kg per axis (x, y, z)
    C_e: list[float] = _f3(10.0, 10.0, 10.0)  # N·s/m per axis
    G_e: list[float] = _f3(100.0, 100.0, 100.0)  # N/m per axis


@dataclasses.dataclass
class HumanModelConfig:
    stiffness: float = 200.0  # K_h [N/m]
    damping: float = 20.0  # D_h [N·s/m]
    noise_std: float = 0.1  # N, white noise on the measured force (a wrist F/T sensor's order)
    max_force: float = 40.0  # N per axis
    # the scripted human (the exosystem's target, Sec. 3.2) acts: null = true in the batch demo, false in --viewer
    # (where the mouse is the human); true in the viewer adds it (tests, unattended runs)
    scripted: Optional[bool] = None


@dataclasses.dataclass
class InnerLoopConfig:
    # null: derived from the robot model (torch_hri.inner.defaults), for an arm other than the Panda
    k_i: Optional[list[float]] = dataclasses.field(default_factory=lambda: [50.0] * 7)
    # Sec. 5's K2 = 10 I tracks the 100 Hz steps of the held u too softly (13 mm TCP error, and the
    # admittance–contact loop oscillates); ours: stiffer on the heavy proximal joints
    K2: Optional[list[float]] = dataclasses.field(default_factory=lambda: [100.0, 100.0, 100.0, 100.0, 60.0, 60.0, 60.0])
    bound_margin: float = 0.05  # rad between the eq. 39 bounds and the joint limits
    # a continuous joint (a hinge without a range) has no limits for eq. 39: its barrier keeps the constant bound
    # -continuous_bound < z1 < continuous_bound around the reference (null: derived, torch_hri.inner.defaults)
    continuous_bound: Optional[float] = None  # rad, finite > 0; unused on an arm whose joints are all limited
    pinv: str = "damped"  # damped ((z2ᵀ)⁺ = z2/(‖z2‖² + ε²)), exact or substitute
    eps: float = 1e-3  # ε of the damped (z2ᵀ)⁺
    nn_variance: float = 1.5  # Sec. 5
    nn_gamma: float = 200.0  # Γ_i = 200 I_16
    nn_sigma: float = 0.02  # leakage σ of eq. 48
    nn_leakage: str = "e"  # e (e-modification), sigma (σ-modification) or none
    # per-signal input scales of [q_i − q_home,i, q̇_i, α_i, α̇_i] so that the operating region maps
    # into the centres' box [−1, 1]^4 (docs/paper_notes.md §2.6: unnormalised, the network is inert)
    nn_scale: list[float] = dataclasses.field(default_factory=lambda: [0.3, 0.5, 0.5, 3.0])
    # "nominal" (default): add M̂(q) q̈_r from the nominal model, as libfranka exposes M̂(q) on the real
    # robot; it removes the joint-1 velocity transient that otherwise corrupts the y-axis force data
    # (docs/hri_demo.md). "none": eq. 46 as printed.
    feedforward: str = "nominal"


@dataclasses.dataclass
class IKConfig:
    """Second-order closed-loop IK: q̈_r = J⁺(a* + k_d ė + k_p e − J̇ q̇_r) + (I − J⁺J)(k_n (q_home − q_r) − d_n q̇_r)."""

    kp: float = 900.0  # 1/s², pose error e = [x* − x; orientation error]
    kd: float = 60.0  # 1/s
    posture_gain: float = 25.0  # k_n, null-space pull to the home posture
    posture_damping: float = 10.0  # d_n
    damping: float = 1e-3  # λ of J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹


@dataclasses.dataclass
class PlantConfig(PlantSection):
    """``plant:`` the perturbed MuJoCo Panda (±20 % link masses, extra damping and friction by
    default): the controller's nominal model is wrong, as on a real robot."""


@dataclasses.dataclass
class DemoSensingConfig(SensingSection):
    """``sensing:`` the joint sensor and the command path of the demo (the keys of
    :class:`~torch_hri.sim.sensing.SensingSection`, docs/sensing.md). Off by default, so the demo's
    published numbers stay those of exact q, q̇ and an ideal actuator; on, the controller sees quantised,
    noisy q and q̇ and its torque goes through libfranka's low-pass, rate limiter and clip, the velocity
    guard and the one-sample delay, in the Python demo and inside the exported controller alike.
    ``f_noise_std`` defaults to 0: the demo's force-sensor noise is ``human.noise_std``."""

    enabled: bool = False
    f_noise_std: PerJoint = 0.0
    # where the measured TCP force comes from (docs/sensing.md, "The force a Panda measures"):
    # wrist_ft: exact contact + human force plus white noise (human.noise_std, f_noise_std);
    # joint_torque_estimate: the robot's own estimate from its joint-torque sensors and nominal model
    force_source: str = "wrist_ft"
    tau_noise_std: PerJoint = 0.005  # N·m, torque-sensor white noise (Panda datasheet: torque noise 0.005 Nm RMS)
    tau_resolution: PerJoint = 0.02  # N·m, torque-sensor step (Panda datasheet: torque resolution 0.02 Nm)
    # N·m, constant torque-sensor offset per joint; null: the offsets that read tcp_offset at the home posture
    tau_offset: PerJoint = None
    tcp_offset: list[float] = _f3(1.4, -0.4, 1.7)  # N, no-contact force estimate at home (franka_ros report)
    observer_gain: float = 100.0  # 1/s, K_O of the momentum observer (assumption; at most 1/dt)
    force_cutoff_hz: Optional[float] = 30.0  # Hz, low-pass of the TCP estimate (assumption); null = off
    force_pinv_damping: float = 1e-3  # λ of (Jᵀ)⁺ = (J Jᵀ + λ² I)⁻¹ J, as in the IK's J⁺
    # before the person takes the robot: hold the TCP at home and at ±calibration_offset along x, y, z with nothing
    # touching, fit the estimate's reading e(Δx) = e0 + S Δx and subtract it from then on (torch_hri.hri.calibration)
    bias_calibration: bool = False
    calibration_offset: float = 0.02  # m

    @property
    def estimates_force(self) -> bool:
        """True when the measured TCP force is the joint-torque estimate (it needs sensing on)."""
        return self.enabled and self.force_source == "joint_torque_estimate"

    def ignored_keys(self) -> list[tuple[str, tuple[str, ...], str]]:
        """:meth:`SensingSection.ignored_keys` plus the force-source rules: the torque-sensor keys are
        unused with ``wrist_ft``, ``f_noise_std`` with ``joint_torque_estimate`` (the noise comes from the
        torque sensors), ``tcp_offset`` when ``tau_offset`` is given. With sensing off ``force_source`` is
        left to :func:`validate_config`, which says why ``joint_torque_estimate`` needs sensing on."""
        out = [r for r in super().ignored_keys() if r[0] != "force_source"]
        if not self.enabled:
            return out
        if self.force_source == "wrist_ft":
            out += [(k, ("force_source",), "sensing.force_source is 'wrist_ft' (no joint-torque estimate)")
                    for k in TORQUE_SENSOR_KEYS]
        elif self.force_source == "joint_torque_estimate":
            out.append(("f_noise_std", ("force_source",), "sensing.force_source is 'joint_torque_estimate' "
                                                          "(the force noise comes from the torque sensors)"))
            if self.tau_offset is not None:
                out.append(("tcp_offset", ("tau_offset",), "sensing.tau_offset is given"))
            if not self.bias_calibration:
                out.append(("calibration_offset", ("bias_calibration",), "sensing.bias_calibration is false"))
        return out

    def validate(self, prefix: str = "sensing") -> None:
        """:meth:`SensingSection.validate` plus the force-source keys (ValueError naming ``prefix.key``)."""
        super().validate(prefix)
        if self.force_source not in FORCE_SOURCES:
            raise ValueError(f"{prefix}.force_source: expected one of {list(FORCE_SOURCES)}, got {self.force_source!r}")
        if self.force_source == "joint_torque_estimate" and not self.enabled:
            raise ValueError(f"{prefix}.force_source: 'joint_torque_estimate' needs {prefix}.enabled = true (it "
                             f"reads the measured q, qd and the torque the command path applies); to switch sensing "
                             f"off also set {prefix}.force_source=wrist_ft and identification.enabled=false (or run "
                             f"configs/hri_demo_ideal.yaml)")
        for key in ("tau_noise_std", "tau_resolution"):
            v = getattr(self, key)
            vals = [v] if not isinstance(v, list) else v
            if any(not (math.isfinite(float(x)) and float(x) >= 0) for x in vals):
                raise ValueError(f"{prefix}.{key}: every value must be finite and >= 0, got {v}")
        v = self.tau_offset
        if v is not None and any(not math.isfinite(float(x)) for x in ([v] if not isinstance(v, list) else v)):
            raise ValueError(f"{prefix}.tau_offset: every value must be finite (or null), got {v}")
        if len(self.tcp_offset) != 3 or not all(math.isfinite(float(x)) for x in self.tcp_offset):
            raise ValueError(f"{prefix}.tcp_offset: expected 3 finite values (x, y, z) in N, got {self.tcp_offset}")
        if not (math.isfinite(self.observer_gain) and self.observer_gain > 0):
            raise ValueError(f"{prefix}.observer_gain: must be finite and > 0 (at most 1/dt), got {self.observer_gain}")
        if self.force_cutoff_hz is not None and not (math.isfinite(self.force_cutoff_hz) and self.force_cutoff_hz > 0):
            raise ValueError(f"{prefix}.force_cutoff_hz: must be > 0 or null, got {self.force_cutoff_hz}")
        if not (math.isfinite(self.force_pinv_damping) and self.force_pinv_damping >= 0):
            raise ValueError(f"{prefix}.force_pinv_damping: must be finite and >= 0, got {self.force_pinv_damping}")
        if not (isinstance(self.calibration_offset, (int, float)) and math.isfinite(self.calibration_offset)
                and 0.001 <= self.calibration_offset <= 0.1):
            raise ValueError(f"{prefix}.calibration_offset: expected a TCP offset in [0.001, 0.1] m, got "
                             f"{self.calibration_offset!r}")


#: the keys of ``sensing:`` only the joint-torque estimate uses
TORQUE_SENSOR_KEYS = ("tau_noise_std", "tau_resolution", "tau_offset", "tcp_offset", "observer_gain",
                      "force_cutoff_hz", "force_pinv_damping", "bias_calibration", "calibration_offset")


@dataclasses.dataclass
class IdentificationConfig:
    """``identification:`` before the person takes the robot, nothing touching, the inner loop drives each joint
    along a multisine around home, and the links' inertial parameters are fitted to the joint-torque sensors'
    readings (:mod:`torch_hri.hri.identification`, docs/sensing.md). The identified model then replaces the
    model file's as the controller's nominal model, so the force estimate subtracts it too. Needs
    ``sensing.force_source: joint_torque_estimate`` (the torque sensors)."""

    enabled: bool = False
    duration: float = 20.0  # s of excitation (1 s fade in and out included); not part of the phases
    amplitude: float = 0.15  # rad, the peak offset of every joint from home
    band_hz: list[float] = dataclasses.field(default_factory=lambda: [0.1, 1.0])  # Hz, the sines' band
    components: int = 4  # sines per joint, each joint on its own frequencies
    prior_std: float = 0.3  # relative std of the prior around the file's parameters (mass, m·ℓ, m·ℓ²)
    cutoff_hz: float = 10.0  # Hz, the zero-phase low-pass of q, q̇ and τ_J before q̈ is formed
    seed_offset: int = 7919  # the sensors' noise streams run on sensing.seed + this (another stretch of time)

    def ignored_keys(self) -> list[tuple[str, tuple[str, ...], str]]:
        """Every other key is unused while ``enabled`` is false."""
        if self.enabled:
            return []
        return [(f.name, ("enabled",), "identification.enabled is false") for f in dataclasses.fields(self)
                if f.name != "enabled"]

    def validate(self, prefix: str = "identification") -> None:
        """ValueError naming ``prefix.key`` for a value out of range."""
        if not isinstance(self.enabled, bool):
            raise ValueError(f"{prefix}.enabled: expected true or false, got {self.enabled!r}")
        for key, lo, hi in (("duration", 4.0, 600.0), ("amplitude", 1e-3, 0.5), ("prior_std", 1e-3, 10.0),
                            ("cutoff_hz", 0.5, 100.0)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{prefix}.{key}: expected a number in [{lo:g}, {hi:g}], got {v!r}")
        b = self.band_hz
        if not (isinstance(b, list) and len(b) == 2 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in b)
                and 0 < b[0] < b[1] < self.cutoff_hz):
            raise ValueError(f"{prefix}.band_hz: expected [low, high] Hz with 0 < low < high < cutoff_hz = "
                             f"{self.cutoff_hz:g}, got {b!r}")
        if isinstance(self.components, bool) or not isinstance(self.components, int) or not 1 <= self.components <= 50:
            raise ValueError(f"{prefix}.components: expected an integer in [1, 50], got {self.components!r}")
        if isinstance(self.seed_offset, bool) or not isinstance(self.seed_offset, int) or not 0 <= self.seed_offset < 2**31:
            raise ValueError(f"{prefix}.seed_offset: expected an integer in [0, 2**31), got {self.seed_offset!r}")


@dataclasses.dataclass
class OutputConfig(OutputSection):
    """``output:`` the shared keys, TensorBoard and log periods, and the render size."""

    tb_every: int = 20  # inner steps between TensorBoard points
    log_every: int = 10  # inner steps between logged samples (plots, result.json)
    render_fps: int = 25  # Hz, frames per second of --render's MP4
    render_width: int = 480  # pixels
    render_height: int = 360  # pixels


@dataclasses.dataclass
class HRIDemoConfig:
    seed: int = 0  # exosystem draws and sensor noise
    phases: PhaseConfig = dataclasses.field(default_factory=PhaseConfig)
    outer: OuterLoopConfig = dataclasses.field(default_factory=OuterLoopConfig)
    admittance: AdmittanceConfig = dataclasses.field(default_factory=AdmittanceConfig)
    environment: ContactConfig = dataclasses.field(default_factory=ContactConfig)
    human: HumanModelConfig = dataclasses.field(default_factory=HumanModelConfig)
    inner: InnerLoopConfig = dataclasses.field(default_factory=InnerLoopConfig)
    ik: IKConfig = dataclasses.field(default_factory=IKConfig)
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    sensing: DemoSensingConfig = dataclasses.field(default_factory=DemoSensingConfig)
    identification: IdentificationConfig = dataclasses.field(default_factory=IdentificationConfig)
    output: OutputConfig = dataclasses.field(default_factory=OutputConfig)

    def ignored_keys(self) -> list[tuple[str, tuple[str, ...], str]]:
        """``human.noise_std`` (white noise on a wrist sensor's reading) is unused when the force comes from the
        joint-torque estimate, whose noise is the torque sensors' (:func:`torch_hri.config.check_ignored_keys`)."""
        if self.sensing.estimates_force:
            return [("human.noise_std", ("sensing.force_source",),
                     "sensing.force_source is 'joint_torque_estimate' (the force noise comes from the torque sensors)")]
        return []


def _bad(key: str, msg: str):
    raise ValueError(f"config key '{key}': {msg}")


def validate_config(cfg: HRIDemoConfig, dt: float = 1e-3) -> None:
    """Raise ValueError naming the key for out-of-range values (before anything is built)."""
    for key, v in (("seed", cfg.seed), ("plant.seed", cfg.plant.seed), ("sensing.seed", cfg.sensing.seed)):
        if seed_problem(v) is not None:
            _bad(key, seed_problem(v))
    p, o = cfg.phases, cfg.outer
    for key, v in (("phases.collect", p.collect), ("phases.segment", p.segment), ("outer.h", o.h)):
        if not (math.isfinite(v) and v > 0):
            _bad(key, f"must be a finite number > 0, got {v}")
    for key, v in (("phases.learn", p.learn), ("phases.apply", p.apply), ("phases.replay", p.replay)):
        if not (math.isfinite(v) and v >= 0):
            _bad(key, f"must be a finite number >= 0, got {v}")
    total = p.collect + p.learn + p.apply
    if not math.isfinite(total / dt) or total > 1e6:  # steps are counted in ints; a day of simulation is plenty
        _bad("phases", f"collect + learn + apply must be at most 1e6 s, got {total:g}")
    n_hold = o.h / dt
    if abs(n_hold - round(n_hold)) > 1e-9 or round(n_hold) < 1:
        _bad("outer.h", f"must be a multiple of the inner-loop step {dt} s, got {o.h}")
    seg_samples = p.segment / o.h
    if abs(seg_samples - round(seg_samples)) > 1e-6:
        _bad("phases.segment", f"must be a multiple of outer.h = {o.h} s, got {p.segment}")
    if p.replay > 1e5:  # three replays of it follow the run (the phases' own 1e6 s bound, in step with it)
        _bad("phases.replay", f"must be at most 1e5 s, got {p.replay:g}")
    for key, v in (("phases.collect", p.collect), ("phases.learn", p.learn), ("phases.apply", p.apply),
                   ("phases.replay", p.replay)):
        if abs(v / p.segment - round(v / p.segment)) > 1e-6:
            _bad(key, f"must be a multiple of phases.segment = {p.segment} s, got {v}")
    if round(seg_samples) <= o.N + 1:
        _bad("phases.segment", f"a segment of {round(seg_samples)} outer samples is too short for windows of N = {o.N}")
    if not isinstance(o.N, int) or o.N < 2:
        _bad("outer.N", f"must be an integer >= 2, got {o.N!r}")
    if o.N > MAX_N:  # before anything is allocated: the window's Bellman sums grow as N⁴
        _bad("outer.N", f"must be at most {MAX_N}, got {o.N}")
    need = opfb_memory_bytes(o.N, 1, round(p.collect / o.h), batch=3)  # one problem per Cartesian axis
    if need > MEMORY_LIMIT_BYTES:
        _bad("outer.N", f"windows of N = {o.N} would need about {need / 2**30:.3g} GiB for the outer loop's sums, "
                        f"above the {MEMORY_LIMIT_BYTES / 2**30:.3g} GiB limit; lower it")
    if o.method not in METHODS:
        _bad("outer.method", f"must be one of {list(METHODS)}, got {o.method!r}")
    if o.intercept not in INTERCEPTS:
        _bad("outer.intercept", f"must be one of {list(INTERCEPTS)}, got {o.intercept!r}")
    if o.output not in ("reference", "measured"):
        _bad("outer.output", f"must be 'reference' or 'measured', got {o.output!r}")
    if o.norm not in ("fro", "max", "spectral"):
        _bad("outer.norm", f"must be 'fro', 'max' or 'spectral', got {o.norm!r}")
    if o.discount_rate is not None:
        if not (math.isfinite(o.discount_rate) and o.discount_rate >= 0):
            _bad("outer.discount_rate", f"must be finite and >= 0, got {o.discount_rate}")
    elif not (0 < o.gamma <= 1):
        _bad("outer.gamma", f"must lie in (0, 1], got {o.gamma}")
    if not o.R > 0:
        _bad("outer.R", f"the input weight must be > 0, got {o.R}")
    for key in ("Q1", "Q2", "explore_scale", "s1_scale", "s2_scale"):
        v = getattr(o, key)
        if not (math.isfinite(v) and v >= 0):
            _bad(f"outer.{key}", f"must be finite and >= 0, got {v}")
    if o.exploration not in EXPLORATIONS:
        _bad("outer.exploration", f"must be one of {list(EXPLORATIONS)}, got {o.exploration!r}")
    if o.exploration == "multisine":
        band = o.explore_band_hz
        nyq = 0.5 / o.h
        if not (isinstance(band, list) and len(band) == 2 and all(math.isfinite(b) for b in band)
                and 0 < band[0] < band[1] < nyq):
            # low == high would put every sine on one frequency, where Schroeder's phases cancel them
            _bad("outer.explore_band_hz", f"expected [low, high] Hz with 0 < low < high < {nyq:g} (the outer "
                                          f"loop's Nyquist frequency), got {band}")
        if not (isinstance(o.explore_components, int) and 1 <= o.explore_components <= 1000):
            _bad("outer.explore_components", f"expected an integer in [1, 1000], got {o.explore_components!r}")
    if not (o.F1 < 0 and o.F2 < 0):
        _bad("outer.F1", f"the exosystems must be stable (F1, F2 < 0), got F1 = {o.F1}, F2 = {o.F2}")
    for sec, keys in (("admittance", ("mass", "damping")), ("environment", ("M_e", "C_e", "G_e"))):
        for key in keys:
            v = getattr(getattr(cfg, sec), key)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                _bad(f"{sec}.{key}", f"expected 3 finite values (x, y, z), got {v}")
            if sec == "admittance" and min(v) <= 0:
                _bad(f"{sec}.{key}", f"must be > 0 per axis, got {v}")
            if sec == "environment" and min(v) < 0:
                _bad(f"{sec}.{key}", f"must be >= 0 per axis, got {v}")
    for key in ("k_i", "K2"):
        v = getattr(cfg.inner, key)
        if v is not None and (len(v) == 0 or min(v) <= 0):  # the count is checked against the robot (builders.inner_gains)
            _bad(f"inner.{key}", f"expected one value > 0 per joint (or null: derived from the model), got {v}")
    if cfg.inner.feedforward not in ("none", "nominal"):
        _bad("inner.feedforward", f"must be 'none' or 'nominal', got {cfg.inner.feedforward!r}")
    if len(cfg.inner.nn_scale) != 4 or min(cfg.inner.nn_scale) <= 0:
        _bad("inner.nn_scale", f"expected 4 values > 0 (q, q̇, α, α̇), got {cfg.inner.nn_scale}")
    cfg.sensing.validate("sensing")
    cfg.identification.validate("identification")
    if cfg.identification.enabled and not cfg.sensing.estimates_force:
        _bad("identification.enabled", "the identification fits the joint-torque sensors' readings: it needs "
                                       "sensing.enabled = true and sensing.force_source = joint_torque_estimate")
    if cfg.sensing.estimates_force and cfg.sensing.observer_gain * dt > 1 + 1e-12:
        _bad("sensing.observer_gain", f"must be at most 1/dt = {1 / dt:g} 1/s (the observer's gain per sample is "
                                      f"K_O dt <= 1), got {cfg.sensing.observer_gain}")
    if cfg.output.log_every < 1 or cfg.output.tb_every < 1:
        _bad("output.log_every", "log_every and tb_every must be >= 1")


def validate_learning(cfg: HRIDemoConfig, dt: float = 1e-3) -> None:
    """Raise ValueError naming the key when the collect phase cannot feed the outer loop's solve.

    Checked before anything is built or written (the double loop always learns at the end of
    ``collect``): at least :data:`MIN_EPISODES` episodes for ``outer.method``, and enough windows —
    VI/PI: E·(T − N) ≥ (4N)(4N + 1)/2, the unknowns of P̄; indirect: episodes longer than the
    instruments' reach T > max(N, N_i + 4N) and E·(T − that) ≥ 5·N_i + 4 equations (N_i = min(N, 2)) —
    with E episodes of T = ``phases.segment / outer.h`` outer samples. :func:`validate_config` first.
    """
    validate_config(cfg, dt)
    p, o = cfg.phases, cfg.outer
    E = int(round(p.collect / p.segment))
    T = int(round(p.segment / o.h))
    need = MIN_EPISODES[o.method]
    if E < need:
        _bad("phases.collect", f"{p.collect:g} s of collection is {E} episode(s) of phases.segment = {p.segment:g} s; "
                               f"outer.method = {o.method} needs at least {need} (distinct s1(0):s2(0) ratios, "
                               f"docs/paper_notes.md §1.7): set phases.collect >= {need * p.segment:g}")
    if o.method == "indirect":
        Ni = min(o.N, 2)
        start = max(o.N, Ni + 4 * o.N)
        if T <= start:
            _bad("phases.segment", f"an episode of {T} outer samples is too short for the indirect method's "
                                   f"instruments with outer.N = {o.N} (need more than {start}: phases.segment > "
                                   f"{start * o.h:g} s)")
        if E * (T - start) < 5 * Ni + 4:
            _bad("phases.collect", f"{E} episode(s) give {E * (T - start)} equations, fewer than the "
                                   f"{5 * Ni + 4} the indirect method needs; collect longer")
    else:
        unknowns = 4 * o.N * (4 * o.N + 1) // 2
        if E * (T - o.N) < unknowns:
            _bad("phases.collect", f"{E} episode(s) of {T} outer samples give {E * (T - o.N)} windows, fewer than "
                                   f"the {unknowns} unknowns of P̄ (outer.N = {o.N}); collect longer or use longer "
                                   f"segments")
