"""Your own controller on the Panda: a computed-torque law registered as ``example_ct`` and run in
the Table II comparison (the perturbed MuJoCo Panda tracking a 10 cm TCP circle) beside the shipped
joint-impedance PD.

    python examples/own_controller_panda.py [--out runs/example_own_controller] [--t-final 5] [--omega 30]

The law, τ = M(q)(q̈_r − ω² z1 − 2ζω ż1) + G(q) with z1 = q − q_r, is computed torque without the
Coriolis term C(q, q̇)q̇ (small at the circle's joint speeds, ~15x dearer to evaluate than M(q)). It
uses the controller's robot model (the nominal Panda); the plant's masses, damping and friction are
perturbed, and its torque passes libfranka's filter, rate limiter and a 1 ms delay like every controller's.
Writes OUT/result.json and OUT/config.yaml; prints both controllers' average tracking error.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from torch_hri.experiments import panda_tracking
from torch_hri.inner import ControlModule, register_controller, tracking_diag


@dataclass
class ComputedTorqueOptions:
    omega: float = 30.0  # closed-loop bandwidth of every joint [rad/s]
    zeta: float = 1.0  # damping ratio


@register_controller("example_ct", options=ComputedTorqueOptions)
class ComputedTorque(ControlModule):
    """Computed torque without Coriolis: τ = M(q)(q̈_r − ω² z1 − 2ζω ż1) + G(q)."""

    def __init__(self, robot, options: ComputedTorqueOptions):
        super().__init__(robot.n_dof)
        if not (options.omega > 0 and options.zeta > 0):
            raise ValueError(f"omega, zeta: must be > 0, got {options.omega}, {options.zeta}")
        self.robot, self.omega, self.zeta = robot, options.omega, options.zeta

    def forward(self, q, qd, q_r, qd_r, qdd_r, f):
        z1, ez = q - q_r, qd - qd_r
        accel = qdd_r - self.omega**2 * z1 - 2.0 * self.zeta * self.omega * ez
        tau = (self.robot.mass_matrix(q) @ accel[..., None])[..., 0] + self.robot.gravity(q)
        return tau, tracking_diag(z1, ez, qd_r, qdd_r)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/example_own_controller", help="run directory (overwritten)")
    ap.add_argument("--t-final", type=float, default=5.0, help="simulated seconds (5 = one circle)")
    ap.add_argument("--omega", type=float, default=30.0, help="example_ct bandwidth [rad/s]")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (one robot's 7x7 ops: 1 is fastest)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    panda_tracking.main([
        "--config", "configs/panda_tracking.yaml",  # the shipped file, found by name from any directory
        "--set", "controllers=[pd,example_ct]", "--set", f"controller_options.example_ct.omega={args.omega}",
        "--set", f"sim.t_final={args.t_final}", "--set", "ablations=false", "--set", "output.plots=false",
        "--set", "output.tensorboard=false", "--set", "output.progress=false",
        "--out", args.out, "--overwrite"])
    res = json.loads((Path(args.out) / "result.json").read_text())["controllers"]
    print(f"\n{args.t_final:g} s on the perturbed Panda, {time.perf_counter() - t0:.1f} s wall:")
    for name in ("pd", "example_ct"):
        m = res[name]
        print(f"  {name:<11} average error {m['average_error']:.3e} rad (mean |q - q_r| over joints and samples), "
              f"max |e| {max(m['max_abs_error']):.3e} rad, joint-limit violations {m['joint_limit_violations']}")
    ratio = res["example_ct"]["average_error"] / res["pd"]["average_error"]
    print(f"  example_ct / pd average error: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
