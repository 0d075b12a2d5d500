"""The live session: the viewer under Xvfb with the perturbation driven by code, the record and its replay, and the
refusals (no display, bad records, a batch demo without a human)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from torch_hri.cli import run_cli
from torch_hri.config import apply_overrides, load_config, to_dict
from torch_hri.hri.config import HRIDemoConfig
from torch_hri.hri.live import RECORD_FORMAT, LiveRecord, load_record

ROOT = Path(__file__).resolve().parents[1]
TINY = ["phases.collect=1", "phases.segment=0.5", "phases.learn=0.5", "phases.apply=0.5", "phases.replay=0",
        "output.progress=false", "output.plots=false", "output.tensorboard=false"]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run not installed (scripts/setup.sh installs it)")
def test_viewer_session_under_xvfb_pushes_the_plant_and_the_sensor(tmp_path):
    """2 s live in the passive viewer (software GL), scripts/viewer_session.py: the perturbation held 5 cm ahead of
    the hand for 1.2 s is the human's force on the plant (up to its spring's 10 N) and the wrist sensor reads it as
    any contact force; the TCP yields; the recorded session replayed by ``demo --replay`` gives the live run's
    result.json numbers; a screenshot is saved (tmp_path/viewer.png)."""
    # one rasteriser thread for Mesa's software GL: it would take both cores of a CI machine from the loop
    env = dict(os.environ, MUJOCO_GL="glfw", OMP_NUM_THREADS="1", LP_NUM_THREADS="1")
    env.pop("DISPLAY", None)
    p = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x720x24", sys.executable,
                        str(ROOT / "scripts" / "viewer_session.py"), str(tmp_path)] + sum((["--set", s] for s in TINY), []),
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    r = json.loads((tmp_path / "session.json").read_text())
    assert r["steps"] == 2000 and r["learned"] and r["switch_steps"] == [1500] and r["replay_exit"] in (0, 3)
    assert 1100 <= r["held_steps"] <= 1210  # held from its first frame after 0.3 s to 1.5 s
    assert r["F_true_push_max_N"][0] > 5.0  # the spring's pull reached the plant (10 N at its full 5 cm stretch)
    assert r["F_meas_vs_true_push_max_dev_N"] < 1e-9  # and the sensor model measured it as any contact force
    assert r["x_push_max_m"] > 0.01  # the robot yielded toward the mouse
    assert all(r["replay_equal"].values()) and all(r["replay_summary_equal"].values()), r["replay_equal"]
    assert r["pacing"]["frames"] > 100
    assert (tmp_path / "viewer_force.png").is_file()
    if r["screenshot"] is not None:  # Pillow without XCB support cannot grab: the session runs all the same
        assert (tmp_path / "viewer.png").stat().st_size > 10_000


def test_viewer_without_a_display_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    from torch_hri.experiments import hri_demo

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "v"), "--viewer"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "xvfb-run" in err[0] and "--viewer" in err[0]
    assert not (tmp_path / "v").exists()


def test_batch_refusals(tmp_path, capsys):
    from torch_hri.experiments import hri_demo

    for argv, needle in ((["--set", "human.scripted=false"], "human.scripted"),
                         (["--record", str(tmp_path / "r.json")], "--record"),
                         (["--replay", str(tmp_path / "none.json")], "--replay")):
        assert run_cli(hri_demo.main, ["--out", str(tmp_path / "o")] + argv) == 1, argv
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _record(tmp_path, **over):
    cfg = apply_overrides(load_config(HRIDemoConfig, ROOT / "configs" / "hri_demo_sensing.yaml"), TINY)
    cfg.human.scripted = False
    rec = LiveRecord(to_dict(cfg), "eager", 2000, {k: [0.03, 0.0, 0.0] for k in range(300, 900)}, [], [1500])
    rec.save(tmp_path / "rec.json")
    data = json.loads((tmp_path / "rec.json").read_text())
    data.update(over)
    (tmp_path / "rec.json").write_text(json.dumps(data))
    return tmp_path / "rec.json"


def test_record_files_are_checked_key_by_key(tmp_path):
    good = load_record(_record(tmp_path))
    assert good.steps == 2000 and len(good.anchors) == 600 and good.switch_steps == [1500]
    for over, needle in (({"format": "x"}, RECORD_FORMAT), ({"steps": 0}, "steps"), ({"steps": "2"}, "steps"),
                         ({"switch_steps": [5000]}, "switch_steps"), ({"cycle_starts": [3, 2]}, "cycle_starts"),
                         ({"anchors": [[1, 0.0, "a", 0.0]]}, "anchors"), ({"anchors": [[1, 0, 0, 0], [1, 0, 0, 0]]},
                                                                          "anchors")):
        with pytest.raises(ValueError, match=needle) as e:
            load_record(_record(tmp_path, **over))
        assert "\n" not in str(e.value)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a JSON session record"):
        load_record(tmp_path / "junk.json")


@pytest.mark.slow
def test_demo_replay_cli_reruns_a_record_without_the_scripted_human(tmp_path):
    """``demo --replay``: the record's config and engine, the held anchor as the only human (scripted off), the
    switch at the recorded step; result.json says so."""
    from torch_hri.experiments import hri_demo

    rec = _record(tmp_path)
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "r"), "--replay", str(rec)]) in (0, 3)
    res = json.loads((tmp_path / "r" / "result.json").read_text())
    live = res["live"]
    assert live["mode"] == "replay" and live["switch_steps"] == [1500] and live["held_steps"] == 600
    assert live["scripted_human"] is False and res["engine"]["used"] == "eager"
    assert res["config"]["human"]["scripted"] is False
