"""The rigid-body parameter identification (torch_hri.robots.identification, torch_hri.hri.identification).

References: MuJoCo's mj_inverse on perturbed models (the regressor), synthetic data with a known truth (the fit),
and the perturbed plant itself (the demo's identification against the plant's true gravity torques).
"""

import copy
import dataclasses
import math

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.config import load_config
from torch_hri.hri.config import HRIDemoConfig, validate_config
from torch_hri.hri.identification import _true_model, excitation, identify_model
from torch_hri.robots import identification as idf
from torch_hri.robots.panda import Panda
from torch_hri.robots.perturb import PerturbationConfig, perturb_model
from torch_hri.robots.serial_arm import SerialArm
from torch_hri.resources import asset_path
from torch_hri.sim.mujoco_plant import MujocoPlant

F64 = torch.float64


@pytest.fixture(scope="module")
def panda():
    return Panda(build_chain=False)


def _perturbed(model, seed):
    """A perturbed copy of a MuJoCo model (masses and inertias, no friction: mj_inverse stays rigid-body only)."""
    pm, _ = perturb_model(model, PerturbationConfig(frictionloss=(0.0, 0.0)), np.random.default_rng(seed))
    return pm


def _mj_rigid(m, q, qd, qdd):
    """mj_inverse's τ minus armature and damping: M q̈ + C q̇ + G of the model's rigid bodies, (B, n)."""
    d = mujoco.MjData(m)
    n = q.shape[-1]
    out = []
    for b in range(q.shape[0]):
        d.qpos[:n], d.qvel[:n], d.qacc[:n] = q[b].numpy(), qd[b].numpy(), qdd[b].numpy()
        mujoco.mj_inverse(m, d)
        out.append(d.qfrc_inverse[:n] - m.dof_armature[:n] * qdd[b].numpy() - m.dof_damping[:n] * qd[b].numpy())
    return torch.tensor(np.array(out))


def _states(q0, B=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = q0.shape[-1]
    return (q0[None] + 0.3 * torch.randn(B, n, generator=g, dtype=F64), torch.randn(B, n, generator=g, dtype=F64),
            torch.randn(B, n, generator=g, dtype=F64))


def test_regressor_is_mj_inverse_of_any_parameters(panda):
    """Y(q, q̇, q̈) π equals MuJoCo's inverse dynamics for the file's π and for a perturbed plant's π."""
    q, qd, qdd = _states(panda.q_home.to(F64))
    Y = idf.regressor(panda, q, qd, qdd)
    assert Y.shape == (6, 7, 70)
    assert torch.allclose(Y @ idf.model_parameters(panda).reshape(-1), _mj_rigid(panda.model, q, qd, qdd), atol=1e-10)
    pm = _perturbed(panda.model, 3)
    true = copy.copy(panda)
    true._parse(pm, "tcp")
    true._cache = {}
    pi_true = idf.model_parameters(true).reshape(-1)
    ref = _mj_rigid(pm, q, qd, qdd)
    assert torch.allclose(Y @ pi_true, ref, atol=1e-10)
    # the file's parameters are visibly wrong for that plant (so the check above can fail)
    assert float((Y @ idf.model_parameters(panda).reshape(-1) - ref).abs().max()) > 0.1
    # a truth outside the scaled family (COMs moved by up to 2 cm, masses scaled): Y π is degree-1 homogeneous, so
    # only such a truth tests the parallel-axis conversion itself
    moved = copy.deepcopy(pm)
    g = np.random.default_rng(7)
    moved.body_ipos[1:] += g.uniform(-0.02, 0.02, size=moved.body_ipos[1:].shape)
    mujoco.mj_setConst(moved, mujoco.MjData(moved))
    true2 = copy.copy(panda)
    true2._parse(moved, "tcp")
    true2._cache = {}
    ref2 = _mj_rigid(moved, q, qd, qdd)
    assert torch.allclose(Y @ idf.model_parameters(true2).reshape(-1), ref2, atol=1e-10)
    assert float((ref2 - ref).abs().max()) > 0.05


def test_regressor_on_a_serial_arm_with_other_axes():
    """The UR5e (hinges about local y and z) through the generic SerialArm: the same identity."""
    arm = SerialArm.from_file(asset_path("ur5e.xml"))
    q, qd, qdd = _states(arm.q_home.to(F64), seed=1)
    Y = idf.regressor(arm, q, qd, qdd)
    assert torch.allclose(Y @ idf.model_parameters(arm).reshape(-1), _mj_rigid(arm.model, q, qd, qdd), atol=1e-9)


def test_parameters_round_trip_and_with_inertials(panda):
    m = torch.as_tensor(panda._mass)
    c = torch.as_tensor(panda._com)
    I = torch.as_tensor(panda._inertia)
    m2, c2, I2 = idf.inertials_from_parameters(idf.inertial_parameters(m, c, I))
    assert torch.allclose(m2, m) and torch.allclose(c2, c, atol=1e-14) and torch.allclose(I2, I, atol=1e-14)
    heavy = idf.with_inertials(panda, 1.1 * m, c, 1.1 * I)
    q = panda.q_home.to(F64)[None]
    # gravity scales with the masses; kinematics and the original model do not change
    assert torch.allclose(heavy.gravity(q), 1.1 * panda.gravity(q), rtol=1e-12)
    assert torch.equal(heavy.fk(q)[0], panda.fk(q)[0])
    assert np.array_equal(panda._mass, m.numpy())
    with pytest.raises(ValueError, match="mass must be > 0"):
        idf.with_inertials(panda, -m, c, I)
    with pytest.raises(ValueError, match="com must be finite with shape"):
        idf.with_inertials(panda, m, c[:3], I)


def test_fit_recovers_a_known_model_and_keeps_the_prior_where_data_are_silent(panda):
    """Synthetic τ = Y π_true + o + noise: the fit predicts fresh torques like the truth and finds the offsets;
    with (almost) no data it stays at the prior."""
    q, qd, qdd = _states(panda.q_home.to(F64), B=400, seed=2)
    Y = idf.regressor(panda, q, qd, qdd)
    pm = _perturbed(panda.model, 5)
    true = copy.copy(panda)
    true._parse(pm, "tcp")
    true._cache = {}
    pi_true = idf.model_parameters(true)
    off = torch.linspace(-0.5, 0.5, 7, dtype=F64)
    g = torch.Generator().manual_seed(3)
    tau = Y @ pi_true.reshape(-1) + off + 0.01 * torch.randn(400, 7, generator=g, dtype=F64)
    pi0 = idf.model_parameters(panda)
    fit = idf.fit_inertial_parameters(Y, tau, pi0, idf.prior_scales(pi0, 0.3))
    assert fit.consistent
    assert torch.allclose(fit.offset, off, atol=0.02)
    assert float(fit.sigma.max()) < 0.02  # the noise level, re-estimated
    q2, qd2, qdd2 = _states(panda.q_home.to(F64), B=50, seed=4)
    Y2 = idf.regressor(panda, q2, qd2, qdd2)
    err_fit = (Y2 @ (fit.pi - pi_true).reshape(-1)).pow(2).mean().sqrt()
    err_file = (Y2 @ (pi0 - pi_true).reshape(-1)).pow(2).mean().sqrt()
    assert err_fit < 0.05 * err_file, (float(err_fit), float(err_file))
    # one sample: 7 equations for 77 unknowns; the prior decides, so π stays near the file's
    few = idf.fit_inertial_parameters(Y[:1], tau[:1], pi0, idf.prior_scales(pi0, 1e-3))
    assert torch.allclose(few.pi, pi0, rtol=1e-2, atol=1e-4)
    with pytest.raises(ValueError, match="expected Y"):
        idf.fit_inertial_parameters(Y[:, :3], tau, pi0, pi0)


def test_zero_phase_lowpass_has_no_lag():
    dt = 1e-3
    t = torch.arange(4000, dtype=F64) * dt
    x = torch.sin(2 * math.pi * 1.0 * t)[:, None]
    y = idf.zero_phase_lowpass(x, dt, 10.0)
    mid = slice(1000, 3000)
    # zero phase: the filtered sine lines up with the input (cross-correlation peak at lag 0) and the gain is the
    # four first-order magnitudes at 1 Hz, (1 + (1/10)²)^-2
    gain = (1 + 0.01) ** -2
    assert torch.allclose(y[mid], gain * x[mid], atol=2e-3)


def test_excitation_derivatives_and_peak(panda):
    cfg = load_config(HRIDemoConfig, None, ["identification.duration=6"])
    q_home = panda.q_home.to(F64)
    dt = 1e-3
    q, qd, qdd = excitation(cfg, q_home, dt)
    assert torch.allclose((q - q_home).abs().amax(0), torch.full((7,), cfg.identification.amplitude, dtype=F64))
    # analytic derivatives against central differences
    assert torch.allclose((q[2:] - q[:-2]) / (2 * dt), qd[1:-1], atol=1e-5)
    assert torch.allclose((qd[2:] - qd[:-2]) / (2 * dt), qdd[1:-1], atol=3e-3)  # peaks of 1-2 rad/s²
    # it starts and ends at rest at home
    for k in (0, -1):
        assert float((q[k] - q_home).abs().max()) < 1e-5 and float(qd[k].abs().max()) < 1e-2


def test_config_errors_name_the_key():
    cfg = load_config(HRIDemoConfig, "configs/hri_demo.yaml", ["identification.enabled=true"])
    validate_config(cfg)
    for over, key in ((["identification.band_hz=[0.5, 20.0]"], "identification.band_hz"),
                      (["identification.duration=1"], "identification.duration"),
                      (["identification.components=0"], "identification.components")):
        bad = load_config(HRIDemoConfig, "configs/hri_demo.yaml", ["identification.enabled=true"] + over)
        with pytest.raises(ValueError, match=key.replace(".", r"\.")):
            validate_config(bad)
    wrist = load_config(HRIDemoConfig, "configs/hri_demo_sensing.yaml", ["identification.enabled=true"])
    with pytest.raises(ValueError, match="identification.enabled.*joint_torque_estimate"):
        validate_config(wrist)


@pytest.mark.slow
def test_demo_identification_shrinks_the_model_error(panda):
    """6 s of excitation on the perturbed plant (seed 0): the identified model predicts held-out torques several
    times better than the file's, and its gravity torque at home is close to the plant's true one."""
    cfg = load_config(HRIDemoConfig, "configs/hri_demo.yaml", ["identification.enabled=true",
                                                                "identification.duration=6"])
    plant = MujocoPlant(1, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed)
    r = identify_model(cfg, panda, plant)
    s = r.summary()
    assert r.used and s["reason"] is None
    rms_file = torch.tensor(s["torque_rms_file_Nm"])
    rms_id = torch.tensor(s["torque_rms_identified_Nm"])
    assert float(rms_id.norm()) < 0.15 * float(rms_file.norm())
    true = _true_model(panda, plant)
    hq = panda.q_home.to(F64)[None]
    e_file = (panda.gravity(hq) - true.gravity(hq)).norm()
    e_id = (r.model.gravity(hq) - true.gravity(hq)).norm()
    assert e_id < 0.05 * e_file, (float(e_id), float(e_file))
    assert s["fit_stage"] in ("full", "scales") and len(s["link_scale"]) == 7
    assert max(s["max_abs_q_dev_rad"]) < cfg.identification.amplitude + 0.01
    assert r.model is not panda and np.array_equal(panda._mass, Panda(build_chain=False)._mass)


@pytest.mark.slow
def test_an_inconsistent_fit_is_not_used_and_says_why(panda, monkeypatch):
    """A fit that is not physically consistent leaves the file's model in place, with the reason."""
    import torch_hri.hri.identification as hid

    real = idf.fit_inertial_parameters

    def broken(*a, **k):
        return dataclasses.replace(real(*a, **k), consistent=False)

    monkeypatch.setattr(hid.idf, "fit_inertial_parameters", broken)
    cfg = load_config(HRIDemoConfig, "configs/hri_demo.yaml", ["identification.duration=4", "output.progress=false"])
    plant = MujocoPlant(1, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed)
    r = identify_model(cfg, panda, plant)
    assert not r.used and r.model is panda and "physically consistent" in r.summary()["reason"]


def test_round_significant_keeps_ten_digits():
    x = torch.tensor([0.0, 1.23456789012345, -9.87654321098765e-7, 4.5e3], dtype=F64)
    y = idf.round_significant(x, 10)
    assert y[0] == 0 and torch.allclose(y, x, rtol=1e-9, atol=0)
    assert float(y[1]) == 1.234567890 and float(y[3]) == 4500.0


def test_a_checkpoints_nominal_model_is_checked_before_use(panda):
    """An untrusted checkpoint's identified links: the file's own links load; another link count, an indefinite
    inertia or a COM a kilometre away are one-line errors naming the file."""
    from torch_hri.hri.checkpoint import nominal_model_of

    good = {"mass": torch.as_tensor(panda._mass), "com": torch.as_tensor(panda._com),
            "inertia": torch.as_tensor(panda._inertia)}
    m = nominal_model_of({"nominal_model": good}, panda, source="ck.pt")
    assert np.array_equal(m._mass, panda._mass) and m is not panda
    assert nominal_model_of({}, panda) is panda
    bad_inertia = dict(good, inertia=good["inertia"].clone())
    bad_inertia["inertia"][3] = -torch.eye(3, dtype=F64)
    far = dict(good, com=good["com"].clone())
    far["com"][6] = torch.tensor([1000.0, 0, 0], dtype=F64)
    short = {k: v[:6] for k, v in good.items()}
    for bad, what in ((bad_inertia, "positive definite"), (far, "more than 2 m"), (short, "6 links")):
        with pytest.raises(ValueError, match=what) as e:
            nominal_model_of({"nominal_model": bad}, panda, source="ck.pt")
        assert str(e.value).startswith("ck.pt: entry 'nominal_model'") and "\n" not in str(e.value)
