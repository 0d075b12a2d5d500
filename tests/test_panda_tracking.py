"""eval.panda_tracking end to end on a short horizon: the result.json contract, figures, CLI errors."""

import json

import pytest

from torch_hri.experiments import arm_tracking, panda_tracking
from torch_hri.cli import run_cli

KEYS = {"average_error", "error_variance", "max_abs_error", "bounds_held", "joint_limit_violations",
        "torque_saturation_fraction", "max_torque_rate", "p99_torque_rate", "torque_rate_violations",
        "velocity_limit_violations"}


@pytest.mark.slow
def test_short_run_writes_the_contract(tmp_path):
    out = tmp_path / "run"
    rc = run_cli(panda_tracking.main, ["--config", "configs/panda_tracking.yaml", "--out", str(out),
                                       "--set", "sim.t_final=0.3", "--set", "output.tensorboard=true"])
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    assert set(res["controllers"]) == {"pd", "pid", "adaptive_nn", "ablf_nn"}
    for name, m in res["controllers"].items():
        assert KEYS <= set(m), name
        assert isinstance(m["average_error"], float) and len(m["max_abs_error"]) == 7
        assert m["bounds_held"] is True and m["joint_limit_violations"] == 0
        assert m["samples"] == 300
        # realistic sensing and libfranka's limits are on by default; rates are of the pre-limiter command
        assert len(m["max_torque_rate"]) == 7 and m["torque_rate_violations"] == 0, name
        assert m["velocity_limit_violations"] == 0 and max(m["max_torque_rate"]) < 1000.0, name
    assert res["sensing"]["enabled"] is True and res["sensing"]["rate_limiter"] is True
    # the ordering after 0.3 s with sensing (measured with the matched learned gains: pd 1.4e-3, pid 8.9e-4,
    # adaptive_nn 1.450e-4, ablf_nn 1.454e-4, ablf_no_nn 2.35e-4 rad)
    e = {k: v["average_error"] for k, v in res["controllers"].items()}
    assert e["adaptive_nn"] < 0.5 * e["pid"] and e["pid"] < e["pd"]
    assert e["ablf_nn"] <= 0.4 * e["pd"]
    r = {k: v["p99_torque_rate"] for k, v in res["controllers"].items()}
    assert r["ablf_nn"] <= 3 * r["pd"], r
    # and the network matters: the same ABLF without it is worse
    assert res["ablations"]["ablf_no_nn"]["average_error"] > 1.5 * e["ablf_nn"]
    assert set(res["other_settings"]["controllers"]) == {"adaptive_nn", "ablf_nn"}
    assert "ablf_no_nn" in res["ablations"]
    for f in ("fig09_tcp_trajectory.png", "fig10_joint_errors.png", "fig11_average_error.png",
              "fig12_smoothness.png", "fig13_torques.png", "config.yaml"):
        assert (out / f).is_file(), f
    assert any((out / "tb").iterdir())


def test_cli_errors(tmp_path, capsys):
    rc = run_cli(panda_tracking.main, ["--out", str(tmp_path), "--set", "sim.t_finale=1"])
    assert rc == 1 and "unknown config key 'sim.t_finale'" in capsys.readouterr().err
    rc = run_cli(panda_tracking.main, ["--out", str(tmp_path), "--set", "controllers=[pd,lqr]"])
    assert rc == 1 and "controllers: unknown controller 'lqr'" in capsys.readouterr().err
    rc = run_cli(panda_tracking.main, ["--config", str(tmp_path / "none.yaml"), "--out", str(tmp_path)])
    assert rc == 1 and "does not exist" in capsys.readouterr().err


def test_pytorch_kinematics_backend_closes_the_same_loop():
    """The design card's path: the ABLF + NN loop on the Panda with every FK/J through pytorch-kinematics
    (controller and plant lever arm) equals the closed-form kinematics' loop to 1e-9 (float64)."""
    import torch

    from torch_hri.config import apply_overrides
    from torch_hri.robots.panda import Panda
    from torch_hri.tasks import run_tracking

    cfg = apply_overrides(panda_tracking.PandaTrackingConfig(), ["sim.t_final=0.2"])
    logs = {}
    for backend in ("closed_form", "pytorch_kinematics"):
        panda = Panda(build_chain=False, kinematics=backend)
        plant = arm_tracking.make_plant(cfg, kinematics=panda)
        cfg, _ = arm_tracking.resolve_config(cfg, panda, plant.dt)  # null gains: derived from the model
        ref = arm_tracking.make_reference(panda, cfg.task, cfg.sim.t_final, plant.dt)
        ctrls, barrier = arm_tracking.build_controllers(cfg, panda, ref, cfg.tuned, ["ablf_nn"])
        logs[backend] = run_tracking(ctrls["ablf_nn"], plant, ref, arm_tracking.disturbance_fn(),
                                     bounds_fn=barrier.bounds)
        plant.close()
    a, b = logs["closed_form"], logs["pytorch_kinematics"]
    assert a.q.shape == (200, 1, 7)
    assert float((a.q - b.q).abs().max()) < 1e-9
    assert float((a.tau - b.tau).abs().max()) < 1e-6
    assert float(a.nn_out.abs().max()) > 1e-3  # the network was active, so its path was compared too
