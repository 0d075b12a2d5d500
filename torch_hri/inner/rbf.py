"""Gaussian RBF network and the adaptive compensator ŴᵀS(Z) of eqs 46–48.

Networks come in *groups*: one group is one network with its own input normalisation and
weights. Two layouts share the code:

* ``"single"``  — one network on the full ``Z ∈ R^{s·n}`` (the paper's 2-DOF setting:
  Z = [q, q̇, α, α̇] ∈ R^8, 2^8 corner nodes), weights ``Ŵ: (l, n)``; stored as G = 1, k = n.
* ``"per_joint"`` — one network per joint on ``[q_i, q̇_i, α_i, α̇_i]`` (the paper's Panda
  setting, 2^4 = 16 nodes per joint, Γ_i = 200 I_16); stored as G = n, k = 1.

Basis (docs/paper_notes.md §2.5), with the normalised input ``u = (Z − offset) / scale``::

    S_j(Z) = exp(−‖u − c_j‖² / (2 v))          v = "variance" (paper: 0.5)

Adaptive law, e-modification (eq. 48 read per docs/paper_notes.md §2.5; σ-modification optional)::

    Ŵ̇_i = Γ_i (S(Z) z2i − σ_i |z2i| Ŵ_i)     (e)      Ŵ̇_i = Γ_i (S(Z) z2i − σ_i Ŵ_i)   (sigma)

Low-frequency learning (``adaptation="low_frequency"``, docs/inner_loop.md), a filtered copy Ŵ_f
of the weights and a term that bleeds out their high-frequency part (after Yucelen & Haddad, IEEE TAC
58(4), 2013)::

    Ŵ̇_i = Γ_i (S z2i − σ_i |z2i| Ŵ_i − κ (Ŵ_i − Ŵ_f,i)),    Ŵ̇_f,i = λ (Ŵ_i − Ŵ_f,i)

Below λ the law integrates S z2 as before; between λ and κΓ it is nearly proportional,
Ŵ ≈ S z2 / κ, which damps the adaptation loop instead of letting it ring.

The law is written once (``RBFCompensator._law``), as the affine map
(Ŵ, Ŵ_f) ↦ keep·(Ŵ, Ŵ_f) + h·(Ŵ̇, Ŵ̇_f): :meth:`RBFCompensator.rate` is that map with keep = 0,
h = 1 (the derivative a continuous integrator needs, returned as a :class:`WeightRate`), and
:meth:`RBFCompensator.step` with keep = 1, h = dt (one explicit Euler step, Ŵ⁺ = Ŵ + dt Ŵ̇). So
the RK4 cross-check (:func:`torch_hri.sim.rollout.rollout_continuous`) and the 1 kHz loop integrate
the same law; Euler on :meth:`~RBFCompensator.rate` equals :meth:`~RBFCompensator.step` to round-off
(the step keeps the fused form Ŵ ⊙ (1 − dt σ|Γ z2|) + dt S ⊗ Γ z2, two passes over the weights).

Ŵ is per-robot state stored as ``(*B, G, k, l)`` (node index innermost, so the per-step passes
over the weights are contiguous; ``Ŵ_i`` = ``W[..., g, kk, :]``), before the first step
``(G, k, l)``, broadcast over the batch); :meth:`RBFCompensator.step` replaces it out-of-place so rollouts stay differentiable.
"""

from __future__ import annotations

import itertools
import math
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from ..memo import memo
from ..validation import check_batch_shape, per_joint

__all__ = [
    "GaussianRBF",
    "RBFCompensator",
    "WeightRate",
    "corner_centres",
    "grid_centres",
    "INPUT_MODES",
    "LAYOUTS",
    "CENTRE_LAYOUTS",
    "LEAKAGES",
    "ADAPTATIONS",
]

#: Which signals make up Z (each an (..., n) tensor). "paper" is eq. 46's Z = [q, q̇, α, α̇].
INPUT_MODES: dict[str, tuple[str, ...]] = {
    "paper": ("q", "qd", "alpha", "alpha_dot"),
    "reference": ("q_r", "qd_r", "qdd_r"),
    "state_reference": ("q", "qd", "q_r", "qd_r", "qdd_r"),
    "state": ("q", "qd"),
}
LAYOUTS = ("single", "per_joint")
CENTRE_LAYOUTS = ("corners", "grid", "given")
LEAKAGES = ("e", "sigma", "none")
#: Adaptive laws: eq. 48 as it stands, or with the low-frequency-learning term (module docstring).
ADAPTATIONS = ("standard", "low_frequency")


# Functional form: the field types stay objects (this module's annotations are strings, which
# TorchScript cannot always resolve for a NamedTuple used from another module: a known limitation of
# its forward-reference handling in NamedTuples).
WeightRate = NamedTuple("WeightRate", [("W", Tensor), ("W_f", Optional[Tensor])])
WeightRate.__doc__ = """Time derivative of the network state under the complete adaptive law (module docstring)::

        W   = Ŵ̇_i  = Γ_i (S z2i − σ_i |z2i| Ŵ_i − κ (Ŵ_i − Ŵ_f,i))   (*B, G, k, l)   (e-modification)
        W_f = Ŵ̇_f,i = λ (Ŵ_i − Ŵ_f,i)                                 (*B, G, k, l)

    ``W_f`` is None for ``adaptation="standard"`` (eq. 48 alone: no κ term and no filter state).
    Returned by :meth:`RBFCompensator.rate` and the controllers' ``adapt_rate``.
    """


def corner_centres(d: int, dtype=torch.float64) -> torch.Tensor:
    """The 2^d corners {−1, +1}^d of [−1, 1]^d (the paper's layout): (2^d, d)."""
    return grid_centres(d, 2, dtype)


def grid_centres(d: int, points: int, dtype=torch.float64) -> torch.Tensor:
    """A regular grid of ``points`` per dimension over [−1, 1]^d: (points^d, d)."""
    if points < 2:
        raise ValueError(f"grid points: need >= 2 per dimension, got {points}")
    if points**d > 200_000:
        raise ValueError(f"grid: {points}^{d} = {points**d} nodes is too many; use per_joint layout or fewer points")
    axis = torch.linspace(-1.0, 1.0, points, dtype=dtype)
    return torch.tensor(list(itertools.product(axis.tolist(), repeat=d)), dtype=dtype)


class GaussianRBF(nn.Module):
    """Gaussian basis S(Z) for G groups sharing one centre set in normalised coordinates.

    Args:
        in_dim: d, input dimension of one group.
        groups: G, number of networks (1 for "single", n for "per_joint").
        centres: "corners", "grid" or a given tensor ``(l, d)`` (normalised coordinates).
        grid_points: points per dimension for "grid".
        variance: v in exp(−‖u − c‖²/(2v)); scalar or ``(G,)``. Kept positive as exp(log v).
        offset, scale: input normalisation u = (Z − offset)/scale; scalar, ``(d,)`` or ``(G, d)``;
            scale kept positive as exp(log scale). Defaults 0 and 1 (the paper: no normalisation).

    ``forward(Z: (..., G, d)) -> S: (..., G, l)``. ``log_variance`` and ``log_scale`` are
    parameters (``requires_grad=False`` until a trainer switches them on); ``offset`` too.
    """

    def __init__(
        self,
        in_dim: int,
        groups: int = 1,
        centres: str | torch.Tensor = "corners",
        grid_points: int = 3,
        variance: float | Sequence[float] | torch.Tensor = 0.5,
        offset: float | Sequence | torch.Tensor = 0.0,
        scale: float | Sequence | torch.Tensor = 1.0,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        if in_dim < 1 or groups < 1:
            raise ValueError(f"GaussianRBF: in_dim and groups must be >= 1, got {in_dim}, {groups}")
        if isinstance(centres, str):
            if centres == "corners":
                c = corner_centres(in_dim, dtype)
            elif centres == "grid":
                c = grid_centres(in_dim, grid_points, dtype)
            else:
                raise ValueError(f"centres: expected one of {CENTRE_LAYOUTS} or a (l, {in_dim}) tensor, got {centres!r}")
            self.centre_layout = centres
        else:
            c = torch.as_tensor(centres, dtype=dtype)
            if c.dim() != 2 or c.shape[1] != in_dim:
                raise ValueError(f"centres: expected shape (l, {in_dim}), got {tuple(c.shape)}")
            self.centre_layout = "given"
        self.in_dim, self.groups = in_dim, groups
        self.register_buffer("centres", c.clone())
        self.register_buffer("centres_sq", (c * c).sum(-1))
        self.register_buffer("centres_t", c.t().contiguous(), persistent=False)  # (d, l) for the matmul
        var = torch.as_tensor(variance, dtype=dtype)
        if not bool((var > 0).all()):
            raise ValueError(f"variance: must be > 0, got {var.tolist()}")
        if var.dim() > 1 or (var.dim() == 1 and var.shape[0] not in (1, groups)):
            raise ValueError(f"variance: expected a scalar or ({groups},) (one per network), got shape {tuple(var.shape)}")
        self.log_variance = nn.Parameter(torch.log(var).expand(groups).clone(), requires_grad=False)
        self.offset = nn.Parameter(self._gd("offset", offset, dtype), requires_grad=False)
        sc = self._gd("scale", scale, dtype)
        if not bool((sc > 0).all()):
            raise ValueError(f"scale: must be > 0, got {sc.tolist()}")
        self.log_scale = nn.Parameter(torch.log(sc), requires_grad=False)

    def _gd(self, name: str, x, dtype) -> torch.Tensor:
        t = torch.as_tensor(x, dtype=dtype)
        G, d = self.groups, self.in_dim
        if t.dim() == 0 or t.shape == (d,) or t.shape == (G, d):
            return torch.broadcast_to(t, (G, d)).clone()
        raise ValueError(f"{name}: expected a scalar, ({d},) or ({G}, {d}), got shape {tuple(t.shape)}")

    @property
    def num_nodes(self) -> int:
        """l, the number of centres (nodes) per group."""
        return self.centres.shape[0]

    @property
    def variance(self) -> torch.Tensor:
        """v = exp(log_variance): (G,), one per network."""
        return torch.exp(self.log_variance)

    @property
    def scale(self) -> torch.Tensor:
        """Input scale exp(log_scale): (G, d)."""
        return torch.exp(self.log_scale)

    def set_normalisation(self, offset, scale) -> None:
        """Replace offset/scale (scalar, (d,) or (G, d)); scale must be > 0."""
        dt = self.offset.dtype
        off, sc = self._gd("offset", offset, dt), self._gd("scale", scale, dt)
        if not bool((sc > 0).all()):
            raise ValueError(f"scale: must be > 0, got {sc.tolist()}")
        with torch.no_grad():  # editing parameters in place, not part of any forward math
            self.offset.copy_(off.to(self.offset.device))
            self.log_scale.copy_(torch.log(sc).to(self.log_scale.device))

    def _coefficients(self) -> Tuple[Tensor, Tensor, Tensor]:
        """(1/scale: (G, d), a = 1/(2v): (G, 1), a‖c‖²: (G, l)) of the differentiable path (tensor code)."""
        a = (0.5 * torch.exp(-self.log_variance)).unsqueeze(-1)
        return torch.exp(-self.log_scale), a, a * self.centres_sq

    def _quadratic_form(self) -> Tuple[Tensor, Tensor]:
        """−‖u − c‖²/(2v) as a quadratic form in the raw input, for the no-gradient control step.

        With s = 1/scale, o = offset, a = 1/(2v) and w_l = s∘o + c_l (per group)::

            −a‖s∘Z − w_l‖² = Σ_d (−a s_d²) Z_d² + Σ_d (2a s_d w_ld) Z_d − a‖w_l‖²

        Returns M: (G, 2d, l) acting on [Z, Z²] and the bias (G, 1, l). Pure tensor code of offset,
        scale and variance: eager ``forward`` memoises it (``torch_hri.memo``) while they are unchanged.
        """
        s = torch.exp(-self.log_scale)  # (G, d)
        a = (0.5 * torch.exp(-self.log_variance))[:, None, None]  # (G, 1, 1)
        w = (s * self.offset)[:, :, None] + self.centres_t  # (G, d, l)
        lin = 2.0 * a * s[:, :, None] * w  # (G, d, l)
        quad = (-a * (s * s)[:, :, None]).expand_as(lin)  # (G, d, l)
        M = torch.cat([lin, quad], dim=1).contiguous()
        bias = -a * (w * w).sum(1, keepdim=True)  # (G, 1, l)
        return M, bias

    def forward(self, Z: Tensor) -> Tensor:
        """S(Z): (..., G, l) for Z: (..., G, d)."""
        # The exponent is floored at −80 (S ≥ 1.8e-35): far nodes would otherwise produce subnormal
        # numbers, whose slow CPU path made a batch of 4096 paper-layout networks ~10× slower.
        log_scale, log_variance, offset = self.log_scale, self.log_variance, self.offset
        if torch.is_grad_enabled() and (log_scale.requires_grad or log_variance.requires_grad or offset.requires_grad):
            # differentiates through the normalisation: −‖u − c‖²/(2v) = (2a u)ᵀc − a‖u‖² − a‖c‖²,
            # one matmul and two passes over the (..., G, l) output instead of an (..., G, l, d)
            # difference tensor. With only the offset trained, the widths' coefficients stay memoised.
            if torch.jit.is_scripting():
                inv_scale, a, ac2 = self._coefficients()
            else:
                inv_scale, a, ac2 = memo(self, "coefficients", (log_scale, log_variance), self._coefficients)
            u = (Z - offset) * inv_scale
            lin = (u * (2.0 * a)) @ self.centres_t
            bias = a * (u * u).sum(-1, keepdim=True) + ac2
            return torch.exp((lin - bias).clamp_min(-80.0))
        if torch.jit.is_scripting():
            M, bias = self._quadratic_form()
        else:
            M, bias = memo(self, "quadratic_form", (log_scale, log_variance, offset), self._quadratic_form)
        # one batched matmul per group over [Z, Z²] with the bias fused in: 7 dispatches instead of
        # 11 at batch 1, the same flops. Round-off can make the squared distance slightly negative,
        # i.e. S = 1 + O(1e-15), which is harmless.
        batch = Z.shape[:-2]
        Zf = Z.reshape(-1, self.groups, self.in_dim)
        X = torch.cat([Zf, Zf * Zf], dim=-1).transpose(0, 1)  # (G, N, 2d)
        e = torch.baddbmm(bias, X, M).transpose(0, 1)  # (N, G, l)
        return torch.exp(e.clamp_min(-80.0)).reshape(batch + e.shape[1:])


class RBFCompensator(nn.Module):
    """Adaptive RBF compensator: output ŴᵀS(Z) (eq. 46) and the adaptive law (eq. 48, optionally with
    low-frequency learning; module docstring).

    Args:
        n_dof: n joints.
        layout: "single" (one network on Z ∈ R^{s n}) or "per_joint" (n networks on R^s).
        inputs: key of :data:`INPUT_MODES` choosing which signals build Z (default "paper").
        centres, grid_points, variance, offset, scale: see :class:`GaussianRBF`. ``offset`` /
            ``scale`` may also be given per signal, shape (s,), and are expanded to the layout.
        gamma: Γ_i = gamma_i I, scalar or (n,) (paper 2-DOF: 100).
        sigma: leakage σ_i, scalar or (n,) (paper: 0.2).
        leakage: "e" (e-modification, default), "sigma" (σ-modification) or "none".
        adapt: False freezes Ŵ (``step`` is then a no-op, and the controllers' ``adapt_rate`` None), e.g.
            for a pre-trained network.
        adaptation: "standard" (eq. 48) or "low_frequency" (module docstring), with
            ``lf_gain`` κ >= 0 (scalar or (n,), per joint) and ``lf_bandwidth`` λ > 0 [rad/s].

    The forward contract: ``forward(signals) -> (out: (..., n), S: (..., G, l))`` where
    ``signals`` maps the names in the input mode to (..., n) tensors. ``rate(S, z2, W, W_f)`` is the
    adaptive law (a :class:`WeightRate`: Ŵ̇ and, for low-frequency learning, Ŵ̇_f), ``step(S, z2, dt)``
    advances (Ŵ, Ŵ_f) by one explicit Euler step of that same law over one sample of length ``dt``.
    """

    def __init__(
        self,
        n_dof: int,
        layout: str = "single",
        inputs: str = "paper",
        centres: str | torch.Tensor = "corners",
        grid_points: int = 3,
        variance: float | Sequence[float] | torch.Tensor = 0.5,
        offset: float | Sequence | torch.Tensor = 0.0,
        scale: float | Sequence | torch.Tensor = 1.0,
        gamma: float | Sequence[float] | torch.Tensor = 100.0,
        sigma: float | Sequence[float] | torch.Tensor = 0.2,
        leakage: str = "e",
        adapt: bool = True,
        dtype: torch.dtype = torch.float64,
        adaptation: str = "standard",
        lf_gain: float | Sequence[float] | torch.Tensor = 1.0,
        lf_bandwidth: float = 2.0,
    ) -> None:
        super().__init__()
        if adaptation not in ADAPTATIONS:
            raise ValueError(f"adaptation: expected one of {ADAPTATIONS}, got {adaptation!r}")
        kappa = torch.as_tensor(lf_gain, dtype=torch.float64)
        if not (bool(torch.isfinite(kappa).all()) and bool((kappa >= 0).all()) and math.isfinite(lf_bandwidth)
                and lf_bandwidth > 0):
            raise ValueError(f"lf_gain, lf_bandwidth: expected >= 0 and > 0, got {kappa.tolist()}, {lf_bandwidth}")
        self.adaptation = adaptation
        self.low_frequency = adaptation == "low_frequency"
        self.lf_bandwidth = float(lf_bandwidth)
        # κ: a float, or (n,) per joint (make_compensator's torque scaling); the per-joint form is a buffer
        self.lf_gain = float(kappa) if kappa.dim() == 0 else float(kappa.max())
        self.lf_per_joint = kappa.dim() > 0
        if layout not in LAYOUTS:
            raise ValueError(f"layout: expected one of {LAYOUTS}, got {layout!r}")
        if inputs not in INPUT_MODES:
            raise ValueError(f"inputs: expected one of {tuple(INPUT_MODES)}, got {inputs!r}")
        if leakage not in LEAKAGES:
            raise ValueError(f"leakage: expected one of {LEAKAGES}, got {leakage!r}")
        self.n_dof, self.layout, self.inputs, self.leakage = n_dof, layout, inputs, leakage
        self.signal_names = INPUT_MODES[inputs]
        s = len(self.signal_names)
        G, d, k = (1, s * n_dof, n_dof) if layout == "single" else (n_dof, s, 1)
        self.G, self.k = G, k
        offset, scale = self._per_signal(offset, s, dtype), self._per_signal(scale, s, dtype)
        self.rbf = GaussianRBF(d, G, centres, grid_points, variance, offset, scale, dtype)
        g = self._per_joint("gamma", gamma, dtype)
        sg = self._per_joint("sigma", sigma, dtype, strict=False)
        self.register_buffer("gamma", g.reshape(G, k, 1))
        self.register_buffer("sigma", sg.reshape(G, k, 1))
        kap = (self._per_joint("lf_gain", kappa, dtype, strict=False) if self.lf_per_joint
               else torch.full((n_dof,), self.lf_gain, dtype=dtype))
        # not saved: a state dict from before per-joint κ loads, and κ is a setting, not state
        self.register_buffer("lf_kappa", kap.reshape(G, k, 1), persistent=False)
        self.adapt_enabled = bool(adapt)
        self.validate = True  # eager step() rejects NaN/inf S, z2 and a bad dt before Ŵ changes
        self.register_buffer("W", torch.zeros(G, k, self.rbf.num_nodes, dtype=dtype))
        # the low-pass copy of Ŵ (low-frequency learning); not saved: a loaded Ŵ restarts it at Ŵ
        self.register_buffer("W_f", torch.zeros(G, k, self.rbf.num_nodes, dtype=dtype), persistent=False)

    # -- construction helpers ----------------------------------------------------------------
    def _per_signal(self, x, s: int, dtype):
        """Per-signal (s,) values expand to the group input layout; other shapes pass through."""
        t = torch.as_tensor(x, dtype=dtype)
        if t.dim() == 1 and t.shape[0] == s and self.layout == "single" and s != s * self.n_dof:
            return t.repeat_interleave(self.n_dof)  # Z = [q(all joints), q̇(all joints), ...]
        return t

    def _per_joint(self, name, x, dtype, strict=True) -> torch.Tensor:
        return per_joint(name, x, self.n_dof, dtype, sign="positive" if strict else "nonnegative")

    @property
    def num_nodes(self) -> int:
        """l, the nodes per network (the last dimension of Ŵ and S)."""
        return self.rbf.num_nodes

    # -- network ------------------------------------------------------------------------------
    def build_input(self, signals: Dict[str, Tensor]) -> Tensor:
        """Z grouped for the layout: (..., G, d) from the (..., n) signals of the input mode."""
        return self._grouped_input(signals)

    def _grouped_input(self, signals: Dict[str, Tensor]) -> Tensor:
        if self.layout == "per_joint":
            return torch.stack([signals[name] for name in self.signal_names], dim=-1)  # (..., n, s)
        # single: Z = [sig_1(all joints), sig_2(all joints), ...] as in eq. 46
        return torch.cat([signals[name] for name in self.signal_names], dim=-1).unsqueeze(-2)

    def output(self, S: Tensor, W: Optional[Tensor] = None) -> Tensor:
        """ŴᵀS: (..., n) from S: (..., G, l) and Ŵ: (*B, G, k, l) (default: the current state)."""
        W = self.W if W is None else W
        if S.numel() * self.k <= 65536:
            # few robots: mul + sum has the least dispatch overhead
            out = (S.unsqueeze(-2) * W).sum(-1)
        elif W.dim() > 3:
            # many per-robot weights: einsum beats mul + sum and a batched (k × l)(l × 1) matmul
            out = torch.einsum("...gl,...gkl->...gk", S, W)
        else:
            out = torch.einsum("...gl,gkl->...gk", S, W)
        return out.reshape(out.shape[:-2] + (self.n_dof,))

    def forward(self, signals: Dict[str, Tensor]) -> Tuple[Tensor, Tensor]:
        """(ŴᵀS(Z): (..., n), S: (..., G, l))."""
        S = self.rbf(self.build_input(signals))
        return self.output(S), S

    # -- adaptive law (eq. 48 + low-frequency learning) ------------------------------------------------
    def rate(self, S: Tensor, z2: Tensor, W: Optional[Tensor] = None, W_f: Optional[Tensor] = None) -> WeightRate:
        """The adaptive law (module docstring) at the state (Ŵ, Ŵ_f): a :class:`WeightRate`.

        ``WeightRate.W`` = Ŵ̇ = Γ (S z2ᵀ − σ |z2| Ŵ − κ (Ŵ − Ŵ_f)) per group (e-modification; σ Ŵ for
        "sigma", no leakage for "none"; the κ term only for ``adaptation="low_frequency"``),
        ``WeightRate.W_f`` = Ŵ̇_f = λ (Ŵ − Ŵ_f) (None for "standard"). Shapes: S (..., G, l), z2 (..., n),
        W, W_f (*B, G, k, l); the rates broadcast to (..., G, k, l). With ``W=None`` the current Ŵ is used
        (and the current Ŵ_f unless ``W_f`` is given). A continuous integrator (RK4) must carry Ŵ_f as state too: for a
        low-frequency network an explicit ``W`` needs an explicit ``W_f`` (ValueError otherwise).
        The same expression as :meth:`step` (one Euler step of this rate, to round-off).
        """
        if W is None:
            W = self.W
            if W_f is None:
                W_f = self.W_f
        elif self.low_frequency and W_f is None:
            raise ValueError("RBFCompensator.rate: low-frequency adaptation integrates the filter state too; "
                             "pass W_f with W")
        Wd, Wfd = self._law(S, z2, W, W_f, 1.0, False)
        return WeightRate(Wd, Wfd)

    def _law(self, S: Tensor, z2: Tensor, W: Tensor, W_f: Optional[Tensor], h: float,
             euler: bool) -> Tuple[Tensor, Optional[Tensor]]:
        """The adaptive law, the one place it is written: keep·(Ŵ, Ŵ_f) + h·(Ŵ̇, Ŵ̇_f) with keep = 1 for
        ``euler`` (one explicit Euler step of length h: :meth:`step`) and keep = 0 otherwise (h = 1:
        the rate, :meth:`rate`). The Ŵ̇_f part is None for standard adaptation without ``euler``."""
        # with b = Γ z2 (Γ > 0), keep·Ŵ + h Γ (S z2 − σ|z2| Ŵ) = Ŵ ⊙ (keep − h σ |b|) + h S ⊗ b: for the
        # Euler step two passes over the (B, G, k, l) weights instead of six (the cost that dominates
        # large batches), and h enters as the ops' scalar factor, so nothing depends on dt outside them
        keep = 1.0 if euler else 0.0
        z2g = z2.reshape(z2.shape[:-1] + (self.G, self.k, 1))
        b = self.gamma * z2g
        if self.leakage == "e":
            Wn = W * torch.rsub(self.sigma * b.abs(), keep, alpha=h)
        elif self.leakage == "sigma":
            Wn = W * torch.rsub(self.gamma * self.sigma, keep, alpha=h)
        elif euler:
            Wn = W
        else:
            Wn = torch.zeros_like(W)
        Wf_n: Optional[Tensor] = W_f if euler else None  # standard adaptation: Ŵ_f is not part of the law
        if self.low_frequency:
            if W_f is None:
                raise ValueError("RBFCompensator: low-frequency adaptation needs the filter state W_f")
            # −h Γ κ (Ŵ − Ŵ_f) with the old Ŵ (explicit Euler), and Ŵ_f follows the old Ŵ at rate λ
            hf = W - W_f
            if self.lf_per_joint:
                Wn = Wn - (h * self.lf_kappa) * self.gamma * hf
            else:
                Wn = Wn - (h * self.lf_gain) * self.gamma * hf
            if euler:
                Wf_n = W_f + (h * self.lf_bandwidth) * hf
            else:
                Wf_n = (h * self.lf_bandwidth) * hf
        return torch.addcmul(Wn, S.unsqueeze(-2), b, value=h), Wf_n

    @torch.jit.export
    def step(self, S: Tensor, z2: Tensor, dt: float) -> None:
        """Euler step (Ŵ, Ŵ_f) ← (Ŵ, Ŵ_f) + dt :meth:`rate` over one sample (no-op when adaptation is off).

        Out-of-place (Ŵ is re-bound, not mutated) so gradients flow through a rollout.

        Raises (eager, ``validate``; Ŵ is untouched then): ValueError for ``dt`` that is not a finite
        number > 0 (a negative step would learn backwards), for NaN/inf in S or z2, and when the step
        itself would make Ŵ non-finite (an overflow, e.g. Γ far too large); TypeError for a ``dt``
        that is not a number.
        """
        if not self.adapt_enabled:
            return
        if not torch.jit.is_scripting():
            if self.validate:
                self._check_step(S, z2, dt)
        self._update(S, z2, dt, self.validate)

    @torch.jit.export
    def step_unchecked(self, S: Tensor, z2: Tensor, dt: float) -> None:
        """:meth:`step` without its input checks, for loops that validate elsewhere or not at all (a
        controller built with ``validate=False``: rollouts, benchmarks). No-op when adaptation is off."""
        if self.adapt_enabled:
            self._update(S, z2, dt, False)

    def _update(self, S: Tensor, z2: Tensor, dt: float, check: bool) -> None:
        # one explicit Euler step of the law (_law with keep = 1, h = dt), bit for bit the fused step
        W, W_f = self._law(S, z2, self.W, self.W_f, dt, True)
        if not torch.jit.is_scripting():
            if check and not bool(torch.isfinite(W).all()):
                raise ValueError("RBFCompensator.step: the update would make the network weights non-finite "
                                 "(overflow: check gamma and the input scales); weights left unchanged")
        self.W = W
        if W_f is not None:
            self.W_f = W_f

    @torch.jit.unused
    def _check_step(self, S: Tensor, z2: Tensor, dt: float) -> None:
        if isinstance(dt, bool) or not isinstance(dt, (int, float)):
            raise TypeError(f"dt: expected a number, got {type(dt).__name__}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number > 0, got {dt}")
        for name, x in (("S", S), ("z2", z2)):
            if not isinstance(x, torch.Tensor):
                raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
            if x.dtype != self.W.dtype or x.device != self.W.device:
                raise TypeError(f"{name}: expected {self.W.dtype} on {self.W.device} like the weights, "
                                f"got {x.dtype} on {x.device}")
            if not bool(torch.isfinite(x).all()):
                raise ValueError(f"{name}: contains NaN or inf")
        if z2.shape[-1] != self.n_dof:
            raise ValueError(f"z2: expected shape (..., {self.n_dof}), got {tuple(z2.shape)}")
        if S.dim() < 2 or tuple(S.shape[-2:]) != (self.G, self.num_nodes):
            raise ValueError(f"S: expected shape (..., {self.G}, {self.num_nodes}), got {tuple(S.shape)}")
        # one robot's data must never update another's weights: z2 (each robot's own error) has the
        # weights' batch; S may broadcast (a network on the shared reference alone has an unbatched S)
        wb, sb, zb = tuple(self.W.shape[:-3]), tuple(S.shape[:-2]), tuple(z2.shape[:-1])
        single = math.prod(zb) == 1 and math.prod(wb) == 1 and len(zb) <= len(wb)
        try:
            s_ok = torch.broadcast_shapes(sb, wb) == torch.Size(wb)
        except RuntimeError:
            s_ok = False
        if not ((zb == wb or single) and s_ok):
            raise ValueError(f"S, z2: batch shapes {sb}, {zb} do not match the weights' batch shape {wb}; "
                             f"call reset({list(zb)}) for per-robot weights of that batch")

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """Ŵ ← 0 with shape (*batch_shape, G, k, l) (Ŵ(0) = 0 as in the paper); ValueError for a
        batch shape that is not a sequence of positive integers."""
        if not torch.jit.is_scripting():
            check_batch_shape(batch_shape)
        self.W = torch.zeros(list(batch_shape) + [self.G, self.k, self.num_nodes], dtype=self.W.dtype,
                             device=self.W.device)
        self.W_f = torch.zeros_like(self.W)

    def weight_norm(self) -> torch.Tensor:
        """‖Ŵ‖_F per robot: (*B,)."""
        return self.W.flatten(-3).norm(dim=-1)

    def extra_repr(self) -> str:
        return (
            f"n_dof={self.n_dof}, layout={self.layout}, inputs={self.inputs}, nodes={self.num_nodes}, "
            f"groups={self.G}, leakage={self.leakage}, adapt={self.adapt_enabled}, adaptation={self.adaptation}"
        )

    # -- checkpoints -----------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        """The structure a checkpoint must match (joints, layout, input mode, nodes, input size, leakage)."""
        return {
            "n_dof": self.n_dof,
            "layout": self.layout,
            "inputs": self.inputs,
            "num_nodes": self.num_nodes,
            "in_dim": self.rbf.in_dim,
            "leakage": self.leakage,
        }

    def set_extra_state(self, state: dict) -> None:
        """Raise ValueError naming the first structural field where ``state`` differs from this network."""
        mine = self.get_extra_state()
        for key, val in mine.items():
            if state.get(key) != val:
                raise ValueError(
                    f"RBFCompensator checkpoint mismatch: {key} is {state.get(key)!r} in the checkpoint but "
                    f"{val!r} in this network"
                )

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        # Check structure and normalisation before anything is copied, so a mismatched
        # checkpoint leaves the module untouched and the error says what differs.
        extra = state_dict.get(prefix + "_extra_state")
        if extra is not None:
            self.set_extra_state(extra)
        for name in ("rbf.centres", "rbf.offset", "rbf.log_scale", "rbf.log_variance"):
            key = prefix + name
            if key not in state_dict:
                continue
            mine = self.get_parameter(name) if name != "rbf.centres" else self.rbf.centres
            theirs = state_dict[key]
            if theirs.shape != mine.shape:
                raise ValueError(
                    f"RBFCompensator checkpoint mismatch: {name} has shape {tuple(theirs.shape)} in the checkpoint "
                    f"but {tuple(mine.shape)} here (node count / joint count / input size differ)"
                )
            if not torch.allclose(theirs.to(mine), mine.detach(), rtol=1e-6, atol=1e-9):
                what = {"rbf.offset": "input offset", "rbf.log_scale": "input scale",
                        "rbf.log_variance": "variance", "rbf.centres": "centres"}[name]
                raise ValueError(
                    f"RBFCompensator checkpoint mismatch: the {what} ({name}) differs from this network's; "
                    f"weights learned under another normalisation are meaningless here — build the network with "
                    f"the checkpoint's normalisation"
                )
        wkey = prefix + "W"
        if wkey in state_dict:
            W = state_dict[wkey]
            if W.shape[-3:] != self.W.shape[-3:]:
                raise ValueError(
                    f"RBFCompensator checkpoint mismatch: weights W have shape {tuple(W.shape)} (..., G, k, l) "
                    f"but this network needs (..., {self.G}, {self.k}, {self.num_nodes})"
                )
            # Ŵ carries the batch shape of the run that saved it; adopt it instead of copying in place.
            self.W = W.detach().clone().to(dtype=self.W.dtype, device=self.W.device)
            self.W_f = self.W.clone()
        super()._load_from_state_dict(
            {k: v for k, v in state_dict.items() if k != wkey}, prefix, local_metadata, strict,
            missing_keys, unexpected_keys, error_msgs,
        )
        if wkey in missing_keys:
            missing_keys.remove(wkey)
