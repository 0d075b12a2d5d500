"""The TCP force a Panda really measures: no wrist sensor, an estimate from its link-side joint-torque
sensors and its own rigid-body model (libfranka's ``tau_ext_hat_filtered`` / ``O_F_ext_hat_K``).

The plant obeys (MuJoCo, joint damping D, Coulomb friction and link masses the controller does not know)::

    M(q) q̈ + C(q, q̇) q̇ + G(q) + D q̇ = τ_J + Jᵀ(q) F_ext          τ_J: the torque the links receive

Per 1 ms sample k, :class:`JointTorqueForceEstimate` does what the robot does, with the controller's
*nominal* model (M̂, b̂ = Ĉq̇ + Ĝ, D̂ from :class:`~torch_hri.robots.panda.Panda`; nothing new is modelled):

1. **Torque sensors** (:meth:`JointTorqueForceEstimate.sense_torque`, once the applied torque is known)::

       τ_J,m = Δ_τ · round((τ_J + o + σ_τ n) / Δ_τ)      n ~ N(0, 1) per joint, o a constant offset

   The sensors are link-side, after the drive (libfranka documents ``tau_J`` as the "measured link-side joint
   torque sensor signals"): τ_J = τ_motor + losses, where ``losses`` is what the plant's unmodelled drive
   friction and extra damping took (:meth:`~torch_hri.sim.mujoco_plant.MujocoPlant.joint_losses`), so those
   never reach the estimate, as on the robot; the nominal joint damping and rotor inertia (armature) stay in
   the nominal model on both sides and cancel.

   n from the counter-based generator of :mod:`torch_hri.prng` (stream :data:`STREAM_TORQUE_SENSOR` of the
   seed; at torque sample k the normals of counters k·n … k·n + n − 1), Δ_τ = 0: no quantisation.

2. **Generalized-momentum observer** (De Luca & Mattone 2003) in its discrete form. With p = M q̇,
   ṗ = τ_J + Jᵀ F_ext + Cᵀq̇ − G − D q̇, and over one step of the plant's integrator
   (semi-implicit, damping implicit: MuJoCo's ``implicitfast``) the momentum balance is exactly::

       y_k = M̂(q_{k−1}) (q̇_k − q̇_{k−1}) / dt + D̂ q̇_k + b̂(q_{k−1}, q̇_{k−1}) − τ_J,m,{k−1}    (B, n)
       r_k = r_{k−1} + a_O (y_k − r_{k−1}),      a_O = K_O dt   (K_O = 1/dt: r = y, no filtering)

   Δp − Ṁq̇ dt = M̂ Δq̇: the observer never forms q̈ on its own; the difference appears only inside the
   first-order filter of gain K_O, which is what r = K_O (p − ∫(τ + Cᵀq̇ − G + r)) does in continuous
   time. On the exact model without noise y_k = J(q_{k−1})ᵀ F_ext,{k−1} to round-off (tested against
   MuJoCo), so the estimate lags the true force by one sample plus the filters.

3. **To the TCP** through the damped pseudo-inverse of the 6-D Jacobian's transpose, as the robot maps
   its external torque to ``O_F_ext_hat_K``, keeping the force::

       ŵ_k = (J Jᵀ + λ² I₆)⁻¹ J r_k,      J = J(q_k) (6, n),   F̂_raw = ŵ_k[:3]            (B, 3)

4. **Low-pass** (first order, libfranka's ``lowpassFilter`` form): F̂_k = F̂_{k−1} + a_f (F̂_raw − F̂_{k−1}),
   a_f = dt / (dt + 1/(2π f_c)); ``cutoff_hz`` None: no filter.

Sign: F̂ estimates F_ext, the force the environment and the human put on the TCP — the same F a wrist
sensor reports. The observer starts at r = 0 at :meth:`reset` (its integral starts there, as on the
robot), so the first sample reads 0. Every input is the measured state the controller sees.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from torch import Tensor

from ..prng import counter_normal, stream_key
from ..validation import per_joint
from .libfranka import lowpass_gain

__all__ = ["JointTorqueForceEstimate", "check_estimate_args", "STREAM_TORQUE_SENSOR", "FORCE_SOURCES", "offset_from_tcp_force", "build_force_estimate",
           "ForceErrorStats", "FORCE_SENSOR_DEFINITIONS"]

#: ``sensing.force_source``: a wrist F/T sensor (exact force + white noise) or the joint-torque estimate
FORCE_SOURCES = ("wrist_ft", "joint_torque_estimate")

#: stream of the counter-based generator for the joint-torque sensor noise (the scenario uses 1 and 2,
#: the joint sensor 3)
STREAM_TORQUE_SENSOR = 4


def check_estimate_args(dt, observer_gain: float, cutoff_hz: Optional[float], pinv_damping: float) -> None:
    """ValueError naming the first bad scalar argument of an estimate (this one and its deployable twin,
    :class:`torch_hri.deploy.force_estimate.JointTorqueForceEstimateModule`)."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    if not (math.isfinite(observer_gain) and 0 < observer_gain * dt <= 1 + 1e-12):
        raise ValueError(f"observer_gain: must lie in (0, 1/dt = {1 / dt:g}] 1/s, got {observer_gain}")
    if cutoff_hz is not None and not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ValueError(f"cutoff_hz: must be > 0 or None, got {cutoff_hz}")
    if not (math.isfinite(pinv_damping) and pinv_damping >= 0):
        raise ValueError(f"pinv_damping: must be finite and >= 0, got {pinv_damping}")


def offset_from_tcp_force(robot, q: Tensor, force: Sequence[float]) -> list[float]:
    """Per-joint sensor offsets o (n,) whose no-contact estimate at posture ``q`` (n,) is ``force`` (3,) [N]:
    o = −J(q)ᵀ [force; 0] (step 2 reads −o as the external torque, step 3 maps J(q)ᵀ[F; 0] back to F)."""
    _, _, J6 = robot.fk_jacobian(q.to(torch.float64)[None])
    w = torch.zeros(J6.shape[-2], dtype=torch.float64)
    w[:3] = torch.as_tensor(force, dtype=torch.float64)
    return (-(J6[0].transpose(-1, -2) @ w)).tolist()


class JointTorqueForceEstimate:
    """The TCP force from joint-torque sensors, a momentum observer and the nominal model (module docstring).

    Args:
        robot: the controller's nominal model: ``inverse_dynamics(q, q̇, q̈)`` = M̂q̈ + b̂ (B, n),
            ``fk_jacobian(q)`` → (p, R, J (B, 6, n)), ``n_dof``; its MJCF joint damping (``robot.model.dof_damping``)
            is D̂ when it has one (the nominal file's damping is part of the nominal model), else 0.
        dt: sample time [s].
        tau_noise_std, tau_resolution, tau_offset: σ_τ, Δ_τ [N·m] (>= 0) and o [N·m], scalar or (n,).
        observer_gain: K_O [1/s], 0 < K_O <= 1/dt.
        cutoff_hz: f_c of the output low-pass [Hz] or None (off).
        pinv_damping: λ of the pseudo-inverse [same units as J], >= 0.
        torque_limit: (n,) the plant's clip of τ_J [N·m] or None: the joints receive the clipped torque.
        seed: seed of the noise stream; :meth:`reset` restarts it.
    """

    def __init__(self, robot, dt: float, *, tau_noise_std: float | Sequence[float] = 0.0,
                 tau_resolution: float | Sequence[float] = 0.0, tau_offset: float | Sequence[float] = 0.0,
                 observer_gain: float = 100.0, cutoff_hz: Optional[float] = None, pinv_damping: float = 1e-3,
                 torque_limit: Optional[Sequence[float] | Tensor] = None, seed: int = 0,
                 dtype: torch.dtype = torch.float64) -> None:
        check_estimate_args(dt, observer_gain, cutoff_hz, pinv_damping)
        n = self.n_dof = int(robot.n_dof)
        self.robot, self.dt, self.dtype = robot, float(dt), dtype
        self.sigma = per_joint("tau_noise_std", tau_noise_std, n, dtype, sign="nonnegative")
        self.resolution = per_joint("tau_resolution", tau_resolution, n, dtype, sign="nonnegative")
        self.offset = per_joint("tau_offset", tau_offset, n, dtype, sign="any")
        self.a_obs = min(1.0, float(observer_gain) * self.dt)
        self.a_f = 1.0 if cutoff_hz is None else lowpass_gain(self.dt, float(cutoff_hz))
        self.lam2 = float(pinv_damping) ** 2
        damping = getattr(getattr(robot, "model", None), "dof_damping", None)
        self.damping = (torch.zeros(n, dtype=dtype) if damping is None
                        else torch.as_tensor(damping[:n].copy(), dtype=dtype))
        self.torque_limit = None if torque_limit is None else torch.as_tensor(torque_limit, dtype=dtype)
        self.key = stream_key(int(seed), STREAM_TORQUE_SENSOR)
        self.reset()

    def reset(self) -> None:
        """Restart the noise stream, clear the observer (r = 0) and the filter; the next call primes."""
        self.count = 0
        self.tau_m: Optional[Tensor] = None  # τ_J,m of the last applied torque
        self.prev: Optional[tuple[Tensor, Tensor]] = None  # (q, q̇) of the previous sample
        self.r: Optional[Tensor] = None  # (B, n) observer residual ≈ Jᵀ F_ext
        self.F: Optional[Tensor] = None  # (B, 3) filtered estimate

    def sense_torque(self, tau_applied: Tensor, losses: Optional[Tensor] = None) -> Tensor:
        """τ_J,m (B, n) of the torque the plant applies this sample (step 1); kept for the next call.

        ``losses``: (B, n) the torque the drive's unmodelled friction and damping took this sample
        (:meth:`~torch_hri.sim.mujoco_plant.MujocoPlant.joint_losses`), or None (0). The sensors are link-side,
        after the drive: they read the clipped motor torque plus these losses."""
        tau = tau_applied.to(self.dtype)
        if self.torque_limit is not None:
            tau = torch.maximum(torch.minimum(tau, self.torque_limit), -self.torque_limit)
        if losses is not None:
            tau = tau + losses.to(self.dtype)
        z = counter_normal(self.key, self.count * tau.numel() + torch.arange(tau.numel(), dtype=torch.int64))
        x = tau + self.offset + self.sigma * z.reshape(tau.shape).to(self.dtype)
        safe = torch.where(self.resolution > 0, self.resolution, torch.ones_like(self.resolution))
        self.tau_m = torch.where(self.resolution > 0, torch.round(x / safe) * safe, x)
        self.count += 1
        return self.tau_m

    def __call__(self, q: Tensor, qd: Tensor) -> Tensor:
        """F̂ (B, 3) at the measured q, q̇ (B, n) of this sample (steps 2-4)."""
        q, qd = q.to(self.dtype), qd.to(self.dtype)
        if self.prev is None or self.tau_m is None:
            self.r = torch.zeros_like(qd)
        else:
            q_prev, qd_prev = self.prev
            # M̂ Δq̇/dt + b̂ as one inverse-dynamics pass (RNEA; forming M̂ costs several times more)
            y = self.robot.inverse_dynamics(q_prev, qd_prev, (qd - qd_prev) / self.dt) + self.damping * qd - self.tau_m
            self.r = self.r + self.a_obs * (y - self.r)
        self.prev = (q, qd)
        _, _, J = self.robot.fk_jacobian(q)
        JJt = J @ J.transpose(-1, -2) + self.lam2 * torch.eye(J.shape[-2], dtype=J.dtype)
        raw = torch.linalg.solve(JJt, (J @ self.r[..., None]))[..., :3, 0]
        self.F = raw if self.F is None else self.F + self.a_f * (raw - self.F)
        return self.F.clone()


#: What :class:`ForceErrorStats` reports, in words (result.json "definitions").
FORCE_SENSOR_DEFINITIONS = {
    "source": "sensing.force_source: wrist_ft (exact contact + human force plus white noise) or "
              "joint_torque_estimate (joint-torque sensors, momentum observer, nominal model; docs/sensing.md)",
    "error_mean_N": "per axis [x, y, z], mean over the collect phase's 1 kHz samples of F_measured - F_true, "
                    "F_true = F_env + F_h at the TCP, before any filtering the outer loop applies (N)",
    "error_std_N": "per axis, standard deviation of that error over the same samples (N)",
    "error_rms_N": "per axis, root mean square of that error (N)",
    "calibration": "only with sensing.bias_calibration: the no-contact fit e(dx) = offset_N + gain_N_per_m dx of the "
                   "estimate's reading at the held TCP offsets poses_m, its rms residual per axis and its duration "
                   "(torch_hri.hri.calibration)",
    "corrected": "only with sensing.bias_calibration: error_mean_N / error_std_N / error_rms_N of the corrected "
                 "force, what the outer loop and the controller use",
}


class ForceErrorStats:
    """Running sums of the force error e (B, 3) over samples: mean, std and rms per axis, cheap per step."""

    def __init__(self) -> None:
        self.n = 0
        self.s1: Optional[Tensor] = None
        self.s2: Optional[Tensor] = None

    def add(self, e: Tensor) -> None:
        """One sample's error (B, 3) (robots pooled)."""
        e = e.detach().to(torch.float64).reshape(-1, e.shape[-1])
        s1, s2 = e.sum(0), (e * e).sum(0)
        self.s1 = s1 if self.s1 is None else self.s1 + s1
        self.s2 = s2 if self.s2 is None else self.s2 + s2
        self.n += e.shape[0]

    def summary(self) -> dict:
        """``error_mean_N``, ``error_std_N``, ``error_rms_N`` as [x, y, z] lists (None before any sample)."""
        if self.n == 0:
            return {"error_mean_N": None, "error_std_N": None, "error_rms_N": None}
        mean, ms = self.s1 / self.n, self.s2 / self.n
        return {"error_mean_N": mean.tolist(), "error_std_N": (ms - mean ** 2).clamp_min(0).sqrt().tolist(),
                "error_rms_N": ms.sqrt().tolist()}


def build_force_estimate(section, robot, plant) -> Optional[JointTorqueForceEstimate]:
    """The estimate of a ``sensing:`` section with the force-source keys (``torch_hri.hri.config.DemoSensingConfig``),
    or None unless ``section.estimates_force`` (``enabled`` and ``force_source == "joint_torque_estimate"``). ``robot``: the nominal model;
    ``plant``: supplies ``dt`` and ``torque_limit`` (the clip of the applied torque). ``tau_offset: null`` takes
    :func:`offset_from_tcp_force` of ``tcp_offset`` at ``robot.q_home``."""
    if not section.estimates_force:
        return None
    offset = section.tau_offset
    if offset is None:
        offset = offset_from_tcp_force(robot, robot.q_home, section.tcp_offset)
    return JointTorqueForceEstimate(
        robot, plant.dt, tau_noise_std=section.tau_noise_std, tau_resolution=section.tau_resolution,
        tau_offset=offset, observer_gain=section.observer_gain, cutoff_hz=section.force_cutoff_hz,
        pinv_damping=section.force_pinv_damping, torque_limit=getattr(plant, "torque_limit", None),
        seed=section.seed, dtype=getattr(plant, "dtype", torch.float64))
