"""The library's main job: the double-loop pHRI controller (Fig. 1) on the simulated Panda, Fig. 16's phases.

    python -m eval.hri_demo --out DIR [--config configs/hri_demo.yaml] [--set key=value ...] [--render]

About 30 s of simulated time at 1 kHz: collect (behaviour law + exploration), learn (batched OPFB over
the 3 Cartesian axes), apply (the learned interaction law), with the ABLF + RBFNN inner loop on the
perturbed MuJoCo Panda, a simulated human and an unknown environment (torch_hri.hri.double_loop).

Writes DIR/report.md with PNGs, DIR/result.json, DIR/config.yaml, TensorBoard logs under DIR/tb and
DIR/checkpoint.pt (the learned law and the NN weights; ``torch_hri.hri.double_loop.load_checkpoint``).
The outer loop's warnings are printed on stderr at the end (``warning: …``) and listed in report.md.
Exit status 0 when every axis's learned law converged and is reliable; 3 (``torch_hri.cli.EXIT_PARTIAL``)
when the run was written but an axis did not converge (it kept the behaviour law) or is not reliable
(``opfb.converged`` / ``opfb.reliable`` per axis in result.json); 1 on bad input (nothing written).
After the run, TensorBoard also gets the resolved config (text, and hparams with final metrics under
DIR/tb/hparams) and the report figures. ``--render`` also writes DIR/render/hri_demo.mp4 (H.264, from
the side, the human force as an arrow, the human's target as a sphere; torch_hri.experiments.render)
where an OpenGL context and imageio-ffmpeg exist, linked from the report and logged to TensorBoard.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Sequence

import torch
import yaml

from torch_hri.cli import EXIT_PARTIAL, experiment_parser, print_warnings
from torch_hri.config import config_from_args, to_dict
from torch_hri.hri.admittance import AXES, impedance_from_gain
from torch_hri.hri.double_loop import DoubleLoop, DoubleLoopResult, HRIDemoConfig, save_checkpoint
from torch_hri.hri.engine import ENGINES, default_engine, select_engine
from torch_hri.hri.human import HumanConfig, SimulatedHuman
from torch_hri.hri.replay import LAWS, replay_after_run, replay_summary
from torch_hri.hri.outer_learning import true_outer_model
from torch_hri.outer.windows import window_maps
from torch_hri.experiments.render import (  # noqa: F401  (GL_BACKENDS, read_video_info: re-exported)
    FORCE_SCALE, GL_BACKENDS, frame_indices, gif_from_video, read_video_info, render_replay)
from torch_hri.runs import check_run_dir, prepare_run_dir, provenance
from torch_hri.io import atomic_write_json, atomic_write_text
from torch_hri.resources import asset_path, config_path, resolve_asset, resolve_config, shipped_configs
from torch_hri.hri.identification import IDENTIFICATION_DEFINITIONS
from torch_hri.sim.force_estimate import FORCE_SENSOR_DEFINITIONS
from torch_hri.sim.sensing import COMMAND_METRIC_DEFINITIONS
from torch_hri.experiments.plotting import pyplot, save_figure

# ------------------------------------------------------------------------------------------ results


#: the config the demo runs without --config
DEFAULT_CONFIG = "configs/hri_demo.yaml"


#: the impedance parameters read off a gain (torch_hri.hri.admittance.Impedance), in the order of its fields
IMPEDANCE_KEYS = ("damping", "stiffness", "ff_s1", "ff_s2")


def impedance_std_err(L_cov: torch.Tensor, Phi_w: torch.Tensor, Psi_w: torch.Tensor,
                      L: torch.Tensor) -> dict[str, torch.Tensor]:
    """Standard errors (B,) of the learned impedance (damping, stiffness, ff_s1, ff_s2) by the delta method.

    The learned gain in state coordinates is K = L X with X = Φ_w Ψ_w⁺ (B, dw, n)
    (:func:`torch_hri.outer.metrics.recover_K`), linear in L, so its covariance is exact given that of L:
    Cov(vec K) = (I_m ⊗ Xᵀ) Cov(vec L) (I_m ⊗ X), with L_cov (B, m·dw, m·dw) the indirect method's
    delta-method covariance of vec(L) (row-major, :class:`~torch_hri.outer.indirect.IndirectResult`).
    The impedance p = g(K) of :func:`~torch_hri.hri.admittance.impedance_from_gain` is propagated with the
    autograd Jacobian J = ∂p/∂vec(K) (B, 4, m·n): Cov(p) = J Cov(vec K) Jᵀ, se = √diag. (g is linear today,
    J = −I on the first input's row; the Jacobian keeps this right if the read-out changes.)

    Args: L_cov (B, m·dw, m·dw); Phi_w (B, dw', n) and Psi_w (B, n, n) the true model's window maps
    (:func:`torch_hri.outer.windows.window_maps`); L (B, m, dw) the learned gain (the point of the Jacobian).
    Returns {key: (B,)} for :data:`IMPEDANCE_KEYS`; NaN where L_cov is NaN (no stabilising solution).
    """
    X = Phi_w @ torch.linalg.pinv(Psi_w)                                     # (B, dw, n)
    Bn, dw, n = X.shape
    m = L.shape[-2]
    Cv = L_cov.reshape(Bn, m, dw, m, dw)
    CK = torch.einsum("bidje,bda,bec->biajc", Cv, X, X).reshape(Bn, m * n, m * n)
    K = (L @ X).detach()

    def read(Kb: torch.Tensor) -> torch.Tensor:
        imp = impedance_from_gain(Kb.reshape(m, n))
        return torch.stack([getattr(imp, k).reshape(()) for k in IMPEDANCE_KEYS])

    J = torch.stack([torch.autograd.functional.jacobian(read, K[b].reshape(-1)) for b in range(Bn)])  # (B, 4, m·n)
    var = torch.diagonal(J @ CK @ J.transpose(-1, -2), dim1=-2, dim2=-1)
    se = torch.where(torch.isnan(var), var, var.clamp_min(0).sqrt())
    return {k: se[:, i] for i, k in enumerate(IMPEDANCE_KEYS)}


def learned_impedance_std_err(ll, cfg: HRIDemoConfig) -> dict[str, torch.Tensor] | None:
    """:func:`impedance_std_err` of a demo's learned law, or None where the method gives no covariance (VI/PI)."""
    L_cov = getattr(ll.result, "L_cov", None)
    if L_cov is None:
        return None
    model = true_outer_model(cfg, L_cov.dtype)
    maps = window_maps(model.A, model.B, model.C, cfg.outer.N)
    return impedance_std_err(L_cov, maps.Phi_w, maps.Psi_w, ll.result.L)


def bound_fractions(z1: torch.Tensor, k_a: torch.Tensor, k_b: torch.Tensor) -> torch.Tensor:
    """The joint errors as signed fractions of their eq. 39 bounds, (S, n): z1/k_b where z1 ≥ 0, z1/k_a where z1 < 0.

    Inside the barrier −k_a < z1 < k_b the fraction lies in (−1, 1); ±1 is the bound on that side.
    """
    return torch.where(z1 >= 0, z1 / k_b, z1 / k_a)


def bound_fraction_summary(logs: dict) -> dict:
    """The largest |bound fraction| of a run's logs: ``max`` (over samples and joints), its ``joint`` (1-based),
    ``side`` (``"k_b"``: toward q_max, ``"k_a"``: toward q_min), ``t_s``, and ``per_joint_max`` (n,)."""
    f = bound_fractions(logs["z1"], logs["k_a"], logs["k_b"]).to(torch.float64)
    a = f.abs()
    i = int(a.flatten().argmax())
    s, j = divmod(i, a.shape[-1])
    return {"max": float(a[s, j]), "joint": j + 1, "side": "k_b" if float(f[s, j]) >= 0 else "k_a",
            "t_s": float(logs["t"][s]), "per_joint_max": a.amax(0).tolist()}


def build_result(res: DoubleLoopResult, cfg: HRIDemoConfig, wall_s: float, robot: dict | None = None) -> dict:
    """The result.json payload of a run: summary, per-phase metrics, the learned vs model-based gain
    and impedance per axis (``K_rel_err``, ``impedance_rel_err``), OPFB solver numbers, timing, config;
    with ``--robot`` the ``robot`` record of :func:`robot_record` (``robot``; none for the default Panda).

    The honest flags per axis (the phase-2 assessment, :func:`torch_hri.outer.diagnostics.assess_result`):
    ``opfb.converged`` (the solver's own rule met, finite gain), ``opfb.reliable`` (converged and no check
    says the gain may be wrong), ``opfb.unreliable_reasons``; ``reliable`` at the top level is true when
    every axis is; ``warnings`` lists every line (``"axis x: …"``)."""
    out: dict = {"summary": {}, "phases": res.metrics["phases"]}
    ll = res.learned
    if ll is not None:
        r, met = ll.result, ll.metrics
        imp_l, imp_m = impedance_from_gain(met.K_rec), impedance_from_gain(ll.dare.K)
        out["impedance"] = {
            ax: {"learned": {k: float(getattr(imp_l, k)[a]) for k in ("damping", "stiffness", "ff_s1", "ff_s2")},
                 "model": {k: float(getattr(imp_m, k)[a]) for k in ("damping", "stiffness", "ff_s1", "ff_s2")}}
            for a, ax in enumerate(AXES)
        }
        # ±1 standard error of the learned impedance (delta method; None for VI/PI, which give no covariance)
        se = learned_impedance_std_err(ll, cfg)
        for a, ax in enumerate(AXES):
            out["impedance"][ax]["learned_std_err"] = (
                None if se is None else {k: _finite_or_none(se[k][a]) for k in IMPEDANCE_KEYS})
        out["K_learned"] = met.K_rec[:, 0].tolist()
        out["K_model"] = ll.dare.K[:, 0].tolist()
        out["K_rel_err"] = met.K_rel_err.tolist()
        out["impedance_rel_err"] = {
            "damping": ((imp_l.damping - imp_m.damping).abs() / imp_m.damping.abs()).tolist(),
            "stiffness": ((imp_l.stiffness - imp_m.stiffness).abs() / imp_m.stiffness.abs()).tolist(),
        }
        out["policy_rel_err"] = met.policy_rel_err.tolist()
        out["value_rel_err"] = met.value_rel_err.tolist()
        out["P_rel_err"] = met.P_rel_err.tolist()
        warnings, converged, reliable, reasons = [], [], [], []
        for a, ax in enumerate(AXES):
            v = ll.assessment[a]
            w = list(v.warnings)
            if not v.converged:  # DoubleLoop applies the learned law only where it converged with a finite gain
                w.append(f"axis {ax}: the solve did not converge; the behaviour law was kept on this axis")
            elif not v.reliable:
                w.append(f"axis {ax}: the learned law is not reliable ({', '.join(v.reasons)}); it converged, so "
                         f"the apply phase uses it all the same")
            warnings += w
            converged.append(v.converged)
            reliable.append(v.reliable)
            reasons.append(v.reasons)
        out["warnings"] = warnings
        out["reliable"] = all(reliable)
        out["opfb"] = {"method": r.method, "iterations": r.iterations.tolist(), "converged": converged,
                       "reliable": reliable, "unreliable_reasons": reasons, "rank": r.rank.tolist(),
                       "data_rank": r.data_rank.tolist(), "residual": r.residual.tolist(),
                       "gamma": ll.gamma, "h_s": cfg.outer.h, "N": cfg.outer.N, "windows_per_axis": ll.n_windows,
                       "subspace_rank": cfg.outer.subspace_rank, "solve_time_s": ll.solve_time_s}
    m = res.metrics
    out["summary"] = {
        "bounds_held": m["bounds_held"], "min_margin_rad": m["min_margin_rad"],
        "joint_limit_violations": m["joint_limit_violations"], "min_joint_limit_margin_rad": m["min_joint_limit_margin_rad"],
        "torque_saturation_fraction": m["torque_saturation_fraction"], "finite": m["finite"],
        "sim_time_s": res.timing["sim_s"], "loop_wall_s": res.timing["steps_s"], "run_time_s": wall_s,
        "realtime_factor": res.timing["sim_s"] / res.timing["steps_s"] if res.timing["steps_s"] > 0 else None,
        "step_us": res.timing["step_us"],
        # the no-contact bias calibration before the run (sensing.bias_calibration), not in sim_time_s
        "calibration_sim_s": res.timing.get("calibration_sim_s", 0.0),
    }
    out["max_abs_torque"] = m["max_abs_torque"]
    if all(k in res.logs for k in ("z1", "k_a", "k_b", "t")):
        out["bound_fraction"] = bound_fraction_summary(res.logs)
    out["sensing"] = {"enabled": cfg.sensing.enabled}
    out["force_sensor"] = m["force_sensor"]  # the raw measured force against F_true, collect phase
    if "model_identification" in m:  # identification.enabled: the nominal model fitted before the run
        mi = out["model_identification"] = m["model_identification"]
        if not mi["used"]:  # the run went on with the file's model: say so where a reader looks
            out.setdefault("warnings", []).append(
                f"identification: the identified model was not used ({mi['reason']}); the controller and the force "
                f"estimate ran on the model file's links")
    out["exploration_rms_N"] = m["exploration_rms_N"]
    out["exploration_peak_N"] = m.get("exploration_peak_N")
    if "command" in m:
        out["sensing"]["command"] = m["command"]
    out["definitions"] = {
        "impedance": "u = -K xi on xi = [xdot, x, s1, s2]; damping = -K[0] (N s/m), stiffness = -K[1] (N/m), "
                     "ff_s1 = -K[2], ff_s2 = -K[3]; learned K recovered from the learned Pbar (docs/paper_notes.md §1.6)",
        "K_model": "discounted DARE on the true per-axis model (admittance + environment + human), "
                   "torch_hri.hri.double_loop.true_outer_model",
        "min_margin_rad": "min over samples and joints of min(z1 + k_a, k_b - z1), eq. 39 bounds",
        "impedance.learned_std_err": "one standard error of each learned impedance parameter, delta method: the "
                                     "indirect method's covariance of the gain L (sandwich, through the DARE) mapped "
                                     "to K = L Phi_w Psi_w^+ (the true model's window maps, as for K_learned) and "
                                     "through the autograd Jacobian of impedance_from_gain; null for vi/pi",
        "bound_fraction": "z1/k_b where z1 >= 0, z1/k_a where z1 < 0 (inside the barrier: |fraction| < 1); max of "
                          "|fraction| over the logged samples and joints, its joint (1-based), side and time",
        "joint_error": "z1 = q - q_r (rad); tcp_tracking_error: |x - x_r| (m)",
        "summary.loop_wall_s": "wall time of the 1 kHz loop's steps, first to last, without setup, the phase-2 solve, "
                               "the replays, plots or the report (s)",
        "summary.realtime_factor": "sim_time_s / loop_wall_s (> 1: faster than real time)",
        "summary.step_us": "p50 and p99 over the steps of the wall time of one whole 1 ms step (us)",
        "force_sensor": FORCE_SENSOR_DEFINITIONS,
        "model_identification": IDENTIFICATION_DEFINITIONS,
        "exploration_rms_N": "per axis [x, y, z], rms over the collect phase of the exploration force e_k added to "
                             "the behaviour law (N)",
        "exploration_peak_N": "per axis [x, y, z], max |e_k| over the collect phase (N): what a person feels at most",
        "sensing.command": {**COMMAND_METRIC_DEFINITIONS,
                            "max_applied_torque_rate": "per joint max over samples of |tau_k - tau_(k-1)| / dt of "
                                                       "the torque applied to the plant, after the command path (N m/s)"},
    }
    if robot is not None:
        out["robot"] = robot
        out["definitions"]["robot"] = ROBOT_DEFINITION
    out["config"] = to_dict(cfg)
    return out


#: result.json's ``definitions`` entry of the ``robot`` record (demo --robot)
ROBOT_DEFINITION = ("the arm of --robot (torch_hri.robots.arm_spec): arm_joints the hinge chain world -> TCP the "
                    "controllers drive (q has one entry each), held_joints (held_modes) every other joint, held at "
                    "home in the plant (a gripper's), continuous_joints the arm joints without a range (constant "
                    "barrier bound inner.continuous_bound), replaced_servos the arm actuators the plant drives as "
                    "torque motors, torque_limit per arm joint (N m; torque_limit_source); inner_gains: 'config' or "
                    "'derived' (torch_hri.inner.defaults) per key, derived_defaults the derived values")

#: the inner-loop keys ``demo --robot`` derives for an arm other than the shipped Panda unless the user sets them
ROBOT_DERIVED_KEYS = ("k_i", "K2")


def user_set_inner_keys(config: str | Path, overrides: Sequence[str]) -> set[str]:
    """The ``inner.*`` keys of :data:`ROBOT_DERIVED_KEYS` the user set: with ``--set inner.KEY=...``, or in
    their own ``--config`` file (a shipped config's values are the Panda's, not the user's)."""
    out = {k.split("=", 1)[0].strip()[len("inner."):] for k in overrides if k.split("=", 1)[0].strip().startswith("inner.")}
    path = Path(resolve_config(config)).resolve()
    shipped = path.name in shipped_configs() and path == config_path(path.name).resolve()
    if not shipped and path.is_file():
        inner = (yaml.safe_load(path.read_text()) or {}).get("inner") or {}
        if isinstance(inner, dict):
            out |= set(inner)
    return {k for k in out if k in ROBOT_DERIVED_KEYS}


def is_shipped_panda(path: str | Path) -> bool:
    """Whether ``path`` is the shipped ``assets/panda.xml`` (whose inner gains the configs are tuned for)."""
    return Path(resolve_asset(path)).resolve() == asset_path("panda.xml").resolve()


def robot_inner_config(cfg: HRIDemoConfig, robot: str | Path, config: str | Path,
                       overrides: Sequence[str] = ()) -> HRIDemoConfig:
    """``cfg`` for ``demo --robot ROBOT``: the configs' inner gains (``inner.k_i``, ``inner.K2``) are tuned for the
    shipped Panda, so on any other arm, with 7 joints or not, they are set to null (derived from its model,
    :func:`torch_hri.hri.builders.inner_gains`, as in configs/hri_demo_ur5e.yaml) unless the user set them
    (:func:`user_set_inner_keys`: ``--set``, their own ``--config``). The shipped Panda file keeps them. In place."""
    if is_shipped_panda(robot):
        return cfg
    mine = user_set_inner_keys(config, overrides)
    for key in ROBOT_DERIVED_KEYS:
        if key not in mine:
            setattr(cfg.inner, key, None)
    return cfg


def robot_record(arm, path: str | Path, cfg: HRIDemoConfig, no_meshes: bool, dt: float) -> dict:
    """result.json's ``robot`` record of ``demo --robot``: the file, the arm's joints (arm, held with their
    modes, continuous), the replaced servos, the torque limits, and which inner gains were derived (values;
    with ``stability``, their check on the arm's own linearised loop, :func:`torch_hri.hri.builders.inner_gains_checked`)."""
    from torch_hri.hri.builders import inner_continuous_bound, inner_gains_checked

    spec = arm.spec
    k_i, K2, stability = inner_gains_checked(cfg, arm, dt)
    cb = inner_continuous_bound(cfg, arm)
    derived: dict = {}
    for key, v in (("k_i", k_i), ("K2", K2)):
        if getattr(cfg.inner, key) is None:
            derived[f"inner.{key}"] = [float(f"{x:.6g}") for x in v]
    if derived:  # the derived gains' check on the arm's own linearised loop (torch_hri.inner.stability)
        derived["stability"] = stability
    if cb is not None and cfg.inner.continuous_bound is None:
        derived["inner.continuous_bound"] = float(f"{cb:.6g}")
    return {"model": str(path), "class": type(arm).__name__, "n_dof": arm.n_dof, "tcp": arm.site,
            "arm_joints": list(spec.arm_joints), "held_joints": list(spec.held_joints),
            "held_modes": list(spec.held_modes), "continuous_joints": list(spec.continuous_joints),
            "continuous_bound": cb, "replaced_servos": list(spec.replaced_servos),
            "torque_limit": arm.torque_limit.tolist(), "torque_limit_source": spec.torque_limit_source,
            "home_source": spec.home_source, "no_meshes": bool(no_meshes),
            "inner_gains": {key: "derived" if getattr(cfg.inner, key) is None else "config" for key in ("k_i", "K2")},
            "derived_defaults": derived}


def _finite_or_none(v) -> float | None:
    """A tensor/float as a JSON number, or None when it is not finite (JSON has no NaN)."""
    v = float(v)
    return v if v == v and abs(v) != float("inf") else None


def summary_table(result: dict) -> str:
    """A markdown table of the learned vs optimal damping / stiffness per axis and the bounds summary."""
    rows = []
    if "impedance" in result:
        rows += ["| axis | damping learned | damping model | stiffness learned | stiffness model | ‖K−K*‖/‖K*‖ | converged "
                 "| reliable |", "|---|---|---|---|---|---|---|---|"]
        rel = result["opfb"].get("reliable", [None] * len(AXES))
        for a, ax in enumerate(AXES):
            i = result["impedance"][ax]
            rows.append(f"| {ax} | {i['learned']['damping']:.3f} | {i['model']['damping']:.3f} | "
                        f"{i['learned']['stiffness']:.3f} | {i['model']['stiffness']:.3f} | "
                        f"{result['K_rel_err'][a]:.3g} | {result['opfb']['converged'][a]} | "
                        f"{rel[a] if rel[a] is not False else '**False**'} |")
        rows.append("")
    rows += ["| phase | mean abs joint error [rad] | max abs joint error [rad] | TCP error rms [m] | force rms x/y/z [N] | stage cost x/y/z |",
             "|---|---|---|---|---|---|"]
    for name, p in result["phases"].items():
        cost = "/".join(f"{c:.3g}" for c in p["stage_cost_mean"]) if p["stage_cost_mean"] else "-"
        rows.append(f"| {name} | {p['joint_error_mean_abs_rad']:.2e} | {p['joint_error_max_abs_rad']:.2e} | "
                    f"{p['tcp_tracking_error_rms_m']:.2e} | {'/'.join(f'{f:.2f}' for f in p['force_rms_N'])} | {cost} |")
    s = result["summary"]
    rows += ["", f"bounds held: {s['bounds_held']}, min margin {s['min_margin_rad']:.4f} rad, joint-limit violations "
             f"{s['joint_limit_violations']}, torque saturation {s['torque_saturation_fraction']:.4f}, "
             f"{s['sim_time_s']:.1f} s simulated in {s['run_time_s']:.1f} s wall"]
    if s.get("realtime_factor"):
        rows[-1] += (f"; the 1 kHz loop {s['loop_wall_s']:.1f} s, {s['realtime_factor']:.2f}× real time, step p50 "
                     f"{s['step_us']['p50']:.0f} µs, p99 {s['step_us']['p99']:.0f} µs")
    return "\n".join(rows)


# ------------------------------------------------------------------------------------------ plots


def _save(fig, path: Path, rect: tuple[float, float, float, float] | None = None) -> str:
    return save_figure(fig, path, dpi=100, rect=rect)


def _shade(ax, t, phase):
    colours = {0: "#fde0c5", 1: "#d9e8f5", 2: "#ddf1da"}
    for i in range(3):
        m = (phase == i).numpy()
        if m.any():
            ax.axvspan(float(t[m].min()), float(t[m].max()), color=colours[i], alpha=0.6, lw=0)


def _bound_fraction_figure(plt, out: Path, L: dict) -> str:
    """joint_errors_bounds.png: per joint, |z1|/k_b (z1 ≥ 0) and |z1|/k_a (z1 < 0) on a log axis up to the bound (1).

    The errors of a benign run are ~1e-5 of bounds 1.3–3 rad wide: on a linear axis with the bounds they are a flat
    line at 0. On the log axis the motion is visible and the distance to the bound reads off in decades; the
    band above 1 (red) is outside the barrier. The last panel is the smallest margin min(z1 + k_a, k_b − z1) [rad].
    """
    t = L["t"]
    f = bound_fractions(L["z1"], L["k_a"], L["k_b"]).to(torch.float64)
    a = f.abs()
    n = f.shape[-1]
    pos = a[a > 0]
    # the axis starts a decade below the 1st percentile: the motion fills the panel, the dips at sign changes
    # (|z1| → 0 on a log axis) are cut instead of stretching it over ten decades
    lo = 10.0 ** math.floor(math.log10(float(torch.quantile(pos, 0.01))) - 1) if pos.numel() else 1e-12
    peak = bound_fraction_summary(L)
    fig, axs = plt.subplots(n + 1, 1, figsize=(9, 1.45 * (n + 1) + 0.8), sharex=True)
    for j in range(n):
        ax = axs[j]
        if "phase" in L:
            _shade(ax, t, L["phase"])
        up, down = f[:, j] >= 0, f[:, j] < 0
        nan = torch.full_like(a[:, j], float("nan"))
        # NaN where the other side holds: each side is its own broken line, never joined across the sign change
        ax.semilogy(t, torch.where(up, a[:, j], nan).clamp_min(lo), lw=0.7, color="tab:blue",
                    label="z1/k_b (z1 ≥ 0, toward q_max)")
        ax.semilogy(t, torch.where(down, a[:, j], nan).clamp_min(lo), lw=0.7, color="tab:orange",
                    label="|z1|/k_a (z1 < 0, toward q_min)")
        ax.axhspan(1.0, 3.0, color="tab:red", alpha=0.15, lw=0)
        ax.axhline(1.0, color="tab:red", lw=0.9, ls="--", label="bound (±1)")
        ax.set_ylim(lo, 3.0)
        ax.set_ylabel(f"j{j + 1}")
        ax.text(0.99, 0.08, f"max {float(a[:, j].max()):.2g}", transform=ax.transAxes, ha="right", va="bottom",
                fontsize=7, bbox=dict(fc="white", ec="none", alpha=0.7, pad=1))
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=3, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.965), frameon=False)
    axs[n].plot(t, L["margin"], lw=0.8, color="k")
    axs[n].set_ylabel("min margin\n[rad]")
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(f"Joint errors as fractions of their eq. 39 bounds (log scale; the bound is 1). Largest: "
                 f"{peak['max']:.2g} (joint {peak['joint']}, {peak['side']} side, t = {peak['t_s']:.2f} s)",
                 fontsize=10)
    fig.supylabel("|z1| / bound on its side", fontsize=9)
    return _save(fig, out / "joint_errors_bounds.png", rect=(0, 0, 1, 0.955))  # room for the legend under the title


def _impedance_figure(plt, out: Path, res: DoubleLoopResult, cfg: HRIDemoConfig) -> str:
    """impedance_learned_vs_model.png: learned (±1 standard error, delta method) vs DARE-optimal, per parameter, axis.

    Points with error bars, not bars from zero: the axis is zoomed on the values, so the distance between the
    learned value and the optimum reads off against the error bar (a bar from zero hides a 5 % difference).
    """
    imp_l, imp_m = impedance_from_gain(res.learned.metrics.K_rec), impedance_from_gain(res.learned.dare.K)
    se = learned_impedance_std_err(res.learned, cfg)
    fig, axs = plt.subplots(1, 4, figsize=(13, 3.4))
    xs = torch.arange(len(AXES), dtype=torch.float64)
    for ax, key, unit in zip(axs, IMPEDANCE_KEYS, ("N·s/m", "N/m", "N", "N")):
        lv, mv = getattr(imp_l, key).tolist(), getattr(imp_m, key).tolist()
        err = None if se is None else [v if v == v else 0.0 for v in se[key].tolist()]
        ax.errorbar((xs - 0.1).tolist(), lv, yerr=err, fmt="o", color="tab:blue", ms=6, capsize=5, lw=1.4,
                    label="learned (OPFB)" + ("" if se is None else " ± 1 standard error"))
        ax.plot((xs + 0.1).tolist(), mv, "D", color="tab:orange", ms=6, label="optimum (DARE on the true model)")
        ax.set_xticks(xs.tolist(), list(AXES))
        ax.set_xlim(-0.5, len(AXES) - 0.5)
        ax.margins(y=0.15)
        ax.grid(axis="y", lw=0.4, alpha=0.6)
        ax.set_title(f"{key} [{unit}]", fontsize=10)
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=2, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.92), frameon=False)
    what = ("error bars: delta method on the indirect identification's covariance" if se is not None
            else f"no error bars: outer.method = {res.learned.result.method} gives no covariance")
    fig.suptitle(f"Learned impedance vs the model-based optimum per axis ({what})", fontsize=10)
    return _save(fig, out / "impedance_learned_vs_model.png", rect=(0, 0, 1, 0.86))


def make_plots(out: Path, res: DoubleLoopResult, cfg: HRIDemoConfig) -> list[str]:
    """Write the report figures (Fig. 16 analogue, TCP positions, joint errors as fractions of their bounds,
    torques, OPFB convergence, impedance with standard errors) as PNGs under ``out``; returns their file names.
    ``cfg`` is the run's config (its true outer model maps the gain's covariance to the impedance)."""
    plt = pyplot()

    L = res.logs
    t, ph = L["t"], L["phase"]
    files = []
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for a, ax in enumerate(axs):
        _shade(ax, t, ph)
        ax.plot(t, L["F"][:, a], lw=0.7, color="k")
        ax.set_ylabel(f"F_{AXES[a]} [N]")
    axs[0].set_title("Interaction force by phase (Fig. 16): collect | learn | apply")
    axs[-1].set_xlabel("t [s]")
    files.append(_save(fig, out / "fig16_interaction_force.png"))

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for a, ax in enumerate(axs):
        _shade(ax, t, ph)
        ax.plot(t, 1e3 * L["x"][:, a], lw=0.8, label="x (TCP)")
        ax.plot(t, 1e3 * L["x_r"][:, a], "--", lw=0.8, label="x_r")
        ax.plot(t, 1e3 * L["x_d"][:, a], ":", lw=0.8, label="x_d (human)")
        ax.plot(t, 1e3 * L["x_e"][:, a], "-.", lw=0.6, label="x_e (environment)")
        ax.set_ylabel(f"{AXES[a]} [mm]")
    axs[0].legend(ncol=4, fontsize=7)
    axs[-1].set_xlabel("t [s]")
    files.append(_save(fig, out / "tcp_positions.png"))

    if res.learned is not None:
        files.append(_impedance_figure(plt, out, res, cfg))
        hist = res.learned.result.history
        if hist and hist["dP"]:
            fig, ax = plt.subplots(figsize=(6, 3.5))
            dP = torch.stack(hist["dP"])
            for a in range(3):
                ax.semilogy(dP[:, a].clamp_min(1e-16), label=AXES[a])
            ax.set_xlabel("iteration"), ax.set_ylabel("‖P̄^{j+1} − P̄^j‖_F"), ax.legend()
            ax.set_title(f"OPFB {res.learned.result.method.upper()} convergence")
            files.append(_save(fig, out / "opfb_convergence.png"))

    n = L["z1"].shape[-1]
    files.append(_bound_fraction_figure(plt, out, L))

    fig, axs = plt.subplots(n, 1, figsize=(9, 11), sharex=True)
    for j in range(n):
        axs[j].plot(t, 1e3 * L["z1"][:, j], lw=0.7)
        axs[j].set_ylabel(f"z1,{j + 1} [mrad]")
    axs[-1].set_xlabel("t [s]")
    fig.suptitle("Joint tracking errors (zoom)")
    files.append(_save(fig, out / "joint_errors_zoom.png"))

    fig, axs = plt.subplots(n, 1, figsize=(9, 11), sharex=True)
    for j in range(n):
        _shade(axs[j], t, ph)
        axs[j].plot(t, L["tau"][:, j], lw=0.7)
        axs[j].set_ylabel(f"τ{j + 1} [N·m]")
    axs[-1].set_xlabel("t [s]")
    fig.suptitle("Joint torques (saturated at the joint torque limits)")
    files.append(_save(fig, out / "torques.png"))
    return files


def write_report(out: Path, result: dict, figures: list[str], extra: list[str]) -> None:
    """Write ``out/report.md``: the summary table, the OPFB line, the warnings (a ``## Warnings`` section, one
    bullet each, or "none"), ``extra`` lines (the render status) and the figures."""
    lines = ["# Double-loop pHRI demo on the simulated Panda", "",
             "Phases as in Fig. 16: collect (behaviour law + exploration), learn (batched OPFB over x, y, z), "
             "apply (learned interaction law). See docs/hri_demo.md for what each part does.", "",
             summary_table(result), ""]
    if "opfb" in result:
        o = result["opfb"]
        lines += [f"OPFB: method {o['method']}, γ = {o['gamma']:.5f} at h = {o['h_s']} s, N = {o['N']}, "
                  f"{o['windows_per_axis']} windows per axis, iterations {o['iterations']}, rank {o['rank']}, "
                  f"solve {o['solve_time_s']:.2f} s", ""]
    if "warnings" in result:
        ws = result["warnings"]
        lines += ["## Warnings", ""]
        if result.get("reliable") is False:
            bad = [ax for ax, ok in zip(AXES, result["opfb"]["reliable"]) if not ok]
            lines += [f"**The learned law is not reliable on axis {', '.join(bad)}** (result.json: `opfb.reliable`, "
                      f"`opfb.unreliable_reasons`); the command exited with status {EXIT_PARTIAL}.", ""]
        lines += [f"- {' '.join(str(w).split())}" for w in ws] if ws else ["none"]
        lines += [""]
    mi = result.get("model_identification")
    if mi is not None:
        norm = lambda v: math.sqrt(sum(x * x for x in v))  # noqa: E731
        ratio = norm(mi["torque_rms_identified_Nm"]) / max(norm(mi["torque_rms_file_Nm"]), 1e-12)
        lines += ["## Nominal model", "",
                  (f"Identified from {mi['duration_s']:g} s of joint excitation with nothing touching, before the run: "
                   f"held-out joint-torque error {ratio:.2f}× the model file's; " +
                   ("the controller and the force estimate use it." if mi["used"] else
                    f"**not used** ({mi['reason']}): they use the model file's.")
                   + " (result.json: `model_identification`; docs/sensing.md)"), ""]
    lines += extra
    if figures:  # each figure with its one-line caption under it (figure_captions)
        caps = figure_captions(result)
        lines += ["## Figures", ""]
        for f in figures:
            lines += [f"![{f}]({f})", "", f"*`{f}`*" + (f": {caps[f]}" if f in caps else ""), ""]
    atomic_write_text("\n".join(lines), out / "report.md")


def figure_captions(result: dict) -> dict[str, str]:
    """One-line captions of the report figures, keyed by file name, stating what a reader should see there (with the
    run's own numbers from ``result``, the result.json payload); a figure without an entry is listed bare."""
    caps: dict[str, str] = {}
    ph = result.get("phases", {})
    s = result.get("summary", {})
    if "collect" in ph and "apply" in ph:
        fc, fa = ph["collect"]["force_rms_N"], ph["apply"]["force_rms_N"]
        caps["fig16_interaction_force.png"] = (
            "measured force per axis, phases shaded (collect orange, learn blue, apply green); it jumps at each new "
            f"episode's target; rms x/y/z {'/'.join(f'{v:.2f}' for v in fc)} N in collect (with the exploration), "
            f"{'/'.join(f'{v:.2f}' for v in fa)} N in apply.")
        caps["tcp_positions.png"] = (
            "the TCP x lies on the virtual reference x_r (apply-phase rms error "
            f"{ph['apply']['tcp_tracking_error_rms_m']:.1e} m) and is pulled toward the human's target x_d "
            "against the environment's rest position x_e; targets change every episode.")
    if "impedance" in result:
        imp = result["impedance"]
        has_se = all(imp[ax].get("learned_std_err") for ax in AXES)
        parts = []
        for key in ("damping", "stiffness"):
            vals = []
            for ax in AXES:
                lv, mv = imp[ax]["learned"][key], imp[ax]["model"][key]
                se = (imp[ax].get("learned_std_err") or {}).get(key)
                vals.append(f"{lv:.4g}" + (f" ± {se:.2g}" if se is not None else "") + f" vs {mv:.4g}")
            parts.append(f"{key} x/y/z {'; '.join(vals)}")
        tail = ""
        if has_se:
            z = [abs(imp[ax]["learned"][k] - imp[ax]["model"][k]) / imp[ax]["learned_std_err"][k]
                 for ax in AXES for k in ("damping", "stiffness")
                 if imp[ax]["learned_std_err"].get(k)]
            if z:
                tail = (f"; the optimum lies within {max(z):.1f} standard errors of the learned value on every axis "
                        f"(damping and stiffness)")
                if max(z) > 2:  # the standard error is a sampling error: a bias (model error) is not in it
                    tail += (", more than sampling error explains: the standard errors do not cover the model error "
                             "(the inner loop's lag is not in the 4-state outer model)")
        caps["impedance_learned_vs_model.png"] = (
            "learned impedance (blue points" + (", ±1 standard error by the delta method" if has_se else
                                                ", no error bars: this method gives no covariance") +
            ") beside the DARE optimum (orange diamonds): " + ", ".join(parts) + tail + ".")
    if "opfb" in result:
        o = result["opfb"]
        its = "/".join(str(i) for i in o["iterations"])
        caps["opfb_convergence.png"] = (f"‖ΔP̄‖ per iteration and axis: {its} "
                                        f"iterations (x/y/z), converged {'/'.join(str(c) for c in o['converged'])}.")
    bf = result.get("bound_fraction")
    if bf is not None:
        caps["joint_errors_bounds.png"] = (
            f"joint errors as fractions of their eq. 39 bounds on a log scale (1 = the bound): the largest is "
            f"{bf['max']:.2g} (joint {bf['joint']}, {bf['side']} side, t = {bf['t_s']:.2f} s), so the barrier "
            + ("never comes near acting in this run" if bf["max"] < 0.1 else "is approached") +
            f"; smallest margin {s.get('min_margin_rad', float('nan')):.3f} rad.")
    if ph:
        worst = max(p["joint_error_max_abs_rad"] for p in ph.values())
        caps["joint_errors_zoom.png"] = f"z1 = q − q_r per joint in mrad: the largest |z1| is {worst:.2e} rad."
    if "max_abs_torque" in result and "torque_saturation_fraction" in s:
        caps["torques.png"] = (f"joint torques per phase; {100 * s['torque_saturation_fraction']:.2f} % of the samples "
                               f"saturate at the joint limits (87/12 N·m).")
    if "cost_initial" in result and "cost_learned" in result:
        ratio = "/".join(f"{cl / ci:.2f}" for ci, cl in zip(result["cost_initial"], result["cost_learned"]))
        caps["replay_interaction_force.png"] = (
            "measured force on the same held-out episodes under the initial, learned and optimal laws; learned / "
            f"initial discounted cost x/y/z = {ratio}.")
    return caps


# ------------------------------------------------------------------------------------------ render

PHASE_NAMES = ("collect", "learn", "apply")
VIDEO = "render/hri_demo.mp4"  # relative to the run directory
TB_VIDEO_FPS, TB_VIDEO_WIDTH = 10, 240  # the replay's animated GIF in TensorBoard (Images tab)


def human_force(logs: dict, cfg: HRIDemoConfig) -> torch.Tensor:
    """The human's (noise-free) force on the TCP at each logged sample, from x, ẋ and x_d (ẋ_d = F1 x_d)."""
    hu = cfg.human
    human = SimulatedHuman(HumanConfig(stiffness=hu.stiffness, damping=hu.damping, noise_std=0.0,
                                       max_force=hu.max_force))
    x_d = logs["x_d"].to(torch.float64)
    return human.force(logs["x"].to(torch.float64), logs["xd"].to(torch.float64), x_d, cfg.outer.F1 * x_d)[0]


def render(out: Path, res: DoubleLoopResult, cfg: HRIDemoConfig) -> str:
    """Replay the run offscreen into DIR/render/hri_demo.mp4 (torch_hri.experiments.render); one status line.

    The side camera shows the Panda, the human force as an orange arrow at the TCP (FORCE_SCALE m per N)
    and the human's target x_d as a translucent green sphere. Logs without t / x / xd / x_d render the robot alone.
    """
    L = res.logs
    q = L["q"].to(torch.float64)
    dt_log = cfg.output.log_every * 1e-3
    t = L["t"].to(torch.float64) if "t" in L else torch.arange(len(q), dtype=torch.float64) * dt_log
    idx = torch.from_numpy(frame_indices(t.numpy(), cfg.output.render_fps))
    force = target = None
    if all(k in L for k in ("x", "xd", "x_d")):
        force = human_force(L, cfg)[idx].numpy()
        # x and x_d are both measured from the home TCP: the target sits at x_d - x from the TCP
        target = (L["x_d"][idx] - L["x"][idx]).to(torch.float64).numpy()
    ph = L["phase"][idx].tolist() if "phase" in L else None
    labels = []
    for j, i in enumerate(idx.tolist()):
        s = f"t = {float(t[i]):5.2f} s"
        if ph is not None:
            s += f"   {PHASE_NAMES[int(ph[j])]}"
        if force is not None:
            s += f"   |F_h| = {float((force[j] ** 2).sum() ** 0.5):4.1f} N"
        labels.append(s)
    return render_replay(out / VIDEO, q[idx].numpy(), fps=cfg.output.render_fps, width=cfg.output.render_width,
                         height=cfg.output.render_height, force=force, target_from_tcp=target, labels=labels)


# ------------------------------------------------------------------------------------------ tensorboard


def flat_scalars(d: dict, prefix: str = "") -> dict:
    """Nested config dict -> {"outer.gamma": 0.3, ...} with its bool/int/float/str leaves (lists, None left out)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat_scalars(v, key + "."))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
    return out


def final_metrics(result: dict) -> dict:
    """A few end-of-run numbers of result.json for the hparams dashboard (tags ``hparam/...``)."""
    m = {}
    for a, ax in enumerate(AXES):
        if "K_rel_err" in result:
            m[f"hparam/K_rel_err_{ax}"] = result["K_rel_err"][a]
        for key in ("damping", "stiffness"):
            if "impedance_rel_err" in result:
                m[f"hparam/{key}_rel_err_{ax}"] = result["impedance_rel_err"][key][a]
    s = result["summary"]
    m["hparam/min_margin_rad"] = s["min_margin_rad"]
    m["hparam/torque_saturation_fraction"] = s["torque_saturation_fraction"]
    for name, p in result["phases"].items():
        m[f"hparam/tcp_tracking_error_rms_m_{name}"] = p["tcp_tracking_error_rms_m"]
    return {k: float(v) for k, v in m.items() if v is not None}


def log_run_summary(writer, out: Path, cfg: HRIDemoConfig, result: dict, figures: list[str],
                    video: Path | None) -> None:
    """After the run: the config (text + hparams in DIR/tb/hparams), the report figures and the replay."""
    import numpy as np
    from PIL import Image

    text = yaml.safe_dump(to_dict(cfg), sort_keys=False)
    writer.add_text("config", "```yaml\n" + text + "```")
    writer.add_hparams(flat_scalars(to_dict(cfg)), final_metrics(result), run_name="hparams")
    for f in figures:
        with Image.open(out / f) as im:
            writer.add_image(f"figures/{Path(f).stem}", np.asarray(im.convert("RGB")), dataformats="HWC")
    if video is not None:
        # what SummaryWriter.add_video writes (an animated GIF as an image summary), without moviepy
        from tensorboard.compat.proto.summary_pb2 import Summary

        gif, w, h = gif_from_video(video, fps=TB_VIDEO_FPS, width=TB_VIDEO_WIDTH)
        img = Summary.Image(height=h, width=w, colorspace=3, encoded_image_string=gif)
        writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag="render/replay", image=img)]), 0)
    writer.flush()


# ------------------------------------------------------------------------------------------ replays


#: result.json's ``definitions`` entry of the replay costs (docs/hri_demo.md "Does learning pay off?")
REPLAY_DEFINITION = ("cost_initial / cost_learned / cost_optimal [x, y, z]: sum over the replayed held-out episodes of "
                     "sum_k gamma^k (y_k' Q y_k + R u_k^2), k the outer sample from each episode's start (the discount "
                     "restarts per episode), Q, R, gamma the outer loop's; the same episodes s(0) and noise under the "
                     "collect phase's behaviour law, the apply phase's law and u = -K_model xi (torch_hri.hri.replay)")
REPLAY_STYLE = {"initial": ("tab:grey", "-", "initial (behaviour law)"), "learned": ("tab:blue", "-", "learned"),
                "optimal": ("k", "--", "optimal (DARE on the true model)")}


def make_replay_plot(out: Path, rep: dict) -> str:
    """The Fig. 16 analogue of the replays: the measured force per axis of the held-out episodes under the
    initial, learned and optimal laws, on one time axis (episode starts dotted); returns the file name."""
    plt = pyplot()
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for name in LAWS:
        L = rep["replays"][name].result.logs
        c, ls, label = REPLAY_STYLE[name]
        for a, ax in enumerate(axs):
            ax.plot(L["t"], L["F"][:, a], ls, color=c, lw=0.7, label=label)
    for a, ax in enumerate(axs):
        for e in range(1, rep["plan"]["episodes"]):
            ax.axvline(e * rep["plan"]["segment_s"], color="0.6", lw=0.6, ls=":")
        costs = " / ".join(f"{float(rep['replays'][n].cost[a]):.3g}" for n in LAWS)
        ax.set_ylabel(f"F_{AXES[a]} [N]")
        ax.set_title(f"{AXES[a]}: discounted cost initial / learned / optimal = {costs}", fontsize=8)
    axs[0].legend(ncol=3, fontsize=7)
    axs[-1].set_xlabel("t [s] (replay)")
    fig.suptitle("Held-out episodes replayed under the three laws (same targets, environment and noise)")
    return _save(fig, out / "replay_interaction_force.png")


def replay_lines(result: dict) -> list[str]:
    """report.md lines of the replay costs (none when the run did not replay)."""
    if "cost_initial" not in result:
        return []
    r = result["replay"]
    lines = ["## Does learning pay off? (held-out replays)", "",
             f"{r['episodes']} held-out episode(s) of {r['samples_per_episode']} outer samples, the same s(0) and noise "
             f"under each law; discounted cost Σ γ^k (yᵀQy + R u²), γ = {r['gamma']:.5f}, restarting per episode.", "",
             "| axis | cost initial | cost learned | cost optimal | learned / initial |", "|---|---|---|---|---|"]
    for a, ax in enumerate(AXES):
        ci, cl, co = (result[f"cost_{n}"][a] for n in LAWS)
        lines.append(f"| {ax} | {ci:.4g} | {cl:.4g} | {co:.4g} | {cl / ci:.3f} |")
    return lines + [""]


# ------------------------------------------------------------------------------------------ main


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``torch-hri demo`` / ``python -m eval.hri_demo``: run the demo and write its outputs; returns 0, or
    :data:`~torch_hri.cli.EXIT_PARTIAL` when an axis's learned law did not converge or is not reliable."""
    parser = experiment_parser(prog or "python -m eval.hri_demo", __doc__, default_config=DEFAULT_CONFIG, config=HRIDemoConfig)
    parser.add_argument("--render", action="store_true",
                        help="also write DIR/render/hri_demo.mp4 with MuJoCo's offscreen renderer")
    parser.add_argument("--robot", default=None,
                        help="MJCF file of another arm, as its maker ships it (torch_hri.robots.SerialArm: a "
                             "gripper's joints held, continuous joints with the constant bound "
                             "inner.continuous_bound); its inner.k_i / inner.K2 are derived from the model unless "
                             "--set or your own --config sets them (assets/panda.xml keeps the config's); default "
                             "the Panda")
    parser.add_argument("--tcp", default=None, help="TCP site of --robot (default: 'tcp', else 'attachment_site')")
    parser.add_argument("--no-meshes", action="store_true",
                        help="with --robot: compile the arm's file without its mesh geoms (missing visual meshes "
                             "are dropped with a warning anyway)")
    parser.add_argument("--engine", choices=ENGINES, default=default_engine(),
                        help="what steps the 1 kHz loop: 'compiled' (torch.compile of the whole step, checked against "
                             "eager over the first 100 ms; the Panda only, other arms run eager with a note) or "
                             "'eager' (default: $TORCH_HRI_ENGINE, else compiled)")
    parser.add_argument("--viewer", action="store_true",
                        help="run live in MuJoCo's viewer, paced to real time: Ctrl + right-drag on the robot is the "
                             "human (human.scripted=true adds the scripted one); N starts a new cycle, Esc quits; "
                             "needs a display (headless: xvfb-run -a)")
    parser.add_argument("--record", default=None, metavar="FILE",
                        help="with --viewer: save the session (the person's held anchor per step, the switch steps, "
                             "the config) as JSON for --replay")
    parser.add_argument("--replay", default=None, metavar="FILE",
                        help="rerun a --record'ed viewer session in batch mode (its config and engine; no viewer)")
    args = parser.parse_args(argv)
    record = None
    if args.replay is not None:
        if args.viewer or args.record:
            raise ValueError("--replay: reruns a recorded session without a viewer; drop --viewer / --record")
        if args.overrides or args.config != DEFAULT_CONFIG:
            raise ValueError("--replay: the session's config comes from its record; drop --config / --set")
        if args.robot is not None:
            raise ValueError("--replay: a record holds the Panda's sessions only (it does not carry an arm file); "
                             "drop --robot")
        from torch_hri.config import from_dict
        from torch_hri.hri.live import load_record

        record = load_record(args.replay)
        cfg = from_dict(HRIDemoConfig, record.config)
        if record.engine not in ENGINES:
            raise ValueError(f"--replay: '{args.replay}' key 'engine': expected one of {', '.join(ENGINES)}, got "
                             f"{record.engine!r}")
        args.engine = record.engine  # the record's engine: the same numbers to the last bit
    else:
        cfg = config_from_args(HRIDemoConfig, args)
    if args.record is not None and not args.viewer:
        raise ValueError("--record: records a --viewer session; add --viewer")
    if args.record is not None and args.robot is not None:
        raise ValueError("--record: a record replays the Panda's sessions only (it does not carry an arm file); "
                         "drop --record or --robot")
    if args.record is not None and not Path(args.record).resolve().parent.is_dir():
        raise ValueError(f"--record: the folder of '{args.record}' does not exist")
    if args.viewer:
        from torch_hri.hri.viewer import display_error

        why = display_error()
        if why is not None:
            raise ValueError(why)
    live_mode = args.viewer or record is not None
    if cfg.human.scripted is False and not live_mode:
        raise ValueError("config key 'human.scripted': false leaves the batch demo without a human; it is for --viewer "
                         "(the mouse is the human)")
    scripted = cfg.human.scripted if cfg.human.scripted is not None else not live_mode
    cfg.human.scripted = scripted
    arm, robot_path = None, None
    if args.no_meshes and args.robot is None:
        raise ValueError("--no-meshes: applies to the arm of --robot FILE; the default Panda has no missing meshes")
    if args.robot is not None:
        import sys

        from torch_hri.robots.serial_arm import SerialArm

        robot_path = resolve_asset(args.robot)
        arm = SerialArm.from_file(robot_path, tcp=args.tcp, no_meshes=args.no_meshes)
        if arm.xml is None:
            raise ValueError(f"--robot: '{args.robot}' is a URDF, which gives the model but no actuators to "
                             f"simulate; the demo needs an MJCF file with one actuator per joint")
        if arm.n_dof < 3:
            raise ValueError(f"--robot: '{args.robot}' has {arm.n_dof} arm joint(s); the demo's outer loop moves the "
                             f"TCP in x, y and z, which needs at least 3")
        if arm.n_dof < 6:
            print(f"note: {args.robot} has {arm.n_dof} arm joints: the demo's IK (torch_hri.hri.reference) follows "
                  f"x_r in position only (the TCP's orientation is free)", file=sys.stderr)
        if record is None:  # a --replay'ed session keeps its recorded config as it is
            cfg = robot_inner_config(cfg, robot_path, args.config, args.overrides)
        if arm.spec.torque_limit_source == "estimated":
            print(f"warning: {args.robot} bounds no joint torque; using limits estimated from its gravity torques "
                  f"{[round(x, 1) for x in arm.torque_limit.tolist()]} N·m (add forcerange to the actuators)",
                  file=sys.stderr)
    t0 = time.perf_counter()
    if cfg.identification.enabled:  # a minute of excitation comes first: refuse a bad --out before it, not after
        check_run_dir(args.out, args.overwrite, command="demo")
    if arm is not None:
        from torch_hri.sim.mujoco_plant import MujocoPlant

        plant = MujocoPlant(1, path=robot_path, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed,
                            kinematics=arm, no_meshes=args.no_meshes)
        try:
            loop = DoubleLoop(cfg, arm, plant)  # validates the config before anything is written
        except Exception:
            plant.close()
            raise
    else:
        loop = DoubleLoop(cfg)  # validates the config before anything is written
    engine = select_engine(loop, args.engine)
    out = prepare_run_dir(args.out, args.overwrite, command="demo")
    prov = provenance(to_dict(cfg), "demo")
    atomic_write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False), out / "config.yaml")
    writer = None
    if cfg.output.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"))
    try:
        try:
            session, live = None, None
            if args.viewer:
                from torch_hri.hri.live import LiveRecord
                from torch_hri.hri.viewer import ViewerSession

                session = live = ViewerSession(loop, LiveRecord(to_dict(cfg), loop.engine.name), scripted=scripted)
            elif record is not None:
                from torch_hri.hri.live import RecordReplay

                live = RecordReplay(record, scripted)
            try:
                res = loop.run(progress=cfg.output.progress and live is None, writer=writer, live=live)
            except BaseException:
                if session is not None and args.record is not None:  # a crashed session is the one to replay
                    session.record.completed = False
                    session.record.save(args.record)
                raise
            finally:
                if session is not None:
                    session.close()
            if session is not None and args.record is not None:
                session.record.save(args.record)
            if record is not None:
                live.check(res.timing["steps"])  # the replay followed its record, or a one-line error
            # held-out replays under the initial, learned and optimal laws: after the run, from a fresh plant
            # state, with the loop's state restored, so nothing above changes (torch_hri.hri.replay)
            rep = replay_after_run(loop) if cfg.phases.replay > 0 and loop.learned is not None else None
        finally:
            loop.plant.close()
        if loop.learned is not None:
            save_checkpoint(out / "checkpoint.pt", loop)
        figures = make_plots(out, res, cfg) if cfg.output.plots else []
        if rep is not None and cfg.output.plots:
            figures.append(make_replay_plot(out, rep))
        extra, video = [], None
        if args.render:
            line = render(out, res, cfg)
            print(line)
            extra.append(line)
            if line.startswith("render: wrote") and (out / VIDEO).is_file():
                video = out / VIDEO
                extra += ["", f"Replay (side view; orange arrow: the human's force at the TCP, "
                              f"{100 * FORCE_SCALE:g} cm per N; green sphere: the human's target x_d): "
                              f"[{VIDEO}]({VIDEO})", ""]
        wall = time.perf_counter() - t0
        result = build_result(res, cfg, wall, robot=None if arm is None else
                              # the model the controller ran on: the identified copy of the arm when identification is on
                              robot_record(loop.panda, robot_path, cfg, args.no_meshes, loop.dt))
        result["engine"] = engine
        if session is not None or record is not None:
            result["live"] = {"mode": "viewer" if session is not None else "replay",
                              "record": args.record if session is not None else args.replay,
                              "scripted_human": scripted, "steps": res.timing["steps"],
                              "stopped_early": res.timing["stopped_early"],
                              "switch_steps": (session.record.switch_steps if session is not None else live.switched),
                              "cycle_starts": (session.record.cycle_starts if session is not None else live.restarted),
                              "held_steps": len((session or live).record.anchors),
                              "pacing": session.pacing() if session is not None else None}
        result["summary"]["engine"] = res.timing["engine"]
        if rep is not None:
            result.update(replay_summary(rep))
            result["definitions"]["cost_replay"] = REPLAY_DEFINITION
        result["figures"] = figures
        result["render"] = extra[0] if extra else None
        result["video"] = VIDEO if video is not None else None
        result["provenance"] = prov
        atomic_write_json(result, out / "result.json")
        write_report(out, result, figures, extra + replay_lines(result))
        if writer is not None:
            log_run_summary(writer, out, cfg, result, figures, video)
    finally:
        if writer is not None:
            writer.close()
    print(summary_table(result))
    if "cost_initial" in result:  # the held-out replays' costs (docs/hri_demo.md "Does learning pay off?")
        print("\n".join(replay_lines(result)[4:]))
    print(f"wrote {out / 'report.md'}, {out / 'result.json'}" + (f", {out / 'checkpoint.pt'}" if loop.learned else ""))
    print_warnings(result.get("warnings", []))
    if result.get("reliable", True):
        return 0
    bad = [ax for ax, ok in zip(AXES, result["opfb"]["reliable"]) if not ok]
    print_warnings([f"the learned law is not reliable on axis {', '.join(bad)}; the run was written to {out} and "
                    f"marked (opfb.reliable, opfb.converged in result.json) (exit status {EXIT_PARTIAL})"])
    return EXIT_PARTIAL

