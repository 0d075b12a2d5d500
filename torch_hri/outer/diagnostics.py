"""Honest flags for an OPFB result: what the data can and cannot support.

A learned law is only as good as its data. These checks turn the solver's own numbers into a list of
plain-language warnings (empty when nothing is suspect) that every result carries, and two flags:

* ``converged``: the solver stopped by its own rule (VI/PI: ‖ΔP̄‖ below the tolerance; indirect: the
  identified model's DARE has a stabilising solution) and the gain is finite. Nothing more.
* ``reliable``: converged, and no check says the gain may be wrong. The reasons that make a result
  unreliable are kept as short codes (:data:`REASONS`); every one of them also has a warning.

The checks:

* **Rank** (VI/PI). Clean windows of a system with n states, m inputs and window length N span a
  subspace of dimension n + mN, so the quadratic regressor has the *structural rank*
  r* = (n + mN)(n + mN + 1)/2 (36 for the paper's Sec. 4.2 setup; docs/paper_notes.md §1.6). A rank
  below r* means too little excitation (P̄ is not identified); above r*, noise or model error fills
  the other directions and least squares fits it (errors in the variables, §1.10): the gain may be
  biased, so the result is not reliable.
* **Noise** (VI/PI). The quadratic Bellman regression is biased under measurement noise (§1.10;
  K errors of 2–60 at noise 1e-4, docs/outer_loop.md): data that claim noise make VI/PI unreliable.
  The indirect method's instrumental-variable estimate is consistent under noise; its least-squares
  variant is biased and is flagged the same way.
* **Residual.** On noise-free data the least-squares residual of policy iteration's last fit (a
  policy evaluation, exact on clean data) is at round-off (measured: 3e-14 to 7e-14 on the Sec. 4.2
  setups); a larger one means the data do not come from the assumed linear model. Value iteration
  stops at its tolerance, so its last residual measures the distance to the fixed point instead
  (3.7e-6 at γ = 0.3 with tol 1e-6) and is not checked. The indirect method's identification
  residual is checked the same way.
* **Standard error** (indirect). A relative standard error above
  :data:`~torch_hri.outer.indirect.REL_STD_ERR_LIMIT` (0.1) is a caution; at
  :data:`UNSUPPORTED_STD_ERR` (1, an error bar as large as the estimate) the data do not determine
  the gain and the result is not reliable.
* **Reference.** Where the model is known (the simulated experiments: ``opfb train`` and the demo),
  a gain whose relative error ‖K_learned − K_model‖/‖K_model‖ exceeds :data:`K_REL_ERR_LIMIT` is not
  reliable whatever the other checks say. :func:`check_reference` raises when the model's own
  discounted DARE has no stabilising solution.
* **Finiteness.** A non-finite P̄ or gain is never ``converged`` (nor reliable).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from .bellman import OPFBResult, identifiable_rank
from .indirect import IndirectResult, indirect_warnings
from .riccati import DareResult

__all__ = ["Assessment", "assess_bellman", "assess_indirect", "assess_result", "result_warnings", "check_reference",
           "RESIDUAL_ROUNDOFF", "K_REL_ERR_LIMIT", "UNSUPPORTED_STD_ERR", "REASONS"]

#: relative Bellman residual above which noise-free data are flagged (round-off is ~1e-12 in float64)
RESIDUAL_ROUNDOFF = 1e-7

#: relative gain error against a known model reference above which a result is not reliable; the shipped
#: runs sit well below it (demo 0.04–0.16, its sensing and UR5e variants ≤ 0.32, docs/hri_demo.md), the
#: failures far above (PI under noise 1e-4: 47)
K_REL_ERR_LIMIT = 0.5

#: relative standard error (indirect method) at which the data no longer determine the gain
UNSUPPORTED_STD_ERR = 1.0

#: the codes of ``Assessment.reasons``: why a result is not reliable
REASONS = {
    "not_finite": "the learned gain is not finite",
    "not_converged": "the solver did not stop by its own rule (VI/PI: tolerance; indirect: no stabilising DARE solution)",
    "rank_below_structural": "the regressor rank is below the structural rank: P̄ is not identified",
    "rank_above_structural": "the regressor rank exceeds the structural rank: noise or model error is fitted, the gain may be biased",
    "noise_bias": "VI/PI (or indirect least squares) on noisy data: the estimate is biased",
    "residual": "the fit's residual is not at round-off on data claimed noise-free, or is not finite",
    "std_err": f"a relative standard error of at least {UNSUPPORTED_STD_ERR:g}: the data do not determine the gain",
    "far_from_reference": f"K_learned is more than {K_REL_ERR_LIMIT:g} (relative) away from the known model's K_model",
}


@dataclasses.dataclass
class Assessment:
    """The honest flags of one problem (one batch entry, one demo axis).

    ``warnings``: plain-language lines, empty when nothing is suspect; ``converged``: the solver's own
    stopping rule was met and the gain is finite; ``reliable``: converged and ``reasons`` is empty;
    ``reasons``: codes of :data:`REASONS`, each with its line in ``warnings``.
    """

    warnings: list[str]
    converged: bool
    reliable: bool
    reasons: list[str]


def check_reference(dare: DareResult, what: str = "the model") -> None:
    """Raise ValueError when the discounted DARE of ``what`` has no stabilising solution (any problem)."""
    bad = ~(dare.converged & torch.isfinite(dare.K).flatten(1).all(-1) & torch.isfinite(dare.P).flatten(1).all(-1))
    if bool(bad.any()):
        i = int(bad.nonzero()[0, 0])
        raise ValueError(f"the discounted DARE of {what} has no stabilising solution (problem {i}: residual "
                         f"{float(dare.residual[i]):.3g}); with this discount the optimal law does not exist — "
                         f"check the exosystem (F1, F2 must give |e^(F h)|·√γ < 1) and the discount")


def _reference(K_rel_err: float | None, prefix: str, w: list[str], reasons: list[str]) -> None:
    if K_rel_err is None:
        return
    if not (K_rel_err <= K_REL_ERR_LIMIT):  # NaN included
        w.append(f"{prefix}K_learned is {K_rel_err:.3g} (relative) away from the model's K_model, above "
                 f"{K_REL_ERR_LIMIT:g}: the learned gain is wrong")
        reasons.append("far_from_reference")


def _finish(w: list[str], converged: bool, reasons: list[str]) -> Assessment:
    if not converged and "not_converged" not in reasons and "not_finite" not in reasons:
        reasons.insert(0, "not_converged")
    reasons = list(dict.fromkeys(reasons))
    return Assessment(w, converged, converged and not reasons, reasons)


def assess_bellman(rank: int, data_rank: int, residual: float, gain: torch.Tensor, *, n: int, m: int, N: int,
                   noise_std: float, converged: bool, method: str = "pi", K_rel_err: float | None = None,
                   prefix: str = "") -> Assessment:
    """Warnings, ``converged`` and ``reliable`` of one VI/PI problem.

    Args:
        rank: effective rank of the last least-squares fit; data_rank: rank of the windows' monomials.
        residual: relative Bellman residual of the last fit.
        gain: the learned gain (any shape); a non-finite entry forces ``converged = False``.
        n, m, N: state, input and window dimensions; noise_std: the measurement noise the data claim.
        converged: the solver's own flag. method: ``"pi"`` or ``"vi"`` (the residual check is PI's).
        K_rel_err: ‖K_learned − K_model‖/‖K_model‖ where the model is known (None: not checked).
        prefix: text put before each warning (e.g. ``"axis x: "``).
    """
    w: list[str] = []
    reasons: list[str] = []
    r_star = identifiable_rank(n, m, N)
    finite = bool(torch.isfinite(gain).all())
    if not finite:
        w.append(f"{prefix}the learned gain is not finite; the result is unusable")
        reasons.append("not_finite")
    elif not converged:
        w.append(f"{prefix}the solver did not converge: ‖ΔP̄‖ never fell below its tolerance within max_iter "
                 f"iterations; the gain is not a solution")
        reasons.append("not_converged")
    if rank < r_star:
        w.append(f"{prefix}regressor rank {rank} is below the structural rank {r_star}: the data do not excite "
                 f"every direction of P̄ (add episodes with other initial states or more exploration)")
        reasons.append("rank_below_structural")
    elif rank > r_star or data_rank > r_star:
        w.append(f"{prefix}regressor rank {max(rank, data_rank)} exceeds the structural rank {r_star}: noise or model "
                 f"error fills directions clean windows never reach, and least squares fits them (errors in the "
                 f"variables); the learned gain may be biased")
        reasons.append("rank_above_structural")
    if method == "pi" and noise_std == 0 and math.isfinite(residual) and residual > RESIDUAL_ROUNDOFF:
        w.append(f"{prefix}Bellman residual {residual:.3g} is not at round-off although the data are claimed "
                 f"noise-free: the data do not follow the assumed linear model")
        reasons.append("residual")
    if not math.isfinite(residual):
        w.append(f"{prefix}the Bellman residual is not finite")
        reasons.append("residual")
    if noise_std > 0:
        size = f"std {noise_std:g}" if math.isfinite(noise_std) else "of unknown size"
        w.append(f"{prefix}measurements carry noise ({size}): quadratic Bellman regression is biased "
                 f"under noise; compare K_learned with K_model before use")
        reasons.append("noise_bias")
    if finite:
        _reference(K_rel_err, prefix, w, reasons)
    return _finish(w, bool(converged and finite), reasons)


def assess_indirect(res: IndirectResult, i: int = 0, *, noise_std: float, K_rel_std_err: float | None = None,
                    K_rel_err: float | None = None, prefix: str = "") -> Assessment:
    """Warnings, ``converged`` and ``reliable`` of problem ``i`` of an indirect result.

    The warnings are :func:`~torch_hri.outer.indirect.indirect_warnings`' (``K_rel_std_err``: the
    relative standard error of K_learned, where the caller knows the state coordinates), plus the
    reference check (``K_rel_err``) and a line when a standard error reaches :data:`UNSUPPORTED_STD_ERR`.
    A numerical rank above n + mN_i is only a caution here: the fit keeps the leading directions.
    """
    w, converged = indirect_warnings(res, i, noise_std=noise_std, K_rel_std_err=K_rel_std_err, prefix=prefix)
    idn = res.identification
    reasons: list[str] = []
    if not bool(torch.isfinite(res.L[i]).all()):
        reasons.append("not_finite")
    if idn.estimator == "ls" and noise_std > 0:
        reasons.append("noise_bias")
    resid = float(res.residual[i])
    if not math.isfinite(resid) or (noise_std == 0 and resid > RESIDUAL_ROUNDOFF):
        reasons.append("residual")
    ses = {"identified window map": float(idn.param_rel_std_err[i])}
    if converged:
        if res.gain_rel_std_err is not None:
            ses["gain's action"] = float(res.gain_rel_std_err[i])
        if K_rel_std_err is not None:
            ses["gain on the state (K_learned)"] = float(K_rel_std_err)
    worst = [(k, v) for k, v in ses.items() if not (v < UNSUPPORTED_STD_ERR)]
    if worst:
        k, v = worst[0]
        w.append(f"{prefix}the {k} has relative standard error {v:.3g} ≥ {UNSUPPORTED_STD_ERR:g}: the data do not "
                 f"determine the gain")
        reasons.append("std_err")
    if converged:
        _reference(K_rel_err, prefix, w, reasons)
    return _finish(w, converged, reasons)


def assess_result(res: OPFBResult, K_learned: torch.Tensor, *, n: int, noise_std: float,
                  K_rel_err: torch.Tensor | None = None, K_rel_std_err: torch.Tensor | None = None,
                  prefixes: list[str] | None = None) -> list[Assessment]:
    """One :class:`Assessment` per problem of ``res`` (VI/PI or indirect), and the result's fields set from them.

    Args:
        res: the solver's result for B problems; its ``warnings`` (list of B lists) and ``reliable`` ((B,)
            bool) are filled in place.
        K_learned: (B, m, n) the gain recovered in state coordinates (:func:`~torch_hri.outer.metrics.recover_K`).
        n: the state dimension; noise_std: the measurement noise the data claim.
        K_rel_err: (B,) relative error against the known model's gain (None: no reference is known).
        K_rel_std_err: (B,) relative standard error of K_learned (indirect only; None: not known).
        prefixes: a text per problem put before its warnings (e.g. ``"axis x: "``).
    """
    Bn = res.Pbar.shape[0]
    pre = prefixes if prefixes is not None else [""] * Bn
    out = []
    for i in range(Bn):
        ke = None if K_rel_err is None else float(K_rel_err[i])
        if res.method == "indirect":
            kse = None if K_rel_std_err is None else float(K_rel_std_err[i])
            a = assess_indirect(res, i, noise_std=noise_std, K_rel_std_err=kse, K_rel_err=ke, prefix=pre[i])
        else:
            m = res.L.shape[-2]
            a = assess_bellman(int(res.rank[i]), int(res.data_rank[i]), float(res.residual[i]), K_learned[i], n=n,
                               m=m, N=int(res.N), noise_std=noise_std, converged=bool(res.converged[i]),
                               method=res.method, K_rel_err=ke, prefix=pre[i])
        out.append(a)
    res.warnings = [a.warnings for a in out]
    res.reliable = torch.tensor([a.reliable for a in out], dtype=torch.bool, device=res.Pbar.device)
    return out


def result_warnings(rank: int, data_rank: int, residual: float, gain: torch.Tensor, *, n: int, m: int, N: int,
                    noise_std: float, converged: bool, method: str = "pi", prefix: str = "") -> tuple[list[str], bool]:
    """(warnings, converged) of one VI/PI problem without a model reference: :func:`assess_bellman`'s first two
    fields (``converged`` is the solver's flag and a finite gain)."""
    a = assess_bellman(rank, data_rank, residual, gain, n=n, m=m, N=N, noise_std=noise_std, converged=converged,
                       method=method, prefix=prefix)
    return a.warnings, a.converged
