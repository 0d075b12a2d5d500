"""Identification of a serial arm's rigid-body parameters from its own joint-torque data.

The inverse dynamics of a chain of rigid links is linear in each link's ten standard inertial parameters
(Atkeson, An & Hollerbach 1986; Khalil & Dombre, *Modeling, Identification and Control of Robots*, ch. 12)::

    π_i = [m_i,  h_i = m_i c_i (3),  I_o,i (xx, xy, xz, yy, yz, zz)]                     (10,) per link
    τ = M(q) q̈ + C(q, q̇) q̇ + G(q) = Y(q, q̇, q̈) π,      π = [π_1 … π_n]                   (10 n,)

with c_i the COM and I_o,i = I_c,i + m_i (|c_i|² 1 − c_i c_iᵀ) the inertia about the link frame's origin (the
joint anchor), both in the link frame. The regressor Y (..., n, 10 n) is the Jacobian of the recursive
Newton-Euler pass (:func:`torch_hri.robots.rigid_body.rnea`) with respect to π; because τ is linear in π the
Jacobian is the regressor exactly, at any π where the COM is defined (m > 0).

:func:`fit_inertial_parameters` solves the regression with a Gaussian prior around the model file's values
(maximum a posteriori, a ridge toward the prior): a short, local excitation cannot determine all 10 n
parameters (several combinations never act on the torques at all, Gautier & Khalil's base parameters), and
the prior keeps those at the file's values instead of letting noise set them. A constant offset per joint
(the torque sensors' zero) is fitted beside π without a prior, so it cannot leak into the gravity parameters.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import torch
from torch import Tensor

from . import rigid_body as rb

__all__ = ["N_PARAM", "inertial_parameters", "inertials_from_parameters", "model_parameters", "model_armature", "regressor",
           "with_inertials", "fresh_copy", "zero_phase_lowpass", "InertialFit", "fit_inertial_parameters", "prior_scales",
           "round_significant"]

#: standard inertial parameters per link: m, h (3), I_o (6)
N_PARAM = 10

_IDX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # I_o's six entries, in π's order


def _sym(v: Tensor) -> Tensor:
    """(…, 6) → symmetric (…, 3, 3) in the order of :data:`_IDX`."""
    xx, xy, xz, yy, yz, zz = v.unbind(-1)
    return torch.stack([torch.stack([xx, xy, xz], -1), torch.stack([xy, yy, yz], -1),
                        torch.stack([xz, yz, zz], -1)], -2)


def _shift(mass: Tensor, com: Tensor) -> Tensor:
    """m (|c|² 1 − c cᵀ): (…, 3, 3), the parallel-axis term from the COM to the frame origin."""
    eye = torch.eye(3, dtype=com.dtype, device=com.device)
    return mass[..., None, None] * ((com * com).sum(-1)[..., None, None] * eye - com[..., :, None] * com[..., None, :])


def inertial_parameters(mass: Tensor, com: Tensor, inertia: Tensor) -> Tensor:
    """π (n, 10) of per-link mass (n,), COM (n, 3) and inertia about the COM (n, 3, 3), link frames."""
    I_o = inertia + _shift(mass, com)
    return torch.cat([mass[..., None], mass[..., None] * com,
                      torch.stack([I_o[..., i, j] for i, j in _IDX], -1)], -1)


def inertials_from_parameters(pi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(mass (n,), com (n, 3), inertia about the COM (n, 3, 3)) of π (n, 10); every mass must be > 0."""
    mass = pi[..., 0]
    com = pi[..., 1:4] / mass[..., None]
    return mass, com, _sym(pi[..., 4:10]) - _shift(mass, com)


def _inertials(model, like: Tensor) -> rb.Inertials:
    """The model's constants as :class:`~torch_hri.robots.rigid_body.Inertials` (the Panda keeps a dict of
    them, a :class:`~torch_hri.robots.serial_arm.SerialArm` the tuple itself)."""
    c = model._const(like)
    if isinstance(c, rb.Inertials):
        return c
    n = int(model.n_dof)
    axis = torch.zeros(n, 3, dtype=like.dtype, device=like.device)
    axis[:, 2] = 1.0  # the Panda's hinges turn about their body's local z (checked when it parses the file)
    return rb.Inertials(mass=c["mass"], com=c["com"], inertia=c["inertia"], armature=c["armature"],
                        gravity=c["gravity"], axis=axis, mask=c["mask"])


def model_armature(model, dtype: torch.dtype = torch.float64) -> Tensor:
    """The rotor inertias (n,) the model adds to M's diagonal (not among π: the plant's are the file's)."""
    return _inertials(model, torch.zeros((), dtype=dtype)).armature.clone()


def model_parameters(model, dtype: torch.dtype = torch.float64) -> Tensor:
    """π (n, 10) of a robot model (:class:`~torch_hri.robots.panda.Panda` or a ``SerialArm``)."""
    c = _inertials(model, torch.zeros((), dtype=dtype))
    return inertial_parameters(c.mass, c.com, c.inertia)


def regressor(model, q: Tensor, qd: Tensor, qdd: Tensor) -> Tensor:
    """Y (B, n, 10 n) with Y π = M q̈ + C q̇ + G (rigid bodies only: no armature, no damping).

    ``q, qd, qdd: (B, n)``. The Jacobian of the RNEA pass in π, taken forward-mode at the model's own π (exact,
    since the map is linear)."""
    n = int(model.n_dof)
    frames = model.joint_frames(q).detach()
    c = _inertials(model, q)
    pi0 = inertial_parameters(c.mass, c.com, c.inertia).reshape(-1)

    def tau(p: Tensor) -> Tensor:
        m, com, I = inertials_from_parameters(p.reshape(n, N_PARAM))
        ci = c._replace(mass=m, com=com, inertia=I, armature=torch.zeros_like(c.armature))
        return rb.rnea(frames, ci, qd, qdd)

    return torch.func.jacfwd(tau)(pi0)  # (B, n, 10 n)


def fresh_copy(model):
    """A shallow copy of a robot model with its own per-dtype constant tables and memo (so constants changed on the
    copy never reach the original's caches)."""
    new = copy.copy(model)
    new._cache = {}
    if hasattr(new, "_memo"):
        new._memo = {}
    return new


def with_inertials(model, mass: Tensor | np.ndarray, com: Tensor | np.ndarray, inertia: Tensor | np.ndarray):
    """A copy of ``model`` whose link masses (n,), COMs (n, 3) and inertias about the COM (n, 3, 3) are the given
    ones; kinematics, armature, damping, limits and the MJCF text stay. The input model is left untouched."""
    n = int(model.n_dof)
    arr = {k: np.asarray(torch.as_tensor(v, dtype=torch.float64).detach().cpu().numpy(), dtype=np.float64).copy()
           for k, v in (("mass", mass), ("com", com), ("inertia", inertia))}
    for k, shape in (("mass", (n,)), ("com", (n, 3)), ("inertia", (n, 3, 3))):
        if arr[k].shape != shape or not np.isfinite(arr[k]).all():
            raise ValueError(f"with_inertials: {k} must be finite with shape {shape}, got {arr[k].shape}")
    if (arr["mass"] <= 0).any():
        raise ValueError(f"with_inertials: every link mass must be > 0, got {arr['mass'].tolist()}")
    new = fresh_copy(model)  # the per-dtype constant tables hold the masses
    new._mass, new._com, new._inertia = arr["mass"], arr["com"], 0.5 * (arr["inertia"] + arr["inertia"].transpose(0, 2, 1))
    return new


def zero_phase_lowpass(x: Tensor, dt: float, cutoff_hz: float, passes: int = 2) -> Tensor:
    """``passes`` first-order low-passes at ``cutoff_hz`` run forward, then as many backward, along dim 0
    (S, …): no phase lag, so a derivative formed from the result lines up with the data. Each pass starts
    at the first sample's value; discard about 1/(2π f_c) · passes of edge."""
    a = dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))
    y = x.clone()
    for direction in (1, -1):
        for _ in range(passes):
            seq = y if direction == 1 else torch.flip(y, (0,))
            out = torch.empty_like(seq)
            acc = seq[0].clone()
            # a Python loop over samples: the record is seconds long, this runs once
            for k in range(seq.shape[0]):
                acc = acc + a * (seq[k] - acc)
                out[k] = acc
            y = out if direction == 1 else torch.flip(out, (0,))
    return y


def prior_scales(pi: Tensor, rel_std: float, length_m: float = 0.05) -> Tensor:
    """Prior standard deviations (n, 10) around π: ``rel_std`` × m for the mass, × m ℓ for h (ℓ = max(|c|,
    ``length_m``)) and × max(‖I_o‖_F / √3, m ``length_m``²) for I_o. A link uniformly heavier by a factor s is
    a shift of (s − 1) π, inside the prior at |s − 1| ≈ ``rel_std``; a COM on the joint axis still gets room to
    move, and a small wrist link's inertia is not given room enough to turn indefinite."""
    m = pi[..., 0]
    ell = (pi[..., 1:4].norm(dim=-1) / m).clamp_min(length_m)
    I_scale = torch.maximum(pi[..., 4:10].norm(dim=-1) / math.sqrt(3.0), m * length_m ** 2)
    return rel_std * torch.cat([m[..., None], (m * ell)[..., None].expand(m.shape + (3,)),
                                I_scale[..., None].expand(m.shape + (6,))], -1)


@dataclasses.dataclass
class InertialFit:
    """A MAP fit of τ_m = Y π + o + e: ``pi`` (n, 10), ``offset`` o (n,) [N·m], ``sigma`` the per-joint
    residual standard deviation used as the noise level (n,) [N·m], ``residual_rms`` of the fit on its data (n,)
    [N·m], ``consistent``: every link mass > 0 and every COM inertia positive definite (a model the controller can
    use), ``iterations`` of the noise-level refinement, ``scale`` (n,) the first stage's per-link scales, ``stage``
    which stage's π this is ("full", or "scales" where the full fit was not consistent)."""

    pi: Tensor
    offset: Tensor
    sigma: Tensor
    residual_rms: Tensor
    consistent: bool
    iterations: int
    scale: Tensor
    stage: str = "full"  # "full": the 10 n parameters; "scales": the full fit was not consistent, the per-link scales

    def inertials(self) -> tuple[Tensor, Tensor, Tensor]:
        """(mass (n,), com (n, 3), inertia about the COM (n, 3, 3)) of the fitted π."""
        return inertials_from_parameters(self.pi)


def _map_solve(A: Tensor, tau: Tensor, prior: Tensor, std: Tensor, sigma0: float, iterations: int):
    """MAP x = [θ; o] of τ (S, n) = A (S, n, p + n) x + e with θ ~ N(prior, diag(std²)) (p,), o free, the
    per-joint σ re-estimated from the residuals ``iterations`` times. Returns (x, σ, iterations)."""
    S, n = tau.shape
    p = prior.numel()
    sigma = torch.full((n,), float(sigma0), dtype=tau.dtype)
    x = torch.cat([prior, torch.zeros(n, dtype=tau.dtype)])
    it = 0
    for it in range(1, iterations + 1):
        Aw = (A / sigma[None, :, None]).reshape(S * n, p + n)
        bw = (tau / sigma).reshape(S * n)
        P = torch.zeros(p, p + n, dtype=tau.dtype)  # the prior as p extra rows (θ − prior)/std = 0
        P[:, :p] = torch.diag(1.0 / std)
        x = torch.linalg.lstsq(torch.cat([Aw, P]), torch.cat([bw, prior / std])[:, None]).solution[:, 0]
        sigma = (tau - A @ x).pow(2).mean(0).sqrt().clamp_min(1e-6)
    return x, sigma, it


def _consistent(pi: Tensor) -> bool:
    """Every link mass > 0 and every inertia about the COM positive definite."""
    if not bool((pi[:, 0] > 0).all()):
        return False
    _, _, I = inertials_from_parameters(pi)
    return bool((torch.linalg.eigvalsh(0.5 * (I + I.transpose(-1, -2)))[:, 0] > 0).all())


def fit_inertial_parameters(Y: Tensor, tau: Tensor, pi_prior: Tensor, prior_std: Tensor, *,
                            sigma0: float = 0.1, iterations: int = 3, rel_std: float = 0.3,
                            digits: int = 10) -> InertialFit:
    """Maximum a posteriori π of ``tau`` (S, n) = Y (S, n, 10 n) π + o + e, e ~ N(0, σ_j²) per joint, o free.

    Two stages, because a local excitation determines only some combinations of π and a prior that stays at the
    file's value in the others can turn a link's COM inertia indefinite once its mass has moved:

    1. per-link scales s (n,): π_i = s_i π_prior,i (a uniformly denser or lighter link), s ~ N(1, ``rel_std``²);
    2. the full π with the prior N(s ⊙ ``pi_prior``, diag((s ⊙ ``prior_std``)²)) ((n, 10) each), so what the data
       do not determine follows the link's fitted scale and stays physical.

    Where stage 2's π is not consistent (a mass <= 0 or a COM inertia not positive definite), stage 1's scaled links
    are returned, and ``stage`` says so.
    σ starts at ``sigma0`` and is re-estimated from the residuals ``iterations`` times per stage. π and the offsets
    are rounded to ``digits`` significant digits (far below any fit's uncertainty), so that the same data give the
    same numbers to the bit. Raises ValueError on mismatched shapes."""
    S, n = tau.shape
    p = pi_prior.numel()
    if Y.shape != (S, n, p) or prior_std.shape != pi_prior.shape or pi_prior.shape != (n, N_PARAM):
        raise ValueError(f"fit_inertial_parameters: expected Y (S, n, 10 n), tau (S, n), prior (n, 10); got "
                         f"{tuple(Y.shape)}, {tuple(tau.shape)}, {tuple(pi_prior.shape)}, {tuple(prior_std.shape)}")
    dt = torch.float64
    Y, tau = Y.to(dt), tau.to(dt)
    prior, std = pi_prior.to(dt), prior_std.to(dt)
    eye = torch.eye(n, dtype=dt).expand(S, n, n)
    # stage 1: the torque of each link's file parameters is one regressor column per link
    Ys = (Y.reshape(S, n, n, N_PARAM) * prior[None, None]).sum(-1)  # (S, n, n_links)
    x1, _, _ = _map_solve(torch.cat([Ys, eye], -1), tau, torch.ones(n, dtype=dt),
                          torch.full((n,), float(rel_std), dtype=dt), sigma0, iterations)
    # a link whose scale comes out implausible (<= 0.05: the data hardly see it) keeps the file's centre
    scale = torch.where(x1[:n] > 0.05, x1[:n], torch.ones_like(x1[:n]))
    centre = (scale[:, None] * prior).reshape(-1)
    A = torch.cat([Y, eye], -1)  # (S, n, p + n): π then the offsets
    x, sigma, it = _map_solve(A, tau, centre, (scale[:, None] * std).reshape(-1), sigma0, iterations)
    pi = x[:p].reshape(n, N_PARAM)
    consistent = _consistent(pi)
    stage = "full"
    if not consistent:  # the scaled links are consistent by construction (the file's are, scales > 0)
        pi, x = centre.reshape(n, N_PARAM), torch.cat([centre, x1[n:]])
        sigma = (tau - A @ x).pow(2).mean(0).sqrt().clamp_min(1e-6)
        consistent, stage = _consistent(pi), "scales"
    # LAPACK's least squares can differ in the last bits from run to run (its kernels depend on memory alignment);
    # rounding to `digits` significant digits makes the same data give the same model in practice (a value on a
    # rounding boundary could still differ), so its consumers (a cached
    # compiled step keyed on the model's values, an export that repeats the identification) see one model
    pi, x = round_significant(pi, digits), round_significant(x, digits)
    res = tau - (A @ x)
    return InertialFit(pi=pi, offset=x[p:].clone(), sigma=sigma, residual_rms=res.pow(2).mean(0).sqrt(),
                       consistent=consistent, iterations=it, scale=x1[:n].clone(), stage=stage)


def round_significant(x: Tensor, digits: int) -> Tensor:
    """``x`` rounded to ``digits`` significant decimal digits, elementwise (zeros, and magnitudes below 1e-200
    where the scale would overflow, stay as they are)."""
    tiny = x.abs() < 1e-200
    mag = torch.where(tiny, torch.ones_like(x), x.abs())
    scale = torch.pow(10.0, digits - 1 - torch.floor(torch.log10(mag)))
    return torch.where(tiny, x, torch.round(x * scale) / scale)
