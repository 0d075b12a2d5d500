"""The Panda's TCP force estimate from joint-torque sensors (torch_hri.sim.force_estimate) against MuJoCo:
the sign convention and exactness on the exact model, the gravity bias of the perturbed plant, the
offsets, the torque sensor's noise and steps, and the config rules of sensing.force_source."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.config import ConfigError, load_config
from torch_hri.hri.config import HRIDemoConfig, validate_config
from torch_hri.resources import config_path
from torch_hri.robots.panda import Panda
from torch_hri.sim.force_estimate import (ForceErrorStats, JointTorqueForceEstimate, build_force_estimate,
                                          offset_from_tcp_force)
from torch_hri.sim.mujoco_plant import MujocoPlant
from torch_hri.robots.perturb import PerturbationConfig


@pytest.fixture(scope="module")
def panda():
    return Panda(build_chain=False)


def _site_jacobian(model, q: np.ndarray) -> np.ndarray:
    """MuJoCo's translational Jacobian (3, 7) of the TCP site at q: the independent reference for Jᵀ F."""
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_forward(model, d)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, d, jacp, None, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp"))
    return jacp


def _holding_torque(model, q: np.ndarray) -> torch.Tensor:
    """mj_inverse at rest: the torque that holds this plant still at q (its own gravity)."""
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_inverse(model, d)
    return torch.tensor(d.qfrc_inverse.copy())[None]


def test_raw_residual_is_the_external_torque_mujoco_applied(panda):
    """Exact model, no noise, K_O = 1/dt, no filter: the observer's residual at sample k equals
    J(q_{k−1})ᵀ F_{k−1}, the torque of the TCP force MuJoCo applied over the last step (mj_jacSite), to
    round-off; that is the sign convention (F̂ estimates the force on the TCP, as a wrist sensor reads it).
    The TCP estimate maps it with J(q_k), one sample later, so it differs by O(dt |J̇|) only."""
    plant = MujocoPlant(1, kinematics=panda)
    est = JointTorqueForceEstimate(panda, plant.dt, observer_gain=1 / plant.dt, cutoff_hz=None, pinv_damping=0.0)
    g = torch.Generator().manual_seed(1)
    st = plant.reset(panda.q_home[None].double(), torch.zeros(1, 7, dtype=torch.float64))
    ref, F_prev, worst_tau, worst_F = None, None, 0.0, 0.0
    for k in range(200):
        F_hat = est(st.q, st.qd)
        if ref is not None:
            worst_tau = max(worst_tau, float((est.r - ref).abs().max()))
            worst_F = max(worst_F, float((F_hat - F_prev).abs().max()))
        else:
            assert torch.equal(F_hat, torch.zeros(1, 3, dtype=torch.float64))  # r starts at 0
        F = torch.tensor([[3.0 * np.sin(0.02 * k), -2.0, 5.0]], dtype=torch.float64) + torch.randn(
            1, 3, generator=g, dtype=torch.float64)
        ref = torch.tensor(_site_jacobian(plant.models[0], st.q[0].numpy()).T @ F[0].numpy())[None]
        tau = panda.gravity(st.q) + torch.randn(1, 7, generator=g, dtype=torch.float64) * 3.0 - 20.0 * st.qd
        est.sense_torque(tau)
        st = plant.step(tau, F)
        F_prev = F
    assert float(st.qd.abs().max()) > 0.05  # the arm moved: M̂ Δq̇, Coriolis and damping all took part
    assert worst_tau < 1e-9
    assert worst_F < 5e-3  # J(q_k) vs J(q_{k−1}): |q̇| dt |∂J/∂q| |F| ~ 1e-3 N here


@pytest.mark.parametrize("perturb", [False, True])
def test_resting_estimate_reads_offset_plus_gravity_model_error(panda, perturb):
    """Held still by its own gravity torque (mj_inverse), nothing touching: the default estimate (offsets from
    tcp_offset at home, filters on, noise off) converges to tcp_offset on the exact plant, and on the perturbed
    plant (±20 % masses) adds pinv(Jᵀ)(Ĝ − G): a pose-dependent bias of a few N, the order of the franka_ros
    no-contact reading."""
    pert = PerturbationConfig() if perturb else None
    plant = MujocoPlant(1, kinematics=panda, perturbation=pert, seed=0)
    cfg = HRIDemoConfig()
    cfg.sensing.enabled, cfg.sensing.force_source = True, "joint_torque_estimate"
    cfg.sensing.tau_noise_std, cfg.sensing.tau_resolution = 0.0, 0.0
    est = build_force_estimate(cfg.sensing, panda, plant)
    q0 = panda.q_home.double().numpy()
    tau = _holding_torque(plant.models[0], q0)
    st = plant.reset(panda.q_home[None].double(), torch.zeros(1, 7, dtype=torch.float64))
    for _ in range(400):  # 40 observer and 75 filter time constants
        F_hat = est(st.q, st.qd)
        est.sense_torque(tau)
        st = plant.step(tau)
    assert float(st.qd.abs().max()) < 1e-9  # it rests
    _, _, J6 = panda.fk_jacobian(panda.q_home[None].double())
    J = J6[0]
    lam2 = cfg.sensing.force_pinv_damping ** 2
    dG = panda.gravity(panda.q_home[None].double())[0] - tau[0]  # what the nominal model gets wrong (0 if exact)
    # the damped pseudo-inverse of the residual Ĝ − G − o the observer settles at
    expected = torch.linalg.solve(J @ J.T + lam2 * torch.eye(6, dtype=torch.float64), J @ (dG - est.offset))[:3]
    assert torch.allclose(F_hat[0], expected, atol=1e-6)
    bias = expected - torch.tensor(cfg.sensing.tcp_offset, dtype=torch.float64)
    if perturb:
        assert 0.5 < float(bias.norm()) < 10.0  # the model-error bias: N, not mN and not tens of N
    else:
        assert float(bias.abs().max()) < 1e-3  # only the damping λ² of the pseudo-inverse


def test_offset_from_tcp_force_maps_back(panda):
    """o = −Jᵀ(q)[F; 0] reads F through the pseudo-inverse (λ = 0), at home and at another posture it differs."""
    q = panda.q_home.double()
    o = torch.tensor(offset_from_tcp_force(panda, q, [1.4, -0.4, 1.7]), dtype=torch.float64)
    _, _, J6 = panda.fk_jacobian(q[None])
    w = torch.linalg.solve(J6[0] @ J6[0].T, J6[0] @ (-o))
    assert torch.allclose(w, torch.tensor([1.4, -0.4, 1.7, 0, 0, 0], dtype=torch.float64), atol=1e-12)
    _, _, J6b = panda.fk_jacobian((q + 0.3)[None])
    wb = torch.linalg.solve(J6b[0] @ J6b[0].T, J6b[0] @ (-o))
    assert float((wb[:3] - w[:3]).norm()) > 0.05  # the same joint offsets read differently elsewhere


def test_torque_sensor_noise_steps_and_reproducibility(panda):
    """τ_J,m lies on the Δ_τ grid, has the configured offset and spread, and a reset replays the same draws."""
    est = JointTorqueForceEstimate(panda, 1e-3, tau_noise_std=0.05, tau_resolution=0.02, tau_offset=0.3)
    tau = torch.full((1, 7), 1.234, dtype=torch.float64)
    a = torch.cat([est.sense_torque(tau) for _ in range(2000)])
    assert torch.allclose(a / 0.02, torch.round(a / 0.02), atol=1e-9)
    assert abs(float(a.mean()) - 1.534) < 0.005 and abs(float(a.std()) - np.sqrt(0.05 ** 2 + 0.02 ** 2 / 12)) < 0.003
    est.reset()
    assert torch.equal(torch.cat([est.sense_torque(tau) for _ in range(2000)]), a)
    lim = torch.tensor([87.0] * 4 + [12.0] * 3, dtype=torch.float64)
    clip = JointTorqueForceEstimate(panda, 1e-3, torque_limit=lim)
    assert torch.equal(clip.sense_torque(torch.full((1, 7), 100.0, dtype=torch.float64)), lim[None])


def test_force_error_stats_match_numpy():
    e = torch.randn(500, 1, 3, dtype=torch.float64) + torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    st = ForceErrorStats()
    for row in e:
        st.add(row)
    s, x = st.summary(), e[:, 0].numpy()
    assert np.allclose(s["error_mean_N"], x.mean(0), atol=1e-12)
    assert np.allclose(s["error_std_N"], x.std(0), atol=1e-9)
    assert np.allclose(s["error_rms_N"], np.sqrt((x ** 2).mean(0)), atol=1e-12)
    assert ForceErrorStats().summary()["error_rms_N"] is None


def test_force_source_config_rules():
    """Unused keys are errors naming them; joint_torque_estimate needs sensing on; switching the source on the
    command line over a file that sets the wrist-sensor noise is allowed (and turns that noise off)."""
    sensing = config_path("hri_demo_sensing.yaml")
    jte = "sensing.force_source=joint_torque_estimate"
    cfg = load_config(HRIDemoConfig, sensing, [jte], reject_ignored=True)
    assert cfg.sensing.force_source == "joint_torque_estimate" and cfg.human.noise_std == 0.1
    from torch_hri.hri.scenario import DemoScenario

    assert DemoScenario(cfg, 1e-3).human.cfg.noise_std == 0.0  # the torque sensors carry the noise now
    for key in ("human.noise_std=0.2", "sensing.f_noise_std=0.1"):
        with pytest.raises(ConfigError, match=rf"'{key.split('=')[0]}' is ignored: sensing.force_source is "
                                              r"'joint_torque_estimate'"):
            load_config(HRIDemoConfig, sensing, [jte, key], reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'sensing.tau_noise_std' is ignored: sensing.force_source is 'wrist_ft'"):
        load_config(HRIDemoConfig, sensing, ["sensing.tau_noise_std=0.01"], reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'sensing.tcp_offset' is ignored: sensing.tau_offset is given"):
        load_config(HRIDemoConfig, sensing, [jte, "sensing.tau_offset=0", "sensing.tcp_offset=[1,2,3]"],
                    reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'sensing.observer_gain' is ignored: sensing.enabled is false"):
        load_config(HRIDemoConfig, config_path("hri_demo.yaml"), ["sensing.enabled=false", "sensing.observer_gain=50"],
                    reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'sensing.calibration_offset' is ignored: sensing.bias_calibration is false"):
        load_config(HRIDemoConfig, config_path("hri_demo.yaml"), ["sensing.calibration_offset=0.01"], reject_ignored=True)
    off = load_config(HRIDemoConfig, None, [jte], reject_ignored=True)
    with pytest.raises(ValueError, match=r"^sensing.force_source: 'joint_torque_estimate' needs sensing.enabled"):
        validate_config(off)
    for bad, key in (("sensing.force_source=strain_gauge", "sensing.force_source"),
                     ("sensing.observer_gain=2000", "sensing.observer_gain"),
                     ("sensing.tau_resolution=-1", "sensing.tau_resolution"),
                     ("sensing.force_cutoff_hz=0", "sensing.force_cutoff_hz"),
                     ("sensing.calibration_offset=0.5", "sensing.calibration_offset")):
        c = load_config(HRIDemoConfig, sensing, [jte, bad])
        with pytest.raises(ValueError, match=key):
            validate_config(c)


@pytest.mark.slow
def test_demo_estimate_on_the_exact_plant_has_no_bias(tmp_path):
    """The double loop with the joint-torque estimate on the exact Panda (plant.perturb=false) and every noise
    and offset off: the raw measured force's collect-phase error against F_true has no bias (|mean| < 0.1 N:
    only the lag at the three episode starts, ~6 N for ~16 ms each over 3 s, ~0.03 N) and a small rms
    (< 1 N: the same start transients plus Ḟ · 16 ms of observer and low-pass lag). The perturbed plant's
    resting bias at home is 1.9 N in z (test above): the model error is what this run removes."""
    import json

    from torch_hri.experiments import hri_demo
    from torch_hri.cli import run_cli

    sets = ["phases.collect=3", "phases.segment=1", "phases.learn=1", "phases.apply=1", "phases.replay=0", "output.progress=false",
            "output.plots=false", "output.tensorboard=false", "plant.perturb=false",
            "sensing.force_source=joint_torque_estimate", "sensing.q_resolution=0", "sensing.q_noise_std=0",
            "sensing.dq_noise_std=0", "sensing.tau_noise_std=0", "sensing.tau_resolution=0", "sensing.tau_offset=0"]
    argv = ["--out", str(tmp_path / "jte"), "--config", "configs/hri_demo_sensing.yaml"]
    argv += sum((["--set", s] for s in sets), [])
    assert run_cli(hri_demo.main, argv) in (0, 3)  # written; the short collect may leave an axis unreliable
    fs = json.loads((tmp_path / "jte" / "result.json").read_text())["force_sensor"]
    assert fs["source"] == "joint_torque_estimate"
    assert max(abs(v) for v in fs["error_mean_N"]) < 0.1
    assert max(fs["error_rms_N"]) < 1.0


def test_link_side_sensors_do_not_see_the_drive_losses(panda):
    """Exact masses, but the plant's joints carry extra damping and Coulomb friction the nominal model lacks.
    Fed the motor torque alone, the observer's residual holds those losses (a force error that grows with the
    motion); fed τ + MujocoPlant.joint_losses() (a link-side sensor, after the drive), it is J(q_{k−1})ᵀ F_{k−1}
    again to round-off (mj_jacSite): the losses MuJoCo applied are exactly what joint_losses reports."""
    pert = PerturbationConfig(mass_scale=(1.0, 1.0), extra_damping=(0.3, 0.5), frictionloss=(0.2, 0.3))
    plant = MujocoPlant(1, kinematics=panda, perturbation=pert, seed=2)
    kw = dict(observer_gain=1 / plant.dt, cutoff_hz=None, pinv_damping=0.0, torque_limit=plant.torque_limit)
    link = JointTorqueForceEstimate(panda, plant.dt, **kw)
    motor = JointTorqueForceEstimate(panda, plant.dt, **kw)
    g = torch.Generator().manual_seed(4)
    st = plant.reset(panda.q_home[None].double(), torch.zeros(1, 7, dtype=torch.float64))
    assert torch.equal(plant.joint_losses(), torch.zeros(1, 7, dtype=torch.float64))
    ref, worst_link, worst_motor, biggest_loss = None, 0.0, 0.0, 0.0
    for k in range(200):
        link(st.q, st.qd)
        motor(st.q, st.qd)
        if ref is not None:
            worst_link = max(worst_link, float((link.r - ref).abs().max()))
            worst_motor = max(worst_motor, float((motor.r - ref).abs().max()))
        F = torch.tensor([[2.0 * np.sin(0.03 * k), 1.0, -3.0]], dtype=torch.float64)
        ref = torch.tensor(_site_jacobian(plant.models[0], st.q[0].numpy()).T @ F[0].numpy())[None]
        tau = panda.gravity(st.q) + 4.0 * torch.randn(1, 7, generator=g, dtype=torch.float64) - 15.0 * st.qd
        st = plant.step(tau, F)
        losses = plant.joint_losses()
        biggest_loss = max(biggest_loss, float(losses.abs().max()))
        link.sense_torque(tau, losses)
        motor.sense_torque(tau)
    assert biggest_loss > 0.1                 # the drive losses are not negligible here
    assert worst_link < 1e-9
    assert worst_motor > 0.1                  # ... and a motor-side reading carries them


def test_fit_force_bias_recovers_an_affine_reading_and_refuses_degenerate_poses():
    from torch_hri.hri.calibration import calibration_targets, fit_force_bias

    targets, windows = calibration_targets(0.02, 1e-3)
    dx = torch.stack([targets[a:b].mean(0) for a, b in windows])          # the 7 held poses
    assert dx.shape == (7, 3) and float(dx.abs().max()) == pytest.approx(0.02)
    assert torch.equal(targets[0], torch.zeros(3, dtype=torch.float64)) and torch.equal(targets[-1], targets[0])
    S = torch.tensor([[-54.0, 9.0, -4.8], [1.1, 0.0, 2.2], [-9.2, 2.0, -1.4]], dtype=torch.float64)
    e0 = torch.tensor([-0.4, -0.4, -1.9], dtype=torch.float64)
    fb = fit_force_bias(dx, e0 + dx @ S.T, 6.0)
    torch.testing.assert_close(fb.gain, S, rtol=0, atol=1e-9)
    torch.testing.assert_close(fb.offset, e0, rtol=0, atol=1e-12)
    torch.testing.assert_close(fb(e0[None] + dx[3:4] @ S.T, dx[3:4]), torch.zeros(1, 3, dtype=torch.float64),
                               rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="span the three axes"):
        fit_force_bias(dx[:, :1].expand(7, 3).contiguous(), dx, 1.0)


def test_bias_calibration_finds_the_resting_bias_mujoco_predicts(panda):
    """DoubleLoop's no-contact calibration on the perturbed plant (noise off): its offset e0 is the resting
    estimate at home that mj_inverse predicts, pinv(Jᵀ)(Ĝ − G − o) (the test above without the fit), to 0.05 N,
    and the correction leaves the holds' readings within the fit's residual."""
    from torch_hri.hri.double_loop import DoubleLoop

    cfg = HRIDemoConfig()
    cfg.sensing.enabled, cfg.sensing.force_source, cfg.sensing.bias_calibration = True, "joint_torque_estimate", True
    cfg.sensing.tau_noise_std, cfg.sensing.tau_resolution = 0.0, 0.0
    cfg.sensing.q_noise_std, cfg.sensing.q_resolution, cfg.sensing.dq_noise_std = 0.0, 0.0, 0.0
    cfg.inner.k_i = cfg.inner.K2 = None   # the lag-aware gains the command path needs
    loop = DoubleLoop(cfg)
    fb = loop._calibrate_force_bias()
    plant = loop.plant
    q0 = panda.q_home.double().numpy()
    tau = _holding_torque(plant.models[0], q0)
    _, _, J6 = panda.fk_jacobian(panda.q_home[None].double())
    J = J6[0]
    dG = panda.gravity(panda.q_home[None].double())[0] - tau[0]
    lam2 = cfg.sensing.force_pinv_damping ** 2
    expected = torch.linalg.solve(J @ J.T + lam2 * torch.eye(6, dtype=torch.float64), J @ (dG - loop.force_estimate.offset))[:3]
    torch.testing.assert_close(fb.offset, expected, rtol=0, atol=0.05)
    assert float(fb.gain.abs().max()) > 5.0            # the ±20 % masses leave a slope a learner would misread
    assert float(fb.residual_rms_N.max()) < 0.05
