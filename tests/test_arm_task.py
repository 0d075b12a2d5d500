"""The tracking task on an arm we know nothing about, and what the comparison does when things go wrong.

- a controller that fails (here: an adaptation gain that overflows its network) is recorded by name with a
  one-line ``error``; the others' results are kept and the exit status is EXIT_PARTIAL;
- contacts between the arm's own bodies at home and along the task are reported (penetration checked
  against the spheres' geometry) and ``--no-collisions`` switches them off in the plant;
- the IK stays within the joint limits by an active set: where a circle point needs a joint at its limit
  it clamps that joint and the others reach the point (plain clipping stalls there); scipy's bounded
  least squares is the independent reference; a circle out of reach is refused in one line, fast;
- the default circle is placed and sized from the model (centre at the home TCP, radius a fraction of the
  reach, shrunk until the sampled points are reachable within the margined limits and away from
  singularities), and recorded in result.json.
"""

import json
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.cli import EXIT_PARTIAL, run_cli
from torch_hri.experiments import tracking
from torch_hri.robots.serial_arm import SerialArm
from torch_hri.tasks.circle import CircleTask, CircleTaskConfig

ARMS = Path(__file__).parent / "data" / "arms"
SHORT = ["--set", "controllers=[pd,ablf_nn]", "--set", "also_run_other_settings=false", "--set", "ablations=false",
         "--set", "output.plots=false", "--set", "output.tensorboard=false", "--set", "output.progress=false",
         "--set", "sim.t_final=0.05"]

# 4 hinges, position-only circle (redundant by one); the wrist's upper limit 0.81 is 0.01 rad above its home
WRIST_ARM = """<mujoco model="wrist_limit_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002"/>
  <default><joint armature="0.05" damping="0.5"/></default>
  <worldbody>
    <body name="l1" pos="0 0 0.1">
      <joint name="yaw" axis="0 0 1" range="-2.9 2.9"/>
      <inertial pos="0 0 0.05" mass="1" diaginertia="0.01 0.01 0.01"/>
      <body name="l2" pos="0 0 0.1">
        <joint name="shoulder" axis="0 1 0" range="-1.8 1.8"/>
        <inertial pos="0 0 0.15" mass="1" diaginertia="0.01 0.01 0.002"/>
        <body name="l3" pos="0 0 0.3">
          <joint name="elbow" axis="0 1 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.15" mass="0.8" diaginertia="0.01 0.01 0.002"/>
          <body name="l4" pos="0 0 0.3">
            <joint name="wrist" axis="0 1 0" range="-1.0 0.81"/>
            <inertial pos="0 0 0.05" mass="0.3" diaginertia="0.001 0.001 0.001"/>
            <site name="tcp" pos="0 0 0.15"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="yaw" ctrlrange="-20 20"/><motor joint="shoulder" ctrlrange="-20 20"/>
    <motor joint="elbow" ctrlrange="-10 10"/><motor joint="wrist" ctrlrange="-5 5"/>
  </actuator>
  <keyframe><key name="home" qpos="0 -0.3 1.6 0.8"/></keyframe>
</mujoco>
"""


@pytest.fixture(scope="module")
def wrist_arm(tmp_path_factory):
    p = tmp_path_factory.mktemp("arm") / "wrist_limit_arm.xml"
    p.write_text(WRIST_ARM)
    return SerialArm.from_file(p)


def _result(d: Path) -> dict:
    return json.loads((d / "result.json").read_text())


def test_a_failing_controller_is_recorded_by_name_and_the_others_kept(tmp_path, one_thread, capsys):
    out = tmp_path / "run"
    # tuned.nn.gamma drives ablf_nn's network only: its first update overflows, PD is untouched
    rc = run_cli(tracking.main, ["--robot", str(ARMS / "gripper_arm.xml"), "--out", str(out), *SHORT,
                                 "--set", "tuned.nn.gamma=1e300"])
    assert rc == EXIT_PARTIAL == 3
    r = _result(out)
    bad, pd = r["controllers"]["ablf_nn"], r["controllers"]["pd"]
    assert bad["failed"] is True and "average_error" not in bad
    assert bad["error"].startswith("ValueError: RBFCompensator.step") and "\n" not in bad["error"]
    assert pd["failed"] is False and pd["samples"] == 25 and np.isfinite(pd["average_error"])
    assert r["failed"] == ["controllers.ablf_nn"] and "ablf_over_pd" not in r
    captured = capsys.readouterr()
    assert "| ablf_nn | **failed** at t = " in captured.out
    assert "warning: controller 'ablf_nn' failed" in captured.err


def test_contacts_at_home_are_the_spheres_overlap():
    from torch_hri.robots.arm_spec import arm_spec
    from torch_hri.sim.contacts import contacts_at, contacts_enabled, set_contacts

    m = mujoco.MjModel.from_xml_path(str(ARMS / "overlap_arm.xml"))
    spec = arm_spec(m, "overlap_arm.xml")
    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_home
    mujoco.mj_kinematics(m, d)
    g1, g3 = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("bump1", "bump3"))
    depth = m.geom_size[g1, 0] + m.geom_size[g3, 0] - np.linalg.norm(d.geom_xpos[g1] - d.geom_xpos[g3])
    assert depth == pytest.approx(0.02, abs=1e-4)
    (c,) = contacts_at(m, spec, np.array([spec.q_home]), "home")
    assert c["bodies"] == ["link1", "link3"] and c["where"] == "home" and c["samples"] == 1
    assert c["max_penetration_m"] == pytest.approx(depth, abs=1e-9) and c["max_force_N"] > 1.0
    set_contacts([m], False)
    assert not contacts_enabled(m)
    mujoco.mj_forward(m, d)
    assert d.ncon == 0  # the plant's step sees none
    assert contacts_at(m, spec, np.array([spec.q_home]), "home") == [c]  # the report still names them
    set_contacts([m], True)
    assert contacts_enabled(m)


def test_no_collisions_switches_the_plant_contacts_off_and_still_reports_them(tmp_path, one_thread, capsys):
    out = tmp_path / "run"
    assert tracking.main(["--robot", str(ARMS / "overlap_arm.xml"), "--out", str(out), "--no-collisions", *SHORT]) == 0
    r = _result(out)
    assert r["plant"]["collisions"] is False
    where = {c["where"]: c for c in r["collisions"]}
    assert set(where) == {"home", "task"} and where["home"]["bodies"] == ["link1", "link3"]
    assert where["home"]["max_penetration_m"] == pytest.approx(0.02, abs=1e-4)
    assert "contact between bodies 'link1' and 'link3' at home" in capsys.readouterr().err


def _plain_clip_ik(robot, pos, iters=200, damping=1e-3, k=0.8):
    """The previous IK: the unconstrained step, then clipped into the limits (the reference for the stall)."""
    q = robot.q_home.expand(pos.shape[0], -1).clone()
    lo, hi = robot.q_min, robot.q_max
    for _ in range(iters):
        p, _, J6 = robot.fk_jacobian(q)
        J = J6[..., :3, :]
        e = pos - p
        Jp = J.transpose(-1, -2) @ torch.linalg.inv(J @ J.transpose(-1, -2) + 1e-14 * torch.eye(3, dtype=q.dtype))
        dn = ((torch.eye(4, dtype=q.dtype) - Jp @ J) @ (k * (robot.q_home - q))[..., None])[..., 0]
        dq = (J.transpose(-1, -2) @ torch.linalg.solve(J @ J.transpose(-1, -2) + damping**2 * torch.eye(3, dtype=q.dtype),
                                                       e[..., None]))[..., 0]
        q = torch.minimum(torch.maximum(q + dq + dn, lo), hi)
    return q


def test_ik_clamps_a_joint_at_its_limit_and_the_others_reach_the_point(wrist_arm):
    from scipy.optimize import least_squares

    arm = wrist_arm
    task = CircleTask(arm, CircleTaskConfig(radius=0.1))
    t = torch.arange(0, 5, 0.1, dtype=torch.float64)
    x, _, _ = task.cartesian(t)
    res = arm.ik(x)
    assert bool(res.converged.all())
    at_limit = res.q[:, 3] == arm.q_max[3]
    assert int(at_limit.sum()) >= 10  # the wrist sits on its limit for part of the circle
    assert bool(((res.q >= arm.q_min) & (res.q <= arm.q_max)).all())
    assert float((arm.fk(res.q)[0] - x).norm(dim=-1).max()) < 1e-10
    # independent reference: scipy's bounded least squares, from the previous point, solves every point too
    lo, hi = arm.q_min.numpy(), arm.q_max.numpy()
    q = arm.q_home.numpy()
    for k in range(len(t)):
        sol = least_squares(lambda qq: (arm.fk(torch.tensor(qq))[0] - x[k]).numpy(), q, bounds=(lo, hi),
                            jac=lambda qq: arm.jacobian6(torch.tensor(qq))[:3].numpy(), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        q = sol.x
        assert np.linalg.norm(sol.fun) < 1e-9, k
    # where plain clipping of the unconstrained step stalls millimetres away
    old = _plain_clip_ik(arm, x)
    assert float((arm.fk(old)[0] - x).norm(dim=-1).max()) > 1e-3


def test_a_joint_the_circle_pins_on_its_range_gets_its_posture_moved_and_q_r_stays_smooth(wrist_arm, tmp_path):
    """The wrist's home is 0.01 rad below its limit: with the home posture the margined IK holds it on the end of
    its range for 1157 of 2500 samples and q_r(t) has corners (q̈_r 128 rad/s² by the task's own differences);
    the task moves that joint's posture a quarter of the range in, the wrist then keeps 0.25 rad off the end
    and q̈_r stays below 0.5 rad/s² on every joint, while the TCP still follows the circle (MuJoCo's site)."""
    cfg = CircleTaskConfig(radius=0.1, limit_margin=0.07)
    task = CircleTask(wrist_arm, cfg)
    lo, hi = task.q_min, task.q_max
    assert list(task.posture_moved) == [3] and task.range_end_samples == 0
    assert CircleTask(wrist_arm, CircleTaskConfig(radius=0.1)).range_end_samples is None  # no margin: not checked
    assert task.posture_moved[3] == pytest.approx(float(hi[3] - 0.25 * (hi[3] - lo[3])), abs=1e-12)
    t = torch.arange(0, 5, 0.002, dtype=torch.float64)
    ref = task.joint_reference(t)
    assert ref.converged
    assert float((hi - ref.q_r).amin()) > 0.2 and float((ref.q_r - lo).amin()) > 0.2
    assert float(ref.qdd_r.abs().max()) < 0.5
    m = wrist_arm.model
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    x, _, _ = task.cartesian(t)
    for k in range(0, len(t), 125):
        d.qpos[:] = ref.q_r[k].numpy()
        mujoco.mj_kinematics(m, d)
        assert np.linalg.norm(d.site_xpos[sid] - x[k].numpy()) < 1e-9
    # the home posture: the wrist rides on the end of its range and q_r has corners
    task.posture = torch.minimum(torch.maximum(wrist_arm.q_home.to(torch.float64), lo), hi)
    old = task.joint_reference(t)
    assert int(((hi - old.q_r)[:, 3] <= 1e-9).sum()) > 1000
    assert float(old.qdd_r.abs().max()) > 100.0
    # an arm whose circle keeps off the ends keeps the home posture exactly
    p = tmp_path / "wide_wrist.xml"
    p.write_text(WRIST_ARM.replace('range="-1.0 0.81"', 'range="-1.0 2.5"'))
    wide = SerialArm.from_file(p)
    t2 = CircleTask(wide, cfg)
    assert t2.posture_moved == {} and torch.equal(t2.posture, wide.q_home.to(torch.float64))


def test_an_unreachable_circle_is_refused_fast_naming_the_point(wrist_arm):
    from torch_hri.experiments.arm_tracking import make_reference

    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match=r"point 0 of 2500 \(t = 0 s, x_d = .*\) is out of reach .*\(task error"):
        make_reference(wrist_arm, CircleTaskConfig(radius=2.0, limit_margin=0.07), 5.0, 0.002)
    assert time.perf_counter() - t0 < 30.0


def test_default_circle_is_placed_from_the_model(wrist_arm):
    from torch_hri.tasks import placement

    cfg = CircleTaskConfig(radius=None, limit_margin=0.07)
    pl = placement.place_circle(wrist_arm, cfg)
    reach = placement.arm_reach(wrist_arm)
    assert reach == pytest.approx(0.1 + 0.3 + 0.3 + 0.15, abs=1e-12)  # joint anchors to the TCP
    r0 = min(placement.RADIUS_CAP, placement.REACH_FRACTION * reach)
    # the wrist starts 0.01 rad below its limit, inside the margin: the posture is moved into the margined range
    assert pl.tried[0] == pytest.approx(r0) and pl.radius <= r0 and pl.radius in pl.tried
    p_home, _ = wrist_arm.fk(wrist_arm.q_home)
    assert torch.allclose(pl.centre, p_home)
    # at the chosen radius, checked independently: MuJoCo's site Jacobian and the margined limits
    task = CircleTask(wrist_arm, CircleTaskConfig(radius=pl.radius, limit_margin=0.07))
    ts = torch.arange(placement.N_POINTS, dtype=torch.float64) * (task.cfg.period / placement.N_POINTS)
    res = task._ik(ts, None)
    assert bool(res.converged.all())
    assert bool(((res.q >= wrist_arm.q_min + 0.07 - 1e-12) & (res.q <= wrist_arm.q_max - 0.07 + 1e-12)).all())
    m = wrist_arm.model
    d = mujoco.MjData(m)
    jacp = np.zeros((3, m.nv))
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    sig = []
    for q in res.q.numpy():
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, None, sid)
        sig.append(np.linalg.svd(jacp, compute_uv=False)[-1])
    assert min(sig) == pytest.approx(pl.min_sigma, rel=1e-6) and min(sig) >= placement.SIGMA_FRACTION * reach


def test_a_circle_that_fits_nowhere_is_refused_in_one_line(tmp_path):
    from torch_hri.tasks import placement

    # stretched straight up (singular at home): the circle's top is beyond the reach at every radius
    p = tmp_path / "straight.xml"
    p.write_text(WRIST_ARM.replace('qpos="0 -0.3 1.6 0.8"', 'qpos="0 0 0 0"'))
    with pytest.raises(ValueError, match=r"^task: no circle around the home TCP fits this arm \(radius 0.1 m down to .* tried\): at .* m "
                                         r"sample \d+ \(x_d = .*\) out of reach within the limits"):
        placement.place_circle(SerialArm.from_file(p), CircleTaskConfig(radius=None, limit_margin=0.07))


def test_robot_agnostic_run_records_the_placement(tmp_path, one_thread, wrist_arm):
    out = tmp_path / "run"
    assert tracking.main(["--robot", wrist_arm.path, "--out", str(out), *SHORT]) == 0
    r = _result(out)
    pl = r["task"]["placement"]
    assert r["task"]["radius_m"] == pytest.approx(pl["radius_m"], rel=1e-5) and r["collisions"] == []
    assert r["robot"]["derived_defaults"]["task.limit_margin"] == pytest.approx(0.07)
    assert r["task"]["centre_m"] == pytest.approx(pl["centre_m"], abs=1e-6)
    # the wrist, held on the end of its range with the home posture, is named with its moved posture
    assert list(r["task"]["posture_moved_rad"]) == ["wrist"] and list(pl["posture_moved_rad"]) == ["3"]
    assert r["task"]["posture_moved_rad"]["wrist"] == pytest.approx(pl["posture_moved_rad"]["3"])


def test_a_home_pose_singular_in_orientation_tracks_the_position_only(tmp_path):
    """A 6-joint arm whose home aligns two wrist axes (the UR5e with wrist 2 at 0, like MuJoCo Menagerie's
    Piper): the (6, 6) Jacobian at home has rank 5, so the circle holds the position only, and its IK
    converges along the whole path; the shipped home keeps the orientation."""
    import re

    from torch_hri.experiments.arm_tracking import make_reference
    from torch_hri.resources import asset_path
    from torch_hri.robots.serial_arm import SerialArm
    from torch_hri.tasks.circle import ORIENTATION_SIGMA_MIN, CircleTask, CircleTaskConfig

    text = asset_path("ur5e.xml").read_text()
    key = re.search(r'<key name="home" qpos="([^"]*)"', text)
    q = key[1].split()
    q[4] = "0"
    p = tmp_path / "ur5e_singular.xml"
    p.write_text(text.replace(key[0], f'<key name="home" qpos="{" ".join(q)}"'))
    for path, singular in ((asset_path("ur5e.xml"), False), (p, True)):
        arm = SerialArm.from_file(path)
        sigma = float(torch.linalg.svdvals(arm.jacobian6(arm.q_home.to(torch.float64)))[-1])
        assert (sigma < ORIENTATION_SIGMA_MIN) == singular
        cfg = CircleTaskConfig(radius=0.05, limit_margin=0.07)
        task = CircleTask(arm, cfg)
        assert task.singular_at_home == singular and task.holds_orientation == (not singular)
        ref = make_reference(arm, cfg, 0.4, 0.002)
        assert ref.converged and float(ref.ik_task_error.max()) < 1e-9
        x, _ = arm.fk(ref.q_r)  # the position follows the circle either way
        torch.testing.assert_close(x, ref.x_d, atol=1e-9, rtol=0)


def test_a_circle_through_an_orientation_singularity_is_refused_naming_it(monkeypatch):
    """Where the circle holds the orientation, placement also needs σ_min of the (6, n) TCP Jacobian >=
    ORIENTATION_SIGMA_MIN at every sample: the UR5e's 10 cm circle passes at 0.03 (its smallest σ_min, as
    MuJoCo's site Jacobian at the IK's solutions says; this UR5e asset: 0.21); against a threshold just above that the same circle is
    refused, naming the sample and the value."""
    from torch_hri.resources import asset_path
    from torch_hri.tasks import placement

    arm = SerialArm.from_file(asset_path("ur5e.xml"))
    cfg = CircleTaskConfig(radius=None, limit_margin=0.07)
    reach = placement.arm_reach(arm)
    reason, stats = placement.check_circle(arm, cfg, 0.1, reach)
    assert reason is None
    task = CircleTask(arm, CircleTaskConfig(radius=0.1, limit_margin=0.07))
    ts = torch.arange(placement.N_POINTS, dtype=torch.float64) * (task.cfg.period / placement.N_POINTS)
    q = task._ik(ts, None).q
    m = arm.model
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, arm.site)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    sig = []
    for qk in q.numpy():
        d.qpos[:] = qk
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, jr, sid)
        sig.append(np.linalg.svd(np.vstack([jp, jr]), compute_uv=False)[-1])
    assert 0.15 < min(sig) < 0.3
    above = round(float(min(sig)) + 0.002, 3)
    monkeypatch.setattr(placement, "ORIENTATION_SIGMA_MIN", above)
    reason, _ = placement.check_circle(arm, cfg, 0.1, reach)
    k = int(np.argmin(sig))
    assert reason is not None and reason.startswith(f"sample {k} ")
    assert f"near a singularity of the orientation (sigma_min(J) = {min(sig):.3g} < {above})" in reason
