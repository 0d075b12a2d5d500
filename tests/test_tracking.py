"""eval.tracking: the Table II comparison on any arm file.

- ``--robot assets/panda.xml --config configs/panda_tracking.yaml`` gives eval.panda_tracking's numbers
  (the generic SerialArm model instead of the closed-form Panda: equal to round-off);
- a file written like MuJoCo Menagerie's (position-servo actuators with force ranges, body
  gravity compensation, an ``attachment_site``, a ``home`` keyframe, no velocity limits) runs with the
  robot-agnostic default config: ablf_nn well below PD, bounds held, no joint-limit violation;
- per-joint lists of the wrong length and undrivable files are one-line errors before any file is written.
"""

import json
import re

import pytest

from torch_hri.experiments import panda_tracking, tracking
from torch_hri.resources import asset_path

SHORT = ["--set", "controllers=[pd,ablf_nn]", "--set", "also_run_other_settings=false", "--set", "ablations=false",
         "--set", "output.plots=false", "--set", "output.tensorboard=false", "--set", "output.progress=false"]


def _result(d):
    return json.loads((d / "result.json").read_text())


def test_panda_file_reproduces_panda_tracking(tmp_path, one_thread):
    args = ["--config", "configs/panda_tracking.yaml", "--set", "sim.t_final=0.4"] + SHORT
    assert panda_tracking.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert tracking.main(["--robot", str(asset_path("panda.xml"))] + args + ["--out", str(tmp_path / "b")]) == 0
    a, b = _result(tmp_path / "a"), _result(tmp_path / "b")
    assert b["robot"]["class"] == "SerialArm" and a["robot"]["class"] == "Panda"
    assert set(a["controllers"]) == set(b["controllers"]) == {"pd", "ablf_nn"}
    for name in a["controllers"]:
        ma, mb = a["controllers"][name], b["controllers"][name]
        assert set(ma) == set(mb)
        for key in ("average_error", "error_variance"):
            assert mb[key] == pytest.approx(ma[key], rel=1e-8, abs=1e-15), (name, key)
        assert mb["max_abs_error"] == pytest.approx(ma["max_abs_error"], rel=1e-8, abs=1e-14)
        assert mb["bounds_held"] == ma["bounds_held"] and mb["joint_limit_violations"] == ma["joint_limit_violations"]


def _menagerie_like(tmp_path):
    """Our UR5e rewritten the way Menagerie writes arms: position servos, gravcomp, attachment_site."""
    text = asset_path("ur5e.xml").read_text()
    text = re.sub(r'<motor name="(actuator\d)" joint="(joint\d)" ctrlrange="(-?[\d.]+) ([\d.]+)"/>',
                  lambda m: (f'<general name="{m[1]}" joint="{m[2]}" gainprm="800" biastype="affine" '
                             f'biasprm="0 -800 -60" ctrlrange="-6.28 6.28" forcerange="{m[3]} {m[4]}"/>'), text)
    text = text.replace('<site name="tcp"', '<site name="attachment_site"')
    text = re.sub(r"\s*<custom>.*?</custom>", "", text, flags=re.S)
    text = text.replace('<body name="link2"', '<body name="link2" gravcomp="1"')
    assert "general" in text and "attachment_site" in text and "velocity_limit" not in text
    p = tmp_path / "arm.xml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_unseen_arm_runs_with_the_default_config(tmp_path, one_thread):
    arm = _menagerie_like(tmp_path)
    out = tmp_path / "run"
    assert tracking.main(["--robot", str(arm), "--out", str(out), "--set", "sim.t_final=1.0"] + SHORT) == 0
    r = _result(out)
    assert r["robot"]["tcp"] == "attachment_site" and r["robot"]["home_source"] == "keyframe"
    assert r["robot"]["velocity_limit_source"] == "default" and r["robot"]["n_dof"] == 6
    assert {"pd.K", "tuned.ablf.k_i", "tuned.ablf.K2"} <= set(r["robot"]["derived_defaults"])
    pd, ablf = r["controllers"]["pd"], r["controllers"]["ablf_nn"]
    assert ablf["bounds_held"] and ablf["joint_limit_violations"] == 0 and pd["joint_limit_violations"] == 0
    assert ablf["average_error"] <= 0.5 * pd["average_error"]


@pytest.mark.slow
def test_bad_inputs_are_one_line_errors_before_any_file(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match=r"pd\.K: expected 6 values"):
        tracking.main(["--robot", str(asset_path("ur5e.xml")), "--out", str(out), "--set", "pd.K=[1,2,3]"] + SHORT)
    bad = tmp_path / "free.xml"
    bad.write_text('<mujoco><worldbody><body name="b"><freejoint/><geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="free joint"):
        tracking.main(["--robot", str(bad), "--out", str(out)] + SHORT)
    # a URDF has no actuators to simulate
    from torch_hri.robots.serial_arm import SerialArm
    from torch_hri.robots.urdf import urdf_from_mujoco

    urdf = tmp_path / "arm.urdf"
    urdf.write_text(urdf_from_mujoco(SerialArm.from_file(asset_path("ur5e.xml")).model, "tcp"))
    with pytest.raises(ValueError, match="is a URDF"):
        tracking.main(["--robot", str(urdf), "--tcp", "tcp", "--out", str(out)] + SHORT)
    # a home pose whose circle (of the radius asked for) runs into a joint limit: refused before any file or
    # simulation (without task.radius the circle would be shrunk to fit: torch_hri.tasks.placement)
    near = tmp_path / "near.xml"
    near.write_text(asset_path("ur5e.xml").read_text().replace('qpos="0 -1.9 1.9 ', 'qpos="6.2 -1.9 1.9 '))
    with pytest.raises((ValueError, RuntimeError), match="bound_margin|did not converge|no circle"):
        tracking.main(["--robot", str(near), "--out", str(out), "--set", "task.radius=0.1"] + SHORT)
    assert not out.exists()


def test_shipped_ur5e_config_is_the_robot_agnostic_default():
    from torch_hri.config import load_config, to_dict
    from torch_hri.experiments.arm_tracking import PER_JOINT_KEYS, PandaTrackingConfig, robot_agnostic_config
    from torch_hri.resources import config_path

    shipped = load_config(PandaTrackingConfig, config_path("ur5e_tracking.yaml"))
    assert to_dict(shipped) == to_dict(robot_agnostic_config())
    assert shipped.pd.K is None and shipped.tuned.ablf.k_i is None and shipped.sensing.velocity_limit is None
    assert len(PER_JOINT_KEYS) == 10


@pytest.mark.slow
def test_double_loop_demo_runs_on_the_ur5e_with_the_default_config(tmp_path, one_thread):
    """The shipped default demo (the joint-torque force estimate, sensing and the command path on) with --robot:
    it runs on the UR5e, the estimate is that arm's, the inner gains are derived for it and the bounds hold."""
    from torch_hri.cli import run_cli
    from torch_hri.experiments import hri_demo

    reduced = ["phases.collect=4", "phases.segment=2", "phases.learn=0", "phases.apply=0", "phases.replay=0",
               "output.progress=false", "output.plots=false", "output.tensorboard=false", "identification.duration=4"]
    out = tmp_path / "demo"
    argv = ["--robot", str(asset_path("ur5e.xml")), "--out", str(out)] + sum((["--set", s] for s in reduced), [])
    assert run_cli(hri_demo.main, argv) in (0, 3)   # written; 4 s of data may leave an axis unreliable
    r = _result(out)
    assert r["summary"]["bounds_held"] and r["summary"]["joint_limit_violations"] == 0
    assert r["force_sensor"]["source"] == "joint_torque_estimate" and max(r["force_sensor"]["error_rms_N"]) > 0.1
    # the default's model identification ran on this arm's own links (the regressor is the generic chain's)
    mi = r["model_identification"]
    assert mi["used"] and len(mi["torque_rms_identified_Nm"]) == 6 and mi["mass_kg"]["plant"] is None
    cfg = (out / "config.yaml").read_text()
    assert "k_i: null" in cfg and "K2: null" in cfg


#: the default demo's keys set back to the idealised demo's (configs/hri_demo_ideal.yaml), on the command line
IDEAL_OVER_DEFAULT = ["outer.exploration=paper", "outer.explore_scale=1.0", "inner.nn_sigma=0.02"]


@pytest.mark.slow
def test_idealised_demo_learns_the_optimum_on_the_ur5e(tmp_path, one_thread):
    """The idealised demo (Panda inner gains in the file) with --robot: the gains are derived for the arm, and on
    clean data VI learns the law near the model optimum."""
    from torch_hri.cli import run_cli
    from torch_hri.experiments import hri_demo

    reduced = ["phases.collect=3", "phases.segment=1", "phases.learn=1", "phases.apply=1", "output.progress=false",
               "output.plots=false", "output.tensorboard=false", "outer.method=vi", "human.noise_std=0.0"]
    out = tmp_path / "demo"
    argv = ["--robot", str(asset_path("ur5e.xml")), "--out", str(out)] + sum((["--set", s] for s in reduced), [])
    argv += ["--set", "sensing.enabled=false", "--set", "sensing.force_source=wrist_ft",
             "--set", "identification.enabled=false"]
    for s in IDEAL_OVER_DEFAULT:
        argv += ["--set", s]
    assert run_cli(hri_demo.main, argv) == 0
    r = _result(out)
    assert r["summary"]["bounds_held"] and r["summary"]["joint_limit_violations"] == 0
    cfg = (out / "config.yaml").read_text()
    assert "k_i: null" in cfg and "K2: null" in cfg
    assert max(r["K_rel_err"]) < 0.1  # clean data, VI: the learned law is near the model optimum


def test_reference_in_the_barrier_margin_is_refused():
    """The check itself, on a reference that stays inside the joint range but enters the margin."""
    import torch

    from torch_hri.experiments.arm_tracking import _check_reference
    from torch_hri.robots.serial_arm import SerialArm
    from torch_hri.tasks.circle import JointReference

    arm = SerialArm.from_file(asset_path("ur5e.xml"))
    q = arm.q_home.expand(10, 6).clone()
    q[:, 2] = torch.linspace(2.9, float(arm.q_max[2]) - 0.01, 10)  # elbow up to 0.01 rad from its limit
    z = torch.zeros(10, 3, dtype=torch.float64)
    ref = JointReference(torch.arange(10.0), q, torch.zeros_like(q), torch.zeros_like(q), z, z, z,
                         torch.zeros(10), True)
    with pytest.raises(ValueError, match="joint 'joint3' reaches within tuned.ablf.bound_margin"):
        _check_reference(robot_agnostic_config_for_test(), arm, ref)


def robot_agnostic_config_for_test():
    from torch_hri.experiments.arm_tracking import robot_agnostic_config

    return robot_agnostic_config()
