"""Batched output-feedback Bellman solver: value and policy iteration on the quadratic basis of z̄
(eqs 25–32 with discount, NOTES §1.5, §1.8), from data sums formed once.

Bellman equation of a target policy μ(w) = −L w with action substitution (NOTES §1.8):

    z̄_{k−1}ᵀ P̄ z̄_{k−1} = y_kᵀQy_k + μ(w_k)ᵀRμ(w_k) + γ z̄^μ_kᵀ P̄ z̄^μ_k,   z̄^μ_k = [μ(w_k); w_k] = T(L) w_k,

T(L) = [−L; I]. Every term is a quadratic form in v_k = [u_{k−1..k−N}; y_k; …; y_{k−N}], whose
monomials φ(v_k) contain those of z̄_{k−1} and w_k; φ(T w) = S(T) φ(w) is linear in φ(w). So the whole
least-squares problem of every iteration is min ‖Φ_v (E θ − g)‖ with Φ_v the (K × 190) monomial
matrix of the data and E, g depending only on (L, P̄). With Φ_v = QR, this equals min ‖R(Eθ − g)‖:
the data enter only through R (190 × 190, a streamed QR), formed once; iterations never touch the
windows. R rather than the Gram matrix ΦᵀΦ keeps the conditioning unsquared, which matters at γ → 1
where neighbouring windows differ by O(h) (NOTES §1.6).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Literal

import torch

from ..validation import check_finite, check_tensor
from .data import window_layout, window_vectors
from .features import n_quad, pair_positions, quad_features, sym_kron, unvech, vech

__all__ = ["BellmanData", "OPFBResult", "RankError", "form_sums", "solve_opfb", "greedy_gain",
           "identifiable_rank", "METHODS"]

METHODS = ("vi", "pi")


class RankError(ValueError):
    """The data do not identify the value function (too little excitation)."""


def identifiable_rank(n: int, m: int, N: int) -> int:
    """(n + mN)(n + mN + 1)/2: the rank of the regressor on clean, sufficiently exciting data (NOTES §1.6)."""
    r = n + m * N
    return r * (r + 1) // 2


@dataclasses.dataclass
class BellmanData:
    """Data sums for B problems: Rt (B, r, 190) rows S_i V_iᵀ of the SVD of R with Φ_v = QR, truncated
    at the numerical rank (rows past a problem's rank are zero); n_samples windows per problem;
    data_rank (B,) numerical rank of Φ_v; m, p, N window sizes."""

    Rt: torch.Tensor
    n_samples: int
    data_rank: torch.Tensor
    m: int
    p: int
    N: int

    @property
    def batch(self) -> int:
        return self.Rt.shape[0]

    def select(self, idx) -> "BellmanData":
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        Rt = self.Rt[idx]
        r = int(self.data_rank[idx].max())
        return BellmanData(Rt[:, :r].contiguous(), self.n_samples, self.data_rank[idx], self.m, self.p, self.N)


def _check_io(u, y, N):
    check_tensor("u", u, (None, None, None), min_dim=4)
    check_tensor("y", y, (None, None, None), min_dim=4)
    if u.dim() != 4 or y.dim() != 4:
        raise ValueError(f"u, y: expected shapes (B, E, T, m) and (B, E, T, p), got {tuple(u.shape)}, {tuple(y.shape)}")
    if u.shape[:3] != y.shape[:3]:
        raise ValueError(f"u {tuple(u.shape)} and y {tuple(y.shape)}: (B, E, T) must agree")
    if u.dtype != y.dtype or u.device != y.device:
        raise ValueError(f"u, y: dtype/device must agree, got {u.dtype}/{u.device} and {y.dtype}/{y.device}")
    if not isinstance(N, int) or N < 1:
        raise ValueError(f"N: window length must be an integer >= 1, got {N!r}")
    if u.shape[2] <= N:
        raise ValueError(f"u, y: episodes of T = {u.shape[2]} samples are too short for windows of N = {N}")
    check_finite("u", u)
    check_finite("y", y)


def form_sums(u: torch.Tensor, y: torch.Tensor, N: int, *, rtol: float | None = None,
              problem_chunk: int = 64, row_chunk: int = 2048) -> BellmanData:
    """Stream the windows of B problems into the R factor of their monomial matrix Φ_v = QR.

    u: (B, E, T, m) applied inputs, y: (B, E, T, p) measured outputs -> Rt (B, r, 190) with
    RtᵀRt = Φ_vᵀΦ_v. Memory is bounded by problem_chunk × (row_chunk + 190) × 190 floats whatever
    E·T is. A Householder QR, not the Gram matrix Φ_vᵀΦ_v: the Gram matrix squares the conditioning,
    and at γ → 1, where the PI regressor is a difference of windows 1 ms apart, the gain learned from
    a Gram factor (even after a Cholesky-QR2 second pass, since the rank is deficient) is wrong by
    orders of magnitude on the paper's system (docs/outer_loop.md). ``rtol`` (default
    eps·max(K, 190)) is the relative singular-value cutoff that sets the data's numerical rank.
    """
    _check_io(u, y, N)
    Bn, E, T, m = u.shape
    p = y.shape[-1]
    d_v = m * N + p * (N + 1)
    nf = n_quad(d_v)
    K = E * (T - N)
    unknowns = n_quad((m + p) * N)
    if K < unknowns:
        raise ValueError(f"u, y: {K} windows (E·(T−N) = {E}·({T}−{N})) are fewer than the {unknowns} unknowns of P̄; "
                         f"record more or longer episodes")
    cut = rtol if rtol is not None else torch.finfo(u.dtype).eps * max(K, nf)
    Rt = u.new_zeros(Bn, nf, nf)
    ranks = torch.zeros(Bn, dtype=torch.long, device=u.device)
    for b0 in range(0, Bn, problem_chunk):
        b1 = min(Bn, b0 + problem_chunk)
        v = window_vectors(u[b0:b1], y[b0:b1], N)
        R = None
        for r0 in range(0, K, row_chunk):
            F = quad_features(v[:, r0:r0 + row_chunk])
            R = torch.linalg.qr(F if R is None else torch.cat([R, F], 1), mode="r")[1]
        s, Vh = torch.linalg.svd(R, full_matrices=False)[1:]
        keep = s > s[:, :1] * cut
        Rt[b0:b1, :R.shape[1]] = (s * keep)[..., None] * Vh
        ranks[b0:b1] = keep.sum(-1)
    r = int(ranks.max())
    return BellmanData(Rt[:, :r].contiguous(), K, ranks, m, p, N)


def greedy_gain(Pbar: torch.Tensor, R: torch.Tensor, gamma: torch.Tensor, m: int) -> torch.Tensor:
    """L of eq. (32): u_k = −(R/γ + p0)⁻¹ [p_u, p_y] w_k = −L w_k.   Pbar: (B, l, l) -> L: (B, m, l − m)."""
    p0 = Pbar[..., :m, :m]
    prest = Pbar[..., :m, m:]
    return torch.linalg.solve(R / gamma[..., None, None] + p0, prest)


@dataclasses.dataclass
class OPFBResult:
    """One entry per problem: Pbar (B, l, l); L (B, m, l − m) the greedy gain of eq. (32) for Pbar
    (for PI: the policy whose value Pbar is, improved once); iterations, converged, residual (relative
    Bellman least-squares residual of the last fit), rank (effective rank of the last fit), cond
    (condition number on the retained singular values), data_rank (rank of the windows' monomials).
    ``history`` (if recorded): per iteration lists of (B,) tensors / Pbar (B, l, l)."""

    Pbar: torch.Tensor
    L: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    residual: torch.Tensor
    rank: torch.Tensor
    cond: torch.Tensor
    data_rank: torch.Tensor
    method: str
    gamma: torch.Tensor
    history: dict | None = None


def _tsvd(A: torch.Tensor, rtol: float):
    """Truncated-SVD pseudo-inverse of A: (B, r, c) -> (pinv (B, c, r), rank (B,), cond (B,))."""
    U, s, Vh = torch.linalg.svd(A, full_matrices=False)
    keep = s > s[:, :1] * rtol
    sinv = torch.where(keep, 1.0 / torch.where(keep, s, torch.ones_like(s)), torch.zeros_like(s))
    pinv = Vh.transpose(-1, -2) @ (sinv[..., None] * U.transpose(-1, -2))
    rank = keep.sum(-1)
    smin = torch.where(keep, s, torch.full_like(s, float("inf"))).min(-1).values
    return pinv, rank, s[:, 0] / smin


def _norm(X: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "fro":
        return torch.linalg.matrix_norm(X)
    if kind == "max":
        return X.abs().amax((-2, -1))
    return torch.linalg.matrix_norm(X, ord=2)


def solve_opfb(data: BellmanData, Q: torch.Tensor, R: torch.Tensor, gamma, *, method: Literal["vi", "pi"] = "vi",
               P0: torch.Tensor | float = 0.01, tol: float = 1e-3, max_iter: int = 500, state_dim: int = 4,
               rtol: float | None = None, norm: Literal["fro", "max", "spectral"] = "fro",
               record_history: bool = False,
               callback: Callable[[int, dict], None] | None = None) -> OPFBResult:
    """Value iteration (``vi``) or policy iteration (``pi``) with action substitution for B problems.

    Q: (B, p, p) output weight Q_d, R: (B, m, m) input weight R_d, gamma: scalar or (B,) in (0, 1];
    P0: (B, l, l) or a scalar fill (paper: 0.01·ones). Stops per problem when ‖P̄^{j+1} − P̄^j‖ < tol
    (``norm``: Frobenius by default; the paper's |·| is ambiguous). ``state_dim`` (n, known model order)
    sets the identifiable rank (n + mN)(n + mN + 1)/2 below which the data cannot determine P̄.
    Converged problems are frozen, so batched results equal per-problem ones. ``callback(j, stats)``
    is called after every iteration with stats = {"Pbar", "dP", "residual", "rank", "active"} ((B,) tensors).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if norm not in ("fro", "max", "spectral"):
        raise ValueError(f"norm must be 'fro', 'max' or 'spectral', got {norm!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")
    Bn, m, p, N = data.batch, data.m, data.p, data.N
    Rt = data.Rt
    dt, dev = Rt.dtype, Rt.device
    l, dw = (m + p) * N, (m + p) * N - m
    check_tensor("Q", Q, (p, p), dtype=dt, device=dev)
    check_tensor("R", R, (m, m), dtype=dt, device=dev)
    if Q.shape[0] != Bn or R.shape[0] != Bn:
        raise ValueError(f"Q, R: expected batch {Bn}, got {tuple(Q.shape)}, {tuple(R.shape)}")
    check_finite("Q", Q)
    check_finite("R", R)
    if not bool((torch.linalg.eigvalsh(0.5 * (R + R.transpose(-1, -2))) > 0).all()):
        raise ValueError("R: the input weight R_d must be positive definite (R > 0)")
    g = torch.as_tensor(gamma, dtype=dt, device=dev)
    g = g.expand(Bn).clone() if g.dim() == 0 else g
    if g.shape != (Bn,) or not bool(torch.isfinite(g).all()) or not bool(((g > 0) & (g <= 1)).all()):
        raise ValueError(f"gamma: the discount must be a scalar or ({Bn},) with values in (0, 1], got {g.tolist()[:8]}")
    if isinstance(P0, (int, float)):
        P = torch.full((Bn, l, l), float(P0), dtype=dt, device=dev)
    else:
        check_tensor("P0", P0, (l, l), dtype=dt, device=dev)
        P = (0.5 * (P0 + P0.transpose(-1, -2))).expand(Bn, l, l).clone()
    check_finite("P0", P)
    rtol = rtol if rtol is not None else torch.finfo(dt).eps * max(Rt.shape[1], n_quad(l))

    lay = window_layout(m, p, N)
    d_v = int(lay["dim"])
    Jz = pair_positions(l, lay["z"], d_v).to(dev)
    Jw = pair_positions(dw, lay["w"], d_v).to(dev)
    Az, Aw = Rt[..., Jz], Rt[..., Jw]
    Pz, rank_z, cond_z = _tsvd(Az, rtol)
    need = identifiable_rank(state_dim, m, N)
    if int(rank_z.min()) < need:
        bad = int(torch.argmin(rank_z))
        raise RankError(f"effective rank {int(rank_z[bad])} of the window regressor (problem {bad}) is below the "
                        f"identifiable rank {need} = (n+mN)(n+mN+1)/2: not enough excitation or a single trajectory; "
                        f"record more episodes with different initial states (and keep exploration on)")
    Qt = torch.zeros(Bn, dw, dw, dtype=dt, device=dev)
    Qt[:, m * (N - 1):m * (N - 1) + p, m * (N - 1):m * (N - 1) + p] = Q  # y_k block of w_k
    eye_w = torch.eye(dw, dtype=dt, device=dev).expand(Bn, dw, dw)
    gv = g[:, None, None]

    def policy(Pb):
        L = greedy_gain(Pb, R, g, m)
        return L, torch.cat([-L, eye_w], dim=-2)

    Pi_w = Pz @ Aw if method == "vi" else None  # VI: θ^{j+1} = pinv(Az) Aw vech(M^j)
    it = torch.zeros(Bn, dtype=torch.long, device=dev)
    done = torch.zeros(Bn, dtype=torch.bool, device=dev)
    residual = torch.full((Bn,), float("nan"), dtype=dt, device=dev)
    rank, cond = rank_z.clone(), cond_z.clone()
    hist = {"dP": [], "residual": [], "rank": [], "Pbar": []} if record_history else None
    if hist is not None:
        hist["Pbar"].append(P.clone())
    for j in range(max_iter):
        L, T = policy(P)
        LRL = L.transpose(-1, -2) @ R @ L
        if method == "vi":
            M = Qt + LRL + gv * T.transpose(-1, -2) @ P @ T
            mv = vech(M)[..., None]
            theta = (Pi_w @ mv)[..., 0]
            res = torch.linalg.vector_norm((Az @ theta[..., None] - Aw @ mv)[..., 0], dim=-1)
            res = res / torch.linalg.vector_norm((Aw @ mv)[..., 0], dim=-1).clamp_min(1e-300)
            rk, cd = rank_z, cond_z
        else:
            X = Az - gv * (Aw @ sym_kron(T).transpose(-1, -2))
            rhs = Aw @ vech(Qt + LRL)[..., None]
            Xp, rk, cd = _tsvd(X, rtol)
            theta = (Xp @ rhs)[..., 0]
            res = torch.linalg.vector_norm((X @ theta[..., None] - rhs)[..., 0], dim=-1)
            res = res / torch.linalg.vector_norm(rhs[..., 0], dim=-1).clamp_min(1e-300)
        P_new = unvech(theta, l)
        dP = _norm(P_new - P, norm)
        act = ~done
        P = torch.where(act[:, None, None], P_new, P)
        residual = torch.where(act, res, residual)
        rank = torch.where(act, rk, rank)
        cond = torch.where(act, cd, cond)
        it = it + act.long()
        newly = act & (dP < tol)
        done = done | newly
        if callback is not None:
            callback(j, {"Pbar": P, "dP": dP, "residual": residual, "rank": rank, "active": act})
        if hist is not None:
            hist["dP"].append(torch.where(act, dP, torch.zeros_like(dP)))
            hist["residual"].append(residual.clone())
            hist["rank"].append(rank.clone())
            hist["Pbar"].append(P.clone())
        if bool(done.all()):
            break
        if not bool(torch.isfinite(P).all()):
            break  # a diverging problem (e.g. a destabilising policy) must not spin to max_iter
    L, _ = policy(P)
    return OPFBResult(Pbar=P, L=L, iterations=it, converged=done & torch.isfinite(P).flatten(1).all(-1),
                      residual=residual, rank=rank, cond=cond, data_rank=data.data_rank, method=method,
                      gamma=g, history=hist)
