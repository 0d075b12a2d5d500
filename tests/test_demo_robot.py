"""``torch-hri demo --robot FILE`` on arms as their makers ship them: continuous joints (the barrier's constant
bound ``inner.continuous_bound``), grippers (held joints), the inner gains derived for every arm but the shipped
Panda, ``--no-meshes`` and the result.json ``robot`` record (torch_hri.experiments.hri_demo, torch_hri.hri.builders)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from torch_hri.config import load_config
from torch_hri.resources import asset_path, config_path

ARMS = Path(__file__).parent / "data" / "arms"


def _loop(cfg, path):
    from torch_hri.hri.double_loop import DoubleLoop
    from torch_hri.robots.serial_arm import SerialArm
    from torch_hri.sim.mujoco_plant import MujocoPlant

    arm = SerialArm.from_file(path)
    plant = MujocoPlant(1, path=path, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed, kinematics=arm)
    try:
        return arm, DoubleLoop(cfg, arm, plant)
    except Exception:
        plant.close()
        raise


def _demo_cfg():
    from torch_hri.hri.double_loop import HRIDemoConfig

    # the barrier and the gains are under test here, not the model identification that runs before the loop
    return load_config(HRIDemoConfig, config_path("hri_demo.yaml"), ["identification.enabled=false"])


@pytest.mark.parametrize("given", [None, 0.7])
def test_continuous_arm_builds_a_double_loop_with_a_constant_bound(given, one_thread):
    """A base joint without a range: the demo's barrier keeps k_a = k_b = continuous_bound on it (derived as
    tracking derives it, or the given value) whatever q_r, its lower/upper stay ∓inf (the double loop's q_r check
    never fires on it), and the limited joints keep their time-varying eq. 39 bounds."""
    from torch_hri.hri.builders import inner_continuous_bound
    from torch_hri.inner.defaults import derive_continuous_bound

    cfg = _demo_cfg()
    cfg.inner.continuous_bound = given
    arm, loop = _loop(cfg, ARMS / "continuous_arm.xml")
    try:
        want = derive_continuous_bound(arm, cfg.inner.bound_margin) if given is None else given
        assert inner_continuous_bound(cfg, arm) == pytest.approx(want)
        b = loop.barrier
        assert list(arm.spec.continuous_joints) == ["base_yaw"]
        assert b.lower[0] == -float("inf") and b.upper[0] == float("inf")
        assert bool(torch.isfinite(b.lower[1:]).all() & torch.isfinite(b.upper[1:]).all())
        for shift in (0.0, 2.0, -5.0):  # far outside any range: the continuous joint's bounds do not move
            q_r = (arm.q_home.to(torch.float64) + shift)[None]
            ka, kb = b.bounds(q_r)
            assert float(ka[0, 0]) == pytest.approx(want) and float(kb[0, 0]) == pytest.approx(want)
            lo = arm.q_min[1:].to(torch.float64) + cfg.inner.bound_margin
            torch.testing.assert_close(ka[0, 1:], q_r[0, 1:] - lo)
        # the q_r check of DoubleLoop.run: never on the continuous joint, still on a limited one
        q_r = arm.q_home.to(torch.float64)[None].clone()
        q_r[0, 0] = 1e6
        assert not bool(((q_r <= b.lower) | (q_r >= b.upper)).any())
        q_r[0, 1] = float(arm.q_max[1])
        assert bool(((q_r <= b.lower) | (q_r >= b.upper))[0, 1])
        assert loop.ablf is not None
    finally:
        loop.plant.close()


def test_bad_continuous_bound_is_refused_naming_the_key():
    from torch_hri.hri.builders import inner_continuous_bound
    from torch_hri.robots.serial_arm import SerialArm

    cfg = _demo_cfg()
    arm = SerialArm.from_file(ARMS / "continuous_arm.xml")
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        cfg.inner.continuous_bound = bad
        with pytest.raises(ValueError, match="inner.continuous_bound"):
            inner_continuous_bound(cfg, arm)


def test_shipped_panda_keeps_its_gains_another_seven_joint_file_gets_derived_ones(tmp_path):
    """configs/hri_demo_ideal.yaml carries the Panda's hand-tuned k_i, K2: --robot assets/panda.xml keeps them, a
    copy of the same file elsewhere (any other 7-joint arm) gets them derived, unless --set or the user's own
    --config sets them."""
    from torch_hri.experiments.hri_demo import robot_inner_config
    from torch_hri.hri.double_loop import HRIDemoConfig

    ideal = str(config_path("hri_demo_ideal.yaml"))
    other = tmp_path / "my_panda.xml"
    shutil.copy(asset_path("panda.xml"), other)

    def cfg_for(robot, config=ideal, overrides=()):
        cfg = load_config(HRIDemoConfig, config, overrides)
        return robot_inner_config(cfg, robot, config, overrides).inner

    tuned = load_config(HRIDemoConfig, ideal).inner
    assert tuned.k_i is not None and tuned.K2 is not None
    for robot in (asset_path("panda.xml"), "assets/panda.xml"):
        i = cfg_for(robot)
        assert i.k_i == tuned.k_i and i.K2 == tuned.K2
    i = cfg_for(other)
    assert i.k_i is None and i.K2 is None
    i = cfg_for(other, overrides=["inner.k_i=[1, 2, 3, 4, 5, 6, 7]"])
    assert i.k_i == [1, 2, 3, 4, 5, 6, 7] and i.K2 is None
    mine = tmp_path / "mine.yaml"
    mine.write_text("inner:\n  K2: [9, 9, 9, 9, 9, 9, 9]\n")
    i = cfg_for(other, config=str(mine))
    assert i.K2 == [9.0] * 7 and i.k_i is None  # the dataclass default k_i is the Panda's, not the user's


def test_demo_refuses_an_arm_with_fewer_than_three_joints(tmp_path):
    from torch_hri.experiments import hri_demo

    arm = tmp_path / "two.xml"
    arm.write_text("""<mujoco><worldbody><body name="l1"><joint name="j1" axis="0 1 0" range="-2 2"/>
      <inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/><body name="l2" pos="0 0 0.2">
      <joint name="j2" axis="0 1 0" range="-2 2"/><inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>
      <site name="tcp" pos="0 0 0.2"/></body></body></worldbody><actuator><motor joint="j1" ctrlrange="-10 10"/>
      <motor joint="j2" ctrlrange="-10 10"/></actuator></mujoco>""")
    with pytest.raises(ValueError, match="at least 3"):
        hri_demo.main(["--robot", str(arm), "--out", str(tmp_path / "out"), "--engine", "eager"])
    assert not (tmp_path / "out").exists()


def test_no_meshes_needs_a_robot(tmp_path):
    from torch_hri.experiments import hri_demo

    with pytest.raises(ValueError, match="--no-meshes"):
        hri_demo.main(["--no-meshes", "--out", str(tmp_path / "out"), "--engine", "eager"])


@pytest.mark.slow
def test_short_demo_on_a_gripper_arm_writes_the_robot_record(tmp_path, one_thread):
    """1 s of collection in two 0.5 s episodes on a 4-joint arm with a tendon-driven gripper (held joints), with
    --no-meshes: result.json carries the robot record (arm / held / continuous joints, servos, torque limits, the
    derived gains) and the bounds hold."""
    from torch_hri.cli import run_cli
    from torch_hri.experiments import hri_demo

    reduced = ["phases.collect=1", "phases.segment=0.5", "phases.learn=0", "phases.apply=0.5", "phases.replay=0",
               "output.progress=false", "output.plots=false", "output.tensorboard=false", "identification.duration=4"]
    out = tmp_path / "demo"
    argv = ["--robot", str(ARMS / "gripper_arm.xml"), "--no-meshes", "--engine", "eager", "--out", str(out)]
    argv += sum((["--set", s] for s in reduced), [])
    assert run_cli(hri_demo.main, argv) in (0, 3)  # written; 1 s of data may leave an axis unreliable
    r = json.loads((out / "result.json").read_text())
    rob = r["robot"]
    assert rob["arm_joints"] == ["joint1", "joint2", "joint3", "joint4"]
    assert rob["held_joints"] == ["finger_left", "finger_right"]
    assert rob["continuous_joints"] == [] and rob["continuous_bound"] is None
    assert isinstance(rob["replaced_servos"], list)
    assert len(rob["torque_limit"]) == 4 and min(rob["torque_limit"]) > 0
    assert rob["no_meshes"] is True
    assert rob["inner_gains"] == {"k_i": "derived", "K2": "derived"}
    assert len(rob["derived_defaults"]["inner.k_i"]) == 4
    assert "robot" in r["definitions"]
    assert r["summary"]["bounds_held"] and r["summary"]["joint_limit_violations"] == 0


def test_demo_ik_follows_the_position_on_an_arm_with_fewer_than_six_joints():
    """The 3-joint continuous arm: the demo's IK follows a moving x_r in position (the orientation rows are
    dropped for n < 6); with them it could not (the pose task is overdetermined), and the TCP lagged by cm."""
    import math
    import warnings

    from torch_hri.hri.config import IKConfig
    from torch_hri.hri.reference import CartesianReference
    from torch_hri.robots.serial_arm import SerialArm

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm = SerialArm.from_file(Path(__file__).parent / "data" / "arms" / "continuous_arm.xml")
    q0 = arm.q_home.to(torch.float64)[None]
    p0, R0 = arm.fk(q0)
    ik = CartesianReference(arm, IKConfig(), q0, R0)
    assert ik.rows == 3
    dt, w, r = 1e-3, 2 * math.pi / 2.0, 0.03
    worst = 0.0
    for k in range(2000):
        t = k * dt
        c, s = math.cos(w * t), math.sin(w * t)
        x = p0 + torch.tensor([[0.0, r * (c - 1), r * s]], dtype=torch.float64)
        xd = torch.tensor([[0.0, -r * w * s, r * w * c]], dtype=torch.float64)
        xdd = torch.tensor([[0.0, -r * w * w * c, -r * w * w * s]], dtype=torch.float64)
        q, _, _ = ik.step(x, xd, xdd, dt)
        if k > 500:  # after the start-up transient of the second-order law
            worst = max(worst, float((arm.fk(q)[0] - x).norm()))
    assert worst < 2e-4, worst
