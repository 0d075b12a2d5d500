"""Run a short live viewer session with the perturbation driven by code (run under xvfb-run by tests/test_viewer.py).

    python tests/scripts/viewer_session.py OUT_DIR [CONFIG]

Holds the mouse 5 cm ahead of the TCP body along +x from t = 0.3 s to 1.5 s through the viewer's perturbation state, records the
session, saves a screenshot, and writes OUT_DIR/session.json with what the test checks.
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from torch_hri.config import apply_overrides, load_config, to_dict
from torch_hri.hri.config import HRIDemoConfig
from torch_hri.hri.double_loop import DoubleLoop
from torch_hri.hri.live import LiveRecord
from torch_hri.hri.viewer import ViewerSession

out = Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
cfg = apply_overrides(load_config(HRIDemoConfig, sys.argv[2] if len(sys.argv) > 2 else "configs/hri_demo_sensing.yaml"),
                      ["phases.collect=1", "phases.segment=0.5", "phases.learn=0.5", "phases.apply=0.5",
                       "phases.replay=0", "human.scripted=true", "output.log_every=1"])
torch.set_num_threads(1)
loop = DoubleLoop(cfg)
body = loop.plant.models[0].nbody - 1  # the TCP's body (the hand)
DRAG = np.array([0.05, 0.0, 0.0])
shots, grab = [], []


def driver(session, k):
    t = (k + 1) * loop.dt
    h = session.handle
    mj = session.mujoco
    with h.lock():
        if 0.3 <= t < 1.5:
            if not grab:  # the person puts the mouse 5 cm ahead of the hand and holds it there
                grab.append(session.data.xpos[body] + DRAG)
            h.perturb.select = body
            h.perturb.active = int(mj.mjtPertBit.mjPERT_TRANSLATE)
            h.perturb.localpos[:] = 0.0
            h.perturb.refpos[:] = grab[0]
        else:
            h.perturb.active = 0
    if 1.0 <= t and not shots:
        shots.append(session.screenshot(out / "viewer.png"))


session = ViewerSession(loop, LiveRecord(to_dict(cfg), loop.engine.name), scripted=True, driver=driver)
try:
    res = loop.run(live=session)
finally:
    session.close()
session.record.save(out / "record.json")
# the same config without anybody dragging, and the record replayed in batch mode (no viewer)
from torch_hri.hri.live import RecordReplay, load_record  # noqa: E402

base = DoubleLoop(cfg).run(live=RecordReplay(LiveRecord(to_dict(cfg), "eager", res.timing["steps"]), True))
again = DoubleLoop(cfg).run(live=RecordReplay(load_record(out / "record.json"), True))
t = res.logs["t"]
held = (t >= 0.3) & (t < 1.5)
mean_x = lambda r, key: float(r.logs[key][held, 0].mean())  # noqa: E731
json.dump({"steps": res.timing["steps"], "held_steps": len(session.record.anchors),
           "switch_steps": session.record.switch_steps, "pacing": session.pacing(),
           "F_true_x_push_max": float((res.logs["F_true"] - base.logs["F_true"])[held, 0].max()),
           "F_true_x_push_mean": mean_x(res, "F_true") - mean_x(base, "F_true"),
           "F_meas_x_push_mean": mean_x(res, "F") - mean_x(base, "F"),
           "F_meas_vs_true_max_dev": float(((res.logs["F"] - base.logs["F"]) - (res.logs["F_true"] - base.logs["F_true"]))[held].abs().max()),
           "x_push": mean_x(res, "x") - mean_x(base, "x"),
           "replay_max_abs_dq": float((again.logs["q"] - res.logs["q"]).abs().max()),
           "replay_max_abs_dF": float((again.logs["F"] - res.logs["F"]).abs().max()),
           "replay_same_K": bool(torch.equal(again.learned.result.L, res.learned.result.L)),
           "screenshot": str(shots[0]) if shots and shots[0] else None,
           "learned": res.learned is not None}, open(out / "session.json", "w"))
print("viewer session ok")
