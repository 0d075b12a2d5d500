"""SerialArm against MuJoCo at 100 random configurations, for the Panda file, the UR5e file and a
synthetic arm with everything the two do not have (off-origin, non-unit hinge axes at ``jnt_pos``,
``ref``, two hinges in one body, rotated bodies and tip site, a welded side body, a general actuator).

References: ``mj_kinematics`` site pose, ``mj_jacSite``, ``mj_jacDot``, ``mj_fullM`` (armature
included), ``qfrc_bias`` (C q̇ + G; G alone at q̇ = 0), ``mj_inverse`` with constraints off
(M q̈ + bias − damping q̇). FK/J to 1e-9, dynamics to 1e-8. Also: the URDF path, the closed-form
Panda, the refusals of files the library cannot drive, and the plant on a non-Panda arm.
"""

import copy
import math

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.resources import asset_path
from torch_hri.robots.panda import Panda
from torch_hri.robots.serial_arm import SerialArm
from torch_hri.robots.urdf import urdf_from_mujoco
from torch_hri.sim import MujocoPlant
from torch_hri.sim.mujoco_compat import full_mass_matrix

TRICKY = """
<mujoco model="tricky_arm">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0.5 -1 -9.81"/>
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3" euler="10 20 30">
      <inertial pos="0.01 0.02 0.03" mass="1.5" diaginertia="0.01 0.02 0.03"/>
      <body name="b1" pos="0.2 0.1 0.05" quat="0.9 0.1 -0.3 0.2">
        <joint name="j1" axis="1 2 3" pos="0.05 -0.02 0.01" range="-170 170" ref="15" armature="0.05" damping="0.3"/>
        <inertial pos="0.01 0.1 -0.02" quat="0.8 0.2 0.1 0.3" mass="2" diaginertia="0.02 0.03 0.04"/>
        <body name="side" pos="0 0.1 0" euler="0 0 45">
          <inertial pos="0 0 0.01" mass="0.3" diaginertia="0.001 0.001 0.001"/>
        </body>
        <body name="b2" pos="0 0.3 0.1" euler="0 90 0">
          <joint name="j2a" axis="0 1 0" pos="0.01 0.02 0.03" range="-120 100"/>
          <joint name="j2b" axis="1 0 0.5" pos="-0.02 0 0.04" range="-90 90" armature="0.02"/>
          <inertial pos="0.05 0 0" mass="1" diaginertia="0.005 0.006 0.007"/>
          <body name="b3" pos="0.1 0 0.2" quat="0.5 0.5 0.5 0.5">
            <joint name="j3" axis="0 0 -1" range="-45 120"/>
            <inertial pos="0 0 0.05" mass="0.5" diaginertia="0.001 0.002 0.003"/>
            <body name="tool" pos="0 0.05 0.1" euler="15 0 -20">
              <inertial pos="0.01 0 0.02" mass="0.2" diaginertia="0.0004 0.0005 0.0006"/>
              <site name="tcp" pos="0.01 0.02 0.15" euler="30 -45 60"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" ctrlrange="-5 5" gear="2"/>
    <motor joint="j2a" ctrlrange="-4 4"/>
    <general joint="j2b" forcerange="-3 4" gainprm="10" biastype="affine" biasprm="0 -10 0"/>
    <motor joint="j3" ctrlrange="-2 2"/>
  </actuator>
  <keyframe><key name="home" qpos="0.3 -0.2 0.4 0.5"/></keyframe>
</mujoco>
"""


def _arm(name: str, tmp_path_factory) -> SerialArm:
    if name == "tricky":
        p = tmp_path_factory.mktemp("arm") / "tricky.xml"
        p.write_text(TRICKY)
        return SerialArm.from_file(p)
    return SerialArm.from_file(asset_path(name))


@pytest.fixture(scope="module", params=["panda.xml", "ur5e.xml", "tricky"])
def arm(request, tmp_path_factory):
    return _arm(request.param, tmp_path_factory)


def _random(arm, n=100, seed=0):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(arm.spec.q_min, arm.spec.q_max, size=(n, arm.n_dof))
    return Q, rng.normal(size=(n, arm.n_dof)), rng.normal(size=(n, arm.n_dof))


def test_kinematics_and_dynamics_match_mujoco(arm):
    m = copy.deepcopy(arm.model)  # the fixture's model stays as built
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)  # mj_inverse without friction/contacts
    d = mujoco.MjData(m)
    Q, QD, QDD = _random(arm)
    q, qd, qdd = (torch.tensor(x) for x in (Q, QD, QDD))
    p, R, J = arm.fk_jacobian(q)
    Jd = arm.jacobian_dot(q, qd)
    M, b, G = arm.mass_matrix(q), arm.bias(q, qd), arm.gravity(q)
    tau = arm.inverse_dynamics(q, qd, qdd)
    C = arm.coriolis(q, qd)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, arm.site)
    n = arm.n_dof
    worst = dict.fromkeys(["fk", "J", "Jd", "M", "bias", "G", "inv"], 0.0)
    for i in range(len(Q)):
        d.qpos[:], d.qvel[:], d.qacc[:] = Q[i], QD[i], QDD[i]
        mujoco.mj_forward(m, d)
        jp, jr = np.zeros((3, n)), np.zeros((3, n))
        mujoco.mj_jacSite(m, d, jp, jr, sid)
        dp, dr = np.zeros((3, n)), np.zeros((3, n))
        mujoco.mj_jacDot(m, d, dp, dr, d.site_xpos[sid], int(m.site_bodyid[sid]))
        MM = np.zeros((n, n))
        full_mass_matrix(m, d, MM)
        worst["fk"] = max(worst["fk"], np.abs(p[i].numpy() - d.site_xpos[sid]).max(),
                          np.abs(R[i].numpy().ravel() - d.site_xmat[sid]).max())
        worst["J"] = max(worst["J"], np.abs(J[i].numpy() - np.vstack([jp, jr])).max())
        worst["Jd"] = max(worst["Jd"], np.abs(Jd[i].numpy() - np.vstack([dp, dr])).max())
        worst["M"] = max(worst["M"], np.abs(M[i].numpy() - MM).max())
        worst["bias"] = max(worst["bias"], np.abs(b[i].numpy() - d.qfrc_bias).max())
        d.qacc[:] = QDD[i]  # mj_forward overwrote it with the forward-dynamics acceleration
        mujoco.mj_inverse(m, d)
        # qfrc_inverse = M q̈ + bias − passive (damping): ours is the rigid-body part
        worst["inv"] = max(worst["inv"], np.abs(tau[i].numpy() - d.qfrc_inverse - d.qfrc_passive).max())
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        worst["G"] = max(worst["G"], np.abs(G[i].numpy() - d.qfrc_bias).max())
    assert worst["fk"] < 1e-9 and worst["J"] < 1e-9 and worst["Jd"] < 1e-9, worst
    assert worst["M"] < 1e-8 and worst["bias"] < 1e-8 and worst["G"] < 1e-8 and worst["inv"] < 1e-8, worst
    # the Coriolis matrix: C q̇ = bias − G and Ṁ − 2C skew (Ṁ by forward-mode AD of M along q̇)
    assert (torch.einsum("bij,bj->bi", C, qd) - (b - G)).abs().max() < 1e-8
    Mdot = torch.func.jvp(arm.mass_matrix, (q[:5],), (qd[:5],))[1]
    S = Mdot - 2 * C[:5]
    assert (S + S.transpose(-1, -2)).abs().max() < 1e-8


def test_float32_and_autograd(arm):
    Q, QD, _ = _random(arm, 4, seed=1)
    q32 = torch.tensor(Q, dtype=torch.float32)
    M32 = arm.mass_matrix(q32)
    assert M32.dtype == torch.float32
    assert (M32.double() - arm.mass_matrix(torch.tensor(Q))).abs().max() < 1e-4
    # dG/dq by autograd equals central differences
    q = torch.tensor(Q[:1], requires_grad=True)
    Jg = torch.autograd.functional.jacobian(lambda x: arm.gravity(x).sum(), q)[0]
    h = 1e-6
    fd = torch.stack([(arm.gravity(torch.tensor(Q[:1]) + h * e).sum() - arm.gravity(torch.tensor(Q[:1]) - h * e).sum()) / (2 * h)
                      for e in torch.eye(arm.n_dof, dtype=torch.float64)])
    assert (Jg - fd).abs().max() < 1e-6


def test_closed_form_panda_agrees():
    arm = SerialArm.from_file(asset_path("panda.xml"))
    pa = Panda(build_chain=False)
    Q, QD, QDD = _random(arm, 20, seed=2)
    q, qd, qdd = (torch.tensor(x) for x in (Q, QD, QDD))
    assert (arm.mass_matrix(q) - pa.mass_matrix(q)).abs().max() < 1e-12
    assert (arm.rnea(q, qd, qdd) - pa.rnea(q, qd, qdd)).abs().max() < 1e-11
    assert (arm.jacobian6(q) - pa.jacobian6(q)).abs().max() < 1e-13
    assert torch.equal(arm.torque_limit, pa.torque_limit) and torch.equal(arm.q_home, pa.q_home)
    assert arm.velocity_limit.tolist() == [2.175] * 4 + [2.61] * 3 and arm.spec.velocity_limit_source == "file"


def test_urdf_file_gives_the_same_arm(tmp_path):
    arm = SerialArm.from_file(asset_path("ur5e.xml"))
    urdf = tmp_path / "ur5e.urdf"
    urdf.write_text(urdf_from_mujoco(arm.model, "tcp", velocity=3.0))
    u = SerialArm.from_file(urdf, tcp="tcp")
    assert u.n_dof == 6 and u.spec.tcp_kind == "body" and u.spec.velocity_limit_source == "argument"
    assert torch.equal(u.torque_limit, arm.torque_limit)
    Q, QD, _ = _random(arm, 20, seed=3)
    q, qd = torch.tensor(Q), torch.tensor(QD)
    assert (u.fk(q)[0] - arm.fk(q)[0]).abs().max() < 1e-9
    # URDF has no armature field: the rigid-body parts agree
    arm_M = arm.mass_matrix(q) - torch.diag(torch.tensor(np.array(arm.model.dof_armature)))
    assert (u.mass_matrix(q) - arm_M).abs().max() < 1e-9
    assert (u.bias(q, qd) - arm.bias(q, qd)).abs().max() < 1e-9


BAD = {
    "free joint": ('<body name="b"><freejoint/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body>', "free joint"),
    "no actuator": ('<body name="b"><joint name="j" range="-1 1"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>'
                    '<site name="tcp"/></body>', "has no actuator"),
    # a hinge without a range is a continuous joint now (tests/test_shipped_arms.py); a ball joint is refused
    "ball": ('<body name="b"><joint name="j" type="ball"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body>',
             "ball joint"),
    "slide": ('<body name="b"><joint name="j" type="slide" range="-1 1"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body>',
              "slide joint"),
    "branch": ('<body name="b"><joint name="j" range="-1 1"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/><site name="tcp"/></body>'
               '<body name="c"><joint name="k" range="-1 1"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body>',
               "is not on the chain"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_undrivable_files_are_refused_in_one_line(tmp_path, case):
    body, msg = BAD[case]
    act = '<actuator><motor joint="j" ctrlrange="-1 1"/></actuator>' if case == "branch" else ""
    p = tmp_path / "arm.xml"
    p.write_text(f'<mujoco><worldbody>{body}</worldbody>{act}</mujoco>')
    with pytest.raises(ValueError) as e:
        SerialArm.from_file(p)
    assert msg in str(e.value) and str(p) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError):
        MujocoPlant(1, path=p)


def test_missing_and_non_xml_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SerialArm.from_file(tmp_path / "nope.xml")
    p = tmp_path / "junk.xml"
    p.write_text("this is not xml")
    with pytest.raises(ValueError, match="cannot compile"):
        SerialArm.from_file(p)


def test_conventions_for_an_unseen_file(tmp_path):
    """No 'tcp' site, an 'attachment_site', no home keyframe, no velocity limits."""
    text = (TRICKY.replace('name="tcp"', 'name="attachment_site"')
            .replace('<keyframe><key name="home" qpos="0.3 -0.2 0.4 0.5"/></keyframe>', ""))
    p = tmp_path / "a.xml"
    p.write_text(text)
    arm = SerialArm.from_file(p)
    assert arm.site == "attachment_site" and arm.spec.home_source == "mid_range"
    assert torch.allclose(arm.q_home, 0.5 * (arm.q_min + arm.q_max))
    assert arm.spec.velocity_limit_source == "default"
    # torque limits from the actuators: gear x ctrlrange, the general actuator's forcerange
    assert arm.torque_limit.tolist() == [10.0, 4.0, 3.0, 2.0]


def test_plant_drives_a_non_panda_arm_with_gravity_compensation():
    plant = MujocoPlant(3, path=asset_path("ur5e.xml"))
    assert isinstance(plant.kin, SerialArm) and plant.n_dof == 6
    st = plant.reset()
    for _ in range(200):
        st = plant.step(plant.kin.gravity(st.q), torch.zeros(3, 3))
    assert (st.q - plant.kin.q_home).abs().max() < 1e-9
    # a TCP force is applied at the TCP: the static torque it needs is Jᵀ f
    f = torch.tensor([[0.0, 0.0, 20.0]], dtype=torch.float64).expand(3, 3).contiguous()
    st = plant.reset()
    for _ in range(200):
        st = plant.step(plant.kin.gravity(st.q) - plant.kin.jacobian_transpose_times(st.q, f), f)
    assert (st.q - plant.kin.q_home).abs().max() < 1e-9


def test_shipped_ur5e_file_is_the_generators_output():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "write_ur5e_mjcf.py"
    r = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


ARM3 = """
<mujoco model="arm3">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="l1">
      <joint name="yaw" axis="0 0 1" range="-3 3"/>
      <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
      <body name="l2" pos="0 0 0.2">
        <joint name="pitch1" axis="1 0 0" range="-2.5 2.5"/>
        <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.015 0.015 0.002"/>
        <body name="l3" pos="0 0 0.3">
          <joint name="pitch2" axis="1 0 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.12" mass="1" diaginertia="0.008 0.008 0.001"/>
          <site name="tcp" pos="0 0 0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="yaw" ctrlrange="-40 40"/><motor joint="pitch1" ctrlrange="-40 40"/><motor joint="pitch2" ctrlrange="-20 20"/>
  </actuator>
  <keyframe><key name="home" qpos="0 0.6 -1.2"/></keyframe>
</mujoco>
"""


def test_circle_task_is_position_only_below_six_joints(tmp_path):
    from torch_hri.tasks.circle import CircleTask, CircleTaskConfig

    p = tmp_path / "arm3.xml"
    p.write_text(ARM3)
    arm = SerialArm.from_file(p)
    task = CircleTask(arm, CircleTaskConfig(radius=0.05, period=5.0))
    assert not task.holds_orientation
    t = torch.arange(0, 500, 10, dtype=torch.float64) * 1e-3
    ref = task.joint_reference(t)
    assert ref.converged and ref.q_r.shape == (50, 3)
    x, _ = arm.fk(ref.q_r)
    assert (x - ref.x_d).abs().max() < 1e-9
    # q̇_r, q̈_r reproduce the Cartesian velocity and acceleration: J q̇_r = ẋ_d, J q̈_r + J̇ q̇_r = ẍ_d
    J = arm.jacobian6(ref.q_r)[..., :3, :]
    assert (torch.einsum("tij,tj->ti", J, ref.qd_r) - ref.xd_d).abs().max() < 1e-6
    Jd = arm.jacobian_dot(ref.q_r, ref.qd_r)[..., :3, :]
    acc = torch.einsum("tij,tj->ti", J, ref.qdd_r) + torch.einsum("tij,tj->ti", Jd, ref.qd_r)
    assert (acc - ref.xdd_d).abs().max() < 1e-5


def test_torque_limits_are_estimated_when_the_file_bounds_none(tmp_path):
    """Position servos without forcerange (as in several Menagerie arms): τ_i = max(e_i, 0.1 max_j e_j),
    e_i = 2 (max|G_i| + f_i) with f_i the joint's frictionloss (here 0, then 0.7 N·m on j3)."""
    text = TRICKY.replace('<motor joint="j1" ctrlrange="-5 5" gear="2"/>', '<position joint="j1" kp="100"/>')
    text = text.replace('<motor joint="j2a" ctrlrange="-4 4"/>', '<position joint="j2a" kp="100"/>')
    text = text.replace('<general joint="j2b" forcerange="-3 4" gainprm="10" biastype="affine" biasprm="0 -10 0"/>',
                        '<position joint="j2b" kp="100"/>')
    text = text.replace('<motor joint="j3" ctrlrange="-2 2"/>', '<position joint="j3" kp="100"/>')
    p = tmp_path / "servo.xml"
    p.write_text(text)
    arm = SerialArm.from_file(p)
    assert arm.spec.torque_limit_source == "estimated"
    # independent check: the largest gravity torque over a dense random sample, from our own G(q)
    q = torch.tensor(np.random.default_rng(7).uniform(arm.spec.q_min, arm.spec.q_max, size=(4000, 4)))
    gmax = arm.gravity(q).abs().amax(0)
    tl = arm.torque_limit
    assert (tl >= 0.1 * tl.max() - 1e-12).all()
    big = tl > 0.1 * tl.max() + 1e-9
    ratio = tl[big] / (2 * gmax[big])  # 1024 samples vs 4000 others: a little below, never far
    assert (ratio > 0.9).all() and (ratio < 1.05).all(), ratio
    # the file's dry friction counts: 0.7 N·m on j3 adds 1.4 N·m to its estimate (read back from MuJoCo's model)
    fr = text.replace('<joint name="j3"', '<joint name="j3" frictionloss="0.7"')
    assert fr != text
    p.write_text(fr)
    arm_f = SerialArm.from_file(p)
    mm = arm_f.model
    assert float(mm.dof_frictionloss[mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "j3")]]) == 0.7
    e = 2 * gmax.clone()
    e[3] += 1.4
    want = torch.maximum(e, 0.1 * e.max())
    torch.testing.assert_close(arm_f.torque_limit, want.to(arm_f.torque_limit), rtol=0.1, atol=1e-9)
    torch.testing.assert_close(arm_f.torque_limit[:3], tl[:3], rtol=1e-12, atol=0)  # the others as before
    assert float(arm_f.torque_limit[3]) > 3 * float(tl[3])  # j3 was on the 0.1 floor (0.48 N·m): now 1.57
    # a file mixing bounded and unbounded actuators is refused
    mixed = text.replace('<position joint="j3" kp="100"/>', '<motor joint="j3" ctrlrange="-2 2"/>')
    p.write_text(mixed)
    with pytest.raises(ValueError, match="has no torque bound while others have one"):
        SerialArm.from_file(p)


def test_ur5e_file_against_universal_robots_dh_table():
    """FK of assets/ur5e.xml against the published standard-DH chain, written out here independently."""
    a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
    d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
    alpha = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]
    arm = SerialArm.from_file(asset_path("ur5e.xml"))
    rng = np.random.default_rng(11)
    for q in rng.uniform(-3.0, 3.0, size=(20, 6)):
        T = np.eye(4)
        for i in range(6):
            ct, st, ca, sa = math.cos(q[i]), math.sin(q[i]), math.cos(alpha[i]), math.sin(alpha[i])
            T = T @ np.array([[ct, -st * ca, st * sa, a[i] * ct], [st, ct * ca, -ct * sa, a[i] * st],
                              [0.0, sa, ca, d[i]], [0.0, 0.0, 0.0, 1.0]])
        p, R = arm.fk(torch.tensor(q))
        assert np.abs(p.numpy() - T[:3, 3]).max() < 1e-12 and np.abs(R.numpy() - T[:3, :3]).max() < 1e-12
    # the published masses, and the torque and speed limits of the specification
    masses = [arm.model.body_mass[arm.model.jnt_bodyid[j]] for j in range(6)]
    assert masses == pytest.approx([3.761, 8.058, 2.846, 1.37, 1.3, 0.365], abs=1e-12)
    assert arm.torque_limit.tolist() == [150.0] * 3 + [28.0] * 3
    assert arm.velocity_limit.tolist() == pytest.approx([math.pi] * 6)


BODY_TCP = """
<mujoco><compiler angle="radian"/>
  <worldbody>
    <body name="a"><joint name="j1" axis="0 0 1" range="-2 2"/>
      <inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>
      <body name="b" pos="0 0 0.3"><joint name="j2" axis="0 1 0" range="-2 2"/>
        <inertial pos="0.1 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
        <body name="c" pos="0.3 0 0" euler="0.2 0.1 0"><joint name="j3" axis="0 1 0" pos="0.1 0 0.02" range="-2 2"/>
          <inertial pos="0.1 0 0" mass="0.5" diaginertia="0.005 0.005 0.005"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="j1" ctrlrange="-5 5"/><motor joint="j2" ctrlrange="-5 5"/><motor joint="j3" ctrlrange="-5 5"/></actuator>
</mujoco>
"""


def test_a_body_tcp_is_the_body_origin(tmp_path):
    """No site: the TCP is the last body's origin, also when its joint sits off the origin (jnt_pos)."""
    p = tmp_path / "b.xml"
    p.write_text(BODY_TCP)
    arm = SerialArm.from_file(p)
    assert arm.spec.tcp_kind == "body" and arm.site == "c"
    m, d = arm.model, mujoco.MjData(arm.model)
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "c")
    for q in np.random.default_rng(3).uniform(-2, 2, size=(10, 3)):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        jp, jr = np.zeros((3, 3)), np.zeros((3, 3))
        mujoco.mj_jacBody(m, d, jp, jr, bid)
        pos, R, J = arm.fk_jacobian(torch.tensor(q))
        assert np.abs(pos.numpy() - d.xpos[bid]).max() < 1e-12
        assert np.abs(R.numpy().ravel() - d.xmat[bid]).max() < 1e-12
        assert np.abs(J.numpy() - np.vstack([jp, jr])).max() < 1e-12
    # and the plant applies a TCP force at that point: holding still needs G - Jᵀ f
    plant = MujocoPlant(1, path=p)
    f = torch.tensor([[3.0, -2.0, 5.0]], dtype=torch.float64)
    st = plant.reset()
    for _ in range(100):
        st = plant.step(plant.kin.gravity(st.q) - plant.kin.jacobian_transpose_times(st.q, f), f)
    assert (st.q - plant.kin.q_home).abs().max() < 1e-9


def test_stateful_actuators_are_refused(tmp_path):
    p = tmp_path / "f.xml"
    p.write_text(BODY_TCP.replace('<motor joint="j3" ctrlrange="-5 5"/>',
                                  '<general joint="j3" dyntype="filter" dynprm="0.01" ctrlrange="-5 5"/>'))
    with pytest.raises(ValueError, match="activation dynamics"):
        SerialArm.from_file(p)


def test_the_closed_form_panda_is_used_only_for_a_panda_like_file(tmp_path):
    text = asset_path("panda.xml").read_text()
    assert type(MujocoPlant(1).kin).__name__ == "Panda"
    p = tmp_path / "ref.xml"
    p.write_text(text.replace('<joint name="joint2"', '<joint ref="0.3" name="joint2"', 1))
    assert 'ref="0.3"' in p.read_text()
    plant = MujocoPlant(1, path=p)
    assert isinstance(plant.kin, SerialArm)  # Panda's closed form ignores ref (qpos0)
