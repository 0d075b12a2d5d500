"""Phase 2 of the demo: the batched OPFB solve over the three Cartesian axes, and its model-based truth.

The learner sees only the measured windows u, y and the known Q, R, γ, N; the true model of the
axis (environment and human included, :func:`true_outer_model`) enters only the reported errors and
the honest flags: each axis is assessed against it (``result.reliable``, ``result.warnings``,
:func:`torch_hri.outer.diagnostics.assess_result`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import torch

from ..outer.bellman import OPFBResult, form_sums, solve_opfb
from ..outer.diagnostics import Assessment, assess_result
from ..outer.indirect import solve_indirect
from ..outer.metrics import IdentifiableMetrics, identifiable_metrics
from ..outer.model import DiscreteModel, zoh
from ..outer.riccati import DareResult, solve_discounted_dare
from ..outer.windows import theta_matrix, window_maps
from .admittance import AXES
from .config import HRIDemoConfig, resolved_gamma

__all__ = ["LearnedLaw", "claimed_force_noise", "learn_interaction_law", "true_outer_model"]


@dataclasses.dataclass
class LearnedLaw:
    """Phase 2 output: the solver result (3 axes; ``result.reliable`` (3,) and ``result.warnings`` filled),
    model-based truth, the identifiable metrics and ``assessment``, one
    :class:`~torch_hri.outer.diagnostics.Assessment` per axis (x, y, z)."""

    result: OPFBResult
    dare: DareResult
    metrics: IdentifiableMetrics
    gamma: float
    solve_time_s: float
    n_windows: int
    assessment: list[Assessment] = dataclasses.field(default_factory=list)


def true_outer_model(cfg: HRIDemoConfig, dtype=torch.float64) -> DiscreteModel:
    """The model the outer loop faces, per axis (batch 3), for the model-based optimum only.

    Along x = x_r (eq. 5 plus environment and human)::

        M ẍ = −(C_d + C_e + D_h) ẋ − (G_e + K_h) x + (K_h + D_h F1) G1 s1 + G_e G2 s2 − u,   M = M_d + M_e

    i.e. the paper's A (docs/paper_notes.md §1.1) with the human's spring and damper added; B = [−1/M, 0, 0, 0]ᵀ,
    y = [ẋ, x, s1], Q = blkdiag(Q1, [[Q2, −Q2 G1], [−G1 Q2, G1² Q2]]), R; ZOH at h.
    """
    o, a, e, hu = cfg.outer, cfg.admittance, cfg.environment, cfg.human
    t = lambda v: torch.as_tensor(v, dtype=dtype)  # noqa: E731
    M = t(a.mass) + t(e.M_e)
    Cs = t(a.damping) + t(e.C_e) + hu.damping
    Gs = t(e.G_e) + hu.stiffness
    z = torch.zeros(3, dtype=dtype)
    one = torch.ones(3, dtype=dtype)
    A = torch.stack([
        torch.stack([-Cs / M, -Gs / M, (hu.stiffness + hu.damping * o.F1) * o.G1 / M, t(e.G_e) * o.G2 / M], -1),
        torch.stack([one, z, z, z], -1),
        torch.stack([z, z, o.F1 * one, z], -1),
        torch.stack([z, z, z, o.F2 * one], -1),
    ], -2)
    B = torch.stack([-1.0 / M, z, z, z], -1)[..., None]
    Ad, Bd = zoh(A, B, o.h)
    C = torch.zeros(3, 3, 4, dtype=dtype)
    C[:, 0, 0] = C[:, 1, 1] = C[:, 2, 2] = 1.0
    Q = torch.tensor([[o.Q1, 0.0, 0.0], [0.0, o.Q2, -o.Q2 * o.G1], [0.0, -o.G1 * o.Q2, o.G1 * o.Q2 * o.G1]],
                     dtype=dtype).expand(3, 3, 3).clone()
    R = torch.full((3, 1, 1), o.R, dtype=dtype)
    return DiscreteModel(Ad, Bd, C, Q, R, o.h)


def claimed_force_noise(cfg: HRIDemoConfig) -> float:
    """The force noise the data claim, for the honest flags: a wrist sensor's ``human.noise_std`` (plus the
    sensing section's ``f_noise_std`` with sensing on); the joint-torque estimate is never noise-free and its
    error (bias, model mismatch, noise) has no size the learner knows: inf."""
    s = cfg.sensing
    if s.estimates_force:
        return math.inf
    f = s.f_noise_std if s.enabled else 0.0
    return cfg.human.noise_std + (max(f) if isinstance(f, (list, tuple)) else float(f))


def learn_interaction_law(u: torch.Tensor, y: torch.Tensor, cfg: HRIDemoConfig,
                          callback: Callable[[int, dict], None] | None = None) -> LearnedLaw:
    """Batched OPFB over the 3 axes from measured windows: u (3, E, T, 1), y (3, E, T, 3).

    The learner uses only u, y and the known Q, R, γ, N; the true model enters only the metrics
    (K and P recovered from P̄ against the DARE on :func:`true_outer_model`, docs/paper_notes.md §1.6)
    and the per-axis assessment (the claimed noise is ``human.noise_std``; the reference is that DARE's gain).
    """
    o = cfg.outer
    g = resolved_gamma(o)
    dt_ = u.dtype
    t0 = time.perf_counter()
    Qm = torch.tensor([[o.Q1, 0.0, 0.0], [0.0, o.Q2, -o.Q2 * o.G1], [0.0, -o.G1 * o.Q2, o.G1 * o.Q2 * o.G1]],
                      dtype=dt_).expand(3, 3, 3).contiguous()
    Rm = torch.full((3, 1, 1), o.R, dtype=dt_)
    gv = torch.full((3,), g, dtype=dt_)
    if o.method == "indirect":  # identify the window model, then its DARE (torch_hri.outer.indirect)
        res = solve_indirect(u, y, Qm, Rm, gv, o.N, state_dim=4, intercept=o.intercept)
        n_windows = u.shape[1] * (u.shape[2] - o.N)
        if callback is not None:
            callback(0, {"Pbar": res.Pbar, "dP": torch.zeros(3, dtype=dt_), "residual": res.residual, "rank": res.rank})
    else:
        # the projected fit uses the QR sums, the raw one the default Gram sums (docs/hri_demo.md)
        data = form_sums(u, y, o.N, sums="qr" if o.subspace_rank is not None else "gram",
                         project_rank=o.subspace_rank)
        res = solve_opfb(data, Qm, Rm, gv, method=o.method, P0=o.P0, tol=o.tol, max_iter=o.max_iter, state_dim=4,
                         norm=o.norm, record_history=True, callback=callback)
        n_windows = data.n_samples
    solve_time = time.perf_counter() - t0
    model = true_outer_model(cfg, dt_)
    dare = solve_discounted_dare(model.A, model.B, model.state_cost(), model.R, gv)
    maps = window_maps(model.A, model.B, model.C, o.N)
    Theta = theta_matrix(model.A, model.B, model.C, o.N)
    met = identifiable_metrics(res.Pbar, res.L, dare.P, dare.K, Theta, maps, n_test=512,
                               generator=torch.Generator().manual_seed(cfg.seed))
    verdict = assess_result(res, met.K_rec, n=4, noise_std=claimed_force_noise(cfg), K_rel_err=met.K_rel_err,
                            prefixes=[f"axis {ax}: " for ax in AXES])
    return LearnedLaw(res, dare, met, g, solve_time, n_windows, verdict)
