"""Fault injection: a long run killed with SIGKILL at random points resumes to the uninterrupted result.

``panda trials`` saves every finished shard atomically (``DIR/shards/<key>/shard-*.json``); killing
the process at any moment (mid-shard, mid-write) must leave only complete shard files, and the rerun
with the same arguments must finish with records equal to an uninterrupted run's.
"""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["panda", "trials", "--config", "configs/panda_tracking.yaml", "--trials", "5", "--batch", "1",
        "--set", "sim.t_final=0.15", "--set", "output.progress=false"]


def _cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "torch_hri.experiments.cli", *ARGS, "--out", str(out)]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_sigkill_at_random_points_then_resume_gives_the_uninterrupted_records(tmp_path):
    ref_out = tmp_path / "ref"
    t0 = time.monotonic()
    r = subprocess.run(_cmd(ref_out), cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    full = time.monotonic() - t0
    reference = json.loads((ref_out / "trials.json").read_text())["records"]
    rng = random.Random(1234)
    killed_with_partial = 0
    for attempt in range(3):
        out = tmp_path / f"run{attempt}"
        # kill 1..3 times at random moments, resuming in between. Most of a short run is start-up, so
        # a uniformly random moment often lands before the first shard is saved; the first kill of the
        # first attempt therefore waits for a saved shard and strikes a random moment after it, so a
        # resume from a partial run is always exercised (the others stay uniformly random).
        for k in range(rng.randint(1, 3)):
            p = subprocess.Popen(_cmd(out), cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            if attempt == 0 and k == 0:
                deadline = time.monotonic() + 10 * full
                while p.poll() is None and not list(out.glob("shards/*/shard-*.json")) and time.monotonic() < deadline:
                    time.sleep(0.01)
                time.sleep(rng.uniform(0.0, 0.05))
            else:
                time.sleep(rng.uniform(0.3, max(0.5, full)))
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
            p.wait(timeout=60)
            saved = sorted(out.glob("shards/*/shard-*.json"))
            if saved:
                killed_with_partial += 1
                for f in saved:  # atomic writes: never a half-written shard
                    assert json.loads(f.read_text())["result"]["records"]
        r = subprocess.run(_cmd(out), cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert json.loads((out / "trials.json").read_text())["records"] == reference
    assert killed_with_partial >= 1  # at least one kill landed after a saved shard, so a resume was exercised
