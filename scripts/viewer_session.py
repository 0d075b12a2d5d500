"""A live viewer session with the person's pushes driven by code, its record, and its batch replay.

    xvfb-run -a -s "-screen 0 1280x720x24" python scripts/viewer_session.py OUT [--config FILE] [--engine E]
        [--set KEY=VALUE ...] [--push T0 T1 DX DY DZ ...] [--screenshot-at T] [--no-realtime]

Runs ``DoubleLoop.run`` in the MuJoCo viewer (:class:`torch_hri.hri.viewer.ViewerSession`, the scripted human on)
and, during each ``--push`` window [T0, T1) s, holds the mouse perturbation on the hand, at the point (DX, DY, DZ) m
from where the hand was when the window opened: what a person does with Ctrl + right-drag, set through the
viewer's perturbation state. Then the same config without pushes (the force the pushes added), and the saved
record replayed through ``torch-hri demo --replay`` (its result.json against the live run's). Writes OUT/record.json,
OUT/viewer.png (the overlay), OUT/session.json (the checks below), OUT/live/ and OUT/replay/ result files and
OUT/viewer_force.png (the force trace). tests/test_viewer.py runs it on a 2 s session; docs/viewer.md on the default.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torch_hri.config import apply_overrides, load_config, to_dict
from torch_hri.experiments import hri_demo
from torch_hri.experiments.plotting import pyplot, save_figure
from torch_hri.hri.config import HRIDemoConfig
from torch_hri.hri.double_loop import DoubleLoop
from torch_hri.hri.engine import select_engine
from torch_hri.hri.live import LiveRecord, RecordReplay
from torch_hri.hri.viewer import ViewerSession
from torch_hri.io import atomic_write_json

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("out")
ap.add_argument("--config", default="configs/hri_demo_sensing.yaml")
ap.add_argument("--engine", default="eager", choices=("eager", "compiled"))
ap.add_argument("--set", dest="overrides", action="append", default=[])
ap.add_argument("--push", nargs=5, type=float, action="append", metavar=("T0", "T1", "DX", "DY", "DZ"))
ap.add_argument("--screenshot-at", type=float, default=1.0)
ap.add_argument("--no-realtime", action="store_true")
args = ap.parse_args()
pushes = args.push or [[0.3, 1.5, 0.05, 0.0, 0.0]]
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
cfg = apply_overrides(load_config(HRIDemoConfig, args.config),
                      ["human.scripted=true", "output.log_every=1", "output.progress=false"] + args.overrides)
torch.set_num_threads(1)
loop = DoubleLoop(cfg)
engine = select_engine(loop, args.engine)
body = loop.plant.models[0].nbody - 1  # the hand, the TCP's body
held_at: dict = {}
shots: list = []


def driver(session, k):
    t = (k + 1) * loop.dt
    h, mj = session.handle, session.mujoco
    with h.lock():
        h.perturb.active = 0
        for i, (t0, t1, *d) in enumerate(pushes):
            if t0 <= t < t1:
                if i not in held_at:  # the person puts the mouse there and holds it
                    held_at[i] = session.data.xpos[body] + np.asarray(d)
                h.perturb.select = body
                h.perturb.active = int(mj.mjtPertBit.mjPERT_TRANSLATE)
                h.perturb.localpos[:] = 0.0
                h.perturb.refpos[:] = held_at[i]
    if t >= args.screenshot_at and not shots:
        shots.append(session.screenshot(out / "viewer.png"))


session = ViewerSession(loop, LiveRecord(to_dict(cfg), loop.engine.name), scripted=True, driver=driver,
                        realtime=not args.no_realtime)
t_wall = time.perf_counter()
try:
    res = loop.run(live=session)
finally:
    session.close()
wall = time.perf_counter() - t_wall
session.record.save(out / "record.json")
live_result = hri_demo.build_result(res, cfg, wall)
(out / "live").mkdir(exist_ok=True)
atomic_write_json(live_result, out / "live" / "result.json")
base = DoubleLoop(cfg)
select_engine(base, args.engine, quiet=True)
# the same switch and cycles as the session, so "what the pushes added" holds the law change out
base_res = base.run(live=RecordReplay(LiveRecord(to_dict(cfg), args.engine, res.timing["steps"], {},
                                                 list(session.record.cycle_starts),
                                                 list(session.record.switch_steps)), True))
rc = hri_demo.main(["--out", str(out / "replay"), "--overwrite", "--replay", str(out / "record.json")])
replay_result = json.loads((out / "replay" / "result.json").read_text())

t = res.logs["t"]
windows = [(t >= a) & (t < b) for a, b, *_ in pushes]
held = torch.stack(windows).any(0)
dF_true = res.logs["F_true"] - base_res.logs["F_true"]
dF_meas = res.logs["F"] - base_res.logs["F"]
keys = ("K_learned", "K_rel_err", "impedance")
summary = {"steps": res.timing["steps"], "wall_s": wall, "engine": engine, "replay_exit": rc,
           "held_steps": len(session.record.anchors), "switch_steps": session.record.switch_steps,
           "pacing": session.pacing(), "pushes": pushes,
           "F_true_push_max_N": dF_true[held].abs().amax(0).tolist(),
           "F_meas_push_max_N": dF_meas[held].abs().amax(0).tolist(),
           "F_meas_vs_true_push_max_dev_N": float((dF_meas - dF_true)[held].abs().max()),
           "x_push_max_m": float((res.logs["x"] - base_res.logs["x"])[held].abs().max()),
           "replay_equal": {k: live_result.get(k) is not None and live_result.get(k) == replay_result.get(k)
                            for k in keys},
           "replay_summary_equal": {k: live_result["summary"][k] == replay_result["summary"][k]
                                    for k in ("bounds_held", "min_margin_rad", "joint_limit_violations")},
           "impedance_live": live_result.get("impedance"), "impedance_replay": replay_result.get("impedance"),
           "screenshot": str(shots[0]) if shots and shots[0] else None, "learned": res.learned is not None}
atomic_write_json(summary, out / "session.json")

plt = pyplot()
fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
tn = t.numpy()
for a, name in enumerate("xyz"):
    ax[0].plot(tn, res.logs["F_true"][:, a].numpy(), lw=0.8, label=f"on the TCP, {name}")
    ax[1].plot(tn, dF_true[:, a].numpy(), lw=0.8, label=f"{name}")
for a0, a1, *_ in pushes:
    for x in ax:
        x.axvspan(a0, a1, color="0.85", zorder=0)
for x, title in zip(ax, ("interaction force [N] (scripted human + environment + the person's pushes, shaded)",
                         "what the pushes added [N] (against the same run without them)")):
    x.set_title(title, fontsize=9)
    x.legend(fontsize=7, ncol=3)
ax[1].set_xlabel("t [s]")
for sw in session.record.switch_steps:
    for x in ax:
        x.axvline(sw * loop.dt, color="k", ls="--", lw=0.8)
save_figure(fig, out / "viewer_force.png")
print(json.dumps({k: summary[k] for k in ("steps", "held_steps", "switch_steps", "replay_equal", "pacing")}))
print("viewer session ok")
sys.exit(0)
