"""What the TCP meets in the demo: the environment contacts, the simulated human and the exosystem.

Per axis the exosystem states are s = [s1, s2] (ṡ1 = F1 s1, ṡ2 = F2 s2): the human's intended
position x_d = G1 s1 and the environment's rest position x_e = G2 s2. Each episode draws new s(0);
in the collect phase the s1(0):s2(0) ratios are spread over a half circle so that every axis sees
distinct ratios (docs/paper_notes.md §1.7 needs ≥ 3), otherwise they are uniform in ±scale.
"""

from __future__ import annotations

import math

import torch

from .config import HRIDemoConfig
from .environment import EnvironmentConfig, EnvironmentContact
from .human import HumanConfig, SimulatedHuman

__all__ = ["DemoScenario"]


class DemoScenario:
    """Environment contacts + simulated human + exosystem of the demo, seeded by ``cfg.seed``.

    ``forces(x, xd, xdd, s) -> (F_true, F_measured)``: (B, 3) each, at TCP position/velocity/
    acceleration relative to home (B, 3) and exosystem state s (B, 3, 2).
    """

    def __init__(self, cfg: HRIDemoConfig, dt: float) -> None:
        self.cfg = cfg
        e, hu = cfg.environment, cfg.human
        # x_e moves (x_e = G2 s2), so the contact is built at x_e = 0 and fed x − x_e; one contact per
        # axis when the axes differ, a single one when they share M_e, C_e, G_e (a third of the cost)
        same = all(len(set(v)) == 1 for v in (e.M_e, e.C_e, e.G_e))
        axes = [(True, True, True)] if same else [tuple(b == a for b in range(3)) for a in range(3)]
        self.environment = [
            EnvironmentContact(EnvironmentConfig(M_e=e.M_e[a], C_e=e.C_e[a], G_e=e.G_e[a], x_e=(0.0, 0.0, 0.0),
                                                 active_axes=ax))
            for a, ax in enumerate(axes)
        ]
        self.generator = torch.Generator().manual_seed(cfg.seed)
        # with the joint-torque estimate the force noise is the torque sensors' (torch_hri.sim.force_estimate):
        # the human's wrist-sensor noise is then off (human.noise_std is an ignored key)
        estimate = cfg.sensing.estimates_force
        self.human = SimulatedHuman(HumanConfig(stiffness=hu.stiffness, damping=hu.damping,
                                                noise_std=0.0 if estimate else hu.noise_std,
                                                max_force=hu.max_force), generator=self.generator)
        o = cfg.outer
        self.decay = torch.tensor([math.exp(o.F1 * dt), math.exp(o.F2 * dt)], dtype=torch.float64)
        # the exploration's lines, fixed by the config (exploration() evaluates them at each outer sample)
        if o.exploration == "multisine":
            n = o.explore_components
            lo, hi = o.explore_band_hz
            i = torch.arange(3 * n, dtype=torch.float64).reshape(n, 3).T           # (3, n): axis a gets a, a+3, …
            j = torch.arange(1, n + 1, dtype=torch.float64)
            self._two_pi_f = 2 * math.pi * (lo * (hi / lo) ** (i / max(3 * n - 1, 1)))
            self._phase = math.pi * j * (j - 1) / n
            self._amp = o.explore_scale * math.sqrt(2.0 / n)
        else:
            self._w = torch.arange(1, 11, dtype=torch.float64)
            self._amp = o.explore_scale / self._w

    def new_segment(self, j: int | None = None, n: int = 1) -> torch.Tensor:
        """s(0) = [s1, s2] per axis (1, 3, 2): collect segment j of n (θ_j = π (j + ½)/n, shifted per
        axis), or a uniform draw in ±scale when ``j`` is None."""
        o = self.cfg.outer
        sc = torch.tensor([o.s1_scale, o.s2_scale], dtype=torch.float64)
        if j is None:
            r = torch.rand(1, 3, 2, generator=self.generator, dtype=torch.float64) * 2 - 1
            return r * sc
        th = math.pi * (j + 0.5) / n + math.pi * torch.arange(3, dtype=torch.float64) / (3 * n)
        return (torch.stack([torch.cos(th), torch.sin(th)], -1) * sc)[None]

    def exploration(self, k: int) -> torch.Tensor:
        """The exploration e_k (3,) per axis x, y, z at outer sample k [N] (``outer.exploration``).

        ``paper``: e_k = Σ_{ω=1}^{10} (scale/ω) sin(k ω) (Sec. 4.2), the same on every axis. ``multisine``:
        3n frequencies (n = ``explore_components``) log-spaced over ``explore_band_hz``,
        f_i = f_lo (f_hi/f_lo)^{i/(3n−1)}, dealt out in turn (axis a gets i = a, a + 3, …), so the three axes'
        inputs share no frequency and are uncorrelated over a long record: an error of the force estimate that
        one axis's motion causes on another (a joint-space error seen through the Jacobian) is then not
        correlated with that axis's own input. Per axis e_k = c Σ_j sin(2π f_j k h − π j(j−1)/n) (Schroeder's
        phases; on log-spaced lines the crest factor is still about 2.7), c = scale·√(2/n): the rms over a long record is ``explore_scale``."""
        if self.cfg.outer.exploration == "multisine":
            return (self._amp * torch.sin(self._two_pi_f * (k * self.cfg.outer.h) - self._phase)).sum(-1)
        return (self._amp * torch.sin(k * self._w)).sum().expand(3).clone()

    def advance(self, s: torch.Tensor) -> torch.Tensor:
        """The exosystem state one inner step later (exact for the linear ṡ = F s)."""
        return s * self.decay

    def forces(self, x: torch.Tensor, xd: torch.Tensor, xdd: torch.Tensor, s: torch.Tensor, human: float = 1.0):
        """(true, measured) TCP force (B, 3) from the environments and the human at relative TCP state. ``human``
        scales the human's force: 1 a person holding the TCP, 0 nobody (the live viewer's mouse,
        :mod:`torch_hri.hri.live`); the sensor's noise is drawn and added either way."""
        o = self.cfg.outer
        x_e = o.G2 * s[..., 1]
        F_env = sum(env.force(x - x_e, xd, xdd) for env in self.environment)
        x_d = o.G1 * s[..., 0]
        xd_d = o.G1 * o.F1 * s[..., 0]
        F_h, F_h_meas = self.human.force(x, xd, x_d, xd_d)
        if human != 1.0:  # the person's part scales; the wrist sensor's noise (F_h_meas − F_h) is there regardless
            F_h, F_h_meas = human * F_h, human * F_h + (F_h_meas - F_h)
        return F_env + F_h, F_env + F_h_meas
