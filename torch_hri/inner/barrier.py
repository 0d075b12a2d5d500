"""Asymmetric barrier Lyapunov function (ABLF) of eqs 39–40, per joint.

The tracking error ``z1 = q − q_r`` (eq. 36 context) must stay in ``−k_a < z1 < k_b`` per joint
(k_a, k_b > 0; the paper prints k_a negative, docs/paper_notes.md §2.3). With the switch applied per joint
(docs/paper_notes.md §2.8), ``κ_i = k_bi if z1i > 0 else k_ai`` and::

    V1 = Σ_i 1/(2p) · log(κ_i^{2p} / (κ_i^{2p} − z1i^{2p}))                   (39)
    ∂V1/∂z1i = c_i = z1i^{2p−1} / (κ_i^{2p} − z1i^{2p})                       (41)

Bounds are constant by default. With joint limits ``lower, upper`` they are time-varying as in
eq. 39: ``k_a = q_r − lower``, ``k_b = upper − q_r`` (their rates are ``±q̇_r``). A joint without
limits (a continuous joint: ``lower = −inf``, ``upper = +inf``) keeps constant bounds ``k_a, k_b``
around the reference among time-varying ones (``constant``; its rates are 0).

Shapes: ``z1, q_r: (..., n)``; ``k_a, k_b: (n,)`` or ``(..., n)``; values ``(...,)``.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import torch
from torch import nn

__all__ = ["AsymmetricBarrier"]


def _vec(name: str, x, n: Optional[int], dtype) -> torch.Tensor:
    t = torch.as_tensor(x, dtype=dtype).clone()
    if t.dim() == 0:
        if n is None:
            raise ValueError(f"{name}: give one value per joint (shape (n,)), got a scalar")
        t = t.expand(n).clone()
    if t.dim() != 1 or (n is not None and t.shape[0] != n):
        raise ValueError(f"{name}: expected shape ({n if n is not None else 'n'},), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name}: must be finite, got {t.tolist()}")
    return t


def _limits(name: str, x, n: int, dtype, fixed: Optional[torch.Tensor]) -> torch.Tensor:
    """Joint limits (n,): finite, except ±inf allowed on the ``fixed`` (constant-bound) joints."""
    if fixed is None:
        return _vec(name, x, n, dtype)
    t = torch.as_tensor(x, dtype=dtype).clone()
    if t.dim() != 1 or t.shape[0] != n:
        raise ValueError(f"{name}: expected shape ({n},), got {tuple(t.shape)}")
    if bool(torch.isnan(t).any()) or not bool((torch.isfinite(t) | fixed).all()):
        raise ValueError(f"{name}: must be finite on the joints with limits, got {t.tolist()}")
    return t


class AsymmetricBarrier(nn.Module):
    """Per-joint asymmetric bounds ``−k_a < z1 < k_b`` with exponent p (eq. 39).

    Args:
        k_a: lower bound magnitudes, (n,) or scalar with ``n_dof``; must be > 0.
        k_b: upper bounds, (n,) or scalar; must be > 0.
        p: positive integer exponent (paper: unstated, default 1).
        lower, upper: optional joint limits (n,) making the bounds time-varying (eq. 39):
            ``k_a = q_r − lower``, ``k_b = upper − q_r``.
        n_dof: number of joints when scalars are given.
        constant: with ``lower, upper``: (n,) bool, the joints whose bounds stay ``k_a, k_b`` (continuous
            joints; their limits may be ±inf); None: every joint follows its limits.
    """

    def __init__(
        self,
        k_a: float | Sequence[float] | torch.Tensor = 1.0,
        k_b: float | Sequence[float] | torch.Tensor = 1.2,
        p: int = 1,
        lower: Optional[Sequence[float] | torch.Tensor] = None,
        upper: Optional[Sequence[float] | torch.Tensor] = None,
        n_dof: Optional[int] = None,
        dtype: torch.dtype = torch.float64,
        constant: Optional[Sequence[bool] | torch.Tensor] = None,
    ) -> None:
        super().__init__()
        if not isinstance(p, int) or isinstance(p, bool) or p < 1:
            raise ValueError(f"p: must be a positive integer, got {p!r}")
        ka = _vec("k_a", k_a, n_dof, dtype)
        n = ka.shape[0]
        kb = _vec("k_b", k_b, n, dtype)
        for name, t in (("k_a", ka), ("k_b", kb)):
            if not bool((t > 0).all()):
                bad = int((t <= 0).nonzero()[0])
                raise ValueError(
                    f"{name}: must be > 0 for every joint (the set is −k_a < z1 < k_b; the paper prints k_a "
                    f"with a minus sign), joint {bad} has {t[bad].item()}"
                )
        self.p = p
        self.n_dof = n
        self.register_buffer("k_a", ka)
        self.register_buffer("k_b", kb)
        self.time_varying = lower is not None or upper is not None
        if self.time_varying:
            if lower is None or upper is None:
                raise ValueError("lower, upper: give both joint limits for time-varying bounds (eq. 39)")
            fixed = None
            if constant is not None:
                fixed = torch.as_tensor(constant, dtype=torch.bool).clone()
                if fixed.shape != (n,):
                    raise ValueError(f"constant: expected shape ({n},), got {tuple(fixed.shape)}")
            lo, up = _limits("lower", lower, n, dtype, fixed), _limits("upper", upper, n, dtype, fixed)
            free = torch.zeros(n, dtype=torch.bool) if fixed is None else fixed
            if not bool(((up > lo) | free).all()):
                raise ValueError(f"upper: must exceed lower on every joint, got lower={lo.tolist()} upper={up.tolist()}")
            self.register_buffer("lower", lo)
            self.register_buffer("upper", up)
            if fixed is not None and bool(fixed.any()):
                self.register_buffer("moving", ~fixed)
            else:
                self.moving = None
        else:
            if constant is not None:
                raise ValueError("constant: only used with joint limits (lower, upper); every bound is constant here")
            self.lower = None
            self.upper = None
            self.moving = None

    @classmethod
    def constant(cls, k_a, k_b, p: int = 1, dtype: torch.dtype = torch.float64) -> "AsymmetricBarrier":
        """Constant bounds ``−k_a < z1 < k_b`` (eq. 39 with fixed κ): ``k_a, k_b``: (n,) [rad], > 0.

        Every argument is used; the plain constructor also takes joint limits, under which ``k_a``/``k_b``
        would be unused, so configs build their barrier through this or :meth:`from_joint_limits`.
        """
        ka = torch.as_tensor(k_a, dtype=dtype)
        return cls(ka, k_b, p, dtype=dtype, n_dof=ka.numel() if ka.dim() == 0 else None)

    @classmethod
    def from_joint_limits(cls, q_min, q_max, margin: float = 0.0, p: int = 1,
                          dtype: torch.dtype = torch.float64,
                          continuous_bound: Optional[float] = None) -> "AsymmetricBarrier":
        """The time-varying bounds of eq. 39 from joint limits: ``k_a = q_r − (q_min + margin)``,
        ``k_b = (q_max − margin) − q_r``, so q stays ``margin`` rad inside ``[q_min, q_max]`` ((n,) each).

        A joint whose limits are infinite (a continuous joint) gets the constant bounds
        ``k_a = k_b = continuous_bound`` [rad] around the reference instead.

        Raises ValueError for a negative margin, limits that the margin leaves empty, or an unlimited
        joint without a finite ``continuous_bound`` > 0.
        """
        if not margin >= 0:
            raise ValueError(f"margin: must be >= 0, got {margin}")
        lo = torch.as_tensor(q_min, dtype=dtype) + margin
        hi = torch.as_tensor(q_max, dtype=dtype) - margin
        n = lo.shape[-1]
        free = ~(torch.isfinite(lo) & torch.isfinite(hi))
        if bool(free.any()):
            j = int(free.nonzero()[0])
            if continuous_bound is None or not math.isfinite(continuous_bound) or not continuous_bound > 0:
                raise ValueError(f"continuous_bound: joint {j} has no limits (a continuous joint); give the constant "
                                 f"bound [rad] its barrier keeps around the reference (finite, > 0), got "
                                 f"{continuous_bound!r}")
            k = torch.where(free, torch.full((n,), float(continuous_bound), dtype=dtype), torch.ones(n, dtype=dtype))
            return cls(k, k.clone(), p, lo, hi, dtype=dtype, constant=free)
        # k_a, k_b are not read with time-varying bounds: ones only give the buffers their shape
        return cls(torch.ones(n, dtype=dtype), torch.ones(n, dtype=dtype), p, lo, hi, dtype=dtype)

    def bounds(self, q_r: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """(k_a, k_b): (n,) for constant bounds, (..., n) from ``q_r: (..., n)`` when time-varying."""
        # written on the Optional limits rather than ``time_varying`` so that TorchScript resolves the
        # branch per instance (a None attribute is a compile-time constant)
        lower, upper = self.lower, self.upper
        if lower is not None and upper is not None:
            if q_r is None:
                raise ValueError("q_r: required for time-varying bounds (eq. 39)")
            moving = self.moving
            if moving is not None:  # continuous joints keep k_a, k_b (their ±inf limits are never read)
                return torch.where(moving, q_r - lower, self.k_a), torch.where(moving, upper - q_r, self.k_b)
            return q_r - lower, upper - q_r
        else:
            return self.k_a, self.k_b

    def bound_rates(self, qd_r: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """(k̇_a, k̇_b) = (q̇_r, −q̇_r) for time-varying bounds (0 on the ``constant`` joints): (..., n)."""
        moving = self.moving
        if moving is not None:
            zero = torch.zeros_like(qd_r)
            return torch.where(moving, qd_r, zero), torch.where(moving, -qd_r, zero)
        return qd_r, -qd_r

    def kappa(self, z1: torch.Tensor, k_a: torch.Tensor, k_b: torch.Tensor) -> torch.Tensor:
        """κ = k_b where z1 > 0 else k_a (switch h1 of eq. 40 per joint): (..., n)."""
        return torch.where(z1 > 0, k_b, k_a)

    def value(self, z1: torch.Tensor, q_r: Optional[torch.Tensor] = None) -> torch.Tensor:
        """V1(z1) of eq. 39: (...,); +inf on or outside the bounds."""
        ka, kb = self.bounds(q_r)
        kap = self.kappa(z1, ka, kb) ** (2 * self.p)
        den = kap - z1 ** (2 * self.p)
        v = torch.log(kap / den) / (2 * self.p)
        v = torch.where(den > 0, v, torch.full_like(v, float("inf")))
        return v.sum(-1)

    def grad(self, z1: torch.Tensor, q_r: Optional[torch.Tensor] = None) -> torch.Tensor:
        """c = ∂V1/∂z1 = z1^{2p−1} / (κ^{2p} − z1^{2p}): (..., n)."""
        ka, kb = self.bounds(q_r)
        kap = self.kappa(z1, ka, kb) ** (2 * self.p)
        return z1 ** (2 * self.p - 1) / (kap - z1 ** (2 * self.p))

    def margin(self, z1: torch.Tensor, q_r: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Distance to the nearest bound, min_i min(z1i + k_ai, k_bi − z1i) [rad]: (...,); < 0 outside."""
        ka, kb = self.bounds(q_r)
        return torch.minimum(z1 + ka, kb - z1).amin(-1)

    def inside(self, z1: torch.Tensor, q_r: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Strictly inside the set on every joint: bool (...,)."""
        ka, kb = self.bounds(q_r)
        return ((z1 > -ka) & (z1 < kb)).all(-1)

    def check_inside(self, z1: torch.Tensor, q_r: Optional[torch.Tensor] = None, what: str = "z1") -> None:
        """Raise ValueError naming the first joint and bound violated (the law is undefined outside)."""
        ka, kb = self.bounds(q_r)
        ka, kb = torch.broadcast_to(ka, z1.shape), torch.broadcast_to(kb, z1.shape)
        low = ~(z1 > -ka)
        high = ~(z1 < kb)
        if bool(low.any()) or bool(high.any()):
            bad = low | high
            idx = tuple(bad.nonzero()[0].tolist())
            j = idx[-1]
            val = z1[idx].item()
            if bool(low[idx]):
                raise ValueError(
                    f"{what}: joint {j} tracking error z1 = {val:.6g} is outside the barrier: lower bound "
                    f"-k_a = {-ka[idx].item():.6g} (need -k_a < z1 < k_b; batch index {idx[:-1]})"
                )
            raise ValueError(
                f"{what}: joint {j} tracking error z1 = {val:.6g} is outside the barrier: upper bound "
                f"k_b = {kb[idx].item():.6g} (need -k_a < z1 < k_b; batch index {idx[:-1]})"
            )
