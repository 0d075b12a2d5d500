"""What a torque-controlled arm's controller really gets: quantised, noisy joint positions, measured
velocities and a noisy external-force estimate; and the config section that builds the sensor and the
command path (torque low-pass, rate limiter, clip, velocity guard, one-sample delay).

:class:`JointSensor` maps the true (q, q̇, f) of a simulation to the measured ones, per sample::

    q_m  = Δ · round((q + n_q) / Δ)                  encoder with resolution Δ (Δ = 0: no quantisation)
    q̇_m  = q̇ + n_q̇                                   "measured": the robot's own velocity estimate, as
                                                     libfranka hands it over (RobotState::dq)
    q̇_m  = (q_m,k − q_m,k−1) / dt                    "difference": the client differentiates q_m itself
    f_m  = f + n_f

with independent zero-mean Gaussian n_q, n_q̇, n_f of per-joint (per-axis) standard deviations.
They come from the counter-based generator of :mod:`torch_hri.prng` (stream
:data:`STREAM_SENSOR` of the seed): at the k-th sample since :meth:`JointSensor.reset` the module draws
the standard normals of counters k·c … k·c + c − 1, c = numel(q) + numel(q̇) + numel(f), in that order
(q's, then q̇'s, then f's, each in row-major order), and scales them by the standard deviations. The
state is one int64 step counter, so the sensor scripts, exports with ``torch.export`` and saves with
the module, and a C++ program running the saved module draws the same numbers. A reset sets the counter
to 0: every rollout that starts with a reset sees the same noise (controllers are compared on equal
terms) and a run is reproducible. An optional first-order low-pass on q̇_m (``dq_cutoff_hz``) is the
filter a client would add. The defaults of :class:`SensingSection` and their sources are in
docs/sensing.md.

Shapes: q, q̇ (*B, n); f (*B, m). float32 or float64; the normals are drawn in float64 whatever the
dtype, so float32 and float64 runs see the same noise. Branch-free (``torch.where`` on the state), so
``torch.export`` traces it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..prng import counter_normal, stream_key
from .libfranka import (LIBFRANKA_MAX_TORQUE_RATE, JointVelocityGuard, TorqueRateLimiter, lowpass_gain,
                             state_like, torque_rate_metrics, velocity_limit_violations)
from ..validation import check_batch_shape, per_joint

__all__ = ["JointSensor", "STREAM_SENSOR", "SensingSection", "CommandPath", "DQ_SOURCES", "resolve_per_joint", "command_path",
           "command_metrics", "COMMAND_METRIC_DEFINITIONS"]

#: How q̇_m is formed (module docstring).
DQ_SOURCES = ("measured", "difference")

PerJoint = Union[float, List[float], None]

#: stream of the counter-based generator for the sensor noise (the demo scenario uses streams 1 and 2)
STREAM_SENSOR = 3


#: eager runs draw the normals of up to this many samples at once (never more than _BLOCK_ENTRIES numbers)
_BLOCK_STEPS = 1000
_BLOCK_ENTRIES = 1 << 14


class JointSensor(nn.Module):
    """Measured (q, q̇, f) from the true ones (module docstring).

    Eager calls draw the normals of the next samples at once (at most :data:`_BLOCK_STEPS`, at most
    :data:`_BLOCK_ENTRIES` numbers, a size that stays in cache) and serve them from there: the generator is stateless, so the block holds exactly the numbers the per-sample draw gives
    (elementwise ops on a longer counter; tested bitwise), at a fraction of the per-op cost of a 1 kHz
    loop. Scripted and exported modules draw per sample (the cache is not part of the module's state).

    Args:
        n_dof: n joints; force_dim: m, the size of f.
        dt: sample time [s].
        q_resolution: Δ per joint [rad], scalar or (n,), >= 0 (0: no quantisation).
        q_noise_std, dq_noise_std: per joint [rad], [rad/s], >= 0. f_noise_std: per axis [N], >= 0.
        dq_source: one of :data:`DQ_SOURCES`.
        dq_cutoff_hz: optional first-order low-pass on q̇_m [Hz] (None: none).
        seed: seed of the noise generator; :meth:`reset` restarts its stream.
    """

    def __init__(self, n_dof: int, force_dim: int = 3, dt: float = 1e-3, q_resolution: float | Sequence[float] = 0.0,
                 q_noise_std: float | Sequence[float] = 0.0, dq_noise_std: float | Sequence[float] = 0.0,
                 f_noise_std: float | Sequence[float] = 0.0, dq_source: str = "measured",
                 dq_cutoff_hz: Optional[float] = None, seed: int = 0, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if not (isinstance(n_dof, int) and n_dof >= 1 and isinstance(force_dim, int) and force_dim >= 1):
            raise ValueError(f"n_dof, force_dim: expected positive integers, got {n_dof!r}, {force_dim!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
        if dq_source not in DQ_SOURCES:
            raise ValueError(f"dq_source: expected one of {DQ_SOURCES}, got {dq_source!r}")
        if dq_cutoff_hz is not None and not (math.isfinite(dq_cutoff_hz) and dq_cutoff_hz > 0):
            raise ValueError(f"dq_cutoff_hz: must be a finite number > 0 or None, got {dq_cutoff_hz!r}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"seed: expected an integer, got {seed!r}")
        self.n_dof, self.force_dim, self.dt = n_dof, force_dim, float(dt)
        self.dq_difference = dq_source == "difference"
        self.dq_source = dq_source
        self.dq_gain = 1.0 if dq_cutoff_hz is None else lowpass_gain(self.dt, float(dq_cutoff_hz))
        self.seed = int(seed)
        self.key = stream_key(self.seed, STREAM_SENSOR)
        nn_ = "nonnegative"
        self.register_buffer("q_resolution", per_joint("q_resolution", q_resolution, n_dof, dtype, sign=nn_))
        self.register_buffer("q_noise_std", per_joint("q_noise_std", q_noise_std, n_dof, dtype, sign=nn_))
        self.register_buffer("dq_noise_std", per_joint("dq_noise_std", dq_noise_std, n_dof, dtype, sign=nn_))
        self.register_buffer("f_noise_std", per_joint("f_noise_std", f_noise_std, force_dim, dtype, sign=nn_))
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))
        self.register_buffer("last_q", torch.zeros(n_dof, dtype=dtype))
        self.register_buffer("last_dq", torch.zeros(n_dof, dtype=dtype))
        self.register_buffer("primed", torch.zeros((), dtype=torch.bool))

    __jit_ignored_attributes__ = ["_block"]

    def _normals(self, q: Tensor, qd: Tensor, f: Tensor, k: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        """The standard normals of sample k (int64 ()) for q, q̇, f (module docstring), in their shapes, float64."""
        nq, nd, nf = q.numel(), qd.numel(), f.numel()
        c = nq + nd + nf
        if not torch.jit.is_scripting() and not torch.compiler.is_compiling():
            z = self._cached_normals(int(k), c, q.device)
        else:
            counter = k.to(q.device) * c + torch.arange(c, dtype=torch.int64, device=q.device)
            z = counter_normal(self.key, counter)
        return z[:nq].reshape(q.shape), z[nq:nq + nd].reshape(qd.shape), z[nq + nd:].reshape(f.shape)

    @torch.jit.unused
    def _cached_normals(self, k: int, c: int, device: torch.device) -> Tensor:
        """Eager: the c normals of sample k from the block cache (class docstring), float64 (c,)."""
        block = self.__dict__.get("_block")  # (first sample, c, device, normals (steps, c))
        if block is None or block[1] != c or block[2] != device or not block[0] <= k < block[0] + block[3].shape[0]:
            steps = max(1, min(_BLOCK_STEPS, _BLOCK_ENTRIES // c))
            counter = k * c + torch.arange(steps * c, dtype=torch.int64, device=device)
            block = (k, c, device, counter_normal(self.key, counter).reshape(steps, c))
            self.__dict__["_block"] = block
        return block[3][k - block[0]]

    def __getstate__(self):  # copies and pickles leave the cache behind (it is recomputed on demand)
        state = self.__dict__.copy()
        state.pop("_block", None)
        return state

    def quantise(self, q: Tensor) -> Tensor:
        """Δ · round(q / Δ) per joint (joints with Δ = 0 pass through): (*B, n)."""
        res = self.q_resolution.to(q.dtype)
        safe = torch.where(res > 0, res, torch.ones_like(res))
        return torch.where(res > 0, torch.round(q / safe) * safe, q)

    def forward(self, q: Tensor, qd: Tensor, f: Tensor, step: Optional[Tensor] = None) -> Tuple[Tensor, Tensor, Tensor]:
        """(q_m: (*B, n), q̇_m: (*B, n), f_m: (*B, m)) for the true q, q̇, f.

        ``step``: the sample index k (int64 ()) to draw for; None: the module's own counter (samples since
        :meth:`reset`). A compiled program should pass it from an input (the deployed loop passes
        k = round(t / dt)): AOTInductor treats buffers as constants and folds what depends on them alone,
        so a self-advancing counter would freeze there.
        """
        k = self.count if step is None else step.to(torch.int64)
        zq, zd, zf = self._normals(q, qd, f, k)
        q_m = self.quantise(q + zq.to(q.dtype) * self.q_noise_std.to(q.dtype))
        if self.dq_difference:
            # no previous sample yet: the first reading is the true velocity
            last_q = state_like(self.last_q, q_m, self.primed, "JointSensor")
            dq = torch.where(self.primed, (q_m - last_q) / self.dt, qd)
        else:
            dq = qd + zd.to(qd.dtype) * self.dq_noise_std.to(qd.dtype)
        if self.dq_gain < 1.0:
            last = state_like(self.last_dq, dq, self.primed, "JointSensor")
            dq = torch.where(self.primed, last + self.dq_gain * (dq - last), dq)
        f_m = f + zf.to(f.dtype) * self.f_noise_std.to(f.dtype)
        self.last_q = q_m.detach()
        self.last_dq = dq.detach()
        self.primed = torch.ones((), dtype=torch.bool, device=q.device)
        self.count = k + 1
        return q_m, dq, f_m

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """Restart the noise stream, forget the previous sample; ``batch_shape`` sizes the state."""
        if not torch.jit.is_scripting():
            check_batch_shape(batch_shape)
        self.count = torch.zeros((), dtype=torch.int64, device=self.count.device)
        self.last_q = torch.zeros(list(batch_shape) + [self.n_dof], dtype=self.last_q.dtype, device=self.last_q.device)
        self.last_dq = torch.zeros_like(self.last_q)
        self.primed = torch.zeros((), dtype=torch.bool, device=self.last_q.device)

    def extra_repr(self) -> str:
        return f"n_dof={self.n_dof}, force_dim={self.force_dim}, dt={self.dt}, dq_source={self.dq_source}, seed={self.seed}"


class CommandPath(nn.Module):
    """Controller torque → what the motors get: velocity guard, libfranka low-pass + rate limit + clip,
    optional one-sample delay. Any piece may be None (absent).

    ``forward(tau, qd_m) -> (tau_sent, tau_applied, rate_clipped)``: ``tau_sent`` (*B, n) the command
    after the guard (what the robot's interface receives: the rate metrics are of this signal),
    ``tau_applied`` what acts on the plant this sample (after the limiter, delayed if ``delay``),
    ``rate_clipped`` (*B, n) bool where the limiter clipped the rate.
    """

    def __init__(self, n_dof: int, limiter: Optional[TorqueRateLimiter] = None,
                 guard: Optional[JointVelocityGuard] = None, delay: bool = False,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.n_dof = int(n_dof)
        self.limiter = limiter
        self.guard = guard
        self.delay = bool(delay)
        self.register_buffer("held", torch.zeros(n_dof, dtype=dtype))
        self.register_buffer("primed", torch.zeros((), dtype=torch.bool))

    def forward(self, tau: Tensor, qd_m: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        """(τ sent, τ applied, rate-clipped mask), each (*B, n)."""
        guard = self.guard
        if guard is not None:
            tau = guard(tau, qd_m)
        sent = tau
        limiter = self.limiter
        if limiter is not None:
            out, clipped = limiter(tau)
        else:
            out, clipped = tau, torch.zeros(tau.shape, dtype=torch.bool, device=tau.device)
        if self.delay:
            applied = torch.where(self.primed, state_like(self.held, out, self.primed, "CommandPath"), out)
            self.held = out.detach()
            self.primed = torch.ones((), dtype=torch.bool, device=tau.device)
        else:
            applied = out
        return sent, applied, clipped

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """Clear the limiter's memory and the delay line."""
        limiter = self.limiter
        if limiter is not None:
            limiter.reset(batch_shape)
        self.held = torch.zeros(list(batch_shape) + [self.n_dof], dtype=self.held.dtype, device=self.held.device)
        self.primed = torch.zeros((), dtype=torch.bool, device=self.held.device)


def resolve_per_joint(name: str, value: PerJoint, n: int, default=None) -> Optional[List[float]]:
    """A per-joint config value as n floats: a scalar is broadcast, a list must have n entries; ``None``
    takes ``default`` (a list, a scalar, a callable returning either, or None: stays None).

    Raises ValueError naming ``name`` for a list of the wrong length or a non-finite entry.
    """
    if value is None:
        value = default() if callable(default) else default
        if value is None:
            return None
    if isinstance(value, torch.Tensor):
        value = value.tolist()
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        vals = [float(value)] * n
    else:
        vals = [float(v) for v in value]
        if len(vals) != n:
            raise ValueError(f"{name}: expected a scalar or {n} values (one per joint), got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: every value must be finite, got {vals}")
    return vals


@dataclasses.dataclass
class SensingSection:
    """``sensing:`` sensors and command path of a simulated torque-controlled arm (docs/sensing.md).

    Per-joint entries take a scalar (all joints), a list of n values, or ``null``: derived from the
    robot model where it has the number (``torque_limit``, ``velocity_limit``), else off.
    """

    enabled: bool = True  # false: exact q, q̇, f and an ideal actuator (the earlier setting)
    seed: int = 0  # noise generator seed (mod 2^32); every rollout starts its stream from the beginning
    q_resolution: PerJoint = 1e-5  # encoder step Δ [rad]; 0 = no quantisation
    q_noise_std: PerJoint = 5e-6  # [rad] std of the white noise on q_m
    dq_source: str = "measured"  # "measured" (robot's estimate + noise) or "difference" (client-side)
    dq_noise_std: PerJoint = 1e-3  # [rad/s] std of the noise on q̇_m, for dq_source = measured
    dq_cutoff_hz: Optional[float] = None  # [Hz] client-side low-pass on q̇_m; null = off
    f_noise_std: PerJoint = 0.1  # [N] std of the force-sensor noise, per force axis
    command_delay: bool = True  # the torque computed at sample k acts from sample k+1
    rate_limiter: bool = True  # libfranka limitRate on the torque command
    max_torque_rate: PerJoint = 1000.0  # [N·m/s] of the rate limiter
    torque_cutoff_hz: Optional[float] = 100.0  # [Hz] libfranka's command low-pass; null = off
    torque_limit: PerJoint = None  # [N·m]; null: the model's
    velocity_limit: PerJoint = None  # q̇_max [rad/s]; null: the model's ``velocity_limit`` if any
    velocity_guard: bool = True  # viscous brake above velocity_guard_ratio · q̇_max
    velocity_guard_ratio: float = 0.9  # the guard acts above this fraction of q̇_max
    velocity_guard_damping: PerJoint = 20.0  # [N·m·s/rad] damping of the velocity guard

    def ignored_keys(self) -> list[tuple[str, tuple[str, ...], str]]:
        """(key, causes, reason) for every key this section's modes leave unused
        (:func:`torch_hri.config.check_ignored_keys`: giving one is an error)."""
        if not self.enabled:
            return [(f.name, ("enabled",), "sensing.enabled is false (exact q, q̇, f and an ideal actuator)")
                    for f in dataclasses.fields(self) if f.name != "enabled"]
        out = []
        if self.dq_source == "difference":
            out.append(("dq_noise_std", ("dq_source",), "sensing.dq_source is 'difference' (q̇ is differenced from q_m)"))
        if not self.rate_limiter:
            out.append(("max_torque_rate", ("rate_limiter",), "sensing.rate_limiter is false"))
        if not self.velocity_guard:
            out += [(k, ("velocity_guard",), "sensing.velocity_guard is false")
                    for k in ("velocity_guard_ratio", "velocity_guard_damping")]
        return out

    def validate(self, prefix: str = "sensing") -> None:
        """Raise ValueError naming ``prefix.key`` for a bad mode, sign or range (lengths are checked by :meth:`build`)."""
        if self.dq_source not in DQ_SOURCES:
            raise ValueError(f"{prefix}.dq_source: expected one of {DQ_SOURCES}, got {self.dq_source!r}")
        for key in ("dq_cutoff_hz", "torque_cutoff_hz"):
            v = getattr(self, key)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{prefix}.{key}: must be > 0 or null, got {v}")
        if not 0 < self.velocity_guard_ratio <= 1:
            raise ValueError(f"{prefix}.velocity_guard_ratio: must be in (0, 1], got {self.velocity_guard_ratio}")
        for key in ("q_resolution", "q_noise_std", "dq_noise_std", "f_noise_std", "velocity_guard_damping"):
            v = getattr(self, key)
            vals = [v] if not isinstance(v, list) else v
            if any(x is not None and not (math.isfinite(float(x)) and float(x) >= 0) for x in vals):
                raise ValueError(f"{prefix}.{key}: every value must be finite and >= 0, got {v}")
        for key in ("max_torque_rate", "torque_limit", "velocity_limit"):
            v = getattr(self, key)
            vals = [] if v is None else [v] if not isinstance(v, list) else v
            if any(not (math.isfinite(float(x)) and float(x) > 0) for x in vals):
                raise ValueError(f"{prefix}.{key}: every value must be finite and > 0, got {v}")

    def velocity_limits(self, n: int, model=None) -> Optional[List[float]]:
        """q̇_max per joint: the configured values, else the model's ``velocity_limit``, else None."""
        return resolve_per_joint("sensing.velocity_limit", self.velocity_limit, n,
                                 lambda: getattr(model, "velocity_limit", None))

    def build(self, n: int, force_dim: int, dt: float, model=None, dtype: torch.dtype = torch.float64
              ) -> Tuple[Optional[JointSensor], Optional[CommandPath]]:
        """(sensor, command path) for an arm of n joints; (None, None) when ``enabled`` is false.

        ``model`` supplies the ``null`` defaults: ``torque_limit`` (e.g. the plant's) and ``velocity_limit``.
        """
        if not self.enabled:
            return None, None
        P = "sensing."
        sensor = JointSensor(
            n, force_dim, dt, resolve_per_joint(P + "q_resolution", self.q_resolution, n, 0.0),
            resolve_per_joint(P + "q_noise_std", self.q_noise_std, n, 0.0),
            resolve_per_joint(P + "dq_noise_std", self.dq_noise_std, n, 0.0),
            resolve_per_joint(P + "f_noise_std", self.f_noise_std, force_dim, 0.0), self.dq_source,
            self.dq_cutoff_hz, self.seed, dtype)
        lim = resolve_per_joint(P + "torque_limit", self.torque_limit, n, lambda: getattr(model, "torque_limit", None))
        limiter = None
        if self.rate_limiter or lim is not None or self.torque_cutoff_hz is not None:
            rate = resolve_per_joint(P + "max_torque_rate", self.max_torque_rate, n) if self.rate_limiter else None
            limiter = TorqueRateLimiter(n, rate, lim, dt, self.torque_cutoff_hz, dtype)
        guard = None
        vmax = self.velocity_limits(n, model)
        if self.velocity_guard and vmax is not None:
            guard = JointVelocityGuard(n, vmax, resolve_per_joint(P + "velocity_guard_damping",
                                                                  self.velocity_guard_damping, n, 0.0),
                                       self.velocity_guard_ratio, dtype)
        return sensor, CommandPath(n, limiter, guard, self.command_delay, dtype)


class _Limits:
    """The ``null`` defaults a plant and its robot model supply: torque and velocity limits (n,) or None."""

    def __init__(self, torque_limit, velocity_limit) -> None:
        self.torque_limit = torque_limit
        self.velocity_limit = velocity_limit


def command_path(section: SensingSection, plant, n: int) -> Tuple[Optional[JointSensor], Optional[CommandPath], dict]:
    """(sensor, command path, limits) of ``section`` for a simulated arm of n joints.

    ``plant`` supplies ``dt`` and the defaults of the ``null`` entries: its ``torque_limit`` and, if its
    kinematics model (``plant.kin``) has one, ``velocity_limit``. ``limits`` holds the resolved
    ``max_torque_rate`` and ``velocity_limit`` (lists of n floats; velocity None if unknown) that
    :func:`command_metrics` judges the run against, also when ``section.enabled`` is false.
    """
    model = _Limits(getattr(plant, "torque_limit", None), getattr(getattr(plant, "kin", None), "velocity_limit", None))
    sensor, command = section.build(n, 3, plant.dt, model=model, dtype=plant.dtype)
    rate = resolve_per_joint("sensing.max_torque_rate", section.max_torque_rate, n, LIBFRANKA_MAX_TORQUE_RATE)
    return sensor, command, {"max_torque_rate": rate, "velocity_limit": section.velocity_limits(n, model)}


#: What :func:`command_metrics` reports, in words (for result.json "definitions").
COMMAND_METRIC_DEFINITIONS = {
    "max_torque_rate": "per joint max over samples of |tau_k - tau_(k-1)| / dt of the command before the rate "
                       "limiter (N m/s)",
    "p99_torque_rate": "99th percentile of that rate over every sample and joint (N m/s)",
    "torque_rate_violations": "number of (sample, joint) whose pre-limiter rate exceeds max_torque_rate "
                              "(libfranka: 1000 N m/s)",
    "velocity_limit_violations": "number of (sample, joint) with the true |qd| above the joint velocity limit "
                                 "(null if no limit is known)",
    "max_abs_velocity": "per joint max over samples of the true |qd| (rad/s)",
    "rate_limiter_active_fraction": "fraction of (sample, joint) where the rate limiter changed the command",
    "p99_network_torque_rate": "99th percentile over every sample and joint of |n_k - n_(k-1)| / dt, n the "
                               "network's own torque W^T S (0 without a network; null if the log has none) (N m/s)",
    "network_torque_rate_violations": "number of (sample, joint) whose network torque rate exceeds max_torque_rate "
                                      "(null if the log has no network torque)",
}


def command_metrics(log, dt: float, limits: dict) -> dict:
    """The :data:`COMMAND_METRIC_DEFINITIONS` values of a run: ``log`` has ``tau_cmd`` and ``qd``
    (T, B, n) and ``rate_clipped`` ((T, B, n) bool or None); ``limits`` from :func:`command_path`."""
    rate = torch.tensor(limits["max_torque_rate"], dtype=log.tau_cmd.dtype)
    out = torque_rate_metrics(log.tau_cmd, dt, rate)
    vmax = limits.get("velocity_limit")
    out["velocity_limit_violations"] = (None if vmax is None else
                                        velocity_limit_violations(log.qd, torch.tensor(vmax, dtype=log.qd.dtype)))
    out["max_abs_velocity"] = log.qd.abs().reshape(-1, log.qd.shape[-1]).amax(0).tolist()
    rc = getattr(log, "rate_clipped", None)
    out["rate_limiter_active_fraction"] = 0.0 if rc is None else float(rc.float().mean())
    # the network's share of the command's rate: the learned laws' feedback (stiffer than a soft PD's) moves the
    # command on sensor noise too, so the command's p99 alone does not say whether the network rings
    nn = getattr(log, "nn_out", None)
    net = None if nn is None or nn.shape[0] < 2 else torque_rate_metrics(nn, dt, rate)
    out["p99_network_torque_rate"] = None if net is None else net["p99_torque_rate"]
    out["network_torque_rate_violations"] = None if net is None else net["torque_rate_violations"]
    return out
