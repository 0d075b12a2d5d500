"""MujocoPlant: batched stepping, wrench application, saturation, perturbation, clear errors."""

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.robots.perturb import PerturbationConfig, perturb_model
from torch_hri.sim import MujocoPlant, SimulationDiverged


def _reference_step(model, q, qd, tau, force_at_tcp=None, n=1):
    """Independent reference: plain MjData, mj_applyFT for the TCP force."""
    d = mujoco.MjData(model)
    d.qpos[:] = q
    d.qvel[:] = qd
    mujoco.mj_forward(model, d)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    for _ in range(n):
        d.ctrl[:] = tau
        d.qfrc_applied[:] = 0
        if force_at_tcp is not None:
            mujoco.mj_forward(model, d)  # mj_applyFT needs cdof from mj_comPos, not just kinematics
            mujoco.mj_applyFT(model, d, force_at_tcp, np.zeros(3), d.site_xpos[sid].copy(), model.site_bodyid[sid], d.qfrc_applied)
        mujoco.mj_step(model, d)
    return d.qpos.copy(), d.qvel.copy()


@pytest.mark.parametrize("batch,threshold", [(3, 100), (12, 8)])
def test_step_matches_mj_applyFT_reference(batch, threshold):
    plant = MujocoPlant(batch, parallel_threshold=threshold, perturbation=PerturbationConfig(frictionloss=(0.0, 0.0)), seed=3)
    rng = np.random.default_rng(0)
    q0 = plant.kin.q_home.numpy() + rng.normal(scale=0.2, size=(batch, 7))
    qd0 = rng.normal(scale=0.5, size=(batch, 7))
    plant.reset(torch.tensor(q0), torch.tensor(qd0))
    tau = torch.tensor(rng.uniform(-5, 5, size=(batch, 7)))
    f = torch.tensor(rng.normal(scale=5.0, size=(batch, 3)))
    st = plant.step(tau, f, n_steps=5)
    assert abs(st.t - 0.005) < 1e-12
    for b in range(batch):
        q_ref, qd_ref = _reference_step(plant.models[b], q0[b], qd0[b], tau[b].numpy(), f[b].numpy(), n=5)
        assert np.abs(st.q[b].numpy() - q_ref).max() < 1e-9
        assert np.abs(st.qd[b].numpy() - qd_ref).max() < 1e-7
    plant.close()


def test_wrench_changes_motion_and_torque_is_saturated():
    plant = MujocoPlant(2, perturbation=None)
    tau = torch.tensor([[200.0, 0, 0, 0, 0, 0, -50.0], [1.0, 0, 0, 0, 0, 0, 0]])
    st = plant.step(tau)
    assert torch.equal(st.tau[0], torch.tensor([87.0, 0, 0, 0, 0, 0, -12.0], dtype=torch.float64))
    assert st.saturated[0].tolist() == [True, False, False, False, False, False, True]
    assert not bool(st.saturated[1].any())
    plant.reset()
    a = plant.step(torch.zeros(2, 7), torch.tensor([[0.0, 0, 0], [0.0, 0, 20.0]]), n_steps=20)
    assert (a.q[0] - a.q[1]).abs().max() > 1e-4


def test_perturbation_is_seeded_and_plant_only():
    cfg = PerturbationConfig()
    p1 = MujocoPlant(4, perturbation=cfg, seed=5)
    p2 = MujocoPlant(4, perturbation=cfg, seed=5)
    p3 = MujocoPlant(4, perturbation=cfg, seed=6)
    s1 = np.stack([p.mass_scale for p in p1.perturbations])
    assert np.array_equal(s1, np.stack([p.mass_scale for p in p2.perturbations]))
    assert not np.array_equal(s1, np.stack([p.mass_scale for p in p3.perturbations]))
    assert ((s1[:, 2:] >= 0.8) & (s1[:, 2:] <= 1.2)).all() and s1[:, 0].tolist() == [1.0] * 4
    base = p1.nominal_model
    m = p1.models[0]
    assert np.allclose(m.body_mass, base.body_mass * s1[0])
    assert np.allclose(m.dof_damping - base.dof_damping, p1.perturbations[0].extra_damping)
    # the nominal model is untouched
    assert np.allclose(base.body_mass[2], 4.970684)
    # perturbed dynamics really differ from the nominal ones
    d0, d1 = mujoco.MjData(base), mujoco.MjData(m)
    for mm, d in ((base, d0), (m, d1)):
        d.qpos[:] = p1.kin.q_home.numpy()
        mujoco.mj_forward(mm, d)
    assert np.abs(d0.qfrc_bias - d1.qfrc_bias).max() > 0.5


def test_bad_inputs_and_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        MujocoPlant(1, path=tmp_path / "missing.xml")
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><geom type='sphere'/></worldbody>")
    with pytest.raises(ValueError, match="invalid MJCF"):
        MujocoPlant(1, path=tmp_path / "bad.xml")
    plant = MujocoPlant(2)
    with pytest.raises(ValueError, match=r"tau: expected shape \(2, 7\)"):
        plant.step(torch.zeros(3, 7))
    with pytest.raises(ValueError, match="wrench"):
        plant.step(torch.zeros(2, 7), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="tau: contains NaN"):
        plant.step(torch.full((2, 7), float("nan")))
    with pytest.raises(ValueError, match="outside the joint limits"):
        plant.reset(torch.zeros(7))  # joint 4 range is [-3.07, -0.07]
    with pytest.raises(ValueError, match="mass_scale"):
        perturb_model(plant.nominal_model, PerturbationConfig(mass_scale=(1.2, 0.8)), np.random.default_rng(0))
    assert plant.t == 0.0  # nothing above changed the state


@pytest.mark.parametrize("threshold", [100, 1])
def test_divergence_raises_and_keeps_last_good_state(threshold, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    plant = MujocoPlant(2, parallel_threshold=threshold, max_qvel=50.0)
    plant.step(torch.zeros(2, 7))
    good = plant.q.clone()
    qd = torch.zeros(2, 7, dtype=torch.float64)
    qd[1, 6] = 1e12  # MuJoCo would flag and silently reset this robot
    plant._state[:, 8:15] = qd.numpy()
    with pytest.raises(SimulationDiverged, match="diverged"):
        plant.step(torch.zeros(2, 7))
    assert torch.equal(plant.q, good)
    # a plain blow-up above max_qvel is caught too
    plant.reset()
    plant._state[0, 8] = 60.0
    with pytest.raises(SimulationDiverged, match=r"robots \[0\]|qd"):
        plant.step(torch.zeros(2, 7))


def test_shared_kinematics_and_state_tensor_safety():
    from torch_hri.robots.panda import Panda

    panda = Panda(build_chain=False)
    with pytest.raises(ValueError, match="same MJCF"):
        MujocoPlant(1, kinematics=Panda(panda.xml.replace('pos="0 0 0.1034"', 'pos="0 0 0.2"'), build_chain=False))
    shared = MujocoPlant(2, kinematics=panda)
    own = MujocoPlant(2)
    f = torch.tensor([[0.0, 3.0, -2.0], [1.0, 0.0, 4.0]], dtype=torch.float64)
    for _ in range(3):
        q = shared.q
        panda.gravity(q)  # a controller's FK at the same q object (cache hit inside the plant step)
        a = shared.step(torch.zeros(2, 7), f)
        b = own.step(torch.zeros(2, 7), f)
    assert torch.equal(a.q, b.q)
    # a caller editing the handed-out state in place cannot corrupt the plant's lever arm
    shared.q.add_(1.0)
    own_q = own.q
    a = shared.step(torch.zeros(2, 7), f)
    b = own.step(torch.zeros(2, 7), f)
    assert torch.equal(a.q, b.q) and not torch.equal(own_q, torch.zeros_like(own_q))
