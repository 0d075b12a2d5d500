"""Benchmark: closed-loop Panda control (controller + MuJoCo) against bare MuJoCo stepping.

    python -m eval.bench_panda [--batches 1 16 256] [--controller ablf_nn] [--out DIR] [--compile]

For each batch size B, in the same process and on the same perturbed plant:

- ``bare``: ``MujocoPlant.step`` with a constant torque (the nominal gravity torque at home, so the
  arms stay put), no controller, no wrench: the simulator's own cost through our plant.
- ``closed``: the full 1 kHz loop of eval.panda_tracking: reference lookup, disturbance force,
  controller forward (validation off, as in the rollouts), adaptive-law step, plant step with the TCP
  wrench (xfrc_applied conversion included).
- ``rollout``: ``mujoco.rollout`` of the same batch for the same number of steps in one call (the
  open-loop upper bound; no Python in the loop).

Throughput is robot-steps per second; ``ratio`` = closed / bare (target >= 0.5 at B = 256), from the
medians of alternating bare / closed segments (robust to a changing machine load). Latency
(B = 1): wall time of one control step (controller forward + adapt) and of one full loop step,
p50 / p99 over ``--latency-steps`` steps, against the real robot's 1 ms budget (target p99 <= 300 µs).
Writes ``DIR/bench_panda.json``. Timings depend on the machine and its load: the JSON records the
load average and core count.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .arm_tracking import PandaTrackingConfig, build_controllers, disturbance_fn, make_reference
from torch_hri.cli import ArgumentParser
from torch_hri.config import load_config
from torch_hri.io import atomic_write_json
from torch_hri.robots.panda import Panda
from torch_hri.robots.perturb import PerturbationConfig
from torch_hri.sim import MujocoPlant


def _steps_for(B: int, base: int) -> int:
    # at least 40 steps per timed segment (5 rounds): with 10, the first steps after a reset
    # (cold caches, the first per-robot weight allocation) dominated the B = 256 median
    return max(200, base // max(1, B // 4)) if B > 4 else base


def bench_batch(cfg, panda, ref, B: int, steps: int, controller: str, compile_: bool, rounds: int = 5) -> dict:
    """Throughputs for one batch size. Bare and closed-loop segments alternate for ``rounds`` rounds
    and the medians are compared, so a change of machine load hits both alike."""
    import mujoco
    from mujoco import rollout as mjr

    plant = MujocoPlant(B, perturbation=PerturbationConfig(), seed=0, kinematics=panda)
    T = ref.q_r.shape[0]
    g_home = panda.gravity(panda.q_home).expand(B, 7).contiguous()
    ctrls, _ = build_controllers(cfg, panda, ref, getattr(cfg, cfg.settings), [controller], validate=False)
    c = ctrls[controller]
    fwd = torch.compile(c.forward, dynamic=False) if compile_ else c.forward
    force = disturbance_fn(1.0)
    ctrl_times: list[float] = []
    seg = max(10, steps // rounds)

    def closed_segment(n: int) -> float:
        st = plant.reset(ref.q_r[0], ref.qd_r[0])
        c.reset((B,))
        t0 = time.perf_counter()
        with torch.no_grad():  # the control loop is not differentiated (MuJoCo is not differentiable)
            for k in range(n):
                kk = k % T
                f = force(k * plant.dt, st.q, st.qd)
                t_c = time.perf_counter()
                tau, diag = fwd(st.q, st.qd, ref.q_r[kk].expand(B, 7), ref.qd_r[kk].expand(B, 7),
                                ref.qdd_r[kk].expand(B, 7), f)
                c.adapt(diag, plant.dt)
                ctrl_times.append(time.perf_counter() - t_c)
                st = plant.step(tau, f)
        return B * n / (time.perf_counter() - t0)

    def bare_segment(n: int) -> float:
        plant.reset(ref.q_r[0], ref.qd_r[0])
        t0 = time.perf_counter()
        for _ in range(n):
            plant.step(g_home)
        return B * n / (time.perf_counter() - t0)

    closed_segment(20)  # warm-up (and compilation)
    bare_segment(5)
    ctrl_times.clear()
    bare, closed = [], []
    for _ in range(rounds):
        bare.append(bare_segment(seg))
        closed.append(closed_segment(seg))
    # raw mujoco.rollout of the same batch, all steps in one call (open-loop upper bound)
    state = plant._state.copy()
    ctrl = np.repeat(plant._ctrl, seg, axis=1)
    ctrl[:, :, :7] = g_home.numpy()[:, None, :]
    nthread = plant.n_threads if B >= 8 else 1
    with mjr.Rollout(nthread=nthread) as r:
        datas = [mujoco.MjData(plant.models[0]) for _ in range(nthread)]
        t0 = time.perf_counter()
        r.rollout(plant.models, datas, state, ctrl,
                  control_spec=int(mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED), nstep=seg)
        raw = B * seg / (time.perf_counter() - t0)
    plant.close()
    ct = np.array(ctrl_times) * 1e6
    b, cl = float(np.median(bare)), float(np.median(closed))
    return {"B": B, "steps_per_round": seg, "rounds": rounds, "bare_steps_per_s": b, "closed_steps_per_s": cl,
            "bare_rounds": bare, "closed_rounds": closed, "rollout_steps_per_s": raw,
            "ratio_closed_over_bare": cl / b, "controller_us_per_call_p50": float(np.percentile(ct, 50))}


def bench_latency(cfg, panda, ref, controller: str, n: int, compile_: bool) -> dict:
    """Wall-clock latency of one robot's 1 kHz loop: control step (forward + adapt) and full loop step.

    Runs ``n`` steps (after 200 warm-up steps) of ``controller`` on a perturbed one-robot plant
    tracking ``ref`` (a :class:`JointReference`) with the paper's disturbance, without autograd;
    ``compile_`` wraps the forward in ``torch.compile``. The full step adds the force evaluation and
    the plant step.

    Returns:
        dict with ``control_step_us_p50/p99/p999`` and ``loop_step_us_p50/p99`` [µs], ``budget_us``
        (1000, the real robot's period), ``target_p99_us`` (300) and ``steps`` (= n).
    """
    plant = MujocoPlant(1, perturbation=PerturbationConfig(), seed=0, kinematics=panda)
    ctrls, _ = build_controllers(cfg, panda, ref, getattr(cfg, cfg.settings), [controller], validate=False)
    c = ctrls[controller]
    fwd = torch.compile(c.forward, dynamic=False) if compile_ else c.forward
    force = disturbance_fn(1.0)
    T = ref.q_r.shape[0]
    st = plant.reset(ref.q_r[0], ref.qd_r[0])
    c.reset((1,))
    ctrl_t, loop_t = [], []
    with torch.no_grad():
        for k in range(n + 200):
            t0 = time.perf_counter()
            f = force(k * plant.dt, st.q, st.qd)
            t1 = time.perf_counter()
            tau, diag = fwd(st.q, st.qd, ref.q_r[k % T][None], ref.qd_r[k % T][None], ref.qdd_r[k % T][None], f)
            c.adapt(diag, plant.dt)
            t2 = time.perf_counter()
            st = plant.step(tau, f)
            t3 = time.perf_counter()
            if k >= 200:
                ctrl_t.append(t2 - t1)
                loop_t.append(t3 - t0)
    plant.close()
    ct, lt = np.array(ctrl_t) * 1e6, np.array(loop_t) * 1e6
    return {"control_step_us_p50": float(np.percentile(ct, 50)), "control_step_us_p99": float(np.percentile(ct, 99)),
            "control_step_us_p999": float(np.percentile(ct, 99.9)),
            "loop_step_us_p50": float(np.percentile(lt, 50)), "loop_step_us_p99": float(np.percentile(lt, 99)),
            "budget_us": 1000.0, "target_p99_us": 300.0, "steps": n}


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Benchmark the closed Panda loop against bare MuJoCo stepping, then one-robot latency (``torch-hri panda bench``).

    For each ``--batches`` size, reports robot-steps per second of bare stepping, the closed loop and
    ``mujoco.rollout``; then :func:`bench_latency` for B = 1. Prints a Markdown table and writes
    ``--out``/bench_panda.json (timings depend on the machine's load, which is recorded).

    Args:
        argv: the command-line arguments without the program name (None: ``sys.argv[1:]``).
        prog: program name shown in usage and errors (``torch-hri …`` passes its subcommand).

    Returns:
        0, the exit status; argparse exits with 2 on a usage error.

    Raises:
        ValueError: for a batch size < 1; ConfigError for a bad ``--config``.
    """
    parser = ArgumentParser(prog=prog or "python -m eval.bench_panda", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/panda_tracking.yaml")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256])
    parser.add_argument("--steps", type=int, default=2000, help="loop steps at B = 1 (fewer for larger B)")
    parser.add_argument("--latency-steps", type=int, default=5000)
    parser.add_argument("--controller", default="ablf_nn", choices=["ablf_nn", "adaptive_nn", "pd", "pid"])
    parser.add_argument("--compile", action="store_true", help="torch.compile the controller forward")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--out", default="runs/bench_panda")
    args = parser.parse_args(argv)
    if any(b < 1 for b in args.batches):
        raise ValueError(f"--batches: must be >= 1, got {args.batches}")
    torch.set_num_threads(args.torch_threads)
    cfg = load_config(PandaTrackingConfig, args.config, ["sim.t_final=1.0"])
    panda = Panda(build_chain=False)
    ref = make_reference(panda, cfg.task, cfg.sim.t_final, 1e-3)
    rows = []
    for B in args.batches:
        rows.append(bench_batch(cfg, panda, ref, B, _steps_for(B, args.steps), args.controller, args.compile))
        r = rows[-1]
        print(f"B={B:4d}  bare {r['bare_steps_per_s']:10.0f}  closed {r['closed_steps_per_s']:10.0f}  "
              f"ratio {r['ratio_closed_over_bare']:.2f}  (rollout {r['rollout_steps_per_s']:.0f})", flush=True)
    lat = bench_latency(cfg, panda, ref, args.controller, args.latency_steps, args.compile)
    print()
    print("| B | bare MuJoCo [robot-steps/s] | closed loop [robot-steps/s] | closed / bare | mujoco.rollout [robot-steps/s] | controller µs/call (p50) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['B']} | {r['bare_steps_per_s']:.0f} | {r['closed_steps_per_s']:.0f} | {r['ratio_closed_over_bare']:.2f} | "
              f"{r['rollout_steps_per_s']:.0f} | {r['controller_us_per_call_p50']:.0f} |")
    print()
    print(f"one-robot control step ({args.controller}): p50 {lat['control_step_us_p50']:.0f} µs, p99 "
          f"{lat['control_step_us_p99']:.0f} µs (target p99 <= 300 µs, budget 1000 µs); full loop step p50 "
          f"{lat['loop_step_us_p50']:.0f} µs, p99 {lat['loop_step_us_p99']:.0f} µs")
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    result = {"controller": args.controller, "compiled": args.compile, "torch_threads": args.torch_threads,
              "batches": rows, "latency_B1": lat,
              "machine": {"cpu_count": os.cpu_count(), "load_average": load, "platform": platform.platform(),
                          "torch": torch.__version__, "mujoco": __import__("mujoco").__version__}}
    out = Path(args.out)
    atomic_write_json(result, out / "bench_panda.json")
    print(f"wrote {out / 'bench_panda.json'} (load average at the end: {load})")
    return 0

