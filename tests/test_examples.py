"""examples/ as a user meets them: each script runs as it stands in a subprocess, from a temporary
directory (not the repo root), exits 0, and prints/writes numbers that are right."""

from __future__ import annotations

import ast
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("*.py"))


def _run(script: str, cwd: Path, *args: str, timeout: float = 300) -> str:
    cwd.mkdir(parents=True, exist_ok=True)
    r = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, f"{script} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    return r.stdout


def test_every_script_is_documented_and_listed():
    readme = (EXAMPLES / "README.md").read_text()
    assert SCRIPTS == ["opfb_own_model.py", "own_controller_panda.py", "tensorboard_run.py"]
    for name in SCRIPTS:
        src = (EXAMPLES / name).read_text()
        doc = ast.get_docstring(ast.parse(src))
        assert doc and f"python examples/{name}" in doc, name  # what it shows and how to run it
        assert '"--out"' in src and len(src.splitlines()) <= 95, name
        assert f"python examples/{name}" in readme, name


def _scipy_discounted_gain(res: dict) -> np.ndarray:
    """K of min Σ γ^k (yᵀQy + uᵀRu) by scipy: the discount folded in as A → √γA, B → √γB."""
    from scipy.linalg import solve_discrete_are

    A, B, C, Q, R = (np.array(res[k], dtype=float) for k in ("A", "B", "C", "Q", "R"))
    s = math.sqrt(res["gamma"])
    As, Bs = s * A, s * B
    P = solve_discrete_are(As, Bs, C.T @ Q @ C, R)
    return np.linalg.solve(R + Bs.T @ P @ Bs, Bs.T @ P @ As)  # ũ = −Kx̃ ⇔ u = −Kx in the original scale


@pytest.mark.parametrize("method", ["vi", pytest.param("pi", marks=pytest.mark.slow)])
def test_opfb_own_model_learns_the_scipy_dare_gain(tmp_path, method):
    out = tmp_path / "opfb"
    stdout = _run("opfb_own_model.py", tmp_path / "cwd", "--out", str(out), "--episodes", "4", "--steps", "200",
                  "--method", method)
    res = json.loads((out / "result.json").read_text())
    K_ref = _scipy_discounted_gain(res)
    K_dare, K_learned = np.array(res["K_dare"])[None], np.array(res["K_learned"])[None]
    np.testing.assert_allclose(K_dare, K_ref, rtol=1e-9, atol=1e-12)  # the package's DARE is scipy's
    rel = np.linalg.norm(K_learned - K_ref) / np.linalg.norm(K_ref)
    assert res["converged"] and res["dare_converged"] and rel < 1e-4
    printed = float(re.search(r"relative gain error .* = (\S+)", stdout).group(1))
    dare_err = np.linalg.norm(K_dare - K_ref) / np.linalg.norm(K_ref)  # ~1e-12: how far the two references differ
    assert printed == pytest.approx(rel, rel=0.01, abs=dare_err + 1e-12)  # the printed number is the scipy-checked one
    assert "converged = True" in stdout
    # the learned gain stabilises the marginally stable drive (its rigid-body mode has |λ| = 1)
    A, B = np.array(res["A"]), np.array(res["B"])
    assert np.abs(np.linalg.eigvals(A)).max() == pytest.approx(1.0, abs=1e-9)
    assert np.abs(np.linalg.eigvals(A - B @ K_learned)).max() < 0.999


@pytest.mark.slow
def test_opfb_own_model_default_out_is_relative_to_the_cwd(tmp_path):
    _run("opfb_own_model.py", tmp_path, "--episodes", "3", "--steps", "200", "--method", "pi")
    assert (tmp_path / "runs" / "example_opfb_own_model" / "result.json").is_file()


@pytest.mark.slow
def test_own_controller_panda_runs_in_table_ii(tmp_path):
    out = tmp_path / "ct"
    stdout = _run("own_controller_panda.py", tmp_path / "cwd", "--out", str(out), "--t-final", "0.5")
    res = json.loads((out / "result.json").read_text())
    ctrl = res["controllers"]
    assert list(ctrl) == ["pd", "example_ct"]
    ct, pd = ctrl["example_ct"], ctrl["pd"]
    # a model-based law on a ±20 % perturbed plant tracks the 10 cm circle to millirad accuracy (the
    # circle's joint excursions are ~0.1 rad); it is no worse than the tuned franka_ros PD
    assert math.isfinite(ct["average_error"]) and 0 < ct["average_error"] < 5e-3
    assert ct["average_error"] < 1.5 * pd["average_error"]
    assert ct["joint_limit_violations"] == 0 and ct["finite"]
    for name in ("pd", "example_ct"):
        printed = float(re.search(rf"^  {name}\s+average error (\S+) rad", stdout, re.M).group(1))
        assert printed == pytest.approx(ctrl[name]["average_error"], rel=1e-3)
    assert "example_ct" in (out / "config.yaml").read_text()


@pytest.mark.slow
def test_tensorboard_run_writes_and_reads_back_the_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "tb_run"
    stdout = _run("tensorboard_run.py", tmp_path / "cwd", "--out", str(out), "--episodes", "4", "--steps", "300")
    for tag in ("opfb/dP", "opfb/gain_rel_err", "opfb/rank", "opfb/residual"):
        assert re.search(rf"^  {re.escape(tag)}\s+\d+ points, last", stdout, re.M), tag
    assert f"tensorboard --logdir {out}" in stdout
    acc = EventAccumulator(str(out / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"opfb/dP", "opfb/gain_rel_err", "opfb/rank", "opfb/residual", "opfb/p0/0"} <= tags
    res = json.loads((out / "result.json").read_text())
    gain = acc.Scalars("opfb/gain_rel_err")
    assert len(gain) == res["iterations"] and gain[-1].step == res["iterations"]
    # the last logged gain error is the run's final one, and the paper's VI learns the DARE gain closely
    assert gain[-1].value == pytest.approx(res["K_rel_err"], rel=1e-3) and res["K_rel_err"] < 1e-3
    printed = float(re.search(r"^  opfb/gain_rel_err\s+\d+ points, last \(iteration \d+\) = (\S+)", stdout,
                              re.M).group(1))
    assert printed == pytest.approx(gain[-1].value, rel=1e-3)
    assert acc.Scalars("opfb/rank")[-1].value == 36  # (n + mN)(n + mN + 1)/2 with n = 4, m = 1, N = 4
