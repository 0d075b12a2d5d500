"""Results that say what they are: ``converged`` vs ``reliable``, the exit status of a written but
unreliable result, warnings on stderr and in report.md, and a collect phase too short to learn from."""

import io
import json
import math

import pytest
import torch

from torch_hri.cli import EXIT_PARTIAL, print_warnings, run_cli
from torch_hri.config import apply_overrides, load_config
from torch_hri.outer.config import OPFBConfig
from torch_hri.outer.diagnostics import K_REL_ERR_LIMIT, assess_bellman
from torch_hri.outer.pipeline import run_opfb

pytestmark = pytest.mark.usefixtures("one_thread")

# PI through output noise at β = 1/s, h = 10 ms: the Bellman regression fits the noise (rank 136 for 36)
# and stops by its tolerance with a gain tens of times off (47x at 40 episodes x 1000 steps)
BIASED = ["method=pi", "noise_std=1e-4", "h=0.01", "discount_rate=1", "episodes=10", "steps=300"]
FAST = ["--no-progress", "--set", "episodes=4", "--set", "steps=400"]
# a demo run of 0.6 s: two 0.3 s episodes, learned at the end (no learn/apply phase), no figures
TINY_DEMO = ["phases.collect=0.6", "phases.segment=0.3", "phases.learn=0", "phases.apply=0", "output.progress=false",
             "output.plots=false", "output.tensorboard=false"]


def _sets(keys):
    return sum((["--set", k] for k in keys), [])


def _demo_sets(keys):
    """--set pairs on the idealised demo config (the default one is the paper's longer experiment)."""
    return ["--config", "configs/hri_demo_ideal.yaml"] + _sets(keys)


def test_biased_gain_converges_but_is_not_reliable():
    run = run_opfb(apply_overrides(load_config(OPFBConfig, "configs/opfb_paper.yaml"), BIASED))
    a = run.assessment[0]
    K_err = float(run.metrics.K_rel_err[0])
    assert K_err > 10  # the gain is far off ...
    assert a.converged is True and bool(run.result.converged[0])  # ... yet the iteration stopped by its tolerance
    assert a.reliable is False and run.result.reliable.tolist() == [False]
    assert {"rank_above_structural", "noise_bias", "far_from_reference"} <= set(a.reasons)
    assert run.result.warnings == [a.warnings] and len(a.warnings) >= len(a.reasons)
    assert any(f"{K_err:.3g} (relative) away" in w for w in a.warnings)


def test_clean_results_stay_reliable():
    for over in (["method=pi", "episodes=4", "steps=400"], ["method=indirect", "episodes=4", "steps=400"]):
        run = run_opfb(apply_overrides(OPFBConfig(), over))
        a = run.assessment[0]
        assert (a.converged, a.reliable, a.reasons, a.warnings) == (True, True, [], []), over
        assert float(run.metrics.K_rel_err[0]) < 1e-6


def test_assessment_rules():
    """Each check on its own: what makes a converged gain unreliable, and what does not."""
    g = torch.ones(1, 4, dtype=torch.float64)
    kw = dict(n=4, m=1, N=4, method="pi")
    ok = assess_bellman(36, 36, 1e-14, g, noise_std=0.0, converged=True, K_rel_err=0.01, **kw)
    assert (ok.reliable, ok.reasons) == (True, [])
    far = assess_bellman(36, 36, 1e-14, g, noise_std=0.0, converged=True, K_rel_err=2 * K_REL_ERR_LIMIT, **kw)
    assert (far.converged, far.reliable, far.reasons) == (True, False, ["far_from_reference"])
    nan_ref = assess_bellman(36, 36, 1e-14, g, noise_std=0.0, converged=True, K_rel_err=math.nan, **kw)
    assert nan_ref.reasons == ["far_from_reference"]
    resid = assess_bellman(36, 36, 1e-3, g, noise_std=0.0, converged=True, **kw)
    assert resid.reasons == ["residual"] and not resid.reliable
    assert assess_bellman(36, 36, 1e-3, g, noise_std=0.0, converged=True, n=4, m=1, N=4, method="vi").reliable
    stuck = assess_bellman(36, 36, 1e-14, g, noise_std=0.0, converged=False, **kw)
    assert (stuck.converged, stuck.reliable, stuck.reasons) == (False, False, ["not_converged"])
    assert any("did not converge" in w for w in stuck.warnings)
    bad = assess_bellman(36, 36, 1e-14, g * math.inf, noise_std=0.0, converged=True, K_rel_err=0.0, **kw)
    assert (bad.converged, bad.reliable, bad.reasons) == (False, False, ["not_finite"])
    # every reason has its own warning line
    worst = assess_bellman(40, 60, math.nan, g, noise_std=1e-3, converged=True, K_rel_err=9.0, **kw)
    assert worst.reasons == ["rank_above_structural", "residual", "noise_bias", "far_from_reference"]
    assert len(worst.warnings) == 4


def test_print_warnings_one_line_each():
    buf = io.StringIO()
    assert print_warnings(["axis x: two\n lines", "plain"], file=buf) == 2
    assert buf.getvalue() == "warning: axis x: two lines\nwarning: plain\n"


def test_biased_train_run_is_written_marked_and_exits_partial(tmp_path, capsys):
    from torch_hri.experiments.opfb_eval import main as eval_main
    from torch_hri.experiments.opfb_train import main as train_main

    out = tmp_path / "biased"
    rc = run_cli(train_main, ["--config", "configs/opfb_paper.yaml", "--out", str(out), "--no-progress"] + _sets(BIASED))
    err = capsys.readouterr().err
    assert rc == EXIT_PARTIAL == 3
    res = json.loads((out / "result.json").read_text())
    assert res["converged"] is True and res["reliable"] is False and res["K_rel_err"] > 10
    assert "far_from_reference" in res["unreliable_reasons"]
    lines = err.strip().splitlines()
    assert all(l.startswith("warning: ") for l in lines), lines
    assert lines[:-1] == [f"warning: {w}" for w in res["warnings"]]
    assert "reliable: false" in lines[-1] and f"exit status {EXIT_PARTIAL}" in lines[-1]
    # the figures still come out, and say so; the run's warnings are shown again
    assert run_cli(eval_main, ["--run", str(out)]) == 0
    assert sum(l.startswith(f"warning: run {out}: ") for l in capsys.readouterr().err.splitlines()) == len(res["warnings"])


def test_clean_train_run_exits_0_and_a_stopped_one_exits_partial(tmp_path, capsys):
    from torch_hri.experiments.opfb_train import main as train_main

    assert run_cli(train_main, ["--out", str(tmp_path / "ok"), "--set", "method=pi"] + FAST) == 0
    ok = json.loads((tmp_path / "ok" / "result.json").read_text())
    assert (ok["converged"], ok["reliable"], ok["unreliable_reasons"], ok["warnings"]) == (True, True, [], [])
    assert "warning" not in capsys.readouterr().err
    # VI cut off after 2 iterations: written, converged false, not reliable, exit 3 (it used to be an error, exit 1)
    rc = run_cli(train_main, ["--out", str(tmp_path / "stop"), "--set", "max_iter=2"] + FAST)
    err = capsys.readouterr().err
    stop = json.loads((tmp_path / "stop" / "result.json").read_text())
    assert rc == EXIT_PARTIAL and stop["converged"] is False and stop["reliable"] is False
    assert stop["unreliable_reasons"][0] == "not_converged" and stop["iterations"] == 2
    assert "did not converge in max_iter = 2" in err.splitlines()[-1] and "error:" not in err


def test_collect_too_short_for_the_outer_loop_is_refused_before_any_file(tmp_path, capsys):
    from torch_hri.experiments import hri_demo

    for over, need in ((["phases.collect=2"], "needs at least 2"),  # one 2 s episode, the default indirect method
                       (["phases.collect=4", "outer.method=vi"], "needs at least 3")):
        out = tmp_path / "one"
        assert run_cli(hri_demo.main, ["--out", str(out)] + _demo_sets(over)) == 1
        err = capsys.readouterr().err
        assert err.startswith("error: config key 'phases.collect':") and need in err and err.count("\n") == 1, err
        assert not out.exists()
    out = tmp_path / "short"
    assert run_cli(hri_demo.main, ["--out", str(out), "--set", "phases.segment=0.1", "--set", "phases.collect=0.4"]) == 1
    assert "config key 'phases.segment'" in capsys.readouterr().err and not out.exists()


def test_demo_warnings_reach_stderr_and_report(tmp_path, capsys):
    """0.6 s of collection: the outer loop warns on every axis; the warnings are on stderr, one line each,
    and in report.md, and the exit status follows result.json's ``reliable``."""
    from torch_hri.experiments import hri_demo

    out = tmp_path / "demo"
    rc = run_cli(hri_demo.main, ["--out", str(out)] + _demo_sets(TINY_DEMO))
    err = capsys.readouterr().err
    res = json.loads((out / "result.json").read_text())
    report = (out / "report.md").read_text()
    ws = res["warnings"]
    assert ws and all(w.startswith("axis ") for w in ws)
    printed = [l for l in err.splitlines() if l.startswith("warning: ")]
    assert printed[:len(ws)] == [f"warning: {w}" for w in ws]
    assert "## Warnings" in report and all(f"- {w}" in report for w in ws)
    assert len(res["opfb"]["reliable"]) == 3 and res["reliable"] == all(res["opfb"]["reliable"])
    assert rc == (0 if res["reliable"] else EXIT_PARTIAL)
    # two 0.3 s episodes cannot support the estimate: this run is not reliable, and says so everywhere
    assert rc == EXIT_PARTIAL and res["reliable"] is False
    assert "not reliable" in printed[-1] and "**The learned law is not reliable on axis" in report
    for a, ax in enumerate("xyz"):
        if not res["opfb"]["reliable"][a]:
            assert res["opfb"]["unreliable_reasons"][a] and any(w.startswith(f"axis {ax}: ") for w in ws)
