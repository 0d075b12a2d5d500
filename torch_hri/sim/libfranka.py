"""The command path between a controller and a torque-controlled arm: libfranka-like low-pass and
torque-rate limiter, torque clip, a joint velocity guard, and the metrics of a command stream.

libfranka (``franka::Robot::control`` for torques) processes every command τ_cmd,k in this order,
with τ_{k−1} the torque it sent one sample earlier (``RobotState::tau_J_d``)::

    τ_f,k = τ_{k−1} + a (τ_cmd,k − τ_{k−1}),  a = dt / (dt + 1/(2π f_c))      lowpassFilter, f_c = 100 Hz default
    τ_k   = τ_{k−1} + clip(τ_f,k − τ_{k−1}, −ρ dt, ρ dt)                     limitRate, ρ = 1000 N·m/s

:class:`TorqueRateLimiter` implements exactly that (the low-pass optional) and then clips
|τ_k| ≤ τ_max, so the torque it sends satisfies both the rate and the magnitude limit
(docs/sensing.md lists the numbers and their sources). The first command after :meth:`reset` has
no predecessor and only gets the magnitude clip (the real robot starts from the torque it holds).

:class:`JointVelocityGuard` is a viscous brake that acts only above a soft velocity
v_s = ratio · q̇_max: τ ← τ − D ⊙ dz(q̇), dz(x) = sign(x) max(|x| − v_s, 0). It is continuous in q̇,
so it adds no torque steps, and it is zero inside the soft limit.

Every module works on (*B, n) tensors in float32 or float64 and keeps its state in plain tensors
(no Python-object state in ``forward``), so it scripts with ``torch.jit.script``.

:func:`torque_rate_metrics` and :func:`high_frequency_rms` measure command streams (T, *B, n).
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from ..validation import check_batch_shape, per_joint

__all__ = [
    "state_like",
    "TorqueRateLimiter",
    "JointVelocityGuard",
    "lowpass_gain",
    "torque_rate_metrics",
    "velocity_limit_violations",
    "high_frequency_rms",
    "LIBFRANKA_MAX_TORQUE_RATE",
    "LIBFRANKA_DEFAULT_CUTOFF_HZ",
]

#: libfranka ``kMaxTorqueRate`` [N·m/s], the same for every joint.
LIBFRANKA_MAX_TORQUE_RATE = 1000.0
#: libfranka ``kDefaultCutoffFrequency`` [Hz] of ``Robot::control``'s command low-pass.
LIBFRANKA_DEFAULT_CUTOFF_HZ = 100.0


def lowpass_gain(dt: float, cutoff_hz: float) -> float:
    """a = dt / (dt + 1/(2π f_c)) of libfranka's first-order ``lowpassFilter``; 1 means no filtering."""
    if not (dt > 0 and cutoff_hz > 0):
        raise ValueError(f"lowpass: dt and cutoff_hz must be > 0, got {dt}, {cutoff_hz}")
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


def state_like(state: Tensor, x: Tensor, primed: Tensor, name: str) -> Tensor:
    """The stored previous sample ``state`` in x's dtype, for a branch-free update ``where(primed, f(state), x)``.

    Both branches are computed, so the state must have x's shape: when it does not (the module was built or
    reset for another batch shape and has no sample yet) zeros of x's shape stand in, which the ``where``
    discards. A primed state of another shape is a caller error (eager: ValueError naming ``name``; call
    ``reset(batch_shape)`` when the batch changes).
    """
    if state.shape == x.shape:
        return state.to(x.dtype)
    if not torch.jit.is_scripting():
        if not torch.compiler.is_compiling() and bool(primed):
            raise ValueError(f"{name}: input of shape {tuple(x.shape)} but the state from the previous sample has "
                             f"shape {tuple(state.shape)}; call reset(batch_shape) when the batch changes")
    return torch.zeros_like(x)


class TorqueRateLimiter(nn.Module):
    """Optional low-pass, rate limit ρ and magnitude clip τ_max of a torque command stream (module docstring).

    Args:
        n_dof: n joints.
        max_rate: ρ per joint [N·m/s], scalar or (n,); None: no rate limit.
        torque_limit: τ_max per joint [N·m], scalar or (n,); None: no magnitude clip.
        dt: sample time [s] (libfranka: 1 ms).
        cutoff_hz: f_c of the first-order low-pass [Hz]; None: no filter.

    ``forward(tau: (*B, n)) -> (tau_out, rate_clipped)``: the torque to send and a bool (*B, n)
    mask of the joints whose rate was clipped this sample. State: the last sent torque ``last``
    (*B, n) and ``primed`` (whether there is one); :meth:`reset` clears it.
    """

    def __init__(self, n_dof: int, max_rate: Optional[float | Sequence[float] | Tensor] = LIBFRANKA_MAX_TORQUE_RATE,
                 torque_limit: Optional[float | Sequence[float] | Tensor] = None, dt: float = 1e-3,
                 cutoff_hz: Optional[float] = None, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if not (isinstance(n_dof, int) and n_dof >= 1):
            raise ValueError(f"n_dof: expected a positive integer, got {n_dof!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
        self.n_dof = n_dof
        self.dt = float(dt)
        inf = torch.full((n_dof,), float("inf"), dtype=dtype)
        self.register_buffer("max_rate", inf.clone() if max_rate is None
                             else per_joint("max_rate", max_rate, n_dof, dtype, sign="positive"))
        self.register_buffer("torque_limit", inf.clone() if torque_limit is None
                             else per_joint("torque_limit", torque_limit, n_dof, dtype, sign="positive"))
        if cutoff_hz is not None and not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"cutoff_hz: must be a finite number > 0 or None, got {cutoff_hz!r}")
        self.cutoff_hz = None if cutoff_hz is None else float(cutoff_hz)
        self.gain = 1.0 if cutoff_hz is None else lowpass_gain(self.dt, float(cutoff_hz))
        self.register_buffer("last", torch.zeros(n_dof, dtype=dtype))
        self.register_buffer("primed", torch.zeros((), dtype=torch.bool))

    def forward(self, tau: Tensor) -> Tuple[Tensor, Tensor]:
        """(τ sent: (*B, n), rate-clipped mask: (*B, n) bool) for the command τ: (*B, n)."""
        lim = self.torque_limit.to(tau.dtype)
        # branch-free on ``primed``: torch.export traces no data-dependent branch
        last = state_like(self.last, tau, self.primed, "TorqueRateLimiter")
        x = last + self.gain * (tau - last) if self.gain < 1.0 else tau
        step = (self.max_rate * self.dt).to(tau.dtype)
        d = x - last
        dc = torch.maximum(torch.minimum(d, step), -step)
        clipped = torch.logical_and(dc != d, self.primed)
        out = torch.where(self.primed, last + dc, tau)
        out = torch.maximum(torch.minimum(out, lim), -lim)
        self.last = out.detach()
        self.primed = torch.ones((), dtype=torch.bool, device=tau.device)
        return out, clipped

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """Forget the last sent torque (the next command has no predecessor); ``batch_shape`` sizes the state."""
        if not torch.jit.is_scripting():
            check_batch_shape(batch_shape)
        self.last = torch.zeros(list(batch_shape) + [self.n_dof], dtype=self.last.dtype, device=self.last.device)
        self.primed = torch.zeros((), dtype=torch.bool, device=self.last.device)

    def extra_repr(self) -> str:
        return f"n_dof={self.n_dof}, dt={self.dt}, cutoff_hz={self.cutoff_hz}"


class JointVelocityGuard(nn.Module):
    """τ ← τ − D ⊙ sign(q̇) max(|q̇| − v_s, 0), v_s = ``soft_ratio`` · q̇_max (module docstring).

    Args:
        n_dof: n joints.
        max_velocity: q̇_max per joint [rad/s], scalar or (n,).
        damping: D per joint [N·m·s/rad], scalar or (n,) (>= 0; 0 switches the brake off on that joint).
        soft_ratio: v_s / q̇_max in (0, 1].

    ``forward(tau, qd) -> tau``; ``violations(qd) -> (*B, n) bool`` flags |q̇| > q̇_max.
    """

    def __init__(self, n_dof: int, max_velocity: float | Sequence[float] | Tensor, damping: float | Sequence[float] | Tensor,
                 soft_ratio: float = 0.9, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if not (isinstance(n_dof, int) and n_dof >= 1):
            raise ValueError(f"n_dof: expected a positive integer, got {n_dof!r}")
        if not (0 < soft_ratio <= 1):
            raise ValueError(f"soft_ratio: must be in (0, 1], got {soft_ratio}")
        self.n_dof = n_dof
        self.soft_ratio = float(soft_ratio)
        vmax = per_joint("max_velocity", max_velocity, n_dof, dtype, sign="positive")
        self.register_buffer("max_velocity", vmax)
        self.register_buffer("soft_velocity", vmax * soft_ratio)
        self.register_buffer("damping", per_joint("damping", damping, n_dof, dtype, sign="nonnegative"))

    def forward(self, tau: Tensor, qd: Tensor) -> Tensor:
        """τ − D ⊙ dz(q̇): (*B, n)."""
        excess = torch.clamp(qd.abs() - self.soft_velocity.to(qd.dtype), min=0.0)
        return tau - self.damping.to(tau.dtype) * torch.sign(qd) * excess

    @torch.jit.export
    def violations(self, qd: Tensor) -> Tensor:
        """|q̇| > q̇_max: (*B, n) bool."""
        return qd.abs() > self.max_velocity.to(qd.dtype)


def torque_rate_metrics(tau: Tensor, dt: float, max_rate: float | Tensor = LIBFRANKA_MAX_TORQUE_RATE) -> dict:
    """Rates r_k = |τ_k − τ_{k−1}| / dt of a command stream τ: (T, *B, n), k = 1 … T−1.

    Returns JSON-ready values: ``max_torque_rate`` (n,) per joint max over samples and robots
    [N·m/s]; ``p99_torque_rate`` the 99th percentile over every (sample, robot, joint) [N·m/s];
    ``torque_rate_violations`` the number of (sample, robot, joint) with r > ``max_rate`` (scalar or (n,)).
    """
    if tau.dim() < 2:
        raise ValueError(f"tau: expected shape (T, ..., n), got {tuple(tau.shape)}")
    n = tau.shape[-1]
    if tau.shape[0] < 2:
        return {"max_torque_rate": [0.0] * n, "p99_torque_rate": 0.0, "torque_rate_violations": 0}
    r = (tau[1:] - tau[:-1]).abs() / dt
    flat = r.reshape(-1, n)
    return {
        "max_torque_rate": flat.amax(0).tolist(),
        "p99_torque_rate": float(torch.quantile(flat.reshape(-1).to(torch.float64), 0.99)),
        "torque_rate_violations": int((r > torch.as_tensor(max_rate, dtype=r.dtype, device=r.device)).sum()),
    }


def velocity_limit_violations(qd: Tensor, max_velocity: Tensor) -> int:
    """Number of (sample, robot, joint) with |q̇| > q̇_max; qd: (T, *B, n), max_velocity: (n,)."""
    return int((qd.abs() > max_velocity.to(qd)).sum())


def high_frequency_rms(x: Tensor, dt: float, cutoff_hz: float = 5.0, dim: int = 0) -> Tensor:
    """RMS over time of the content of x above ``cutoff_hz`` (ideal high-pass by the DFT).

    With X_m the DFT of the N samples along ``dim`` (the mean included), frequencies f_m = m/(N dt)
    for the one-sided spectrum, and Parseval::

        hf_rms = sqrt( Σ_{|f_m| > f_c} |X_m|² ) / N

    which equals the RMS over time of the signal that remains after zeroing every DFT bin at or
    below f_c. Returns x's shape without ``dim``.
    """
    if not (dt > 0 and cutoff_hz >= 0):
        raise ValueError(f"high_frequency_rms: dt must be > 0 and cutoff_hz >= 0, got {dt}, {cutoff_hz}")
    N = x.shape[dim]
    X = torch.fft.fft(x.to(torch.float64), dim=dim)
    f = torch.fft.fftfreq(N, d=dt, dtype=torch.float64).abs()
    shape = [1] * x.dim()
    shape[dim] = N
    mask = (f > cutoff_hz).reshape(shape)
    power = (X.abs() ** 2 * mask).sum(dim)
    return power.sqrt() / N
