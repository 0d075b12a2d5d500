"""Builders of the demo's components from its config: the outer-loop admittance and the inner loop."""

from __future__ import annotations

import math
import warnings

import torch

from ..inner.baselines import GravityCompensated, NominalFeedforward
from ..inner import ABLFController, AsymmetricBarrier, RBFCompensator
from ..inner.defaults import scaled_gamma
from ..outer.bellman import greedy_gain
from .admittance import AdmittanceModel, OPFBAdmittance
from .config import HRIDemoConfig, resolved_gamma

__all__ = ["build_admittance", "build_inner", "inner_gains", "inner_gains_checked", "inner_continuous_bound"]


def build_admittance(cfg: HRIDemoConfig, batch: int = 1, dtype=torch.float64) -> OPFBAdmittance:
    """OPFBAdmittance with the behaviour law greedy for P̄0 = P0·ones (eq. 32), one per axis."""
    o = cfg.outer
    l = 4 * o.N
    P0 = torch.full((3, l, l), o.P0, dtype=dtype)
    R = torch.full((3, 1, 1), o.R, dtype=dtype)
    g = torch.full((3,), resolved_gamma(o), dtype=dtype)
    L0 = greedy_gain(P0, R, g, 1)
    adm = AdmittanceModel(cfg.admittance.mass, cfg.admittance.damping, dtype=dtype)
    return OPFBAdmittance(L0, o.N, adm, batch=batch, dtype=dtype)


def inner_continuous_bound(cfg: HRIDemoConfig, panda) -> float | None:
    """The constant barrier bound [rad] of ``panda``'s continuous joints (hinges without limits, ±inf):
    ``inner.continuous_bound``, or where null :func:`torch_hri.inner.defaults.derive_continuous_bound`
    (as ``torch-hri tracking`` derives ``ablf.continuous_bound``); None for an arm whose joints are all limited.

    Raises:
        ValueError: an ``inner.continuous_bound`` that is not a finite number > 0 (naming the key).
    """
    cb = cfg.inner.continuous_bound
    if cb is not None and (isinstance(cb, bool) or not isinstance(cb, (int, float)) or not math.isfinite(cb)
                           or not cb > 0):
        raise ValueError(f"inner.continuous_bound: must be a finite bound > 0 rad (or null: derived), got {cb!r}")
    continuous = ~(torch.isfinite(panda.q_min) & torch.isfinite(panda.q_max))
    if not bool(continuous.any()):
        return None
    if cb is None:
        from ..inner.defaults import derive_continuous_bound

        cb = derive_continuous_bound(panda, cfg.inner.bound_margin)
    return float(cb)


def inner_gains(cfg: HRIDemoConfig, panda, dt: float = 1e-3) -> tuple[list[float], list[float]]:
    """(k_i, K2) of ``cfg.inner`` for ``panda``'s n joints: the configured lists, or where null the
    model-derived defaults of :func:`torch_hri.inner.defaults.derive_gains` (any arm; on a continuous
    joint with the barrier's constant bound :func:`inner_continuous_bound`), scaled down where the arm's
    own linearised loop needs it (:func:`inner_gains_checked`).

    Raises:
        ValueError: a configured list without n values (naming the key).
    """
    k_i, K2, _ = inner_gains_checked(cfg, panda, dt)
    return k_i, K2


def inner_gains_checked(cfg: HRIDemoConfig, panda, dt: float = 1e-3) -> tuple[list[float], list[float], dict]:
    """:func:`inner_gains` and the record of its stability check: the ABLF's linearised loop on ``panda``'s
    own M(q_home) (:func:`torch_hri.inner.stability.stable_gains`, the lag of ``cfg.sensing``: the one-sample
    delay and the torque low-pass when sensing is on, none when off). Derived gains (both keys null) that
    fail are scaled; a configured key makes the check a report only. The record: ``{"rho_max",
    "mass_margin", "loop", "controllers": {"ablf": {...}}}`` as :func:`stable_gains` gives it.
    """
    from ..inner.defaults import derive_gains, home_bounds
    from ..inner.stability import MASS_MARGIN, rho_max_for, stable_gains

    n = panda.n_dof
    ic = cfg.inner
    cb = inner_continuous_bound(cfg, panda)
    out = []
    g = None
    for key in ("k_i", "K2"):
        v = getattr(ic, key)
        if v is None:
            if g is None:
                g = derive_gains(panda, dt, bound_margin=ic.bound_margin, continuous_bound=cb)
            v = (g.k_i if key == "k_i" else g.K2).tolist()
        elif len(v) != n:
            raise ValueError(f"inner.{key}: expected {n} values (one per joint of the robot), got {len(v)}")
        out.append([float(x) for x in v])
    sens = cfg.sensing
    delay = 1 if sens.enabled and sens.command_delay else 0
    cutoff = sens.torque_cutoff_hz if sens.enabled else None
    ka, kb = home_bounds(panda, ic.bound_margin, cb)
    explicit = ["ablf"] if ic.k_i is not None or ic.K2 is not None else []
    checked, rec = stable_gains(panda, dt, {"ablf": {"k_i": out[0], "K2": out[1]}}, k_a=ka, k_b=kb,
                                explicit=explicit, delay_steps=delay, cutoff_hz=cutoff, pinv=ic.pinv)
    if not explicit:
        out = [checked["ablf"]["k_i"].tolist(), checked["ablf"]["K2"].tolist()]
    r = rec.get("ablf", {})
    if r and (r.get("scale", 1.0) != 1.0 or not r.get("passed", True)):
        # a default run whose derived gains changed (or still fail) says so, once per call site
        warnings.warn(f"inner.k_i / inner.K2: the ABLF gains {'derived' if not explicit else 'configured'} for "
                      f"this arm give spectral radius {r.get('rho', float('nan')):.4g} on its linearised loop; "
                      + (f"stiffness scaled per joint by {[float(f'{v:.3g}') for v in r.get('joint_scale', [])]} to "
                         f"{r.get('rho_after', float('nan')):.4g}" if not explicit
                         else "kept as configured") + ("" if r.get("passed", True) else " (still failing the check)"),
                      stacklevel=2)
    record = {"rho_max": float(f"{rho_max_for(dt):.6g}"), "mass_margin": MASS_MARGIN,
              "loop": {"dt_s": dt, "delay_steps": delay, "torque_cutoff_hz": cutoff}, "controllers": rec}
    return out[0], out[1], record


def build_inner(cfg: HRIDemoConfig, panda, validate: bool = False, dt: float = 1e-3):
    """(controller, ablf, compensator, barrier): ABLF + per-joint RBF (eq. 46) with Ĝ(q), eq. 39 bounds.

    The bounds are time-varying, k_a = q_r − (q_min + margin), k_b = (q_max − margin) − q_r, so
    q − q_r inside the barrier is the same as q inside the joint limits shrunk by the margin. A continuous
    joint (±inf limits) keeps the constant bounds k_a = k_b = :func:`inner_continuous_bound` around q_r
    (its ``barrier.lower`` / ``upper`` stay ∓inf, so the double loop's q_r-inside-the-limits check never
    fires on it). ``panda``: the robot model (Panda or any SerialArm, n joints); gains from :func:`inner_gains`.
    """
    ic = cfg.inner
    n = panda.n_dof
    barrier = AsymmetricBarrier.from_joint_limits(panda.q_min, panda.q_max, ic.bound_margin,
                                                  continuous_bound=inner_continuous_bound(cfg, panda))
    s = torch.tensor(ic.nn_scale, dtype=torch.float64)
    z = torch.zeros(n, dtype=torch.float64)
    offset = torch.stack([panda.q_home.to(torch.float64), z, z, z], -1)
    comp = RBFCompensator(n, layout="per_joint", centres="corners", variance=ic.nn_variance, offset=offset,
                          scale=s.expand(n, 4).clone(), gamma=scaled_gamma(ic.nn_gamma, panda), sigma=ic.nn_sigma,
                          leakage=ic.nn_leakage)
    k_i, K2 = inner_gains(cfg, panda, dt)
    ablf = ABLFController(panda, barrier, k_i=k_i, K2=K2, compensator=comp, pinv=ic.pinv, eps=ic.eps,
                          validate=validate)
    ctrl = GravityCompensated(ablf, panda)
    if ic.feedforward == "nominal":
        ctrl = NominalFeedforward(ctrl, panda)
    return ctrl, ablf, comp, barrier
