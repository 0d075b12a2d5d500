"""The indirect (certainty-equivalent) baseline: identify the window-to-output map, then solve its DARE
(docs/outer_loop.md, "Learning through noise: VI, PI and the indirect method").

From the same input/output episodes the VI/PI learners use, fit the window predictor

    y_k = A_w z̄_{k−1,k−N},     z̄_{k−1,k−N} = [u_{k−1}; …; u_{k−N}; y_{k−1}; …; y_{k−N}]   (eq. 23 order),

which is exact on clean data: ξ_k = Θ z̄ (eq. 22), so y_k = CΘ z̄ (docs/paper_notes.md §1.4). It defines
the non-minimal window model on w_k = [u_{k−1..k−N+1}; y_k..y_{k−N+1}] (the w_k of eq. 32):

    w_{k+1} = F w_k + G u_k      ([u_k; w_k] = z̄_{k,k−N+1}; the y_{k+1} block is A_w [u_k; w_k], the rest shifts)

with the stage cost y_kᵀQy_k + u_kᵀRu_k = w_kᵀQ_w w_k + u_kᵀRu_k (Q on the y_k block of w_k). Its discounted
DARE gives P_w and the gain L = (R/γ + GᵀP_wG)⁻¹GᵀP_wF on w_k, i.e. the layout of OPFBResult.L, and
P̄ = [G, F]ᵀP_w[G, F] in the z̄ coordinates of VI/PI (z̄ᵀP̄z̄ = V(next window); its greedy gain, eq. 32, is L).
``converged`` requires a stabilising solution: Riccati residual at round-off, ρ(√γ(F − GL)) < 1, and no
mode |λ| ≥ 1 of √γF that the input cannot reach (PBH test): the window model is only stabilisable, and
round-off would otherwise let the solver "stabilise" an unreachable unstable mode with a huge gain.

Identification. The predictor uses the last N_i ≤ N lags (default ⌈n/p⌉, the generic observability index;
A_w is zero on older lags, so the law keeps the eq. 32 layout). Clean windows span only a subspace of
dimension r = n + mN_i (docs/paper_notes.md §1.6), so A_w is fixed only there; we keep the r leading
directions (column-scaled) and take the minimum-norm solution, which the DARE sees as extra stable modes
of the window model (|λ| ≤ 0.71 measured, 0.5 at the default N_i). Under output noise the regressor holds
y_{k−1..k−N_i} + noise and least squares is biased (errors in the variables, docs/paper_notes.md §1.10). The default
``estimator="iv"`` uses the samples k−N_i−1 … k−N_i−M (M = 4N) as instruments, orthonormalised (two-stage
least squares): the equation error y_k − A_w z̄ involves only the noise v_k … v_{k−N_i} (the behaviour
policy's feedback puts noise into u_{k−1}, … but only from samples it has seen), so the instruments are
uncorrelated with it and the cross moment has the clean windows' range in expectation: the estimate is
consistent. ``estimator="ls"`` is ordinary least squares (same truncation), kept for comparison.

Uncertainty. The equation error is MA(N_i) in the noise, so the parameter covariance is the sandwich
S⁻¹ Ω S⁻¹ with Ω the sum of the instrument × residual score covariances over lags |j| ≤ N_i within each
episode (for LS with white errors it is σ̂²(ΦᵀΦ)⁻¹ in the retained coordinates). It is propagated to the gain
L through the DARE by the delta method (autograd through :func:`solve_discounted_dare`'s implicit-function
step). The sandwich measures sampling error only, not the bias of LS under noise.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import torch

from .bellman import OPFBResult, RankError, _check_io
from .riccati import check_cost_weights, solve_discounted_dare

__all__ = ["ESTIMATORS", "INTERCEPTS", "REL_STD_ERR_LIMIT", "STABILISABILITY_TOL", "Identification", "IndirectResult", "identify_window_model",
           "window_model", "window_cost", "solve_indirect", "indirect_warnings", "recovered_gain_std_err"]

ESTIMATORS = ("iv", "ls")

#: the constant the predictor may carry: none, one per problem ("global") or one per episode ("episode")
INTERCEPTS = ("none", "global", "episode")

#: relative standard error (of the identified map or of the gain's action) above which a result is flagged
REL_STD_ERR_LIMIT = 0.1

#: relative identification residual above which claimed-clean data are flagged (round-off is ~1e-14)
_RESIDUAL_ROUNDOFF = 1e-7

#: PBH measure |qᴴG|/(‖q‖‖G‖) below which a mode |λ| ≥ 1 of √γF counts as unreachable by the input
#: (round-off gives ~1e-15 on clean data; the reachable modes of the Sec. 4.2 model give ~7e-6 at 1 ms)
STABILISABILITY_TOL = 1e-9


@dataclasses.dataclass
class Identification:
    """The identified window predictor y_k = A_w z̄_{k−1,k−N} for B problems and its uncertainty.

    A_w: (B, p, l), l = (m+p)N; F: (B, l−m, l−m), G: (B, l−m, m) the window model; basis: (B, l, r) and
    beta: (B, r, p) with A_wᵀ = basis·beta (the r identified coordinates); beta_cov: (B, r·p, r·p) the
    covariance of vec(beta) (row-major (a, i)); param_std_err: (B, p, l) standard errors of A_w;
    param_rel_std_err: (B,) ‖se(A_w)‖_F/‖A_w‖_F; residual: (B,) ‖Y − ZA_wᵀ‖_F/‖Y‖_F; residual_std: (B, p)
    σ̂ per output; rank: (B,) retained rank r = n + mN; data_rank: (B,) numerical rank of the moment
    matrix; cond: (B,) its condition number on the r retained directions; window_moment: (B, l−m, l−m)
    mean w_k w_kᵀ of the data; n_samples: equations per problem; estimator: ``"iv"`` or ``"ls"``;
    id_window: N_i, the lags the predictor uses (A_w, basis and param_std_err are zero on older lags).
    """

    A_w: torch.Tensor
    F: torch.Tensor
    G: torch.Tensor
    basis: torch.Tensor
    beta: torch.Tensor
    beta_cov: torch.Tensor
    param_std_err: torch.Tensor
    param_rel_std_err: torch.Tensor
    residual: torch.Tensor
    residual_std: torch.Tensor
    rank: torch.Tensor
    data_rank: torch.Tensor
    cond: torch.Tensor
    window_moment: torch.Tensor
    n_samples: int
    estimator: str
    id_window: int


@dataclasses.dataclass
class IndirectResult(OPFBResult):
    """OPFBResult of the indirect method (method ``"indirect"``), plus: identification; Pw (B, l−m, l−m) the
    DARE solution on the window model; closed_loop_radius (B,) ρ(√γ(F − GL)) (< 1: stabilising);
    dare_residual (B,); reach (B,) the smallest PBH measure over the modes |λ| ≥ 1 of √γF (inf if none; below
    :data:`STABILISABILITY_TOL` the identified model is not stabilisable and ``converged`` is false);
    L_cov (B, m(l−m), m(l−m)) delta-method covariance of vec(L) (row-major);
    gain_rel_std_err (B,) standard error of the action −Lw over the data windows relative to its rms.
    ``iterations`` counts the DARE's doubling steps; ``residual`` is the identification residual. Where
    ``converged`` is false, Pbar and L are what the solver returned (not a usable law) and L_cov,
    gain_rel_std_err are NaN."""

    identification: Identification | None = None
    Pw: torch.Tensor | None = None
    closed_loop_radius: torch.Tensor | None = None
    dare_residual: torch.Tensor | None = None
    reach: torch.Tensor | None = None
    L_cov: torch.Tensor | None = None
    gain_rel_std_err: torch.Tensor | None = None


def _windows(u: torch.Tensor, y: torch.Tensor, N: int, start: int, offset: int) -> torch.Tensor:
    """z̄_{k−1−offset, k−N−offset} for k = start..T−1: (B, E, T − start, (m+p)N)."""
    T = u.shape[-2]
    parts = [u[..., start - j - offset:T - j - offset, :] for j in range(1, N + 1)]
    parts += [y[..., start - j - offset:T - j - offset, :] for j in range(1, N + 1)]
    return torch.cat(parts, dim=-1)


def window_model(A_w: torch.Tensor, m: int, p: int, N: int) -> tuple[torch.Tensor, torch.Tensor]:
    """F: (B, l−m, l−m), G: (B, l−m, m) of w_{k+1} = F w_k + G u_k for the predictor A_w: (B, p, l).

    [u_k; w_k] = z̄_{k,k−N+1}; w_{k+1} = [u_k; u_{k−1..k−N+2}; A_w z̄_{k,k−N+1}; y_k..y_{k−N+2}]. Differentiable.
    """
    l = (m + p) * N
    if A_w.shape[-2:] != (p, l):
        raise ValueError(f"A_w: expected shape (B, {p}, {l}), got {tuple(A_w.shape)}")
    Bn = A_w.shape[0]
    top = A_w.new_zeros(m * (N - 1), l)     # u_k, …, u_{k−N+2}: entries 0.. of z̄_{k,k−N+1}
    top[:, :m * (N - 1)] = torch.eye(m * (N - 1), dtype=A_w.dtype, device=A_w.device)
    bottom = A_w.new_zeros(p * (N - 1), l)  # y_k, …, y_{k−N+2}: entries mN.. of z̄_{k,k−N+1}
    bottom[:, m * N:m * N + p * (N - 1)] = torch.eye(p * (N - 1), dtype=A_w.dtype, device=A_w.device)
    M = torch.cat([top.expand(Bn, -1, -1), A_w, bottom.expand(Bn, -1, -1)], dim=-2)  # (B, dw, l)
    return M[..., m:], M[..., :m]


def window_cost(Q: torch.Tensor, m: int, N: int) -> torch.Tensor:
    """Q_w: (B, l−m, l−m) with w_kᵀQ_w w_k = y_kᵀQy_k (Q: (B, p, p) on the y_k block of w_k)."""
    p = Q.shape[-1]
    dw = (m + p) * N - m
    Qw = Q.new_zeros(Q.shape[0], dw, dw)
    a = m * (N - 1)
    Qw[:, a:a + p, a:a + p] = Q
    return Qw


def _embed(X: torch.Tensor, m: int, p: int, Ni: int, N: int, dim: int) -> torch.Tensor:
    """Place the rows/columns (along ``dim``) of a (m+p)Ni window layout into the (m+p)N layout (zeros elsewhere)."""
    if Ni == N:
        return X
    shape = list(X.shape)
    shape[dim] = (m + p) * N
    out = X.new_zeros(shape)
    idx = torch.tensor(list(range(m * Ni)) + list(range(m * N, m * N + p * Ni)), device=X.device)
    return out.index_copy(dim, idx, X)


def identify_window_model(u: torch.Tensor, y: torch.Tensor, N: int, *, estimator: Literal["iv", "ls"] = "iv",
                          state_dim: int = 4, id_window: int | None = None, instrument_lags: int | None = None,
                          rtol: float | None = None, problem_chunk: int = 8,
                          intercept: str = "none") -> Identification:
    """Fit y_k = A_w z̄_{k−1,k−N} for B problems (module docstring) and the window model it defines.

    Args:
        u: (B, E, T, m) applied inputs; y: (B, E, T, p) measured outputs (the VI/PI data).
        N: window length of the layout (A_w is (B, p, (m+p)N), the window model acts on w_k of eq. 32).
        estimator: ``"iv"`` (instruments: the samples k−N_i−1 … k−N_i−M, consistent under output noise) or
            ``"ls"`` (least squares, biased under noise).
        state_dim: the model order n.
        id_window: N_i ≤ N, the lags the predictor uses (default ⌈n/p⌉, the generic observability index:
            the shortest window that can hold the state). The fit keeps r = n + mN_i directions (the
            dimension of the consistent windows) and A_w is zero on the older lags. Must be at least the
            observability index of the system; below it the clean-data residual is not at round-off.
        instrument_lags: M ≥ N_i, how far back the instruments reach (default 4N).
        rtol: relative singular-value cutoff for the numerical ranks (default eps·max(K, l)).
        problem_chunk: problems processed at once (memory ∝ chunk × E·T × (m+p)M).
        intercept: ``"none"``; ``"global"``: y_k = A_w z̄ + c with one constant c (p,) per problem, e.g. a
            constant bias of a measured input the data do not show; ``"episode"``: one c per episode. The constant
            is partialled out of the outputs, the regressors and the instruments alike (Frisch–Waugh; for 2SLS an
            exogenous constant in both the regressors and the instruments), so A_w is the slope of the affine
            fit; the residuals and standard errors are those of the centred data (σ̂ with the constants' degrees of
            freedom taken off). Centring within an episode uses that episode's later samples too, so with
            ``"episode"`` the instruments are only approximately exogenous (a bias of order 1/samples per episode).

    Raises:
        RankError: if the regression has numerical rank below r (too little excitation, e.g. a single
            trajectory or no exploration).
        ValueError: for bad shapes, non-finite data or too few samples.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {list(ESTIMATORS)}, got {estimator!r}")
    if intercept not in INTERCEPTS:
        raise ValueError(f"intercept must be one of {list(INTERCEPTS)}, got {intercept!r}")
    _check_io(u, y, N)
    Bn, E, T, m = u.shape
    p = y.shape[-1]
    if not (isinstance(state_dim, int) and 1 <= state_dim <= p * N):
        raise ValueError(f"state_dim: expected an integer in [1, {p * N}] (n ≤ pN), got {state_dim!r}")
    Ni = id_window if id_window is not None else min(N, -(-state_dim // p))
    if not (isinstance(Ni, int) and 1 <= Ni <= N and state_dim <= p * Ni):
        raise ValueError(f"id_window: expected an integer in [{-(-state_dim // p)}, {N}] (n ≤ p·N_i ≤ pN), "
                         f"got {id_window!r}")
    li = (m + p) * Ni
    r = state_dim + m * Ni
    M = instrument_lags if instrument_lags is not None else 4 * N
    if not (isinstance(M, int) and M >= Ni):
        raise ValueError(f"instrument_lags: expected an integer >= N_i = {Ni}, got {instrument_lags!r}")
    start = max(N, Ni + M if estimator == "iv" else Ni)
    if T <= start:
        raise ValueError(f"u, y: episodes of T = {T} samples are too short for {estimator} with N = {N} "
                         f"(need T > {start})")
    Ke = T - start
    K = E * Ke
    if K < li + r:
        raise ValueError(f"u, y: {K} equations (E·(T−{start})) are too few for {li} regressors; record more data")
    dt, dev = u.dtype, u.device
    eps = torch.finfo(dt).eps
    cut = rtol if rtol is not None else eps * max(K, (m + p) * N)
    out = {k: [] for k in ("A_w", "basis", "beta", "beta_cov", "se", "rel_se", "res", "res_std", "drank", "cond", "Sw")}
    for b0 in range(0, Bn, problem_chunk):
        b1 = min(Bn, b0 + problem_chunk)
        Z = _windows(u[b0:b1], y[b0:b1], Ni, start, 0)                      # (b, E, Ke, li): z̄_{k−1,k−N_i}
        Y = y[b0:b1, :, start:]                                              # (b, E, Ke, p)
        if estimator == "iv":
            Wr = _windows(u[b0:b1], y[b0:b1], M, start, Ni)                  # samples k−N_i−1 .. k−N_i−M
        if intercept != "none":  # partial the constant out of every variable (Frisch–Waugh; exact for 2SLS too)
            dims = (2,) if intercept == "episode" else (1, 2)
            Z, Y = Z - Z.mean(dims, keepdim=True), Y - Y.mean(dims, keepdim=True)
            if estimator == "iv":
                Wr = Wr - Wr.mean(dims, keepdim=True)
        sc = Z.pow(2).mean((1, 2)).sqrt()
        sc = sc.clamp_min(sc.amax(-1, keepdim=True) * eps)                   # a silent channel stays finite
        Zs = Z / sc[:, None, None]
        Zf, Yf = Zs.flatten(1, 2), Y.flatten(1, 2)
        if estimator == "iv":
            Wf = Wr.flatten(1, 2)
            Uw, sw, _ = torch.linalg.svd(Wf, full_matrices=False)            # orthonormal instruments (two-stage LS)
            Ws = Uw * (sw > sw[:, :1] * cut)[:, None, :]                     # drop directions the data do not hold
            del Uw, Wf
            U, s, Vh = torch.linalg.svd(Ws.transpose(-1, -2) @ Zf, full_matrices=False)
            My = Ws.transpose(-1, -2) @ Yf                                   # (b, d_i, p)
        else:  # least squares by the SVD of the regressor itself: conditioning not squared
            Ws = None
            U, s, Vh = torch.linalg.svd(Zf, full_matrices=False)             # U: (b, K, li)
            My = U.transpose(-1, -2) @ Yf
        drank = (s > s[:, :1] * cut).sum(-1)
        if int(drank.min()) < r:
            bad = int(torch.argmin(drank))
            raise RankError(f"rank {int(drank[bad])} of the window regression (problem {b0 + bad}) is below "
                            f"n + mN_i = {r}: not enough excitation or a single trajectory; record more episodes "
                            f"with different initial states (and keep exploration on)")
        Ur, sr, Vr = U[..., :r], s[..., :r], Vh[..., :r, :].transpose(-1, -2)
        beta = My[:, :r] / sr[..., None] if Ws is None else (Ur.transpose(-1, -2) @ My) / sr[..., None]  # (b, r, p)
        basis = Vr / sc[..., None]                                           # A_wᵀ = basis @ beta (N_i layout)
        A_i = (basis @ beta).transpose(-1, -2)                               # (b, p, li)
        eps_res = Y - Z @ A_i.transpose(-1, -2)[:, None]                     # (b, E, Ke, p)
        res = torch.linalg.vector_norm(eps_res, dim=(1, 2, 3)) / torch.linalg.vector_norm(Y, dim=(1, 2, 3)).clamp_min(1e-300)
        n_const = 0 if intercept == "none" else (1 if intercept == "global" else E)  # constants partialled out
        res_std = (eps_res.pow(2).sum((1, 2)) / max(K - r - n_const, 1)).sqrt()
        # sandwich covariance of vec(beta): δβ_{a,i} = Σ_k ι_{k,a} ε_{k,i} / s_a; the equation error is MA(N_i)
        # in the noise and the instruments predate it, so the scores are MA(N_i) within an episode
        iota = (Ur if Ws is None else Ws @ Ur).reshape(b1 - b0, E, Ke, r)
        g = (iota[..., :, None] * eps_res[..., None, :]).flatten(-2)          # (b, E, Ke, r·p)
        Om = torch.einsum("beki,bekj->bij", g, g)
        for j in range(1, min(Ni, Ke - 1) + 1):
            Gj = torch.einsum("beki,bekj->bij", g[:, :, j:], g[:, :, :-j])
            Om = Om + Gj + Gj.transpose(-1, -2)
        lam, V = torch.linalg.eigh(0.5 * (Om + Om.transpose(-1, -2)))
        Om = (V * lam.clamp_min(0)[..., None, :]) @ V.transpose(-1, -2)       # finite-sample PSD
        inv_s = (1.0 / sr)[..., :, None].expand(-1, r, p).flatten(-2)         # (b, r·p) for index (a, i)
        beta_cov = Om * inv_s[..., :, None] * inv_s[..., None, :]
        C4 = beta_cov.reshape(b1 - b0, r, p, r, p)
        Cd = torch.diagonal(C4, dim1=2, dim2=4)                              # (b, r, r, p): Cov(β_ai, β_di)
        se = torch.einsum("bca,bcd,badi->bic", basis, basis, Cd).clamp_min(0).sqrt()  # se(A_w[i, c])
        rel_se = torch.linalg.vector_norm(se, dim=(1, 2)) / torch.linalg.matrix_norm(A_i).clamp_min(1e-300)
        Wd = _windows(u[b0:b1], y[b0:b1], N, start, 0)[..., m:].flatten(1, 2)  # the data windows w_{k−1} (N layout)
        Sw = Wd.transpose(-1, -2) @ Wd / K
        basis = _embed(basis, m, p, Ni, N, 1)
        for k, v in (("A_w", _embed(A_i, m, p, Ni, N, 2)), ("basis", basis), ("beta", beta), ("beta_cov", beta_cov),
                     ("se", _embed(se, m, p, Ni, N, 2)), ("rel_se", rel_se), ("res", res), ("res_std", res_std),
                     ("drank", drank), ("cond", s[:, 0] / sr[:, -1]), ("Sw", Sw)):
            out[k].append(v)
        del Z, Zs, Ws, Zf, g, eps_res, iota, U, Wd
    cat = {k: torch.cat(v) for k, v in out.items()}
    F, G = window_model(cat["A_w"], m, p, N)
    return Identification(A_w=cat["A_w"], F=F, G=G, basis=cat["basis"], beta=cat["beta"], beta_cov=cat["beta_cov"],
                          param_std_err=cat["se"], param_rel_std_err=cat["rel_se"], residual=cat["res"],
                          residual_std=cat["res_std"], rank=torch.full((Bn,), r, dtype=torch.long, device=dev),
                          data_rank=cat["drank"], cond=cat["cond"], window_moment=cat["Sw"], n_samples=K,
                          estimator=estimator, id_window=Ni)


def _dare(F, G, Qw, R, g):
    """Batched discounted DARE of the window models; a problem on which the solver breaks down gets NaN."""
    try:
        d = solve_discounted_dare(F, G, Qw, R, g)
        return d.P, d.K, d.residual, d.converged, d.iterations
    except (RuntimeError, ValueError):  # torch.linalg errors on a singular step: retry one problem at a time
        Ps, Ks, rs, cs, its = [], [], [], [], 0
        for b in range(F.shape[0]):
            try:
                d = solve_discounted_dare(F[b:b + 1], G[b:b + 1], Qw[b:b + 1], R[b:b + 1], g[b:b + 1])
                Ps.append(d.P)
                Ks.append(d.K)
                rs.append(d.residual)
                cs.append(d.converged)
                its = max(its, d.iterations)
            except (RuntimeError, ValueError):
                n, m = F.shape[-1], G.shape[-1]
                Ps.append(F.new_full((1, n, n), math.nan))
                Ks.append(F.new_full((1, m, n), math.nan))
                rs.append(F.new_full((1,), math.inf))
                cs.append(torch.zeros(1, dtype=torch.bool, device=F.device))
        return torch.cat(Ps), torch.cat(Ks), torch.cat(rs), torch.cat(cs), its


def solve_indirect(u: torch.Tensor, y: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, gamma, N: int, *,
                   estimator: Literal["iv", "ls"] = "iv", state_dim: int = 4, id_window: int | None = None,
                   instrument_lags: int | None = None, rtol: float | None = None, std_err: bool = True,
                   intercept: str = "none") -> IndirectResult:
    """Indirect OPFB for B problems: identify the window model, solve its discounted DARE (module docstring).

    Args:
        u: (B, E, T, m), y: (B, E, T, p): the behaviour episodes (as for :func:`form_sums`).
        Q: (B, p, p) output weight, R: (B, m, m) input weight, gamma: scalar or (B,) in (0, 1]; N: window length.
        estimator, state_dim, id_window, instrument_lags, rtol, intercept: see :func:`identify_window_model`
            (the constant of an affine predictor does not enter the DARE: it shifts the equilibrium, not the gain).
        std_err: propagate the parameter covariance to the gain (delta method through the DARE).

    Returns:
        IndirectResult with Pbar (B, l, l) = [G, F]ᵀP_w[G, F], L (B, m, l−m), ``converged`` (B,) true where the
        identified model's DARE has a stabilising solution (residual at round-off, ρ(√γ(F − GL)) < 1, every mode
        |λ| ≥ 1 of √γF reachable by the input) and everything is finite; ``rank`` the regression's retained
        rank n + mN_i, ``data_rank`` its numerical rank, ``iterations`` the DARE's doubling steps.
    """
    if isinstance(u, torch.Tensor) and isinstance(y, torch.Tensor) and u.dim() == 4 and y.dim() == 4:
        # the weights first, and here, not in _dare: a weight the DARE refuses is the caller's error (before
        # any identification), not a problem to mark NaN
        for name, t, shp in (("Q", Q, (u.shape[0], y.shape[-1], y.shape[-1])), ("R", R, (u.shape[0],) + (u.shape[-1],) * 2)):
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != shp:
                raise ValueError(f"{name}: expected a tensor of shape {shp}, got {tuple(getattr(t, 'shape', ()))}")
        check_cost_weights(Q, R, q_name="Q")
    ident = identify_window_model(u, y, N, estimator=estimator, state_dim=state_dim, id_window=id_window,
                                  instrument_lags=instrument_lags, rtol=rtol, intercept=intercept)
    Bn, m, p = u.shape[0], u.shape[-1], y.shape[-1]
    dt, dev = u.dtype, u.device
    dw = (m + p) * N - m
    g = torch.as_tensor(gamma, dtype=dt, device=dev)
    g = g.expand(Bn).clone() if g.dim() == 0 else g
    if g.shape != (Bn,) or not bool(torch.isfinite(g).all()) or not bool(((g > 0) & (g <= 1)).all()):
        raise ValueError(f"gamma: the discount must be a scalar or ({Bn},) with values in (0, 1], got {g.tolist()[:8]}")
    Qw = window_cost(Q, m, N)
    beta = ident.beta.detach().clone().requires_grad_(std_err)
    with torch.set_grad_enabled(std_err):
        F, G = window_model((ident.basis @ beta).transpose(-1, -2), m, p, N)
        Pw, L, dres, dconv, iters = _dare(F, G, Qw, R, g)
    with torch.no_grad():
        Acl = g.sqrt()[:, None, None] * (F - G @ L)
        finite = torch.isfinite(Acl).flatten(1).all(-1)
        rho = torch.full((Bn,), math.inf, dtype=dt, device=dev)
        if bool(finite.any()):
            rho[finite] = torch.linalg.eigvals(Acl[finite]).abs().amax(-1)
        # stabilisability (PBH): a mode |λ| ≥ 1 of √γF the input cannot reach makes the DARE ill-posed, even
        # where round-off lets the solver "stabilise" it with a gain ∝ 1/round-off
        sF, sG = g.sqrt()[:, None, None] * F.detach(), g.sqrt()[:, None, None] * G.detach()
        reach = torch.full((Bn,), math.inf, dtype=dt, device=dev)
        fin_model = torch.isfinite(sF).flatten(1).all(-1) & torch.isfinite(sG).flatten(1).all(-1)
        if bool(fin_model.any()):
            lam, Q_l = torch.linalg.eig(sF[fin_model].transpose(-1, -2))  # columns: left eigenvectors of √γF
            c = torch.linalg.vector_norm(Q_l.conj().transpose(-1, -2) @ sG[fin_model].to(Q_l.dtype), dim=-1)
            c = c / (torch.linalg.vector_norm(Q_l, dim=-2) * torch.linalg.matrix_norm(sG[fin_model]).clamp_min(1e-300)[:, None])
            c = torch.where(lam.abs() >= 1, c, torch.full_like(c, math.inf))
            reach[fin_model] = c.amin(-1)
        M = torch.cat([G, F], dim=-1)                                        # [u_k; w_k] -> w_{k+1}
        Pbar = M.transpose(-1, -2) @ Pw @ M
        Pbar = 0.5 * (Pbar + Pbar.transpose(-1, -2))
        ok = (dconv & (rho < 1) & (reach >= STABILISABILITY_TOL) & fin_model
              & torch.isfinite(Pbar).flatten(1).all(-1) & torch.isfinite(L).flatten(1).all(-1)
              & torch.isfinite(ident.A_w).flatten(1).all(-1))
    L_cov = gain_se = None
    if std_err:
        rows = []
        with torch.enable_grad():  # the caller may run under no_grad (the demo's closed loop does)
            for i in range(m):
                for c in range(dw):
                    gr, = torch.autograd.grad(L[:, i, c].sum(), beta, retain_graph=True, allow_unused=True)
                    rows.append(torch.zeros_like(beta) if gr is None else gr)
        J = torch.stack(rows, 1).flatten(-2)                                 # (B, m·dw, r·p)
        L_cov = J @ ident.beta_cov @ J.transpose(-1, -2)
        Ld = L.detach()
        Cv = L_cov.reshape(Bn, m, dw, m, dw)
        var = torch.einsum("bcdi,bcd->b", torch.diagonal(Cv, dim1=1, dim2=3), ident.window_moment)
        size = torch.einsum("bic,bcd,bid->b", Ld, ident.window_moment, Ld)
        gain_se = (var.clamp_min(0) / size.clamp_min(1e-300)).sqrt()
        bad = ~ok
        L_cov = torch.where(bad[:, None, None], torch.full_like(L_cov, math.nan), L_cov)
        gain_se = torch.where(bad, torch.full_like(gain_se, math.nan), gain_se)
    return IndirectResult(Pbar=Pbar, L=L.detach(), iterations=torch.full((Bn,), iters, dtype=torch.long, device=dev),
                          converged=ok, residual=ident.residual, rank=ident.rank, cond=ident.cond,
                          data_rank=ident.data_rank, method="indirect", gamma=g, history=None, p=p, N=N,
                          identification=ident, Pw=Pw.detach(), closed_loop_radius=rho,
                          dare_residual=dres.detach(), reach=reach, L_cov=L_cov, gain_rel_std_err=gain_se)


def recovered_gain_std_err(L_cov: torch.Tensor, Phi_w: torch.Tensor, Psi_w: torch.Tensor) -> torch.Tensor:
    """Standard errors (B, m, n) of K_rec = L Φ_w Ψ_w⁺ (metrics.recover_K) from L_cov (B, m·dw, m·dw).

    Φ_w, Ψ_w come from the true model (windows.window_maps): this is the evaluation's view of the learner's
    own uncertainty, for comparing the predicted standard error with the realised K error.
    """
    X = Phi_w @ torch.linalg.pinv(Psi_w)                                     # (B, dw, n)
    Bn, dw, n = X.shape
    m = L_cov.shape[-1] // dw
    Cv = L_cov.reshape(Bn, m, dw, m, dw)
    var = torch.einsum("bcdi,bcj,bdj->bij", torch.diagonal(Cv, dim1=1, dim2=3), X, X)
    return var.clamp_min(0).sqrt()


def indirect_warnings(res: IndirectResult, i: int = 0, *, noise_std: float, K_rel_std_err: float | None = None,
                      prefix: str = "") -> tuple[list[str], bool]:
    """Warnings for problem ``i`` of an indirect result and its honest ``converged`` flag.

    Flags: a non-finite gain; no stabilising solution of the identified model's DARE; a regression of
    numerical rank above n + mN (noise or model error, the fit keeps the leading directions); least squares
    on noisy data (biased); a relative standard error of the identified map or of the gain's action above
    :data:`REL_STD_ERR_LIMIT` (a caution: an uncertain estimate; :mod:`torch_hri.outer.diagnostics` marks
    the result not reliable from a relative standard error of 1); the same for ``K_rel_std_err``, the
    relative standard error of the gain in state coordinates when the caller knows them
    (:func:`recovered_gain_std_err`); an identification residual above round-off on data claimed noise-free.

    Returns:
        (warnings, converged) — ``converged`` is the result's flag (stabilising DARE, finite).
    """
    idn = res.identification
    w: list[str] = []
    finite = bool(torch.isfinite(res.L[i]).all())
    conv = bool(res.converged[i])
    if not finite:
        w.append(f"{prefix}the identified gain is not finite; the result is unusable")
    if not conv:
        reach = float(res.reach[i]) if res.reach is not None else math.inf
        why = (f"a mode |λ| ≥ 1 of √γF is unreachable by the input (PBH measure {reach:.2g})"
               if reach < STABILISABILITY_TOL else
               f"closed-loop spectral radius {float(res.closed_loop_radius[i]):.4g}, Riccati residual "
               f"{float(res.dare_residual[i]):.3g}")
        w.append(f"{prefix}the discounted DARE of the identified window model has no stabilising solution ({why}): "
                 f"the identified model is not stabilisable/detectable under this discount, so there is no "
                 f"certainty-equivalent law")
    r, dr = int(idn.rank[i]), int(idn.data_rank[i])
    if dr > r:
        w.append(f"{prefix}the window regression has numerical rank {dr} above n + mN_i = {r}: noise or model error "
                 f"fills directions clean windows never reach; the fit keeps the {r} leading directions")
    if idn.estimator == "ls" and noise_std > 0:
        w.append(f"{prefix}least squares on noisy outputs (std {noise_std:g}) is biased (errors in the variables); "
                 f"use the instrumental-variable estimator")
    pse = float(idn.param_rel_std_err[i])
    if not (pse <= REL_STD_ERR_LIMIT):
        w.append(f"{prefix}the identified window map has relative standard error {pse:.3g} > {REL_STD_ERR_LIMIT:g}: "
                 f"an uncertain estimate (a caution; at 1 or more the result is marked not reliable)")
    if res.gain_rel_std_err is not None and conv:
        gse = float(res.gain_rel_std_err[i])
        if not (gse <= REL_STD_ERR_LIMIT):
            w.append(f"{prefix}the identified gain's action has relative standard error {gse:.3g} > "
                     f"{REL_STD_ERR_LIMIT:g}: an uncertain estimate (a caution; record more or longer "
                     f"episodes, or reduce the noise, to tighten it)")
    if K_rel_std_err is not None and conv and not (K_rel_std_err <= REL_STD_ERR_LIMIT):
        w.append(f"{prefix}the gain on the state, K_learned, has relative standard error {K_rel_std_err:.3g} > "
                 f"{REL_STD_ERR_LIMIT:g} (delta method): an uncertain estimate (a caution: weakly excited state "
                 f"directions; record more episodes or more exploration to tighten it)")
    resid = float(res.residual[i])
    if noise_std == 0 and math.isfinite(resid) and resid > _RESIDUAL_ROUNDOFF:
        w.append(f"{prefix}identification residual {resid:.3g} is not at round-off although the data are claimed "
                 f"noise-free: the data do not follow a linear model of order n")
    if not math.isfinite(resid):
        w.append(f"{prefix}the identification residual is not finite")
    return w, bool(conv and finite)
