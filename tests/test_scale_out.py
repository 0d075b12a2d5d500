"""Sharded runs (torch_hri.shards): same records whatever the backend, worker count or shard order;
resume after an interruption, extension to more trials, one-line errors; the sweep command."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from torch_hri.cli import run_cli
from torch_hri.config import load_config, to_dict
from torch_hri.experiments import inner_eval, panda_trials, sweep
from torch_hri.experiments.inner_eval import merge_trial_shards, randomized_trials, trial_shard
from torch_hri.inner.config import InnerLoopConfig
from torch_hri.shards import Shard, ShardOutcome, ShardStore, plan_shards, run_shards

ROOT = Path(__file__).resolve().parents[1]
PANDA = ["--config", "configs/panda_tracking.yaml", "--set", "sim.t_final=0.1", "--set", "output.progress=false"]


def _strip(rec):
    """A trials/sweep record without its wall times and run info (the only parts allowed to differ)."""
    if isinstance(rec, dict):
        return {k: _strip(v) for k, v in rec.items() if k not in ("wall_s", "run", "provenance", "backend")}
    if isinstance(rec, list):
        return [_strip(v) for v in rec]
    return rec


def _same(a, b) -> bool:
    """Equal after :func:`_strip`, NaN equal to NaN (short horizons have no late-window samples)."""
    return json.dumps(_strip(a), sort_keys=True) == json.dumps(_strip(b), sort_keys=True)


@pytest.fixture(scope="module")
def ours(one_thread):
    return load_config(InnerLoopConfig, "configs/inner_2dof_ours.yaml", ["sim.t_final=0.05"])


def test_plan_and_store(tmp_path):
    assert [(s.index, s.start, s.size) for s in plan_shards(10, 4)] == [(0, 0, 4), (1, 4, 4), (2, 8, 2)]
    with pytest.raises(ValueError, match="--batch: must be >= 1"):
        plan_shards(10, 0)
    with pytest.raises(ValueError, match="--trials: must be >= 1"):
        plan_shards(0, 4)
    store, s = ShardStore(tmp_path, "k1"), Shard(1, 4, 4)
    assert store.load(s) is None
    store.save(ShardOutcome(s, {"x": [1.5]}, 0.1))
    assert store.load(s).result == {"x": [1.5]} and store.load(s).resumed
    assert ShardStore(tmp_path, "k2").load(s) is None  # another study: its own folder
    store.path(s).write_text(json.dumps({"key": "k1", "shard": {"index": 1, "start": 0, "size": 4}, "result": {}}))
    with pytest.raises(ValueError, match=r"shard file '.*shard-000001-n4.json' is not readable \(not a shard"):
        store.load(s)


def test_local_backend_never_imports_ray():
    code = ("import sys\n"
            "from torch_hri.config import load_config\n"
            "from torch_hri.inner.config import InnerLoopConfig\n"
            "from torch_hri.experiments import inner_eval, panda_trials, sweep\n"
            "from torch_hri.experiments.cli import main\n"
            "cfg = load_config(InnerLoopConfig, 'configs/inner_2dof_ours.yaml', ['sim.t_final=0.01'])\n"
            "inner_eval.randomized_trials(cfg, 4, ['ablf_nn'], batch=2, progress=False)\n"
            "assert 'ray' not in sys.modules, sorted(m for m in sys.modules if m.startswith('ray'))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr[-2000:]


def test_inner_shards_are_independent_of_order_and_batching(ours):
    """Shards run in any order (or on any worker) give the same summaries; one shard of all trials
    draws exactly what the unsharded study drew (shard 0 keeps the base seed)."""
    names = ["ablf_nn", "model_based"]
    out = randomized_trials(ours, 10, names, seed=3, batch=4, progress=False)
    assert out["backend"] == "local" and out["n_trials"] == 10 and out["run"]["shards"] == 3
    payload = {"config": to_dict(ours), "names": names, "t_final": ours.sim.t_final, "seed": 3, "frac": 0.9,
               "force_max": 3.0, "mass_spread": 0.3, "start": "rest"}
    shards = plan_shards(10, 4)
    by_index = {s.index: trial_shard(payload, s) for s in reversed(shards)}
    merged = merge_trial_shards([by_index[s.index] for s in shards], shards, names)
    assert _same(merged, out["controllers"])
    one = randomized_trials(ours, 10, names, seed=3, progress=False)  # batch None: a single shard
    assert one["run"]["shards"] == 1 and one["controllers"]["ablf_nn"]["violations"] == 0


def test_inner_cli_resume_and_extension(tmp_path, capsys):
    args = ["--config", "configs/inner_2dof_ours.yaml", "--out", str(tmp_path), "--set", "sim.t_final=0.05",
            "--set", "plots=false", "--set", "tb_every=0", "--set", "controllers=[ablf_nn,ablf_no_nn]",
            "--no-progress", "--batch", "3"]
    assert run_cli(inner_eval.main, args + ["--trials", "6"]) == 0, capsys.readouterr().err
    first = json.loads((tmp_path / "trials.json").read_text())
    assert first["backend"] == "local" and first["n_trials"] == 6 and set(first["controllers"]) == {"ablf_nn", "ablf_no_nn"}
    files = sorted(tmp_path.glob("shards/*/shard-*.json"))
    assert len(files) == 2
    files[1].unlink()  # an interrupted run: one shard missing
    assert run_cli(inner_eval.main, args + ["--trials", "6"]) == 0
    again = json.loads((tmp_path / "trials.json").read_text())
    assert again["run"]["resumed_shards"] == 1 and _same(again, first)
    assert run_cli(inner_eval.main, args + ["--trials", "8"]) == 0  # extension: 2 shards reused, 1 new (2 trials)
    ext = json.loads((tmp_path / "trials.json").read_text())
    assert ext["n_trials"] == 8 and ext["run"]["resumed_shards"] == 2 and ext["run"]["computed_trials"] == 2


def test_panda_extension_reuses_finished_shards(tmp_path, capsys):
    args = PANDA + ["--out", str(tmp_path), "--batch", "2"]
    assert run_cli(panda_trials.main, args + ["--trials", "2"]) == 0, capsys.readouterr().err
    short = json.loads((tmp_path / "trials.json").read_text())
    assert short["backend"] == "local" and short["n_trials"] == 2
    capsys.readouterr()
    assert run_cli(panda_trials.main, args + ["--trials", "3"]) == 0
    assert "resuming: 2 of 3" in capsys.readouterr().out
    long = json.loads((tmp_path / "trials.json").read_text())
    assert long["records"][:2] == short["records"] and long["run"]["computed_trials"] == 1
    assert [r["index"] for r in long["records"]] == [0, 1, 0]  # index within its shard, as before shards


@pytest.mark.parametrize("extra, needle", [
    (["--backend", "spark"], "--backend: invalid choice"),
    (["--batch", "0"], "--batch"),
    (["--workers", "0"], "--workers: must be >= 1"),
    (["--address", "127.0.0.1:6379"], "--address: only with --backend ray"),
])
def test_bad_backend_flags_are_one_line_errors(tmp_path, capsys, extra, needle):
    out = tmp_path / "o"
    rc = run_cli(panda_trials.main, PANDA + ["--out", str(out), "--trials", "2"] + extra)
    err = capsys.readouterr().err
    assert rc in (1, 2) and needle in err and err.count("\n") == 1, err
    assert not out.exists()  # nothing written
    rc = run_cli(inner_eval.main, ["--out", str(out), "--trials", "2"] + extra)
    err = capsys.readouterr().err
    assert rc in (1, 2) and needle in err and err.count("\n") == 1 and not out.exists(), err


# ------------------------------------------------------------------------------------------ sweep


def _sweep_file(tmp_path, body: str) -> str:
    p = tmp_path / "sweep.yaml"
    p.write_text("experiment: inner eval\nconfig: configs/inner_2dof_ours.yaml\n"
                 "set: [sim.t_final=0.02, plots=false, tb_every=0, 'controllers=[ablf_nn]']\n"
                 "args: [--no-progress]\n" + body)
    return str(p)


def test_grid_sweep_writes_json_csv_and_heat_map(tmp_path, capsys):
    cfg = _sweep_file(tmp_path, "grid:\n  ablf.K2: [[2.0, 2.0], [6.0, 6.0]]\n  nn.gamma: [100.0, 300.0]\n"
                                "metrics:\n  margin: controllers.ablf_nn.min_margin\n"
                                "  worst_z1: max(controllers.ablf_nn.max_abs_z1)\n  nope: controllers.pd.min_margin\n")
    out = tmp_path / "s"
    assert run_cli(sweep.main, ["--config", cfg, "--out", str(out), "--no-progress"]) == 0, capsys.readouterr().err
    res = json.loads((out / "sweep.json").read_text())
    assert res["backend"] == "local" and res["keys"] == ["ablf.K2", "nn.gamma"] and len(res["points"]) == 4
    p = res["points"]
    assert [pt["overrides"]["nn.gamma"] for pt in p] == [100.0, 300.0, 100.0, 300.0]
    assert all(0 < pt["metrics"]["margin"] < 1.2 and pt["metrics"]["worst_z1"] > 0 for pt in p)
    # a metric the result does not have: every point is marked failed with that cause, the sweep finishes
    assert all(pt["failed"] and pt["cause"] == "missing metric" and pt["metrics"]["nope"] is None for pt in p)
    assert len((out / "sweep.csv").read_text().splitlines()) == 5 and (out / "sweep.png").stat().st_size > 1000
    assert run_cli(sweep.main, ["--config", cfg, "--out", str(out), "--no-progress"]) == 0  # resumed: same points
    assert _same(json.loads((out / "sweep.json").read_text())["points"], p)


def test_random_sweep_and_bad_sweep_configs(tmp_path, capsys):
    cfg = _sweep_file(tmp_path, "mode: random\nrandom: {n: 3, seed: 1, ranges: {nn.gamma: [10.0, 1000.0]}, log: [nn.gamma]}\n"
                                "metrics: {margin: controllers.ablf_nn.min_margin}\n")
    out = tmp_path / "r"
    assert run_cli(sweep.main, ["--config", cfg, "--out", str(out), "--no-progress"]) == 0, capsys.readouterr().err
    p = json.loads((out / "sweep.json").read_text())["points"]
    assert len(p) == 3 and all(10.0 <= pt["overrides"]["nn.gamma"] <= 1000.0 and not pt["failed"] for pt in p)
    for body, needle in [("grid: {ablf.K9: [1]}\nmetrics: {m: a}\n", "unknown config key 'ablf.K9'"),
                         ("grid: {nn.gamma: [abc]}\nmetrics: {m: a}\n", "nn.gamma"),
                         ("grid: {nn.gamma: [1.0]}\nmetrics: {}\n", "metrics"),
                         ("grid: {nn.gamma: [1.0]}\nmetrics: {m: 'median(x)'}\n", "reductions are max, min, mean"),
                         ("experiment: rocket\ngrid: {nn.gamma: [1.0]}\nmetrics: {m: a}\n", "experiment")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(Path(_sweep_file(tmp_path, body)).read_text())
        out = tmp_path / "never"
        assert run_cli(sweep.main, ["--config", str(bad), "--out", str(out)]) == 1
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1 and not out.exists(), (body, err)


# ------------------------------------------------------------------------------------------ ray



@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_gives_the_local_records_bit_for_bit(tmp_path, local_ray, capsys):
    args = PANDA + ["--trials", "4", "--batch", "2"]
    assert run_cli(panda_trials.main, args + ["--out", str(tmp_path / "l")]) == 0, capsys.readouterr().err
    assert run_cli(panda_trials.main, args + ["--out", str(tmp_path / "r"), "--backend", "ray", "--workers", "2"]) == 0
    loc, ray_ = (json.loads((tmp_path / d / "trials.json").read_text()) for d in ("l", "r"))
    assert ray_["backend"] == "ray" and ray_["run"]["workers"] == 2 and ray_["n_trials"] == 4
    assert ray_["records"] == loc["records"] and ray_["summary"] == loc["summary"]
    iargs = ["--config", "configs/inner_2dof_ours.yaml", "--set", "sim.t_final=0.05", "--set", "plots=false",
             "--set", "tb_every=0", "--trials", "6", "--batch", "2", "--no-progress"]
    assert run_cli(inner_eval.main, iargs + ["--out", str(tmp_path / "il")]) == 0
    assert run_cli(inner_eval.main, iargs + ["--out", str(tmp_path / "ir"), "--backend", "ray", "--workers", "1"]) == 0
    il, ir = (json.loads((tmp_path / d / "trials.json").read_text()) for d in ("il", "ir"))
    assert ir["backend"] == "ray" and _same(ir, il)


@pytest.mark.slow
def test_ray_records_a_failing_shard_and_keeps_the_others(local_ray):
    def fail_on_odd(payload, shard):  # a local function: Ray ships it by value (the test module is not importable there)
        if shard.index % 2:
            raise ValueError(f"odd shard {shard.index}\nsecond line")
        return {"v": shard.index * payload["k"]}

    outcomes, info = run_shards(fail_on_odd, {"k": 2}, plan_shards(4, 1), backend="ray", workers=2, progress=False)
    assert [o.ok for o in outcomes] == [True, False, True, False], [(o.cause, o.error) for o in outcomes]
    assert info["failed_shards"] == 2 and outcomes[1].cause == "ValueError" and outcomes[1].error == "odd shard 1"
    assert [o.result for o in outcomes if o.ok] == [{"v": 0}, {"v": 4}]


def test_unreachable_address_is_a_one_line_error(tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "o"
    rc = run_cli(panda_trials.main, PANDA + ["--out", str(out), "--trials", "2", "--backend", "ray",
                                             "--address", "127.0.0.1:1"])
    err = capsys.readouterr().err
    assert rc == 1 and "--address: no Ray cluster reachable at 127.0.0.1:1" in err and err.count("\n") == 1
    assert not out.exists()
