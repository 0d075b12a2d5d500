"""A TensorBoard run: train the outer-loop OPFB law of Sec. 4.2 (``torch-hri opfb train``), which logs
one point per iteration under OUT/tb, then read the event files back and print the scalar tags.

    python examples/tensorboard_run.py [--out runs/example_tensorboard] [--config configs/opfb_paper.yaml]
                                       [--episodes 10] [--steps 1000]
    tensorboard --logdir runs/example_tensorboard        # then open http://localhost:6006

Tags: opfb/dP (‖P̄^{j+1} − P̄^j‖_F, the stopping quantity), opfb/residual (relative Bellman
least-squares residual), opfb/rank (effective rank of the fit), opfb/gain_rel_err (‖K_j − K_DARE‖/‖K_DARE‖
of iteration j's greedy gain) and one tag per entry of the learned kernel blocks opfb/p0/i, opfb/p_u/i,
opfb/p_y/i. Configs are found by name: the shipped configs/opfb_paper.yaml (VI, γ = 0.3) or
configs/opfb_ours.yaml (PI, γ ≈ 0.999), or a path to your own.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torch_hri.experiments import opfb_train


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/example_tensorboard", help="run directory (overwritten)")
    ap.add_argument("--config", default="configs/opfb_paper.yaml", help="opfb train config (shipped name or path)")
    ap.add_argument("--episodes", type=int, default=10, help="behaviour episodes")
    ap.add_argument("--steps", type=int, default=1000, help="samples per episode")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    opfb_train.main(["--config", args.config, "--set", f"episodes={args.episodes}", "--set", f"steps={args.steps}",
                     "--out", args.out, "--overwrite", "--no-progress"])
    tb = Path(args.out) / "tb"
    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0})  # 0: keep every point
    acc.Reload()
    tags = sorted(acc.Tags()["scalars"])
    main_tags = [t for t in tags if t.count("/") == 1]
    blocks = sorted({t.rsplit("/", 1)[0] for t in tags if t.count("/") == 2})
    print(f"\n{len(tags)} scalar tags in {tb} ({time.perf_counter() - t0:.1f} s):")
    for t in main_tags:
        ev = acc.Scalars(t)
        print(f"  {t:<20} {len(ev):4d} points, last (iteration {ev[-1].step}) = {ev[-1].value:.4g}")
    for b in blocks:
        n = sum(t.startswith(b + "/") for t in tags)
        print(f"  {b + f'/0..{n - 1}':<20} {n:4d} tags, one per entry of the learned kernel block")
    res = json.loads((Path(args.out) / "result.json").read_text())
    print(f"result.json: K_rel_err = {res['K_rel_err']:.3g} (final learned vs DARE gain), "
          f"converged = {res['converged']}")
    print(f"watch it:  tensorboard --logdir {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
