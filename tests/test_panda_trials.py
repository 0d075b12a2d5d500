"""Small version of eval.panda_trials: randomized starts/forces/masses, summary, checkpoint resume."""

import json

import pytest

from torch_hri.experiments import panda_trials as panda_trials
from torch_hri.cli import run_cli


def test_small_randomized_trials_and_resume(tmp_path, capsys):
    args = ["--config", "configs/panda_tracking.yaml", "--out", str(tmp_path), "--trials", "4", "--batch", "2",
            "--set", "sim.t_final=0.2"]
    assert run_cli(panda_trials.main, args) == 0
    res = json.loads((tmp_path / "trials.json").read_text())
    s = res["summary"]
    assert s["trials"] == 4 and len(res["records"]) == 4
    assert s["bound_violations"] == 0 and s["joint_limit_violations"] == 0 and s["nan_or_diverged"] == 0
    assert 0 < s["smallest_margin"] < 3.0
    recs = res["records"]
    # the draws really differ between trials: initial errors, force amplitudes, link masses
    assert len({tuple(r["z1_0"]) for r in recs}) == 4
    assert len({tuple(r["force_amplitude"]) for r in recs}) == 4
    assert len({tuple(r["mass_scale"]) for r in recs}) == 4
    assert all(0.8 <= m <= 1.2 for r in recs for m in r["mass_scale"][2:])
    capsys.readouterr()
    assert run_cli(panda_trials.main, args) == 0  # same arguments: everything is resumed
    assert "resuming: 4 of 4" in capsys.readouterr().out
    assert json.loads((tmp_path / "trials.json").read_text())["records"] == recs


def test_bad_arguments(tmp_path, capsys):
    assert run_cli(panda_trials.main, ["--out", str(tmp_path), "--init-fraction", "1.5"]) == 1
    assert "--init-fraction" in capsys.readouterr().err


@pytest.mark.slow
def test_a_breaking_trial_is_recorded_and_the_run_goes_on(tmp_path, capsys):
    """Large forces breach the barrier of one trial; its torque turns non-finite. The trial is recorded
    with its cause, the batch's other trials are kept, the run exits 0 and a resume reproduces it."""
    args = ["--config", "configs/panda_tracking.yaml", "--out", str(tmp_path), "--trials", "6", "--batch", "3",
            "--init-fraction", "0.8", "--force-max", "200", "--set", "sim.t_final=1.0", "--set", "output.progress=false",
            # the earlier tuned setting (unbounded eq. 46, k_i = 50 constant as eq. 35 prints it, eq. 48) on ideal
            # sensors: the shipped bounded law, command path and velocity guard do not break here, nor does the
            # held gain
            "--set", "tuned.ablf.t_max=null", "--set", "tuned.ablf.freeze_above=null", "--set", "sensing.enabled=false",
            "--set", "tuned.ablf.k_i=[50,50,50,50,50,50,50]", "--set", "tuned.nn.adaptation=standard",
            "--set", "tuned.ablf.gain_schedule=paper"]
    assert run_cli(panda_trials.main, args) == 0, capsys.readouterr().err
    res = json.loads((tmp_path / "trials.json").read_text())
    s, recs = res["summary"], res["records"]
    assert s["trials"] == 6 and len(recs) == 6 and [r["index"] for r in recs] == [0, 1, 2] * 2
    failed = [r for r in recs if r["failed"]]
    assert len(failed) == s["failed"] >= 1 and sum(s["failure_causes"].values()) == len(failed)
    assert all(r["cause"] in ("non-finite torque", "network weights diverged", "simulation diverged")
               and r["error"] and not r["bounds_held"] for r in failed)
    assert any(not r["failed"] and "average_error" in r for r in recs)  # the others were kept
    shard_file = sorted((tmp_path / "shards").glob("*/shard-*.json"))[0]
    shard_file.write_text("{not json")
    assert run_cli(panda_trials.main, args) == 1
    err = capsys.readouterr().err
    assert f"shard file '{shard_file}' is not readable" in err and err.count("\n") == 1
