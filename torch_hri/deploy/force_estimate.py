"""The Panda's TCP force estimate from its joint-torque sensors as a deployable module.

:class:`~torch_hri.sim.force_estimate.JointTorqueForceEstimate` (its module docstring has the derivation)
keeps its state in Python (``None`` until the first sample) and holds the eager
:class:`~torch_hri.robots.panda.Panda`; :class:`JointTorqueForceEstimateModule` is the same computation,
same op sequence, as an ``nn.Module`` that ``torch.jit.script`` and ``torch.export`` accept, on the
scriptable :class:`~torch_hri.robots.panda_module.PandaModule`, with every piece of state a buffer of
fixed shape. Per 1 ms sample k, with the controller's nominal model (M̂, b̂ = Ĉq̇ + Ĝ by RNEA, D̂ its joint
damping)::

    sense_torque(τ_J, k):  τ_J,m = Δ_τ · round((clip(τ_J) + o + σ_τ n) / Δ_τ)         (1, 7)
                           n: the normals of counters 7k … 7k + 6 (Δ_τ = 0: no rounding)
    forward(q_k, q̇_k):     y_k = M̂(q_{k−1}) (q̇_k − q̇_{k−1}) / dt + b̂(q_{k−1}, q̇_{k−1}) + D̂ q̇_k − τ_J,m,{k−1}
                           r_k = r_{k−1} + a_O (y_k − r_{k−1})       (1, 7); r = 0 until both a previous
                                                                     sample and a torque reading exist
                           F̂_raw = [(J Jᵀ + λ² I₆)⁻¹ J r_k]_{:3}     (1, 3),  J = J(q_k) (1, 6, 7)
                           F̂_k = F̂_{k−1} + a_f (F̂_raw − F̂_{k−1})    (1, 3); F̂_raw at the first sample

with a_O = min(1, K_O dt) and a_f = dt / (dt + 1/(2π f_c)) (1 without a low-pass), as the eager estimate.

Shapes, with the batch dimension of the deployed loop: q, q̇, τ_J (1, 7); F̂ (1, 3); k () int64 (any batch
shape given to :meth:`~JointTorqueForceEstimateModule.reset`). The noise comes from the counter-based generator
of :mod:`torch_hri.prng` (stream :data:`~torch_hri.sim.force_estimate.STREAM_TORQUE_SENSOR`), so a C++ program
running the saved module draws the same numbers. Call order per sample, as
:meth:`~torch_hri.hri.double_loop.DoubleLoop.run` does: ``forward`` on the measured (q, q̇), then, once the
torque that reaches the plant is known, ``sense_torque`` of it.
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence

import torch
from torch import Tensor, nn

from ..prng import counter_normal, stream_key
from ..robots.panda_module import PandaModule
from ..sim.force_estimate import STREAM_TORQUE_SENSOR, JointTorqueForceEstimate, build_force_estimate, check_estimate_args
from ..sim.libfranka import lowpass_gain
from ..validation import check_batch_shape, per_joint
from .controller import spd_solve

__all__ = ["JointTorqueForceEstimateModule", "build_force_estimate_module"]


class JointTorqueForceEstimateModule(nn.Module):
    """:class:`~torch_hri.sim.force_estimate.JointTorqueForceEstimate` as a scriptable, exportable module
    (module docstring); :meth:`from_estimate` converts one with its numbers unchanged.

    Args:
        panda: the :class:`PandaModule` of the controller (inverse dynamics and Jacobian of the nominal model).
        dt: sample time [s].
        tau_noise_std, tau_resolution, tau_offset: σ_τ, Δ_τ [N·m] (>= 0) and o [N·m], scalar or (7,).
        observer_gain: K_O [1/s], 0 < K_O <= 1/dt.
        cutoff_hz: f_c of the output low-pass [Hz] or None (off).
        pinv_damping: λ of the pseudo-inverse, >= 0.
        torque_limit: (7,) the plant's clip of τ_J [N·m] or None.
        damping: D̂ (7,) [N·m·s/rad]; None: ``panda.damping``, the nominal file's joint damping (what
            ``JointTorqueForceEstimate`` reads from the eager Panda's ``model.dof_damping``).
        seed: seed of the noise stream.
        batch_shape: the state's batch shape (the deployed loop: (1,)); :meth:`reset` changes it.

    ``forward(q, qd) -> F̂`` and ``sense_torque(tau, k=None) -> τ_J,m``. ``k``: the sample index (int64 ()) of the
    draw; None uses the module's own count of torque samples since :meth:`reset`. A compiled program must pass
    it from an input: AOTInductor folds what depends on buffers alone, so a self-advancing counter would freeze
    at its first value (docs/deploy.md).
    """

    def __init__(self, panda: PandaModule, dt: float, *, tau_noise_std: float | Sequence[float] | Tensor = 0.0,
                 tau_resolution: float | Sequence[float] | Tensor = 0.0,
                 tau_offset: float | Sequence[float] | Tensor = 0.0, observer_gain: float = 100.0,
                 cutoff_hz: Optional[float] = None, pinv_damping: float = 1e-3,
                 torque_limit: Optional[Sequence[float] | Tensor] = None,
                 damping: Optional[Sequence[float] | Tensor] = None, seed: int = 0,
                 batch_shape: Sequence[int] = (1,), dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        # the same checks and derived gains as JointTorqueForceEstimate, so equal arguments give equal numbers
        check_estimate_args(dt, observer_gain, cutoff_hz, pinv_damping)
        n = self.n_dof = int(panda.n_dof)
        self.panda = panda
        self.dt = float(dt)
        self.a_obs = min(1.0, float(observer_gain) * self.dt)
        self.a_f = 1.0 if cutoff_hz is None else lowpass_gain(self.dt, float(cutoff_hz))
        self.lam2 = float(pinv_damping) ** 2
        self.key = stream_key(int(seed), STREAM_TORQUE_SENSOR)
        as_list = lambda v: v.tolist() if isinstance(v, Tensor) else v  # noqa: E731
        self.register_buffer("sigma", per_joint("tau_noise_std", as_list(tau_noise_std), n, dtype, sign="nonnegative"))
        self.register_buffer("resolution", per_joint("tau_resolution", as_list(tau_resolution), n, dtype,
                                                     sign="nonnegative"))
        self.register_buffer("offset", per_joint("tau_offset", as_list(tau_offset), n, dtype, sign="any"))
        d = panda.damping if damping is None else damping
        self.register_buffer("damping", per_joint("damping", as_list(d), n, dtype, sign="any"))
        # a Python flag, not an infinite limit: min/max with ±inf would be exact too, but cost two ops a step
        self.clip = torque_limit is not None
        lim = torch.zeros(n, dtype=dtype) if torque_limit is None else torch.as_tensor(torque_limit, dtype=dtype)
        self.register_buffer("torque_limit", lim.detach().clone().reshape(n))
        self.register_buffer("eye6", torch.eye(6, dtype=dtype))
        # the state (sized by reset): the previous sample, the last torque reading, the observer and the filter;
        # primed: forward ran since reset; sensed: sense_torque ran since reset (JointTorqueForceEstimate's Nones)
        for name in ("prev_q", "prev_qd", "tau_m", "r"):
            self.register_buffer(name, torch.zeros(n, dtype=dtype))
        self.register_buffer("F", torch.zeros(3, dtype=dtype))
        self.register_buffer("primed", torch.zeros((), dtype=torch.bool))
        self.register_buffer("sensed", torch.zeros((), dtype=torch.bool))
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))
        self.reset(list(batch_shape))

    @classmethod
    def from_estimate(cls, est: JointTorqueForceEstimate, panda: PandaModule,
                      batch_shape: Sequence[int] = (1,)) -> "JointTorqueForceEstimateModule":
        """The module of ``est`` (its sensor, observer and filter settings, damping D̂ and noise stream) on ``panda``,
        which must be the scriptable twin of ``est.robot`` (``PandaModule(est.robot)``)."""
        if int(est.n_dof) != int(panda.n_dof):
            raise ValueError(f"from_estimate: the estimate has {est.n_dof} joints, the PandaModule {panda.n_dof}")
        m = cls(panda, est.dt, tau_noise_std=est.sigma, tau_resolution=est.resolution, tau_offset=est.offset,
                torque_limit=est.torque_limit, damping=est.damping, batch_shape=batch_shape, dtype=est.dtype)
        # the estimate keeps only its derived gains and stream key: take them as they are (recomputing them
        # from K_O, f_c or the seed is not possible, and a round trip could move the last bit)
        m.a_obs, m.a_f, m.lam2, m.key = float(est.a_obs), float(est.a_f), float(est.lam2), int(est.key)
        return m

    @torch.jit.export
    def reset(self, batch_shape: List[int] = (1,)) -> None:
        """Clear the observer (r = 0), the filter and the previous sample, restart the noise stream; ``batch_shape``
        sizes the state (inputs then have shape batch_shape + [7])."""
        if not torch.jit.is_scripting():
            check_batch_shape(batch_shape)
        shape: List[int] = list(batch_shape)
        dt, dev = self.r.dtype, self.r.device
        self.prev_q = torch.zeros(shape + [self.n_dof], dtype=dt, device=dev)
        self.prev_qd = torch.zeros(shape + [self.n_dof], dtype=dt, device=dev)
        self.tau_m = torch.zeros(shape + [self.n_dof], dtype=dt, device=dev)
        self.r = torch.zeros(shape + [self.n_dof], dtype=dt, device=dev)
        self.F = torch.zeros(shape + [3], dtype=dt, device=dev)
        self.primed = torch.zeros((), dtype=torch.bool, device=dev)
        self.sensed = torch.zeros((), dtype=torch.bool, device=dev)
        self.count = torch.zeros((), dtype=torch.int64, device=dev)

    @torch.jit.unused
    def _check_shape(self, name: str, x: Tensor) -> None:
        if x.shape != self.r.shape:
            raise ValueError(f"JointTorqueForceEstimateModule: {name} has shape {tuple(x.shape)} but the state has "
                             f"{tuple(self.r.shape)}; call reset(batch_shape) for another batch")

    def forward(self, q: Tensor, qd: Tensor) -> Tensor:
        """F̂ (*B, 3) at the measured q, q̇ (*B, 7) of this sample (module docstring); advances the observer."""
        if not torch.jit.is_scripting():
            if not torch.compiler.is_compiling():
                # the state is updated in place (an exported program keeps in-place buffer updates): the
                # input must have the state's shape
                self._check_shape("q", q)
                self._check_shape("qd", qd)
        qd = qd.to(q.dtype)
        # copies: the state is overwritten below, and the eager / export FK scope keys frames on the object
        q_prev = self.prev_q.clone().to(q.dtype)
        qd_prev = self.prev_qd.clone().to(q.dtype)
        r_prev = self.r.clone().to(q.dtype)
        F_prev = self.F.clone().to(q.dtype)
        # M̂ Δq̇/dt + b̂ as one RNEA pass, as the eager estimate does (forming M̂ costs several times more)
        y = (self.panda.inverse_dynamics(q_prev, qd_prev, (qd - qd_prev) / self.dt) + self.damping.to(q.dtype) * qd
             - self.tau_m.to(q.dtype))
        zero = torch.zeros_like(qd)
        # both flags enter a where with input-dependent branches: a combined flag (primed & sensed) would be a
        # computation on buffers alone, which AOTInductor folds to its value at compile time
        r = torch.where(self.primed, torch.where(self.sensed, r_prev + self.a_obs * (y - r_prev), zero), zero)
        _, _, J = self.panda.fk_jacobian(q)
        JJt = J @ J.transpose(-1, -2) + self.lam2 * self.eye6.to(q.dtype)
        rhs = J @ r[..., None]
        if not torch.jit.is_scripting() and torch.compiler.is_compiling():
            # torch.export / AOTInductor: the fusable Cholesky solve (linalg.solve has no C shim and goes through
            # the slow proxy executor); J Jᵀ + λ²I is SPD, so it equals the LU solve below to round-off
            sol = spd_solve(JJt.reshape(-1, 6, 6), rhs.reshape(-1, 6, 1)).reshape(rhs.shape)
        else:
            sol = torch.linalg.solve(JJt, rhs)
        raw = sol[..., :3, 0]
        F = torch.where(self.primed, F_prev + self.a_f * (raw - F_prev), raw)
        self.prev_q.copy_(q)
        self.prev_qd.copy_(qd)
        self.r.copy_(r)
        self.F.copy_(F)
        self.primed.fill_(True)
        return F

    @torch.jit.export
    def sense_torque(self, tau: Tensor, k: Optional[Tensor] = None, losses: Optional[Tensor] = None) -> Tensor:
        """τ_J,m (*B, 7) of the torque the plant applies this sample (its clip, offset, noise of sample ``k``,
        resolution); kept for the next :meth:`forward`. ``losses`` (*B, 7): what the drive's friction and damping
        took this sample, added after the clip (link-side sensors, as the eager estimate's ``losses``); None: 0
        (an exported controller cannot see its plant's losses)."""
        if not torch.jit.is_scripting():
            if not torch.compiler.is_compiling():
                self._check_shape("tau", tau)
        if self.clip:
            lim = self.torque_limit.to(tau.dtype)
            tau = torch.maximum(torch.minimum(tau, lim), -lim)
        if losses is not None:
            tau = tau + losses.to(tau.dtype)
        kk = self.count if k is None else k.to(torch.int64)
        n = tau.numel()
        counter = kk.to(tau.device) * n + torch.arange(n, dtype=torch.int64, device=tau.device)
        z = counter_normal(self.key, counter).reshape(tau.shape).to(tau.dtype)
        x = tau + self.offset.to(tau.dtype) + self.sigma.to(tau.dtype) * z
        res = self.resolution.to(tau.dtype)
        safe = torch.where(res > 0, res, torch.ones_like(res))
        tau_m = torch.where(res > 0, torch.round(x / safe) * safe, x)
        self.tau_m.copy_(tau_m)
        self.sensed.fill_(True)
        self.count.copy_(kk + 1)
        return tau_m

    def extra_repr(self) -> str:
        return (f"n_dof={self.n_dof}, dt={self.dt}, a_obs={self.a_obs:.6g}, a_f={self.a_f:.6g}, "
                f"lambda2={self.lam2:.3g}, clip={self.clip}")


def build_force_estimate_module(section, robot, plant, panda: PandaModule,
                                batch_shape: Sequence[int] = (1,)) -> Optional[JointTorqueForceEstimateModule]:
    """The module of :func:`~torch_hri.sim.force_estimate.build_force_estimate` (``section``, the eager nominal
    ``robot``, ``plant``) on ``panda`` (``PandaModule(robot)``), or None when that gives None (sensing off or
    ``force_source`` not ``joint_torque_estimate``)."""
    est = build_force_estimate(section, robot, plant)
    return None if est is None else JointTorqueForceEstimateModule.from_estimate(est, panda, batch_shape)
