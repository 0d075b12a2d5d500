"""Benchmark: the generic SerialArm (pytorch-kinematics frames) against the closed-form Panda, same file.

    python scripts/bench_serial_arm.py [--json runs/bench_serial_arm.json] [--repeats 200]

Times, interleaved in one run on one torch thread (float64, CPU), the per-call cost of the model
quantities a control step needs -- the FK/Jacobian pass, M(q), G(q), and the whole ABLF + NN control
step (GravityCompensated(ABLFController), the Panda tracking settings) -- at batch 1 and 256, for
``Panda`` and ``SerialArm.from_file("assets/panda.xml")``, and the UR5e's SerialArm for scale.
Every timed call gets a fresh q tensor, so the FK memo does not hide the work. Prints a table
(median µs per call, and the SerialArm / Panda ratio) and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from torch_hri.inner.barrier import AsymmetricBarrier
from torch_hri.inner.baselines import GravityCompensated
from torch_hri.inner.controllers import ABLFController
from torch_hri.inner.rbf import RBFCompensator
from torch_hri.resources import asset_path
from torch_hri.robots.panda import Panda
from torch_hri.robots.serial_arm import SerialArm


def _controller(robot):
    n = robot.n_dof
    bar = AsymmetricBarrier(k_a=torch.ones(n), k_b=torch.ones(n), lower=robot.q_min + 0.05, upper=robot.q_max - 0.05)
    comp = RBFCompensator(n, layout="per_joint", centres="corners", gamma=500.0)
    return GravityCompensated(ABLFController(robot, bar, k_i=10.0, K2=40.0, compensator=comp, validate=False), robot)


def _cases(robot, B: int):
    n = robot.n_dof
    g = torch.Generator().manual_seed(0)
    base = robot.q_home.expand(B, n)
    ctrl = _controller(robot)
    ctrl.reset((B,))
    zeros = torch.zeros(B, n, dtype=torch.float64)
    f = torch.zeros(B, 3, dtype=torch.float64)

    def fresh():
        return base + 0.01 * torch.randn(B, n, generator=g, dtype=torch.float64)

    return {
        "fk_jacobian": lambda: robot.fk_jacobian(fresh()),
        "mass_matrix": lambda: robot.mass_matrix(fresh()),
        "gravity": lambda: robot.gravity(fresh()),
        "ablf_nn_step": lambda: ctrl(fresh(), zeros, base, zeros, zeros, f),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="runs/bench_serial_arm.json", help="where to write the results")
    ap.add_argument("--repeats", type=int, default=200, help="timed calls per case and round")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    models = {"Panda (closed form)": Panda(build_chain=False),
              "SerialArm (panda.xml)": SerialArm.from_file(asset_path("panda.xml")),
              "SerialArm (ur5e.xml)": SerialArm.from_file(asset_path("ur5e.xml"))}
    results: dict = {}
    with torch.no_grad():
        for B in (1, 256):
            cases = {name: _cases(m, B) for name, m in models.items()}
            times = {name: {c: [] for c in cs} for name, cs in cases.items()}
            for _ in range(5):  # rounds, interleaved across models so drift hits all alike
                for name, cs in cases.items():
                    for c, fn in cs.items():
                        fn()
                        t0 = time.perf_counter()
                        for _ in range(args.repeats):
                            fn()
                        times[name][c].append((time.perf_counter() - t0) / args.repeats * 1e6)
            results[str(B)] = {name: {c: statistics.median(v) for c, v in cs.items()} for name, cs in times.items()}
    ref, gen = "Panda (closed form)", "SerialArm (panda.xml)"
    print("| batch | quantity | Panda closed form [µs] | SerialArm panda.xml [µs] | ratio | SerialArm ur5e.xml [µs] |")
    print("|---|---|---|---|---|---|")
    for B, r in results.items():
        for c in r[ref]:
            print(f"| {B} | {c} | {r[ref][c]:.1f} | {r[gen][c]:.1f} | {r[gen][c] / r[ref][c]:.2f} | "
                  f"{r['SerialArm (ur5e.xml)'][c]:.1f} |")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"unit": "median microseconds per call, 1 torch thread, float64 CPU",
                               "results": results, "torch": torch.__version__}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
