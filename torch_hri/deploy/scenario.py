"""The demo's simulated world as modules: the exosystem (human target, environment position) and the forces.

:class:`~torch_hri.hri.scenario.DemoScenario` draws from a ``torch.Generator`` and keeps its state in
Python; here the same world is a pair of TorchScript / ``torch.export`` modules, so a closed loop can
run with no Python (``deploy/hri_rt``), and every random number comes from the counter-based generator
of :mod:`torch_hri.prng`, keyed on the step index: C++ and Python draw the same numbers.

Per Cartesian axis (coordinates relative to the home TCP), at inner step k = round(t / dt):

    segment j = k // n_segment, i = k mod n_segment
    s(k) = s_j ⊙ [e^{F1 dt}, e^{F2 dt}]^i,   s_j = [s1_scale, s2_scale] ⊙ (2 U_j − 1)   (U_j uniform, per axis)
    x_d = G1 s1, ẋ_d = G1 F1 s1 (the human's target),  x_e = G2 s2 (the environment's rest position)
    F_env = −(M_e ẍ + C_e ẋ + G_e (x − x_e)),   F_h = clip(K_h (x_d − x) + D_h (ẋ_d − ẋ), ±max_force)
    F_true = F_env + F_h,   F_meas = F_true + σ n_k   (n_k standard normal per axis)

with ẍ the backward difference of the TCP velocity over the last step (as in the demo). The segment
draws follow the demo's apply phase (uniform in ±scale); the collect phase's spread ratios are for
learning and not part of the deployed world.

Shapes: t () float64; x, ẋ (B, 3) with B = 1 for the deployed loop; forces (B, 3); s (B, 3, 2).
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from ..hri.config import HRIDemoConfig
from ..prng import counter_normal, counter_uniform, stream_key

__all__ = ["Exosystem", "ScenarioModule", "STREAM_SEGMENT", "STREAM_FORCE_NOISE"]

#: streams of the counter-based generator: the segment draws and the force-sensor noise
STREAM_SEGMENT = 1
STREAM_FORCE_NOISE = 2


class Exosystem(nn.Module):
    """s(k) of the module docstring: the per-axis exosystem states [s1, s2] at inner step k, (1, 3, 2).

    Args:
        cfg: the demo config (outer.F1, F2, s1_scale, s2_scale, phases.segment, seed).
        dt: the inner-loop step [s].
    """

    def __init__(self, cfg: HRIDemoConfig, dt: float, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        o = cfg.outer
        self.seed = int(cfg.seed)
        self.n_segment = int(round(cfg.phases.segment / dt))
        self.key = stream_key(self.seed, STREAM_SEGMENT)
        self.register_buffer("decay", torch.tensor([math.exp(o.F1 * dt), math.exp(o.F2 * dt)], dtype=dtype))
        self.register_buffer("scale", torch.tensor([o.s1_scale, o.s2_scale], dtype=dtype))
        self.register_buffer("s0", torch.zeros(1, 3, 2, dtype=dtype))
        self.register_buffer("segment", torch.full((), -1, dtype=torch.int64))

    def draw(self, j: Tensor) -> Tensor:
        """s_j, the exosystem state at the start of segment j (int64 ()): (1, 3, 2)."""
        counter = j * 6 + torch.arange(6, dtype=torch.int64, device=j.device)
        u = counter_uniform(self.key, counter).to(self.scale.dtype).reshape(1, 3, 2)
        return (u * 2 - 1) * self.scale

    def forward(self, k: Tensor) -> Tensor:
        """s(k): (1, 3, 2) for the int64 step index k (shape ())."""
        j = torch.div(k, self.n_segment, rounding_mode="floor")
        i = k - j * self.n_segment
        if torch.jit.is_scripting():
            # the draw changes once per segment: a scripted loop keeps it (an exported graph redraws)
            if int(j) != int(self.segment):
                self.s0.copy_(self.draw(j))
                self.segment.fill_(j)
            s0 = self.s0
        else:
            s0 = self.draw(j)
        return s0 * torch.pow(self.decay, i.to(self.decay.dtype))


class ScenarioModule(nn.Module):
    """The environment contact and the simulated human of the demo: (t, TCP position, TCP velocity) → forces.

    ``forward(t, p, v) -> (F_true, F_meas)``: t () float64 [s], p, v: (1, 3) world TCP position [m] and
    linear velocity [m/s]; forces (1, 3) [N] on the TCP. Stateful (the previous velocity, for ẍ):
    call once per step, in order, from t = 0 (``reset()`` starts over).

    Args:
        cfg: the demo config (environment, human, outer exosystem keys, seed).
        p_home: (3,) the world TCP position at home, the origin of the task coordinates.
        dt: the inner-loop step [s].
    """

    def __init__(self, cfg: HRIDemoConfig, p_home: Tensor, dt: float, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        e, hu, o = cfg.environment, cfg.human, cfg.outer
        self.dt = float(dt)
        self.seed = int(cfg.seed)
        self.key = stream_key(self.seed, STREAM_FORCE_NOISE)
        self.G1, self.F1, self.G2 = float(o.G1), float(o.F1), float(o.G2)
        self.stiffness, self.damping = float(hu.stiffness), float(hu.damping)
        self.max_force, self.noise_std = float(hu.max_force), float(hu.noise_std)
        self.exo = Exosystem(cfg, dt, dtype)
        self.register_buffer("M_e", torch.tensor(e.M_e, dtype=dtype))
        self.register_buffer("C_e", torch.tensor(e.C_e, dtype=dtype))
        self.register_buffer("G_e", torch.tensor(e.G_e, dtype=dtype))
        self.register_buffer("p_home", p_home.detach().clone().to(dtype).reshape(1, 3))
        self.register_buffer("xd_prev", torch.zeros(1, 3, dtype=dtype))

    @torch.jit.export
    def reset(self) -> None:
        """Forget the previous TCP velocity (a new run from t = 0)."""
        self.xd_prev.zero_()

    @torch.jit.export
    def forces_at(self, x: Tensor, xd: Tensor, xdd: Tensor, s: Tensor, noise: Tensor,
                  human: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """(F_true, F_meas): (1, 3) at task coordinates x, ẋ, ẍ (1, 3), exosystem s (1, 3, 2) and
        standard-normal noise (1, 3) (the formulas of the module docstring). ``human`` (()): a factor on the
        human's force (0: nobody holds the TCP; the sensor's noise stays); None: 1."""
        x_e = self.G2 * s[..., 1]
        F_env = -(self.C_e * xd + self.G_e * (x - x_e)) - self.M_e * xdd
        x_d = self.G1 * s[..., 0]
        xd_d = self.G1 * self.F1 * s[..., 0]
        F_h = self.stiffness * (x_d - x) + self.damping * (xd_d - xd)
        F_h = F_h.clamp(-self.max_force, self.max_force)
        if human is not None:  # the person's part scales; the sensor's noise is there regardless
            F_h = human * F_h
        return F_env + F_h, F_env + (F_h + self.noise_std * noise)

    def forward(self, t: Tensor, p: Tensor, v: Tensor) -> Tuple[Tensor, Tensor]:
        """(F_true, F_meas): (1, 3) each at time t () and world TCP position / velocity p, v (1, 3)."""
        k = torch.round(t.to(torch.float64) / self.dt).to(torch.int64)
        x = p - self.p_home
        xdd = (v - self.xd_prev) / self.dt
        self.xd_prev.copy_(v)
        s = self.exo(k)
        counter = k * 3 + torch.arange(3, dtype=torch.int64, device=k.device)
        noise = counter_normal(self.key, counter).to(p.dtype).reshape(1, 3)
        return self.forces_at(x, v, xdd, s, noise, None)
