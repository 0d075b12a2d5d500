"""The double loop end to end (a reduced eval.hri_demo run), its checkpoint, its bounds and bad input."""

import json
import os

import pytest
import torch

from torch_hri.cli import run_cli
from torch_hri.config import apply_overrides
from torch_hri.hri.admittance import impedance_from_gain
from torch_hri.hri.double_loop import (
    CHECKPOINT_FORMAT,
    DoubleLoop,
    HRIDemoConfig,
    load_checkpoint,
)
from torch_hri.outer import greedy_gain

from torch_hri.experiments import hri_demo as hri_demo

#: the idealised demo (exact sensors, the dataclass defaults): the default config is the paper's heavier experiment
IDEAL = "configs/hri_demo_ideal.yaml"

# 3 episodes of 1 s (distinct s1:s2 ratios per axis), 1 s of behaviour law, 1 s of the learned law
REDUCED = ["phases.collect=3", "phases.segment=1", "phases.learn=1", "phases.apply=1", "phases.replay=0", "output.progress=false",
           "output.tb_every=50", "outer.method=vi", "human.noise_std=0.0"]  # VI on clean data (indirect: below)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("hri_demo")
    argv = ["--out", str(out), "--config", IDEAL] + sum((["--set", s] for s in REDUCED), [])
    assert run_cli(hri_demo.main, argv) == 0
    return out, json.loads((out / "result.json").read_text())


@pytest.mark.slow
def test_reduced_demo_writes_everything(demo):
    out, res = demo
    for name in ("report.md", "result.json", "config.yaml", "checkpoint.pt", "fig16_interaction_force.png",
                 "impedance_learned_vs_model.png", "joint_errors_bounds.png", "torques.png", "opfb_convergence.png"):
        assert (out / name).is_file(), name
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())
    report = (out / "report.md").read_text()
    assert "![fig16_interaction_force.png](fig16_interaction_force.png)" in report
    assert set(res["phases"]) == {"collect", "learn", "apply"}
    assert res["summary"]["finite"] and res["summary"]["sim_time_s"] == pytest.approx(5.0)
    sm = res["summary"]
    # the loop's own time: its steps, without setup, the solve or the report (so below the whole run's)
    assert 0 < sm["loop_wall_s"] < sm["run_time_s"]
    assert sm["realtime_factor"] == pytest.approx(sm["sim_time_s"] / sm["loop_wall_s"])
    assert 0 < sm["step_us"]["p50"] <= sm["step_us"]["p99"]
    assert 0.2 * sm["loop_wall_s"] < sm["step_us"]["p50"] * 1e-6 * 5000 < 1.5 * sm["loop_wall_s"]
    for key in ("impedance", "K_learned", "K_model", "K_rel_err", "opfb", "config"):
        assert key in res
    assert all(res["opfb"]["converged"])
    # 3 episodes × (100 − N) windows, rank (n+mN)(n+mN+1)/2 = 36 on the estimated subspace
    assert res["opfb"]["windows_per_axis"] == 3 * (100 - 4)
    assert res["opfb"]["rank"] == [36, 36, 36]
    assert res["warnings"] == []  # clean rank, converged, finite, noise-free sensor: nothing to flag


@pytest.mark.slow
def test_bounds_and_limits_held(demo):
    _, res = demo
    s = res["summary"]
    assert s["bounds_held"] and s["min_margin_rad"] > 0
    assert s["joint_limit_violations"] == 0 and s["min_joint_limit_margin_rad"] > 0
    assert max(res["max_abs_torque"][:4]) <= 87.0 + 1e-9 and max(res["max_abs_torque"][4:]) <= 12.0 + 1e-9
    # the inner loop tracks the virtual reference to well under a millimetre
    for p in res["phases"].values():
        assert p["tcp_tracking_error_rms_m"] < 5e-4


@pytest.mark.slow
def test_learned_impedance_is_near_the_model_optimum(demo):
    """Even from 3 s of data the x and z damping/stiffness land near the DARE optimum (docs/hri_demo.md)."""
    _, res = demo
    for ax in ("x", "z"):
        imp = res["impedance"][ax]
        for key in ("damping", "stiffness"):
            rel = abs(imp["learned"][key] - imp["model"][key]) / abs(imp["model"][key])
            assert rel < 0.35, (ax, key, imp)
    # the model optimum adds positive damping and stiffness (sign convention of eq. 5)
    assert all(res["impedance"][ax]["model"]["stiffness"] > 0 for ax in ("x", "y", "z"))


@pytest.mark.slow
def test_checkpoint_round_trip(demo):
    out, res = demo
    cfg, adm, comp, ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["format"] == CHECKPOINT_FORMAT
    pr = ck["probe"]
    # the reloaded modules answer the probe exactly as the live ones did when saving
    assert torch.equal(adm.law(pr["u_hist"], pr["y_hist"]), pr["u"])
    assert torch.equal(comp(pr["signals"])[0], pr["nn_out"])
    assert float(comp.weight_norm().max()) > 0  # the network did adapt during the run
    # and the law is eq. 32 of the saved P̄ on every converged axis
    L = greedy_gain(ck["Pbar"], torch.full((3, 1, 1), cfg.outer.R, dtype=torch.float64),
                    torch.full((3,), ck["gamma"], dtype=torch.float64), 1)
    assert torch.allclose(adm.L, L, rtol=1e-12, atol=0)
    assert torch.allclose(ck["K_learned"][:, 0], torch.tensor(res["K_learned"], dtype=torch.float64))
    assert impedance_from_gain(ck["K_model"]).stiffness.shape == (3,)


def test_bad_input(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a torch_hri.hri_demo"):
        load_checkpoint(tmp_path / "other.pt")
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "a"), "--set", "outer.gamma_typo=0.9"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: unknown config key 'outer.gamma_typo'") and "outer.discount_rate" in err
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "b"), "--set", "phases.learn=1.5"]) == 1
    assert "phases.learn" in capsys.readouterr().err
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "c"), "--set", "outer.method=lstd"]) == 1
    assert "outer.method" in capsys.readouterr().err
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "d"), "--set", "inner.feedforward=full"]) == 1
    assert "inner.feedforward" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in "bcd")  # nothing written before the checks
    with pytest.raises(ValueError, match="multiple of the inner-loop step"):
        DoubleLoop(apply_overrides(HRIDemoConfig(), ["outer.h=0.0105"]))


def test_projected_sums_recover_clean_rank_and_reject_short_data():
    """On data of the exact model the projection keeps the identifiable rank (36); too few windows raise."""
    from torch_hri.hri.double_loop import true_outer_model
    from torch_hri.outer import exploration_signal, form_sums, simulate_episodes

    cfg = HRIDemoConfig()
    m = true_outer_model(cfg)
    g = torch.Generator().manual_seed(0)
    xi0 = (torch.rand(3, 4, 4, generator=g, dtype=torch.float64) * 2 - 1) * 0.05
    eps = simulate_episodes(m, None, 4, xi0, exploration_signal(120, 1, scale=1.0))
    data = form_sums(eps.u, eps.y, 4, sums="qr", project_rank=8)
    assert data.data_rank.tolist() == [36, 36, 36]
    with pytest.raises(ValueError, match="fewer than the 136 unknowns"):
        form_sums(eps.u[:, :1, :40], eps.y[:, :1, :40], 4, project_rank=8)
    with pytest.raises(ValueError, match="project_rank"):
        form_sums(eps.u, eps.y, 4, project_rank=0)


def _fake_run(n: int = 50):
    """0.5 s of logs (log_every = 10 at 1 kHz): the arm swings, the human's target circles the TCP."""
    from torch_hri.robots.panda import PANDA_HOME

    t = torch.arange(n, dtype=torch.float64) * 0.01
    q = torch.tensor(PANDA_HOME, dtype=torch.float64) + 0.3 * torch.sin(4 * t)[:, None] * torch.tensor(
        [1.0, 0.5, 0.0, 0.5, 0.0, 0.5, 0.0], dtype=torch.float64)
    x = torch.zeros(n, 3, dtype=torch.float64)
    x_d = torch.stack([0.08 * torch.cos(6 * t), 0.08 * torch.sin(6 * t), 0.04 + 0 * t], -1)
    logs = {"t": t, "q": q, "x": x, "xd": torch.zeros_like(x), "x_d": x_d, "phase": (t >= 0.25).long()}
    return type("R", (), {"logs": logs})()


def test_render_reports_cleanly(tmp_path):
    """--render writes a real H.264 MP4 or says in one line that it cannot; it never fails the run."""
    res = _fake_run()
    cfg = HRIDemoConfig()  # 25 fps, 480x360: 0.49 s of logs -> 13 frames
    line = hri_demo.render(tmp_path, res, cfg)
    assert line.startswith("render: ") and "\n" not in line
    video = tmp_path / hri_demo.VIDEO
    assert ("wrote" in line) == video.is_file(), line
    assert not list((tmp_path / "render").glob("*.npz"))  # the frame data handed to the child is gone
    if video.is_file():
        assert video.stat().st_size > 10_000
        info = hri_demo.read_video_info(video)
        assert info["frames"] == 13 and info["size"] == (480, 360) and info["fps"] == 25
        assert info["codec"] == "h264" and info["pix_fmt"].startswith("yuv420p")
    # a GL backend that cannot load is the clean one-line skip, with no video left behind
    old = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "no-such-backend"
    try:
        line = hri_demo.render(tmp_path / "none", res, cfg)
    finally:
        if old is None:
            del os.environ["MUJOCO_GL"]
        else:
            os.environ["MUJOCO_GL"] = old
    assert line.startswith("render: ") and line.endswith("skipped") and "\n" not in line
    assert not (tmp_path / "none" / hri_demo.VIDEO).exists()


#: what the default config (the paper's experiment) sets beyond the dataclass defaults (configs/hri_demo_ideal.yaml)
PAPER_EXPERIMENT = [
    "phases.collect=30", "phases.replay=6", "outer.intercept=global", "outer.exploration=multisine",
    "outer.explore_band_hz=[0.2,3.0]", "outer.explore_components=10", "outer.explore_scale=1.8", "inner.k_i=null",
    "inner.K2=null", "inner.nn_sigma=0.1", "sensing.enabled=true", "sensing.force_source=joint_torque_estimate",
    "identification.enabled=true"]


def test_yaml_configs_equal_the_dataclass_defaults_and_say_how_they_differ():
    """configs/hri_demo_ideal.yaml documents the dataclass defaults; configs/hri_demo.yaml (what the CLI reads
    by default) is those plus exactly PAPER_EXPERIMENT; configs/hri_demo_sensing.yaml is the default with a wrist
    sensor instead of the estimate. None may drift from the others."""
    from torch_hri.config import apply_overrides, load_config

    from torch_hri.resources import config_path

    assert load_config(HRIDemoConfig, config_path("hri_demo_ideal.yaml")) == HRIDemoConfig()
    default = load_config(HRIDemoConfig, config_path("hri_demo.yaml"))
    assert default == apply_overrides(HRIDemoConfig(), PAPER_EXPERIMENT)
    assert hri_demo.DEFAULT_CONFIG == "configs/hri_demo.yaml"
    wrist = load_config(HRIDemoConfig, config_path("hri_demo_sensing.yaml"))
    # the wrist sensor has no torque sensors to identify the model from
    assert wrist == apply_overrides(default, ["sensing.force_source=wrist_ft", "identification.enabled=false"])


@pytest.mark.slow
def test_indirect_method_runs_in_the_demo(tmp_path):
    """outer.method=indirect: the identified window model's DARE gives the law; its own warnings are reported."""
    out = tmp_path / "ind"
    argv = ["--out", str(out), "--config", IDEAL, "--set", "output.plots=false", "--set", "output.tensorboard=false"] + \
        sum((["--set", s] for s in REDUCED), []) + ["--set", "outer.method=indirect", "--set", "human.noise_std=0.1"]
    assert run_cli(hri_demo.main, argv) == 0
    res = json.loads((out / "result.json").read_text())
    assert res["opfb"]["method"] == "indirect" and all(res["opfb"]["converged"])
    assert max(res["K_rel_err"]) < 0.5  # 3 s of closed-loop data; the full demo is in docs/hri_demo.md
    assert isinstance(res["warnings"], list) and all(w.startswith("axis ") for w in res["warnings"])


@pytest.mark.slow
def test_demo_with_sensing_on(demo, tmp_path, capsys):
    """sensing.enabled: the controller sees the JointSensor's readings and its torque goes through the command
    path (the model-derived, lag-aware inner gains of configs/hri_demo_sensing.yaml); the run keeps its bounds
    and reports the per-step command metrics (the exact-sensor run has none). A bad sensing key is a one-line
    error naming it, before anything is written."""
    out = tmp_path / "sens"
    # Sec. 4.2's 11-48 Hz exploration: its held steps are what drive the command path's rate limiter here
    sets = REDUCED + ["output.plots=false", "output.tensorboard=false", "outer.exploration=paper", "outer.explore_scale=1.0"]
    argv = ["--out", str(out), "--config", "configs/hri_demo_sensing.yaml"] + sum((["--set", s] for s in sets), [])
    assert run_cli(hri_demo.main, argv) == 0
    res = json.loads((out / "result.json").read_text())
    assert res["config"]["sensing"]["enabled"] and res["config"]["inner"]["k_i"] is None
    s = res["summary"]
    assert s["finite"] and s["bounds_held"] and s["joint_limit_violations"] == 0
    for p in res["phases"].values():
        assert p["tcp_tracking_error_rms_m"] < 1e-3
    cmd = res["sensing"]["command"]
    assert len(cmd["max_torque_rate"]) == 7 and 0 < cmd["p99_torque_rate"] < 1000
    assert cmd["velocity_limit_violations"] == 0
    # the held u steps every h (and the episode starts) put torque steps above 1000 N m/s into the
    # pre-limiter command; what the motors get never changes faster than libfranka's 1000 N m/s
    assert max(cmd["max_torque_rate"]) > 1000.0 and cmd["torque_rate_violations"] > 0
    assert max(cmd["max_applied_torque_rate"]) <= 1000.0 * (1 + 1e-9)
    assert 0 < cmd["rate_limiter_active_fraction"] < 0.01
    assert demo[1]["sensing"] == {"enabled": False}
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "bad"), "--set", "sensing.dq_source=encoder"]) == 1
    assert "sensing.dq_source" in capsys.readouterr().err and not (tmp_path / "bad").exists()



