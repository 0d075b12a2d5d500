"""Run directories, provenance, safe loading of untrusted torch files and the CLI error rule."""

import json
import os

import pytest
import torch

from torch_hri.cli import run_cli
from torch_hri.io import atomic_torch_save, safe_torch_load
from torch_hri.runs import config_hash, prepare_run_dir, provenance

FAST_OPFB = ["--no-progress", "--set", "method=pi", "--set", "episodes=4", "--set", "steps=300"]


pytestmark = pytest.mark.usefixtures("one_thread")


def test_prepare_run_dir_rules(tmp_path):
    out = tmp_path / "run"
    assert prepare_run_dir(out) == out and out.is_dir()
    assert prepare_run_dir(out) == out  # empty: reusable
    (out / "result.json").write_text("{}")
    (out / "tb").mkdir()
    (out / "tb" / "events.out.tfevents.1").write_text("x")
    (out / "mine.txt").write_text("keep")
    with pytest.raises(ValueError, match="already holds a run.*--overwrite"):
        prepare_run_dir(out)
    assert prepare_run_dir(out, resumable=True) == out and (out / "result.json").exists()
    prepare_run_dir(out, overwrite=True, extra_records=("mine.txt",))
    assert sorted(p.name for p in out.iterdir()) == []
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        prepare_run_dir(f)
    with pytest.raises(ValueError, match="lies under the file"):
        prepare_run_dir(f / "sub")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_read_only_out_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(ValueError, match="permission denied"):
            prepare_run_dir(ro / "run")
    finally:
        ro.chmod(0o700)


def test_provenance_records_versions_and_config_hash():
    rec = provenance({"a": 1, "b": [1, 2]}, "demo")
    for k in ("torch_hri", "git_commit", "torch", "mujoco", "numpy", "python", "command", "config_sha256"):
        assert k in rec, k
    assert rec["torch"] == torch.__version__
    assert config_hash({"b": [1, 2], "a": 1}) == rec["config_sha256"] != config_hash({"a": 2, "b": [1, 2]})


def test_cli_refuses_a_used_out_dir_and_overwrite_replaces_the_run(tmp_path, capsys):
    from torch_hri.experiments.opfb_train import main

    out = tmp_path / "run"
    assert run_cli(main, ["--out", str(out)] + FAST_OPFB) == 0
    first = json.loads((out / "result.json").read_text())
    assert first["provenance"]["command"] == "opfb train"
    events = sorted(p.name for p in (out / "tb").iterdir())
    capsys.readouterr()
    assert run_cli(main, ["--out", str(out)] + FAST_OPFB) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: --out:") and "--overwrite" in err and err.count("\n") == 1
    # a rerun that fails validation with --overwrite changes nothing on disk
    assert run_cli(main, ["--out", str(out), "--overwrite", "--set", "gamma=2"] + FAST_OPFB) == 1
    assert json.loads((out / "result.json").read_text()) == first
    assert run_cli(main, ["--out", str(out), "--overwrite", "--set", "seed=3"] + FAST_OPFB) == 0
    second = json.loads((out / "result.json").read_text())
    assert second["config"]["seed"] == 3 and second["provenance"]["config_sha256"] != first["provenance"]["config_sha256"]
    new_events = sorted(p.name for p in (out / "tb").iterdir())
    assert len(new_events) == 1 and new_events != events  # the old run's TensorBoard events are gone


def test_cli_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, capsys):
    from torch_hri.experiments.opfb_train import main

    f = tmp_path / "afile"
    f.write_text("x")
    assert run_cli(main, ["--out", str(f / "run")] + FAST_OPFB) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: --out:") and err.count("\n") == 1 and "Traceback" not in err
    assert run_cli(main, ["--out", str(f / "run"), "--debug"] + FAST_OPFB) == 1
    assert "Traceback" in capsys.readouterr().err


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))  # creates the marker file if it is ever unpickled


def test_safe_load_refuses_code_corrupt_and_foreign_files(tmp_path):
    marker = tmp_path / "PWNED"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "torch_hri.x", "payload": _Evil(str(marker))}, evil)
    with pytest.raises(ValueError, match="refused to load"):
        safe_torch_load(evil, "checkpoint", "torch_hri.x")
    assert not marker.exists()
    good = atomic_torch_save({"format": "torch_hri.x", "w": torch.ones(3)}, tmp_path / "good.pt")
    assert torch.equal(safe_torch_load(good, "checkpoint", "torch_hri.x")["w"], torch.ones(3))
    with pytest.raises(ValueError, match="not a torch_hri.y file"):
        safe_torch_load(good, "checkpoint", "torch_hri.y")
    data = good.read_bytes()
    cases = {"empty.pt": b"", "trunc.pt": data[: len(data) // 2], "random.pt": os.urandom(2048),
             "text.pt": b"hello world\n"}
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(ValueError, match=f"checkpoint '.*{name}'"):
            safe_torch_load(tmp_path / name, "checkpoint", "torch_hri.x")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        safe_torch_load(tmp_path / "none.pt", "checkpoint")


def test_more_hostile_inputs_get_one_line_errors(tmp_path, capsys):
    """Cases a hostile tester found: usage errors, directories for files, empty --out, bad history files."""
    from torch_hri.experiments.cli import main as torch_hri
    from torch_hri.experiments.opfb_eval import main as eval_main

    for argv, needle in ((["demo", "--out", str(tmp_path / "a"), "--bogus"], "unrecognized arguments: --bogus"),
                         (["demo", "--out", str(tmp_path / "b"), "--config", str(tmp_path)], "is a directory"),
                         (["demo", "--out", ""], "--out: expected a directory path"),
                         (["panda", "trials", "--out", str(tmp_path / "c"), "--force-max", "nan"], "--force-max"),
                         (["demo", "--out", str(tmp_path / "d"), "--set", "phases.collect=1e308"], "phases")):
        rc = torch_hri(argv)
        err = capsys.readouterr().err
        assert rc != 0 and needle in err and err.count("\n") == 1 and "Traceback" not in err, (argv, err)
    run = tmp_path / "run"
    run.mkdir()
    (run / "result.json").write_text("{bad")
    (run / "history.json").write_text("{}")
    assert run_cli(eval_main, ["--run", str(run), "--out", str(tmp_path / "o")]) == 1
    assert "result.json is not valid JSON" in capsys.readouterr().err
    (run / "result.json").write_text('{"K_model": [[1, 2]], "K_learned": "oops", "config": {}}')
    assert run_cli(eval_main, ["--run", str(run), "--out", str(tmp_path / "o")]) == 1
    assert "'K_learned' must be a matrix" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_library_rejects_mixed_dtypes_and_bad_batch_shapes():
    from torch_hri.inner import RBFCompensator
    from torch_hri.outer.policy import OPFBPolicy, WindowHistory

    c = RBFCompensator(2, layout="per_joint")
    _, S = c({k: torch.zeros(1, 2, dtype=torch.float64) for k in c.signal_names})
    W0 = c.W.clone()
    with pytest.raises(TypeError, match="z2: expected torch.float64"):
        c.step(S, torch.zeros(1, 2), 1e-3)
    with pytest.raises(ValueError, match=r"z2: expected shape \(\.\.\., 2\)"):
        c.step(S, torch.zeros(1, 3, dtype=torch.float64), 1e-3)
    assert torch.equal(c.W, W0)
    with pytest.raises(ValueError, match="batch_shape"):
        c.reset((-1,))
    with pytest.raises(TypeError, match="batch_shape"):
        c.reset("ab")
    pol = OPFBPolicy(torch.ones(1, 15, dtype=torch.float64), 1, 3, 4)
    with pytest.raises(TypeError, match="u_hist, y_hist: expected torch.float64"):
        pol(torch.zeros(1, 3), torch.zeros(1, 12))
    with pytest.raises(ValueError, match="N: expected an integer >= 1"):
        OPFBPolicy(torch.ones(1, 3, dtype=torch.float64), 1, 3, 0)
    with pytest.raises(ValueError, match="N: expected an integer >= 1"):
        WindowHistory(1, 1, 3, -1)
    with pytest.raises(ValueError, match="batch: expected an integer >= 1"):
        WindowHistory(0, 1, 3, 4)


def test_result_files_get_the_ordinary_permissions(tmp_path):
    """Atomic writes go through a mkstemp file (mode 0600); the result must have the mode a plain
    open() gives under the process umask, so other users and tools can read results as usual."""
    import os

    from torch_hri.io import atomic_write_json, atomic_write_text

    old = os.umask(0o022)
    try:
        a = atomic_write_json({"x": 1}, tmp_path / "r.json")
        b = atomic_write_text("y", tmp_path / "c.yaml")
    finally:
        os.umask(old)
    assert (a.stat().st_mode & 0o777) == 0o644 and (b.stat().st_mode & 0o777) == 0o644
