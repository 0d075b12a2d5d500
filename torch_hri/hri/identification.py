"""The demo's nominal model identified from the robot's own joint-torque data (``identification:``).

The joint-torque force estimate subtracts the nominal model's torques from the torque sensors' readings, so
every error of that model is an error of the measured force: at seed 0 the model file's link masses, ±20 % off
the plant's, leave an apparent spring, mass and damping in the reading that the outer loop cannot tell from the
environment's (docs/outer_loop.md). A real Panda's users identify its dynamics from its own data for the same
reason (Gaz, Cognetti, Oliva, Robuffo Giordano & De Luca, "Dynamic identification of the Franka Emika Panda
robot with retrieval of feasible parameters using penalty-based optimization", IEEE RA-L 4(4), 2019). Here:

1. **Excitation** (nothing touching, before the run): the demo's own inner loop (ABLF + RBF, sensors, command
   path) tracks q_d(t) = q_home + w(t) A s_j(t) per joint: s_j a sum of ``components`` sines with Schroeder
   phases on joint j's own frequencies (log-spaced over ``band_hz``, dealt out to the joints in turn, so no two
   joints share one), scaled so the peak of |q_d − q_home| is ``amplitude``, faded in and out by the
   quintic smoothstep w over 1 s. The robot moves through the workspace the demo uses, with its accelerations.
2. **Data**: the measured q, q̇ (the joint sensor) and the link-side torque readings τ_J,m (the estimate's own
   torque sensors: noise, step, offset), on noise streams ``sensing.seed + seed_offset`` (another stretch of
   time than the run's). A zero-phase low-pass at ``cutoff_hz`` on q, q̇ and τ_J,m (the same filter on both
   sides of the equation), q̈ from the filtered q̇ by differences in the plant's own step equation
   (M(q_k)(q̇_{k+1} − q̇_k)/dt + b(q_k, q̇_k) + D q̇_{k+1} = τ_J,k), and every 10th sample kept (100 Hz).
3. **Fit** (:func:`torch_hri.robots.identification.fit_inertial_parameters`):
   τ_J,m − D̂ q̇ − armature ⊙ q̈ = Y(q, q̇, q̈) π + o + e, π the 10 n standard parameters with a Gaussian prior
   of relative std ``prior_std`` around the file's, o a free offset per joint. The first 75 % of the record is
   fitted and the last 25 % held out: ``torque_rms_*_Nm`` compare the file's and the identified model there
   (each with its best offset on the fitted part).
4. **Use**: a fit that is consistent (masses > 0, COM inertias positive definite; the full fit, or where that is
   not consistent the per-link scales, ``fit_stage``) and predicts the held-out torques better than the file
   replaces the nominal
   model (:func:`~torch_hri.robots.identification.with_inertials`); otherwise the file's stays, and
   ``used: false`` says why. The offsets o are the sensors' and are not subtracted: the outer loop's intercept
   handles a constant, and the estimate keeps the no-contact offset a real Panda reads.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Optional

import torch

from ..inner import TorqueSaturation
from ..robots import identification as idf
from ..sim.force_estimate import build_force_estimate
from ..sim.sensing import command_path
from .builders import build_inner
from .config import HRIDemoConfig

__all__ = ["ModelIdentification", "excitation", "identify_model", "IDENTIFICATION_DEFINITIONS", "FADE_S", "DECIMATE"]

#: s of the quintic fade at both ends of the excitation
FADE_S = 1.0
#: keep every DECIMATE-th filtered sample (1 kHz → 100 Hz)
DECIMATE = 10
#: share of the record fitted; the rest is held out
FIT_SHARE = 0.75

IDENTIFICATION_DEFINITIONS = {
    "used": "true when the identified model replaced the model file's as the controller's nominal model (and the "
            "force estimate's); false: the file's was kept, `reason` says why",
    "duration_s": "simulated seconds of the no-contact excitation before the run (not part of the phases)",
    "samples": "filtered 100 Hz samples fitted / held out",
    "torque_rms_file_Nm": "per joint, rms of tau_J,m - (model torque + offset) on the held-out samples with the "
                          "model file's parameters",
    "torque_rms_identified_Nm": "the same with the identified parameters",
    "mass_kg": "per link (welded descendants merged in): the model file's, the identified and (simulation only) "
               "the plant's true masses",
    "gravity_error_home_Nm": "per joint |G_model(q_home) - G_plant(q_home)| for the file's and the identified model "
                             "(simulation only: the plant's true model is known)",
    "offset_Nm": "the fitted constant offset per joint (the torque sensors' zero; not subtracted by the estimate)",
    "fit_stage": "'full': the 10 inertial parameters per link; 'scales': the full fit was not physically consistent, "
                 "so each link is the file's scaled by its fitted factor (link_scale)",
    "link_scale": "per link, the first stage's fitted factor on the file's parameters",
    "max_abs_q_dev_rad": "largest |q - q_home| of the excitation per joint",
}


def excitation(cfg: HRIDemoConfig, q_home: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(q_d, q̇_d, q̈_d), each (S, n), of the identification's excitation (module docstring, step 1)."""
    ic = cfg.identification
    n = q_home.shape[-1]
    S = int(round(ic.duration / dt))
    t = torch.arange(S, dtype=torch.float64) * dt
    lo, hi = ic.band_hz
    m = n * ic.components
    freqs = torch.logspace(math.log10(lo), math.log10(hi), m, dtype=torch.float64)
    q_d = torch.empty(S, n, dtype=torch.float64)
    qd_d, qdd_d = torch.empty_like(q_d), torch.empty_like(q_d)
    # the fade w(t): a quintic smoothstep up over FADE_S, flat, down over the last FADE_S (w, ẇ, ẅ continuous,
    # so the commanded acceleration has no step)
    T = S * dt
    tf = min(FADE_S, 0.5 * T)
    up, down = t < tf, t > T - tf
    w = torch.ones_like(t)
    wd, wdd = torch.zeros_like(t), torch.zeros_like(t)
    for mask, u_of, sgn in ((up, t, 1.0), (down, T - t, -1.0)):
        u = u_of[mask] / tf
        w[mask] = u ** 3 * (10 - 15 * u + 6 * u * u)
        wd[mask] = sgn * 30 * u * u * (1 - u) ** 2 / tf
        wdd[mask] = 60 * u * (1 - 3 * u + 2 * u * u) / tf ** 2
    for j in range(n):
        f = freqs[j::n]
        k = torch.arange(f.numel(), dtype=torch.float64)
        phase = -math.pi * k * (k + 1) / f.numel()  # Schroeder
        arg = 2 * math.pi * f[None, :] * t[:, None] + phase[None, :]
        om = 2 * math.pi * f[None, :]
        s = torch.sin(arg).sum(-1)
        sd = (om * torch.cos(arg)).sum(-1)
        sdd = (-(om ** 2) * torch.sin(arg)).sum(-1)
        a = ic.amplitude / float((w * s).abs().max().clamp_min(1e-12))
        q_d[:, j] = q_home[j] + a * w * s
        qd_d[:, j] = a * (wd * s + w * sd)
        qdd_d[:, j] = a * (wdd * s + 2 * wd * sd + w * sdd)
    return q_d, qd_d, qdd_d


@dataclasses.dataclass
class ModelIdentification:
    """What :func:`identify_model` found: ``model`` the nominal model the demo uses from then on (the identified
    one when ``used``, else the input), ``fit`` the regression, and the numbers of :meth:`summary`."""

    model: object
    used: bool
    reason: Optional[str]
    fit: idf.InertialFit
    record: dict

    def summary(self) -> dict:
        """result.json's ``model_identification`` block (:data:`IDENTIFICATION_DEFINITIONS`)."""
        return {"used": self.used, "reason": self.reason, **self.record}

    def tensors(self) -> dict:
        """The identified link constants (for a checkpoint): mass (n,), com (n, 3), inertia (n, 3, 3)."""
        m, c, I = self.fit.inertials()
        return {"mass": m.detach().clone(), "com": c.detach().clone(), "inertia": I.detach().clone()}


def _true_model(panda, plant):
    """The plant's own rigid-body model as ``panda``'s class reads it, or None where that cannot be formed
    (the Panda class parses any MJCF of its arm; other arms report no truth)."""
    parse = getattr(panda, "_parse", None)
    models = getattr(plant, "models", None)
    if parse is None or not models or type(panda).__name__ != "Panda":
        return None
    true = idf.fresh_copy(panda)
    try:
        true._parse(models[0], panda.site)
    except (ValueError, AttributeError):
        return None
    return true


def identify_model(cfg: HRIDemoConfig, panda, plant) -> ModelIdentification:
    """Run the excitation on ``plant`` with a controller built on ``panda`` (the model file's) and fit (module
    docstring). The plant is left wherever the excitation ended; the demo's run resets it. Raises RuntimeError
    when the excitation leaves the barrier (lower ``identification.amplitude``)."""
    t_wall = time.perf_counter()
    ic = cfg.identification
    if cfg.output.progress:  # nothing else shows while it runs
        print(f"identification: {ic.duration:g} s of joint excitation with nothing touching, then the fit of the "
              f"links' parameters (about {2 * ic.duration + 5:.0f} s)", file=sys.stderr, flush=True)
    dt = plant.dt
    n = panda.n_dof
    sens = dataclasses.replace(cfg.sensing, seed=cfg.sensing.seed + ic.seed_offset)
    controller, _, _, _ = build_inner(cfg, panda, dt=dt)
    sensor, command, _ = command_path(sens, plant, n)
    estimate = build_force_estimate(sens, panda, plant)  # for its torque sensors
    saturation = TorqueSaturation(panda.torque_limit, n)
    q_home = panda.q_home.to(torch.float64)
    q_d, qd_d, qdd_d = excitation(cfg, q_home, dt)
    st = plant.reset(q_home[None], torch.zeros(1, n, dtype=torch.float64))
    controller.reset((1,))
    for part in (sensor, command):
        if part is not None:
            part.reset([1])
    estimate.reset()
    zero = torch.zeros(1, 3, dtype=torch.float64)
    q_log, qd_log, tau_log, q_true = [], [], [], []
    with torch.no_grad():
        for k in range(q_d.shape[0]):
            q, qd = st.q, st.qd
            q_true.append(q[0].clone())
            if sensor is not None:
                q, qd, _ = sensor(q, qd, zero)
            q_log.append(q[0].clone())
            qd_log.append(qd[0].clone())
            tau_cmd, diag = controller(q, qd, q_d[k][None], qd_d[k][None], qdd_d[k][None], zero)
            if not bool(diag.inside.all()):
                raise RuntimeError(f"model identification, t = {k * dt:.3f} s: the tracking error left the ABLF "
                                   f"barrier; lower identification.amplitude")
            tau = saturation(tau_cmd)[0]
            applied = command(tau, qd)[1] if command is not None else tau
            st = plant.step(applied, None)
            tau_log.append(estimate.sense_torque(applied, plant.joint_losses())[0].clone())
            controller.adapt(diag, dt)
    qm, qdm, taum = torch.stack(q_log), torch.stack(qd_log), torch.stack(tau_log)
    # the plant's step (MuJoCo's implicitfast, damping implicit) is exactly
    #   M(q_k) (q̇_{k+1} − q̇_k)/dt + b(q_k, q̇_k) + D q̇_{k+1} = τ_J,k
    # (the form the estimate's observer uses), so the equation of sample k takes q_k, q̇_k, that difference, and
    # the damping at q̇_{k+1}
    qf = idf.zero_phase_lowpass(qm, dt, ic.cutoff_hz)
    qdf = idf.zero_phase_lowpass(qdm, dt, ic.cutoff_hz)
    tauf = idf.zero_phase_lowpass(taum, dt, ic.cutoff_hz)
    q_h = qf[:-1]
    qd_h = qdf[:-1]
    qd_next = qdf[1:]
    qdd_h = (qdf[1:] - qdf[:-1]) / dt
    tau_h = tauf[:-1]
    edge = int(round(0.5 / dt))  # the filters' start-up at both ends
    idx = torch.arange(edge, q_h.shape[0] - edge, DECIMATE)
    q_s, qd_s, qdd_s, tau_s = q_h[idx], qd_h[idx], qdd_h[idx], tau_h[idx]
    damping = estimate.damping.to(torch.float64)  # D̂, the same the estimate adds
    armature = idf.model_armature(panda)
    b = tau_s - damping * qd_next[idx] - armature * qdd_s
    Y = idf.regressor(panda, q_s, qd_s, qdd_s)
    pi0 = idf.model_parameters(panda)
    std = idf.prior_scales(pi0, ic.prior_std)
    n_fit = int(FIT_SHARE * b.shape[0])
    fit = idf.fit_inertial_parameters(Y[:n_fit], b[:n_fit], pi0, std, rel_std=ic.prior_std)
    # held out: each model with its best offset on the fitted part
    res_file_fit = b[:n_fit] - Y[:n_fit] @ pi0.reshape(-1)
    off_file = res_file_fit.mean(0)
    rms_file = (b[n_fit:] - Y[n_fit:] @ pi0.reshape(-1) - off_file).pow(2).mean(0).sqrt()
    rms_id = (b[n_fit:] - Y[n_fit:] @ fit.pi.reshape(-1) - fit.offset).pow(2).mean(0).sqrt()
    used, reason, model = True, None, panda
    if not fit.consistent:
        used, reason = False, "the fit is not physically consistent (a mass <= 0 or an inertia not positive definite)"
    elif float(rms_id.pow(2).mean()) >= float(rms_file.pow(2).mean()):
        used, reason = False, "the identified model does not predict the held-out torques better than the file's"
    if used:
        m, c, I = fit.inertials()
        model = idf.with_inertials(panda, m, c, I)
        Ms = model.mass_matrix(q_s[::10])
        if not bool((torch.linalg.eigvalsh(Ms)[..., 0] > 0).all()):
            used, reason, model = False, "M(q) of the identified model is not positive definite along the record", panda
    true = _true_model(panda, plant)
    hq = q_home[None]
    fitted = model if used else (idf.with_inertials(panda, *fit.inertials()) if fit.consistent else None)
    record = {
        "duration_s": q_d.shape[0] * dt, "samples": [n_fit, int(b.shape[0]) - n_fit],
        "band_hz": list(ic.band_hz), "amplitude_rad": ic.amplitude, "prior_std": ic.prior_std,
        "torque_rms_file_Nm": rms_file.tolist(), "torque_rms_identified_Nm": rms_id.tolist(),
        "mass_kg": {"file": pi0[:, 0].tolist(), "identified": fit.pi[:, 0].tolist(),
                    "plant": None if true is None else idf.model_parameters(true)[:, 0].tolist()},
        "gravity_error_home_Nm": None if true is None else {
            "file": (panda.gravity(hq) - true.gravity(hq))[0].abs().tolist(),
            "identified": None if fitted is None else (fitted.gravity(hq) - true.gravity(hq))[0].abs().tolist()},
        "fit_stage": fit.stage, "link_scale": fit.scale.tolist(),
        "offset_Nm": fit.offset.tolist(),
        "max_abs_q_dev_rad": (torch.stack(q_true) - q_home).abs().amax(0).tolist(),
        "wall_s": time.perf_counter() - t_wall,
    }
    if cfg.output.progress:
        rel = float(rms_id.norm() / rms_file.norm().clamp_min(1e-12))
        print(f"identification: {'used' if used else 'not used: ' + reason}; held-out torque error "
              f"{rel:.2f}x the model file's ({record['wall_s']:.0f} s)", file=sys.stderr, flush=True)
    return ModelIdentification(model=model, used=used, reason=reason, fit=fit, record=record)
