"""Any arm as its maker ships it: a gripper held at home, continuous joints, geared motors, servos, meshes.

The files are ours (``tests/data/arms/``), written the way MuJoCo Menagerie ships arms. Every number is
checked against an independent reference: MuJoCo's own ``mj_fullM`` / ``mj_inverse`` / ``mj_jacSite``
on the *full* file (held joints at home, at rest) against the arm model on the arm joints, MuJoCo's
simulation for the held fingers, and finite differences for the virtual control's rate.
"""

import json
import math
import re
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.inner.barrier import AsymmetricBarrier
from torch_hri.inner.controllers import virtual_control
from torch_hri.inner.defaults import derive_continuous_bound, derive_gains
from torch_hri.robots.arm_spec import arm_spec, flange_body
from torch_hri.robots.serial_arm import SerialArm, compile_mjcf_file
from torch_hri.sim import MujocoPlant

ARMS = Path(__file__).parent / "data" / "arms"
GRIPPER = ARMS / "gripper_arm.xml"


def _variant(tmp_path, text: str, name: str = "arm.xml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _full_M(m, d) -> np.ndarray:
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


# ------------------------------------------------------------------------------------------ the gripper arm
def test_gripper_arm_is_the_chain_to_the_tcp():
    arm = SerialArm.from_file(GRIPPER)
    s = arm.spec
    assert s.arm_joints == s.joint_names == ("joint1", "joint2", "joint3", "joint4") and arm.n_dof == 4
    assert s.held_joints == ("finger_left", "finger_right") and s.held_modes == ("actuator", "actuator")
    assert s.continuous_joints == () and s.replaced_servos == ()
    assert s.tcp == "link_tcp" and s.tcp_kind == "site"
    assert s.torque_limit.tolist() == [40.0, 40.0, 20.0, 5.0] and s.torque_limit_source == "file"
    # the tendon servo is held at its zero-force set point at home: u* = 2000 L / gain, L = (0.03 + 0.03) / 2
    assert s.held_ctrl[4] == pytest.approx(2000 * 0.03 / 0.31372549, rel=1e-12) and np.isnan(s.held_ctrl[:4]).all()
    assert s.qpos_home.tolist() == [0.2, 0.4, 1.1, 0.3, 0.03, 0.03]
    assert arm.q_home.tolist() == [0.2, 0.4, 1.1, 0.3]


def test_gripper_mass_rides_on_the_arm_model():
    """M, τ = M q̈ + C q̇ + G and J on the arm joints equal MuJoCo's on the full file with the fingers at home."""
    arm = SerialArm.from_file(GRIPPER)
    m = mujoco.MjModel.from_xml_path(str(GRIPPER))  # the file as it is, an independent compile
    d = mujoco.MjData(m)
    arm_dofs = list(arm.spec.dof_adr)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "link_tcp")
    rng = np.random.default_rng(7)
    for _ in range(8):
        q, qd, qdd = rng.uniform(-1.5, 1.5, 4), rng.uniform(-2, 2, 4), rng.uniform(-3, 3, 4)
        d.qpos[:] = arm.spec.full_qpos(q)
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        d.qvel[arm_dofs], d.qacc[arm_dofs] = qd, qdd
        mujoco.mj_inverse(m, d)
        tq = torch.tensor(q)
        M = _full_M(m, d)[np.ix_(arm_dofs, arm_dofs)]
        assert np.abs(arm.mass_matrix(tq).numpy() - M).max() < 1e-12
        # mj_inverse subtracts the passive (damping) force; the held fingers' constraints load no arm dof
        assert np.abs(d.qfrc_constraint[arm_dofs]).max() == 0.0
        tau = d.qfrc_inverse[arm_dofs] + d.qfrc_passive[arm_dofs]
        assert np.abs(arm.inverse_dynamics(tq, torch.tensor(qd), torch.tensor(qdd)).numpy() - tau).max() < 1e-11
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        assert np.abs(arm.jacobian6(tq).numpy() - np.vstack([jp, jr])[:, arm_dofs]).max() < 1e-12
        assert np.abs(arm.fk(tq)[0].numpy() - d.site_xpos[site]).max() < 1e-12
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    assert np.abs(arm.gravity(tq).numpy() - d.qfrc_bias[arm_dofs]).max() < 1e-12
    # without the fingers' 0.1 kg the gravity torque would differ: the check above sees the gripper
    bare = SerialArm.from_file(_bare_gripper(), tcp="link_tcp")
    assert np.abs(bare.gravity(tq).numpy() - d.qfrc_bias[arm_dofs]).max() > 1e-2


def _bare_gripper() -> Path:
    import tempfile

    text = re.sub(r"<body name=\"(left|right)_finger\".*?</body>", "", GRIPPER.read_text(), flags=re.S)
    text = re.sub(r"<tendon>.*?</tendon>|<equality>.*?</equality>|<general .*?/>", "", text, flags=re.S)
    text = text.replace(' 0.03 0.03"', '"').replace(' ctrl="0 0 0 0 191.25"', "")
    p = Path(tempfile.mkdtemp()) / "bare.xml"
    p.write_text(text)
    return p


def _moving_arm_keeps_fingers(path: Path) -> tuple[float, float]:
    """(max finger drift [m], arm motion [rad]) over 0.5 s of gravity + a constant torque."""
    plant = MujocoPlant(1, path=path)
    st = plant.reset()
    fingers = [plant.nominal_model.jnt_qposadr[mujoco.mj_name2id(plant.nominal_model, mujoco.mjtObj.mjOBJ_JOINT, n)]
               for n in plant.spec.held_joints]
    home = plant.datas[0].qpos[fingers].copy()
    drift = 0.0
    extra = torch.tensor([[3.0, -4.0, 2.0, 0.5]], dtype=torch.float64)
    for _ in range(int(round(0.5 / plant.dt))):
        st = plant.step(plant.kin.gravity(st.q) + extra)
        drift = max(drift, float(np.abs(plant.datas[0].qpos[fingers] - home).max()))
    return drift, float((st.q - plant.kin.q_home).abs().max())


def test_held_fingers_stay_put_while_the_arm_moves():
    drift, moved = _moving_arm_keeps_fingers(GRIPPER)
    assert moved > 0.3 and drift < 1e-3


def test_a_gripper_without_servo_or_equality_is_locked(tmp_path):
    text = re.sub(r"<tendon>.*?</tendon>|<equality>.*?</equality>|<general .*?/>", "", GRIPPER.read_text(), flags=re.S)
    p = _variant(tmp_path, text.replace(' ctrl="0 0 0 0 191.25"', ""))
    spec = SerialArm.from_file(p).spec
    assert spec.held_modes == ("locked", "locked")
    drift, moved = _moving_arm_keeps_fingers(p)
    assert moved > 0.3 and drift < 1e-3


def test_plant_maps_arm_vectors_to_their_qpos_entries(tmp_path):
    """Fingers declared *before* the arm's last joint in qpos order: q, qd, reset and tau still hit the arm."""
    text = GRIPPER.read_text()
    # move the gripper from the hand onto link3 (a branch in the middle of the chain, TCP on link4)
    hand = re.search(r"(\s*<body name=\"left_finger\".*?</body>\s*<body name=\"right_finger\".*?</body>)", text, re.S)[1]
    text = text.replace(hand, "")
    text = text.replace('<body name="link4" pos="0 0 0.25">', hand + '\n<body name="link4" pos="0 0 0.25">')
    text = text.replace('qpos="0.2 0.4 1.1 0.3 0.03 0.03"', 'qpos="0.2 0.4 1.1 0.03 0.03 0.3"')
    p = _variant(tmp_path, text)
    plant = MujocoPlant(2, path=p)
    assert plant.spec.qpos_adr == (0, 1, 2, 5) and plant.spec.dof_adr == (0, 1, 2, 5)
    q0 = torch.tensor([[0.1, 0.2, 0.3, 0.4], [-0.1, 0.5, 1.0, -0.4]], dtype=torch.float64)
    qd0 = torch.tensor([[0.5, 0.0, 0.0, -0.5], [0.0, 0.1, 0.2, 0.3]], dtype=torch.float64)
    st = plant.reset(q0, qd0)
    assert torch.equal(st.q, q0) and torch.equal(st.qd, qd0)
    assert plant.datas[0].qpos[[3, 4]].tolist() == [0.03, 0.03] and plant.datas[1].qpos[5] == -0.4
    # a torque on the last arm joint alone accelerates that joint (qpos index 5), not a finger
    plant.reset()
    st = plant.step(plant.kin.gravity(plant.q) + torch.tensor([[0.0, 0.0, 0.0, 2.0]] * 2, dtype=torch.float64))
    assert float(st.qd[0, 3]) > 1e-3 and abs(plant.datas[0].qvel[3]) < 1e-3


def test_batched_rollout_path_holds_the_gripper_like_the_loop():
    """mujoco.rollout (held controls and activations in the state/control buffers) = the mj_step loop."""
    from torch_hri.robots.perturb import PerturbationConfig

    a = MujocoPlant(4, path=GRIPPER, parallel_threshold=4, n_threads=2, perturbation=PerturbationConfig())
    b = MujocoPlant(4, path=GRIPPER, parallel_threshold=5, perturbation=PerturbationConfig())
    assert a.perturbations[0].extra_damping.shape == (4,)  # the arm joints only, not the fingers
    sa, sb = a.reset(), b.reset()
    for _ in range(50):
        tau = a.kin.gravity(sa.q) + 0.5
        sa, sb = a.step(tau), b.step(tau)
    assert (sa.q - sb.q).abs().max() < 1e-12 and (sa.qd - sb.qd).abs().max() < 1e-12
    a.close()


def test_tcp_choice_rules(tmp_path):
    text = GRIPPER.read_text()

    def tcp(t: str):
        s = arm_spec(mujoco.MjModel.from_xml_string(t), "arm.xml")
        return s.tcp, s.tcp_kind
    assert tcp(text) == ("link_tcp", "site")
    assert tcp(text.replace('"link_tcp"', '"gripper_tcp"')) == ("gripper_tcp", "site")
    # the finger pads' "*grip*" sites are skipped (moved by slides); the hand's "pinch" site is taken
    assert tcp(text.replace('"link_tcp"', '"pinch"')) == ("pinch", "site")
    # no named site at all: the flange, the hand (where the chain branches into fingers), never a finger
    none = re.sub(r"<site [^>]*/>", "", text)
    assert tcp(none) == ("hand", "body")
    # earlier tiers win: attachment_site over link_tcp, tcp over both
    both = text.replace('<site name="link_tcp" pos="0 0 0.1"/>',
                        '<site name="link_tcp" pos="0 0 0.1"/><site name="attachment_site"/><site name="tcp"/>')
    assert tcp(both)[0] == "tcp" and tcp(both.replace('<site name="tcp"/>', ""))[0] == "attachment_site"
    m = mujoco.MjModel.from_xml_string(none)
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, flange_body(m)) == "hand"


def test_flange_of_a_hinge_fingered_gripper_is_its_base():
    """Two jointed hinge fingers: the longest hinge chain runs into a finger, the flange stops at their base."""
    xml = """<mujoco><worldbody><body name="l1"><joint name="a" range="-1 1"/><geom size="0.1" mass="1"/>
      <body name="l2" pos="0 0 0.3"><joint name="b" axis="0 1 0" range="-1 1"/><geom size="0.1" mass="1"/>
        <body name="palm" pos="0 0 0.3"><geom size="0.05" mass="0.2"/>
          <body name="f1" pos="0.02 0 0.05"><joint name="f1a" axis="0 1 0" range="0 1"/><geom size="0.01" mass="0.01"/>
            <body name="f1b" pos="0 0 0.05"><joint name="f1b" axis="0 1 0" range="0 1"/><geom size="0.01" mass="0.01"/></body></body>
          <body name="f2" pos="-0.02 0 0.05"><joint name="f2a" axis="0 1 0" range="-1 0"/><geom size="0.01" mass="0.01"/></body>
        </body></body></body></worldbody>
      <actuator><motor joint="a" ctrlrange="-5 5"/><motor joint="b" ctrlrange="-5 5"/></actuator></mujoco>"""
    s = arm_spec(mujoco.MjModel.from_xml_string(xml), "hand.xml")
    assert (s.tcp, s.tcp_kind) == ("palm", "body") and s.arm_joints == ("a", "b")
    assert s.held_joints == ("f1a", "f1b", "f2a") and s.held_modes == ("locked",) * 3


def test_a_single_moving_jaw_is_held_not_the_tcp():
    """A gripper of one fixed and one moving jaw (so_arm100, the low-cost arm) and no site: the chain does not
    branch, so without the name rule the moving jaw would be the flange and its hinge an arm joint. A hinge
    named like a finger (*jaw*, *finger*, *grip*) stops the flange above it and is held; an arm hinge that
    merely sits on a body named like a finger ("static_finger") stays an arm joint."""
    def arm(jaw_joint: str, palm: str = "palm"):
        return f"""<mujoco><worldbody><body name="l1"><joint name="a" range="-1 1"/><geom size="0.1" mass="1"/>
          <body name="l2" pos="0 0 0.3"><joint name="b" axis="0 1 0" range="-1 1"/><geom size="0.1" mass="1"/>
            <body name="{palm}" pos="0 0 0.3"><joint name="roll" range="-3 3"/><geom size="0.05" mass="0.2"/>
              <body name="moving" pos="0.02 0 0.05"><joint name="{jaw_joint}" axis="0 1 0" range="0 1"/>
                <geom size="0.01" mass="0.01"/></body></body></body></body></worldbody>
          <actuator><motor joint="a" ctrlrange="-5 5"/><motor joint="b" ctrlrange="-5 5"/>
            <motor joint="roll" ctrlrange="-5 5"/><position joint="{jaw_joint}" kp="10" ctrlrange="0 1" forcerange="-1 1"/></actuator></mujoco>"""
    for name in ("Jaw", "gripper", "finger_joint"):
        s = arm_spec(mujoco.MjModel.from_xml_string(arm(name, palm="static_finger")), "jaw.xml")
        assert (s.tcp, s.tcp_kind) == ("static_finger", "body"), name
        assert s.arm_joints == ("a", "b", "roll") and s.held_joints == (name,) and s.held_modes == ("actuator",)
    # an ordinary name: the chain runs on into the last body, as for any serial arm
    s = arm_spec(mujoco.MjModel.from_xml_string(arm("wrist_pitch")), "arm.xml")
    assert s.tcp == "moving" and s.arm_joints == ("a", "b", "roll", "wrist_pitch") and s.held_joints == ()


# ------------------------------------------------------------------------------------------ continuous joints
def test_continuous_joint_is_accepted_with_infinite_limits(tmp_path):
    arm = SerialArm.from_file(ARMS / "continuous_arm.xml")
    s = arm.spec
    assert s.continuous_joints == ("base_yaw",) and s.tcp == "tool_tcp"
    assert math.isinf(s.q_min[0]) and s.q_min[0] < 0 < s.q_max[0] and math.isinf(s.q_max[0])
    assert s.q_home.tolist() == [3.0, 0.4, 1.1]  # the keyframe, beyond π: no range to leave
    plant = MujocoPlant(1, path=ARMS / "continuous_arm.xml")
    assert math.isinf(float(plant.q_min[0])) and float(plant.q_min[1]) == -1.8
    plant.reset(torch.tensor([10.0, 0.4, 1.1], dtype=torch.float64))  # any angle is a valid start
    # no keyframe: home is 0 on the continuous joint, mid-range elsewhere
    text = re.sub(r"<keyframe>.*?</keyframe>", "", (ARMS / "continuous_arm.xml").read_text(), flags=re.S)
    nokey = arm_spec(mujoco.MjModel.from_xml_string(text), "c.xml")
    assert nokey.q_home.tolist() == [0.0, 0.0, 0.0] and nokey.home_source == "mid_range"
    # a torque estimate samples the continuous joint in [-π, π] (the servo file bounds no torque)
    servo = re.sub(r'<motor name="(motor\d)" joint="(\w+)" ctrlrange="[^"]*"/>',
                   lambda mm: f'<position name="{mm[1]}" joint="{mm[2]}" kp="100"/>', text)
    est = arm_spec(mujoco.MjModel.from_xml_string(servo), "s.xml")
    assert est.torque_limit_source == "estimated" and np.isfinite(est.torque_limit).all()
    assert est.replaced_servos == ("motor1", "motor2", "motor3")


def test_continuous_joint_gets_a_constant_barrier_bound():
    arm = SerialArm.from_file(ARMS / "continuous_arm.xml")
    cb = derive_continuous_bound(arm, 0.05)
    # the median over the limited joints of the distance from home to the nearer margined limit
    assert cb == pytest.approx(float(np.median([min(0.4 + 1.75, 1.75 - 0.4), min(1.1 + 2.45, 2.45 - 1.1)])))
    bar = AsymmetricBarrier.from_joint_limits(arm.q_min, arm.q_max, 0.05, continuous_bound=0.3)
    q_r = torch.tensor([[5.0, 0.2, 0.9], [-7.0, 0.0, 1.2]], dtype=torch.float64)
    ka, kb = bar.bounds(q_r)
    assert ka[:, 0].tolist() == [0.3, 0.3] and kb[:, 0].tolist() == [0.3, 0.3]
    assert torch.allclose(ka[:, 1:], q_r[:, 1:] - (arm.q_min[1:] + 0.05))
    assert torch.allclose(kb[:, 1:], (arm.q_max[1:] - 0.05) - q_r[:, 1:])
    rates = bar.bound_rates(torch.ones(2, 3, dtype=torch.float64))
    assert rates[0][:, 0].tolist() == [0.0, 0.0] and rates[0][:, 1:].eq(1).all() and rates[1][:, 1:].eq(-1).all()
    with pytest.raises(ValueError, match="continuous_bound: joint 0 has no limits"):
        AsymmetricBarrier.from_joint_limits(arm.q_min, arm.q_max, 0.05)
    g = derive_gains(arm, 1e-3, 0.05, continuous_bound=0.3)
    assert torch.isfinite(g.k_i).all() and (g.k_i > 0).all()


def test_virtual_control_rate_with_mixed_bounds():
    """α̇ of eq. 35 is the time derivative of α along a trajectory, with one constant-bound joint among
    time-varying ones (central differences of α(t) as the reference)."""
    lo, hi = torch.tensor([-math.inf, -1.0, -2.0]), torch.tensor([math.inf, 1.5, 2.0])
    bar = AsymmetricBarrier.from_joint_limits(lo, hi, 0.0, continuous_bound=0.4)
    k = torch.tensor([3.0, 2.0, 1.0], dtype=torch.float64)

    def state(t: float):
        tt = torch.tensor(t, dtype=torch.float64)
        w = torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64)
        q_r, qd_r, qdd_r = 0.3 * torch.sin(w * tt), 0.3 * w * torch.cos(w * tt), -0.3 * w * w * torch.sin(w * tt)
        q, qd = q_r + 0.1 * torch.cos(3 * tt), qd_r - 0.3 * torch.sin(3 * tt)
        return q, qd, q_r, qd_r, qdd_r

    def vc(t: float):
        q, qd, q_r, qd_r, qdd_r = state(t)
        ka, kb = bar.bounds(q_r)
        return virtual_control(q, qd, q_r, qd_r, qdd_r, k, ka, kb, bar.p, bar.time_varying, bar.moving)

    h = 1e-5
    fd = (vc(0.7 + h).alpha - vc(0.7 - h).alpha) / (2 * h)
    assert torch.allclose(vc(0.7).alpha_dot, fd, rtol=0, atol=1e-7)
    # without the mask the continuous joint's rate would be wrong
    q, qd, q_r, qd_r, qdd_r = state(0.7)
    ka, kb = bar.bounds(q_r)
    wrong = virtual_control(q, qd, q_r, qd_r, qdd_r, k, ka, kb, bar.p, True).alpha_dot
    assert abs(float(wrong[0] - fd[0])) > 1e-3


# ------------------------------------------------------------------------------------------ actuators
def test_geared_motors_torque_limit_and_application():
    arm = SerialArm.from_file(ARMS / "geared_arm.xml")
    assert arm.spec.torque_limit.tolist() == [100.0, 100.0, 30.0] and arm.spec.replaced_servos == ()
    plant = MujocoPlant(1, path=ARMS / "geared_arm.xml")
    m = plant.nominal_model
    assert m.actuator_gear[:, 0].tolist() == [1.0, 1.0, 1.0] and m.actuator_ctrlrange[:, 1].tolist() == [100.0, 100.0, 30.0]
    st = plant.reset()
    for _ in range(100):
        st = plant.step(plant.kin.gravity(st.q))
    assert (st.q - plant.kin.q_home).abs().max() < 1e-9
    # the torque is applied as commanded: one step of τ from rest gives MuJoCo's q̈ = M⁻¹(τ − G) of the file
    raw = mujoco.MjModel.from_xml_path(str(ARMS / "geared_arm.xml"))
    d = mujoco.MjData(raw)
    d.qpos[:] = arm.spec.qpos_home
    mujoco.mj_forward(raw, d)
    tau = np.array([20.0, -15.0, 5.0])
    d.ctrl[:] = tau / raw.actuator_gear[:, 0]  # the file's own gearing: joint torque = gear x ctrl
    mujoco.mj_step(raw, d)
    st = plant.reset()
    st = plant.step(torch.tensor(tau[None]))
    assert np.abs(st.qd.numpy()[0] - d.qvel).max() < 1e-12


def test_position_servos_are_replaced_by_torque_motors():
    arm = SerialArm.from_file(ARMS / "servo_arm.xml")
    s = arm.spec
    assert s.replaced_servos == ("servo1", "servo2", "servo3") and s.torque_limit.tolist() == [60.0, 60.0, 25.0]
    assert s.tcp == "attachment_site" and s.torque_limit_source == "file"
    plant = MujocoPlant(1, path=ARMS / "servo_arm.xml")
    m = plant.nominal_model
    assert (m.actuator_biastype == int(mujoco.mjtBias.mjBIAS_NONE)).all() and (m.actuator_gainprm[:, 0] == 1).all()
    st = plant.reset()
    for _ in range(100):
        st = plant.step(plant.kin.gravity(st.q))
    assert (st.q - plant.kin.q_home).abs().max() < 1e-9


# ------------------------------------------------------------------------------------------ meshes
def test_missing_visual_mesh_is_dropped_with_a_warning():
    path = ARMS / "missing_visual_mesh.xml"
    with pytest.warns(UserWarning, match=r"hand_visual\.stl, link2_visual\.stl not found; dropped the 2 visual") as w:
        arm = SerialArm.from_file(path)
    assert len(w) == 1 and "\n" not in str(w[0].message)
    assert arm.n_dof == 3 and arm.model.ngeom == 1 and arm.model.nmesh == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # deliberate: no warning
        bare = compile_mjcf_file(path, no_meshes=True)
    assert bare.ngeom == 1 and bare.body_mass.tolist() == arm.model.body_mass.tolist()
    with pytest.warns(UserWarning):
        plant = MujocoPlant(1, path=path)
    assert plant.n_dof == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the plant of the controllers' model: warned once, by the model
        MujocoPlant(1, path=path, kinematics=arm)


def test_a_primitive_sized_from_a_missing_mesh_goes_with_it(tmp_path):
    """A capsule fitted to a mesh (``type="capsule" mesh="…"``, as some vendors' collision classes do) cannot be
    sized without the mesh: it is dropped with the mesh geoms (its body has an <inertial>, so nothing changes
    the dynamics), where MuJoCo alone refuses the file."""
    text = (ARMS / "missing_visual_mesh.xml").read_text().replace(
        '<geom class="visual" mesh="link2_visual"/>',
        '<geom class="visual" mesh="link2_visual"/><geom name="fitted" type="capsule" mesh="link2_visual" group="3"/>')
    path = tmp_path / "fitted.xml"
    path.write_text(text.replace('meshdir="meshes"', f'meshdir="{ARMS / "meshes"}"'))
    with pytest.raises(ValueError):
        mujoco.MjModel.from_xml_path(str(path))  # what MuJoCo says without the mesh file
    with pytest.warns(UserWarning, match="dropped the 3 visual"):
        arm = SerialArm.from_file(path)
    ref = compile_mjcf_file(ARMS / "missing_visual_mesh.xml", no_meshes=True)
    assert arm.model.ngeom == 1 and arm.model.body_mass.tolist() == ref.body_mass.tolist()
    assert compile_mjcf_file(path, no_meshes=True).ngeom == 1


def test_missing_mesh_that_carries_inertia_is_refused():
    path = ARMS / "missing_inertia_mesh.xml"
    with pytest.raises(ValueError) as e:
        SerialArm.from_file(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and "link2_collision.stl" in msg and "inertia" in msg
    with pytest.raises(ValueError, match="link2_collision.stl"):
        MujocoPlant(1, path=path)


# ------------------------------------------------------------------------------------------ refusals
def _refused(text: str, tcp: str | None = None) -> str:
    with pytest.raises(ValueError) as e:
        arm_spec(mujoco.MjModel.from_xml_string(text), "arm.xml", tcp=tcp)
    assert "\n" not in str(e.value) and "arm.xml" in str(e.value)
    return str(e.value)


def test_refusals_name_the_joint_or_actuator():
    text = GRIPPER.read_text()
    # a TCP on a finger puts its slide joint on the chain
    assert "joint 'finger_left' is a slide joint on the chain" in _refused(text, tcp="left_grip_pad")
    nokey = re.sub(r"<keyframe>.*?</keyframe>", "", text, flags=re.S)  # a ball or free joint changes nq
    ball = nokey.replace('<joint name="joint4" axis="0 0 1" range="-2.9 2.9"/>', '<joint name="joint4" type="ball"/>')
    assert "joint 'joint4' is a ball joint" in _refused(ball.replace('<motor name="motor4" joint="joint4" ctrlrange="-5 5"/>', ""))
    free = nokey.replace("</worldbody>", '<body name="box"><freejoint name="loose"/><geom size="0.1"/></body></worldbody>')
    assert "joint 'loose' is a free joint" in _refused(free)
    coupled = text.replace("</equality>", '<joint joint1="joint4" joint2="joint3"/></equality>')
    assert "couples arm joint 'joint4'" in _refused(coupled)
    tendon = text.replace('<joint joint="finger_right" coef="0.5"/>', '<joint joint="finger_right" coef="0.5"/>'
                          '<joint joint="joint4" coef="0.1"/>')
    assert "actuator 'gripper' moves arm joint 'joint4' through a tendon transmission" in _refused(tendon)


# ------------------------------------------------------------------------------------------ the command
def test_tracking_command_runs_the_gripper_arm_and_records_the_joints(tmp_path, one_thread):
    from torch_hri.experiments import tracking

    short = ["--set", "controllers=[pd,ablf_nn]", "--set", "also_run_other_settings=false", "--set", "ablations=false",
             "--set", "output.plots=false", "--set", "output.tensorboard=false", "--set", "output.progress=false",
             "--set", "sim.t_final=0.3"]
    out = tmp_path / "run"
    assert tracking.main(["--robot", str(GRIPPER), "--out", str(out)] + short) == 0
    r = json.loads((out / "result.json").read_text())
    robot = r["robot"]
    assert robot["arm_joints"] == ["joint1", "joint2", "joint3", "joint4"] and robot["n_dof"] == 4
    assert robot["held_joints"] == ["finger_left", "finger_right"] and robot["held_modes"] == ["actuator"] * 2
    assert robot["continuous_joints"] == [] and robot["replaced_servos"] == [] and robot["tcp"] == "link_tcp"
    ablf = r["controllers"]["ablf_nn"]
    assert ablf["bounds_held"] and ablf["joint_limit_violations"] == 0
    assert ablf["average_error"] < r["controllers"]["pd"]["average_error"]
