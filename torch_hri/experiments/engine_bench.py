"""Benchmark: the default demo's 1 kHz loop on both engines, against a bare ``mj_step`` of the same Panda.

    torch-hri demo bench [--config configs/hri_demo.yaml] [--set KEY=VALUE ...] [--engines eager,compiled]
                         [--unquantized] [--mj-steps 20000] --out DIR

Runs the demo's schedule (collect, learn, apply; no held-out replays) once per engine, from the same config,
tracing the plant's q and the applied τ of every step, and times a bare ``mujoco.mj_step`` of the plant's own
(perturbed) MuJoCo model in the same process (median over 5 runs of ``--mj-steps`` steps, a torque held). Prints a
table: per engine the loop's wall time per 1 ms step (``summary.loop_wall_s`` / steps: the steps' own time, the
phase-2 solve and the setup left out), as a multiple of the bare ``mj_step``, p50 / p99 of the whole step,
``realtime_factor``; then the compiled run against the eager one over the whole run: max |Δq|, max |Δτ|, and the
learned gain K of each with their relative difference. ``--unquantized`` adds a pair with the encoder and
torque-sensor quantisation off (``sensing.q_resolution = sensing.tau_resolution = 0``): a quantiser turns a
round-off difference into a whole quantum at the first rounding tie, after which the two runs are two
realisations of the same experiment; without them the round-off stays round-off. Writes DIR/engine_bench.json
with the machine (CPU, cores, load average before and after: the figures move with the load of a shared machine).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np
import torch

from ..cli import experiment_parser
from ..config import apply_overrides, config_from_args, to_dict
from ..hri.admittance import AXES, impedance_from_gain
from ..hri.config import HRIDemoConfig
from ..hri.double_loop import DoubleLoop
from ..hri.engine import ENGINES, select_engine
from ..io import atomic_write_json
from ..runs import prepare_run_dir, provenance
from .deploy_bench import machine

__all__ = ["main", "bare_mj_step_us", "run_engine", "compare"]

DEFAULT_CONFIG = "configs/hri_demo.yaml"


def bare_mj_step_us(model: mujoco.MjModel, steps: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean wall time of one ``mj_step`` [µs], from the model's home keyframe (or
    qpos0) with a small constant torque, a fresh MjData per repeat."""
    out = []
    for _ in range(repeats):
        d = mujoco.MjData(model)
        if model.nkey:
            mujoco.mj_resetDataKeyframe(model, d, 0)
        d.ctrl[:] = 0.1
        for _ in range(100):  # warm-up: caches, the constraint solver's first steps
            mujoco.mj_step(model, d)
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, d)
        out.append((time.perf_counter() - t0) / steps * 1e6)
    return float(np.median(out))


def run_engine(cfg: HRIDemoConfig, engine: str) -> dict:
    """One run of ``cfg``'s schedule on ``engine``: its timing, the engine record, the trace and the learned K."""
    loop = DoubleLoop(cfg)
    rec = select_engine(loop, engine)
    trace: dict = {}
    try:
        res = loop.run(trace=trace)
    finally:
        loop.plant.close()
    t = res.timing
    out = {"engine": rec, "steps": t["steps"], "loop_wall_s": t["steps_s"], "solve_s": t["solve_s"],
           "step_us": t["step_us"], "realtime_factor": t["sim_s"] / t["steps_s"], "trace": trace, "K": None,
           "impedance": None}
    if res.learned is not None:
        K = res.learned.metrics.K_rec
        imp, opt = impedance_from_gain(K), impedance_from_gain(res.learned.dare.K)
        out["K"] = K
        out["K_model"] = res.learned.dare.K
        out["impedance"] = {ax: {"damping": float(imp.damping[a]), "stiffness": float(imp.stiffness[a]),
                                 "damping_opt": float(opt.damping[a]), "stiffness_opt": float(opt.stiffness[a])}
                            for a, ax in enumerate(AXES)}
    return out


def compare(a: dict, b: dict) -> dict:
    """Run b against run a over the whole trace: max |Δq| [rad], max |Δτ| [N·m], the step where |Δq| first exceeds
    1e-9 rad (None: never), and per axis ‖K_b − K_a‖ / ‖K_a‖."""
    dq = (a["trace"]["q"] - b["trace"]["q"]).abs().amax(-1)
    dtau = (a["trace"]["tau"] - b["trace"]["tau"]).abs()
    over = torch.nonzero(dq > 1e-9)
    out = {"max_abs_dq": float(dq.max()), "max_abs_dtau": float(dtau.max()),
           "first_step_dq_above_1e-9": int(over[0, 0]) if len(over) else None, "K_rel_diff": None}
    if a["K"] is not None and b["K"] is not None:
        out["K_rel_diff"] = ((b["K"] - a["K"]).flatten(1).norm(dim=-1) / a["K"].flatten(1).norm(dim=-1)).tolist()
    return out


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``torch-hri demo bench`` (``python -m eval.bench_engine``): the table of the module docstring; returns 0."""
    parser = experiment_parser(prog or "python -m eval.bench_engine", __doc__, default_config=DEFAULT_CONFIG,
                               config=HRIDemoConfig)
    parser.add_argument("--engines", default="eager,compiled",
                        help="comma-separated engines to time (eager is the baseline of the comparison)")
    parser.add_argument("--unquantized", action="store_true",
                        help="also run both engines with the encoder and torque-sensor quantisation off")
    parser.add_argument("--mj-steps", type=int, default=20000, help="steps per timing of the bare mj_step")
    args = parser.parse_args(argv)
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    bad = [e for e in engines if e not in ENGINES]
    if bad or not engines:
        raise ValueError(f"--engines: expected a comma-separated subset of {', '.join(ENGINES)}, got {args.engines!r}")
    if args.mj_steps < 100:
        raise ValueError(f"--mj-steps: expected >= 100, got {args.mj_steps}")
    cfg = config_from_args(HRIDemoConfig, args)
    cfg = apply_overrides(cfg, ["phases.replay=0", "output.progress=false", "output.plots=false",
                                "output.tensorboard=false"])
    out = prepare_run_dir(args.out, args.overwrite, command="demo bench")
    torch.set_num_threads(1)
    before = machine()
    variants = {"default": cfg}
    if args.unquantized:
        variants["unquantized"] = apply_overrides(cfg, ["sensing.q_resolution=0", "sensing.tau_resolution=0"])
    probe = DoubleLoop(cfg)
    mj_us = bare_mj_step_us(probe.plant.models[0], args.mj_steps)
    probe.plant.close()
    result = {"bare_mj_step_us": mj_us, "variants": {}, "machine_before": before}
    rows = []
    for vname, vcfg in variants.items():
        runs = {e: run_engine(vcfg, e) for e in engines}
        entry = {}
        for e, r in runs.items():
            per_step_us = r["loop_wall_s"] / r["steps"] * 1e6
            entry[e] = {k: r[k] for k in ("engine", "steps", "loop_wall_s", "solve_s", "step_us", "realtime_factor",
                                          "impedance")}
            entry[e]["per_step_us"] = per_step_us
            entry[e]["x_mj_step"] = per_step_us / mj_us
            entry[e]["K"] = r["K"].tolist() if r["K"] is not None else None
            used = r["engine"]["used"]  # a compiled run that fell back is labelled what it ran
            if used == "compiled" and r["engine"].get("backend"):
                used = f"compiled ({r['engine']['backend']})"
            rows.append(f"| {vname} | {used if used.startswith(e) else f'{used} (asked {e})'} | {per_step_us:.0f} | {per_step_us / mj_us:.0f}× | {r['step_us']['p50']:.0f} | "
                        f"{r['step_us']['p99']:.0f} | {r['realtime_factor']:.2f} |")
        if "eager" in runs and "compiled" in runs and runs["compiled"]["engine"]["used"] == "compiled":
            entry["compiled_vs_eager"] = compare(runs["eager"], runs["compiled"])
        result["variants"][vname] = entry
    result["machine_after"] = machine()
    result["config"] = to_dict(cfg)
    result["provenance"] = provenance(to_dict(cfg), "demo bench")
    atomic_write_json(result, out / "engine_bench.json")
    print(f"bare mj_step of the plant's model: {mj_us:.1f} µs (median of 5 × {args.mj_steps} steps); load "
          f"{before['load_average_1_5_15'][0]} → {result['machine_after']['load_average_1_5_15'][0]} "
          f"on {before['logical_cores']} cores ({before['cpu']})")
    print("| sensors | engine | µs per 1 ms step | × mj_step | step p50 µs | step p99 µs | realtime factor |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    for vname, entry in result["variants"].items():
        c = entry.get("compiled_vs_eager")
        if c is not None:
            kd = "n/a" if c["K_rel_diff"] is None else " / ".join(f"{v:.2g}" for v in c["K_rel_diff"])
            print(f"{vname}: compiled vs eager over {entry['eager']['steps']} steps: max |Δq| {c['max_abs_dq']:.2g} rad, "
                  f"max |Δτ| {c['max_abs_dtau']:.2g} N·m, |Δq| > 1e-9 rad from step {c['first_step_dq_above_1e-9']}; "
                  f"‖ΔK‖/‖K‖ x/y/z {kd}")
    print(f"wrote {out / 'engine_bench.json'}")
    return 0

