"""torch_hri.inner.stability: the derived gains checked on the arm's own linearised, sampled loop.

Every reference here is independent of the module: the zero-order hold against scipy; the spectral
radius against the growth rate of a step-by-step simulation written here (scipy's discretisation, the
filter and the delay line as explicit recurrences, the real CommandPath module in one case); the
equivalent PD gains against finite differences of the controller modules the tracking command builds;
the stability verdict against MuJoCo holding a small coupled arm (tests/data/arms/coupled_arm.xml)
whose per-joint gain rules diverge.
"""

import math
import warnings
from collections import deque
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
import torch

from torch_hri.inner import AsymmetricBarrier, RBFCompensator
from torch_hri.inner.baselines import PDGravity
from torch_hri.inner.controllers import ABLFController
from torch_hri.inner.defaults import derive_gains, home_bounds
from torch_hri.inner.stability import (MASS_MARGIN, closed_loop_matrix, equivalent_pd, loop_spectral_radius,
                                       rho_max_for, scale_gains, spectral_radius, stable_gains, zoh)
from torch_hri.robots.panda import Panda
from torch_hri.robots.serial_arm import SerialArm
from torch_hri.sim.libfranka import TorqueRateLimiter
from torch_hri.sim.sensing import CommandPath

COUPLED = Path(__file__).parent / "data" / "arms" / "coupled_arm.xml"


@pytest.fixture(scope="module")
def coupled():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SerialArm.from_file(COUPLED)


def _spd(n, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.2 * np.eye(n))


def _agnostic():
    """The robot-agnostic tracking config with a fixed circle (a 3-joint arm cannot hold the TCP's
    orientation along the placed one; resolve_config needs no reference otherwise)."""
    from torch_hri.experiments.arm_tracking import robot_agnostic_config

    cfg = robot_agnostic_config()
    cfg.task.radius = 0.05
    return cfg


def _all_gains(g):
    return {"pd": {"K": g.K, "D": g.D}, "pid": {"K": g.K, "D": g.D, "K_I": g.K_I},
            "ablf": {"k_i": g.k_i, "K2": g.K2}, "adaptive_nn": {"k": g.k, "K2": g.K2}}


# ------------------------------------------------------------------------------------------ the discrete plant


@pytest.mark.parametrize("damped", [False, True])
def test_zoh_matches_scipy(damped):
    n, dt = 3, 2e-3
    M = _spd(n, 1, 0.05)
    Dv = np.array([0.3, 0.0, 1.0]) if damped else np.zeros(n)
    Minv = np.linalg.inv(M)
    Ac = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), -Minv @ np.diag(Dv)]])
    Bc = np.vstack([np.zeros((n, n)), Minv])
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, np.eye(2 * n), np.zeros((2 * n, n))), dt, method="zoh")
    A_t, B_t = zoh(torch.tensor(M), dt, torch.tensor(Dv) if damped else None)
    np.testing.assert_allclose(A_t.numpy(), Ad, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(B_t.numpy(), Bd, rtol=1e-10, atol=1e-13)
    # and the plain definition: A_d = expm(A_c dt), B_d = ∫_0^dt expm(A_c s) ds B_c (quadrature)
    np.testing.assert_allclose(A_t.numpy(), scipy.linalg.expm(Ac * dt), rtol=1e-10, atol=1e-13)
    s = np.linspace(0.0, dt, 2001)
    vals = np.stack([scipy.linalg.expm(Ac * si) @ Bc for si in s])
    np.testing.assert_allclose(B_t.numpy(), np.trapezoid(vals, s, axis=0), rtol=1e-6, atol=1e-12)


# ------------------------------------------------------------------------------------------ ρ vs a simulation


def _simulate_growth(M, Kp, Kd, dt, delay, cutoff, KI=None, Dv=None, steps=3000, real_path=False, seed=0):
    """Per-sample growth rate of ‖state_k‖ (≈ ‖state_k‖^(1/k) for large k) over the second half of a run of
    the sampled loop, stepped here."""
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    Dm = np.zeros((n, n)) if Dv is None else np.diag(Dv)
    Ac = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), -Minv @ Dm]])
    Bc = np.vstack([np.zeros((n, n)), Minv])
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, np.eye(2 * n), np.zeros((2 * n, n))), dt, method="zoh")
    a = 1.0 if cutoff is None else dt / (dt + 1.0 / (2 * math.pi * cutoff))
    rng = np.random.default_rng(seed)
    x = rng.normal(size=2 * n)
    integ = np.zeros(n)
    f_last = np.zeros(n)
    line = deque([np.zeros(n)] * delay)
    if real_path:  # the sensing module itself: libfranka's filter (no rate limit, no clip) + the one-sample delay
        assert delay == 1
        path = CommandPath(n, TorqueRateLimiter(n, max_rate=None, torque_limit=None, dt=dt, cutoff_hz=cutoff),
                           delay=True)
        path.reset([])
        path.limiter.last = torch.zeros(n, dtype=torch.float64)  # the loop starts at rest with zero torque held
        path.limiter.primed = torch.ones((), dtype=torch.bool)
        path.primed = torch.ones((), dtype=torch.bool)
    logs = []
    for _ in range(steps):
        e, ed = x[:n], x[n:]
        tau = -Kp * e - Kd * ed - (0.0 if KI is None else KI * integ)
        if real_path:
            _, u, _ = path(torch.tensor(tau), torch.zeros(n, dtype=torch.float64))
            u = u.numpy()
            state = np.concatenate([x, path.held.numpy()])
        else:
            f = f_last + a * (tau - f_last)
            line.append(f)
            u = line.popleft()
            state = np.concatenate([x, integ, f_last, *list(line)])
            f_last = f
        if KI is not None:
            integ = integ + dt * e
        x = Ad @ x + Bd @ u
        logs.append(np.log(np.linalg.norm(state)))
    h = steps // 2  # the slope of log ‖state‖ over the second half (a fit: a complex pair makes it wobble)
    return math.exp(np.polyfit(np.arange(steps - h), np.array(logs[h:]), 1)[0])


# loops whose radius is set by the lag (a sample more delay or a 30 % faster filter moves it by > 0.5 %),
# not only by their slow modes
@pytest.mark.parametrize("delay, cutoff, integral, omega, zeta, steps", [
    (1, 100.0, False, 100.0, 1.0, 3000),   # the sensing defaults, stable (one more sample: unstable)
    (1, 100.0, False, 200.0, 1.0, 600),    # the same loop too stiff: unstable
    (1, 100.0, False, 300.0, 1.0, 400),
    (0, None, False, 200.0, 1.0, 2000),    # an ideal actuator
    (2, 50.0, True, 150.0, 1.0, 600),      # a two-sample delay, a slower filter and an integral
    (0, 100.0, True, 300.0, 0.3, 3000),
])
def test_spectral_radius_is_the_growth_rate_of_the_loop(delay, cutoff, integral, omega, zeta, steps):
    n, dt = 3, 1e-3
    M = _spd(n, 2, 0.2)
    m = np.diag(M)
    Kp = m * omega**2
    Kd = 2 * zeta * m * omega
    KI = 5.0 * Kp if integral else None
    Dv = np.array([0.1, 0.2, 0.0])
    rho = loop_spectral_radius(torch.tensor(M), torch.tensor(Kp), torch.tensor(Kd), dt, delay, cutoff,
                               None if KI is None else torch.tensor(KI), torch.tensor(Dv))
    growth = _simulate_growth(M, Kp, Kd, dt, delay, cutoff, KI, Dv, steps=steps)
    assert growth == pytest.approx(rho, rel=2e-3)
    A = closed_loop_matrix(torch.tensor(M), torch.tensor(Kp), torch.tensor(Kd), dt, delay, cutoff,
                           None if KI is None else torch.tensor(KI), torch.tensor(Dv))
    assert A.shape == ((2 + integral + max(delay, 1)) * n,) * 2
    assert spectral_radius(A) == pytest.approx(rho, rel=1e-12)


def test_spectral_radius_matches_the_real_command_path(coupled):
    """The derived PD on the coupled arm (unstable) and scaled (stable), through sensing's CommandPath."""
    dt = float(coupled.model.opt.timestep)
    g = derive_gains(coupled, dt)
    M = coupled.mass_matrix(coupled.q_home.double()).numpy()
    for s, steps in ((1.0, 300), (0.05, 3000)):
        K, D = (g.K * s).numpy(), (g.D * math.sqrt(s)).numpy()
        rho = loop_spectral_radius(torch.tensor(M), torch.tensor(K), torch.tensor(D), dt, 1, 100.0)
        growth = _simulate_growth(M, K, D, dt, 1, 100.0, steps=steps, real_path=True)
        assert growth == pytest.approx(rho, rel=2e-3)
        assert (rho > 1) == (s == 1.0)


# ------------------------------------------------------------------------------------------ the linearisations


def _jacobians(ctrl, robot, n):
    """Central differences of τ − Ĝ(q) in e and ė at rest on the reference q_r = q_h: (−∂τ/∂e, −∂τ/∂ė)."""
    qh = robot.q_home.to(torch.float64)
    z = torch.zeros(n, dtype=torch.float64)
    f = torch.zeros(robot.force_dim, dtype=torch.float64)

    def tau(q, qd):
        ctrl.reset(())
        t, _ = ctrl(q, qd, qh, z, z, f)
        return t - robot.gravity(q)

    h = 1e-7
    Jq, Jd = torch.zeros(n, n, dtype=torch.float64), torch.zeros(n, n, dtype=torch.float64)
    for j in range(n):
        d = torch.zeros(n, dtype=torch.float64)
        d[j] = h
        Jq[:, j] = -(tau(qh + d, z) - tau(qh - d, z)) / (2 * h)
        Jd[:, j] = -(tau(qh, z + d) - tau(qh, z - d)) / (2 * h)
    return Jq, Jd


@pytest.fixture(scope="module")
def arm_controllers(coupled):
    """The controllers ``torch-hri tracking`` builds for the coupled arm (robot-agnostic config, derived
    gains as the check leaves them), at rest on a constant reference at home."""
    from torch_hri.experiments.arm_tracking import build_controllers, resolve_config
    from torch_hri.tasks.circle import JointReference

    dt = float(coupled.model.opt.timestep)
    cfg, _ = resolve_config(_agnostic(), coupled, dt)
    n, T = coupled.n_dof, 20
    Z = torch.zeros(T, n, dtype=torch.float64)
    z3 = torch.zeros(T, 3, dtype=torch.float64)
    ref = JointReference(t=torch.arange(T, dtype=torch.float64) * dt,
                         q_r=coupled.q_home.to(torch.float64).expand(T, n).clone(), qd_r=Z, qdd_r=Z, x_d=z3,
                         xd_d=z3, xdd_d=z3, ik_residual=torch.zeros(T, dtype=torch.float64), converged=True)
    ctrls, barrier = build_controllers(cfg, coupled, ref, cfg.tuned,
                                       ["pd", "pid", "adaptive_nn", "ablf_nn", "ablf_no_nn"])
    return cfg, ctrls, barrier


@pytest.mark.parametrize("name", ["pd", "pid", "adaptive_nn", "ablf_nn", "ablf_no_nn"])
def test_equivalent_pd_matches_the_controllers_own_torque(coupled, arm_controllers, name):
    cfg, ctrls, barrier = arm_controllers
    n = coupled.n_dof
    ctrl = ctrls[name]
    ka, kb = home_bounds(coupled, cfg.tuned.ablf.bound_margin, cfg.tuned.ablf.continuous_bound)
    bka, bkb = barrier.bounds(coupled.q_home.to(torch.float64))
    torch.testing.assert_close(bka, ka)
    torch.testing.assert_close(bkb, kb)
    gains = {"pd": {"K": cfg.pd.K, "D": cfg.pd.D}, "pid": {"K": cfg.pd.K, "D": cfg.pd.D, "K_I": cfg.pid.K_I},
             "adaptive_nn": {"k": cfg.tuned.adaptive_nn.k, "K2": cfg.tuned.adaptive_nn.K2}}
    ab = {"k_i": cfg.tuned.ablf.k_i, "K2": cfg.tuned.ablf.K2}
    kind = "ablf" if name.startswith("ablf") else name
    Kp, Kd, KI = equivalent_pd(kind, ab if kind == "ablf" else gains[name], ka, kb, cfg.tuned.ablf.pinv)
    Jq, Jd = _jacobians(ctrl, coupled, n)
    torch.testing.assert_close(Jq, torch.diag(Kp), rtol=1e-6, atol=1e-6 * float(Kp.max()))
    torch.testing.assert_close(Jd, torch.diag(Kd), rtol=1e-6, atol=1e-6 * float(Kd.max()))
    if name == "pid":  # the integral's torque and its Euler step ι ← ι + dt e
        qh = coupled.q_home.to(torch.float64)
        z, f = torch.zeros(n, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
        ctrl.reset(())
        t0, _ = ctrl(qh, z, qh, z, z, f)
        ctrl.integral = torch.full((n,), 1e-4, dtype=torch.float64)
        t1, _ = ctrl(qh, z, qh, z, z, f)
        torch.testing.assert_close((t0 - t1) / 1e-4, KI, rtol=1e-9, atol=1e-9)
        ctrl.reset(())
        e = torch.full((n,), 1e-3, dtype=torch.float64)
        _, diag = ctrl(qh + e, z, qh, z, z, f)
        ctrl.adapt(diag, 2e-3)
        torch.testing.assert_close(ctrl.integral, 2e-3 * e)


@pytest.mark.parametrize("pinv", ["damped", "exact", "substitute"])
def test_ablf_linearisation_per_pinv_mode(coupled, pinv):
    n = coupled.n_dof
    barrier = AsymmetricBarrier.from_joint_limits(coupled.q_min, coupled.q_max, 0.05)
    comp = RBFCompensator(n, layout="per_joint")
    k_i, K2 = torch.tensor([3.0, 7.0, 5.0], dtype=torch.float64), torch.tensor([2.0, 4.0, 1.5], dtype=torch.float64)
    ctrl = ABLFController(coupled, barrier, k_i=k_i, K2=K2, compensator=comp, pinv=pinv)
    ka, kb = home_bounds(coupled, 0.05)
    Kp, Kd, _ = equivalent_pd("ablf", {"k_i": k_i, "K2": K2}, ka, kb, pinv)
    qh = coupled.q_home.to(torch.float64)
    z, f = torch.zeros(n, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    h = 1e-7
    for j in range(n):  # one-sided slopes: substitute's c term has a kink at e = 0 when k_a != k_b
        d = torch.zeros(n, dtype=torch.float64)
        d[j] = h
        up = -(ctrl(qh + d, z, qh, z, z, f)[0] - ctrl(qh, z, qh, z, z, f)[0])[j] / h
        down = -(ctrl(qh, z, qh, z, z, f)[0] - ctrl(qh - d, z, qh, z, z, f)[0])[j] / h
        base = float(K2[j] * k_i[j] * ka[j] * kb[j])
        if pinv == "substitute":
            assert float(up) == pytest.approx(base + 1 / float(kb[j]) ** 2, rel=1e-5)
            assert float(down) == pytest.approx(base + 1 / float(ka[j]) ** 2, rel=1e-5)
            assert float(Kp[j]) == pytest.approx(max(float(up), float(down)), rel=1e-5)
        else:
            assert float(up) == pytest.approx(float(Kp[j]), rel=1e-5)
            assert float(down) == pytest.approx(float(Kp[j]), rel=1e-5)
    torch.testing.assert_close(Kd, K2)


def test_scaling_keeps_the_damping_ratio():
    m = torch.tensor([0.5, 0.02], dtype=torch.float64)
    K, D = m * 400.0, 2 * 0.7 * torch.sqrt(m * m * 400.0)
    for name, gains in (("pd", {"K": K, "D": D}), ("ablf", {"k_i": torch.tensor([3.0, 9.0]), "K2": m * 60.0}),
                        ("adaptive_nn", {"k": torch.tensor([50.0, 50.0]), "K2": m * 60.0})):
        ka = kb = torch.tensor([1.0, 1.0], dtype=torch.float64)
        Kp0, Kd0, _ = equivalent_pd(name, gains, ka, kb)
        Kp1, Kd1, _ = equivalent_pd(name, scale_gains(name, gains, 0.25), ka, kb)
        zeta0, zeta1 = Kd0 / (2 * torch.sqrt(Kp0 * m)), Kd1 / (2 * torch.sqrt(Kp1 * m))
        # adaptive_nn too: its K_p = 1 + K2 k is scaled as a whole (its k absorbs the unscaled 1)
        torch.testing.assert_close(zeta1, zeta0)
        torch.testing.assert_close(Kp1, Kp0 * 0.25)
        torch.testing.assert_close(Kd1, Kd0 * 0.5)
    # where the 1 alone exceeds the target stiffness, k keeps half its scaled value (a feedback, not 0)
    g = {"k": torch.tensor([50.0]), "K2": torch.tensor([0.01])}  # K_p = 1.5
    out = scale_gains("adaptive_nn", g, 0.25)
    torch.testing.assert_close(out["k"], torch.tensor([12.5], dtype=torch.float64))


# ------------------------------------------------------------------------------------------ stable_gains


def test_shipped_panda_passes_unchanged():
    panda = Panda(build_chain=False)
    g = derive_gains(panda, 1e-3)
    ka, kb = home_bounds(panda)
    out, rec = stable_gains(panda, 1e-3, _all_gains(g), k_a=ka, k_b=kb)
    for name, r in rec.items():
        assert r["scale"] == 1.0 and r["passed"] and r["rho"] < rho_max_for(1e-3), (name, r)
        for key, v in _all_gains(g)[name].items():
            torch.testing.assert_close(torch.as_tensor(out[name][key], dtype=torch.float64), v)
    assert rec["pid"]["K_I_scale"] == 1.0


def test_coupled_arm_rule_unstable_and_stable_gains_fix_it(coupled):
    dt = float(coupled.model.opt.timestep)
    g = derive_gains(coupled, dt)
    ka, kb = home_bounds(coupled)
    out, rec = stable_gains(coupled, dt, _all_gains(g), k_a=ka, k_b=kb)
    rmax = rho_max_for(dt)
    M = coupled.mass_matrix(coupled.q_home.double())
    for name, r in rec.items():
        assert r["rho"] > 1.2 and r["rho_rule"] < 1.0, (name, r)  # the per-joint view misses the coupling
        assert r["passed"] and max(r["rho_after"], r["rho_light_after"]) <= rmax + 1e-6, (name, r)  # 6 digits
        if name != "pid":
            assert r["scale"] < 1.0
            js = torch.tensor(r["joint_scale"], dtype=torch.float64)
            assert float(js.min()) == pytest.approx(r["scale"], rel=1e-5)
            # the returned gains are the given ones slowed per joint by joint_scale
            for key, v in scale_gains(name, _all_gains(g)[name], js).items():
                torch.testing.assert_close(torch.as_tensor(out[name][key], dtype=torch.float64), v, rtol=1e-5, atol=0)

            def worst(s):
                Kp, Kd, _ = equivalent_pd(name, scale_gains(name, _all_gains(g)[name], s), ka, kb)
                return max(loop_spectral_radius(M, Kp, Kd, dt), loop_spectral_radius(M * MASS_MARGIN, Kp, Kd, dt))
            if name != "pd":  # the greedy search's factors are powers of 1/√2 (to the record's 6 digits)
                k = -2.0 * torch.log2(js)
                torch.testing.assert_close(k, k.round(), rtol=0, atol=1e-4)
            # and the arm as a whole is stiffer than with one common factor on every joint (geometric mean); pd's
            # factors must also pass pid's loop (which runs on pd's K, D), and on this arm only a common one does
            common = next(c for c in (0.5 ** (k / 8) for k in range(200)) if worst(c) <= rmax)
            if name == "pd":  # the common factor, the same on every joint
                assert float(js.max() - js.min()) == 0.0 and float(js.min()) >= 0.7 * common, (name, js, common)
            else:
                assert float(js.log().mean().exp()) > 1.5 * common, (name, js, common)
    torch.testing.assert_close(out["pid"]["K"], out["pd"]["K"])
    # explicit gains are only checked
    out2, rec2 = stable_gains(coupled, dt, {"pd": {"K": g.K, "D": g.D}}, explicit=["pd"])
    assert rec2["pd"]["explicit"] and rec2["pd"]["scale"] == 1.0 and not rec2["pd"]["passed"]
    torch.testing.assert_close(torch.as_tensor(out2["pd"]["K"]), g.K)


def test_resolve_config_records_and_applies_the_check(coupled):
    from torch_hri.experiments.arm_tracking import resolve_config

    dt = float(coupled.model.opt.timestep)
    g = derive_gains(coupled, dt)
    cfg, derived = resolve_config(_agnostic(), coupled, dt)
    st = derived["stability"]
    assert st["rho_max"] == pytest.approx(rho_max_for(dt), rel=1e-6)
    assert set(st["controllers"]) == {"pd", "pid", "tuned.ablf", "tuned.adaptive_nn", "paper.ablf",
                                      "paper.adaptive_nn"}
    s = st["controllers"]["pd"]["scale"]
    assert s < 1 and all(r["passed"] for r in st["controllers"].values())
    np.testing.assert_allclose(cfg.pd.K, (g.K * s).numpy(), rtol=1e-5)
    np.testing.assert_allclose(derived["pd.K"], cfg.pd.K, rtol=1e-5)
    # an explicit value wins: pd is only reported, the others still scaled
    base = _agnostic()
    base.pd.K = g.K.tolist()
    cfg2, derived2 = resolve_config(base, coupled, dt)
    rec = derived2["stability"]["controllers"]
    assert rec["pd"]["explicit"] and rec["pd"]["scale"] == 1.0 and not rec["pd"]["passed"]
    assert cfg2.pd.K == g.K.tolist() and cfg2.pd.D == pytest.approx(g.D.tolist())
    assert rec["tuned.ablf"]["scale"] < 1 and not rec["tuned.ablf"]["explicit"]


def test_demo_inner_gains_checked(coupled):
    from torch_hri.hri.builders import inner_gains, inner_gains_checked
    from torch_hri.hri.config import HRIDemoConfig

    cfg = HRIDemoConfig()
    cfg.inner.k_i, cfg.inner.K2 = None, None
    k_i, K2, rec = inner_gains_checked(cfg, coupled, 2e-3)
    assert (k_i, K2) == inner_gains(cfg, coupled, 2e-3)
    r = rec["controllers"]["ablf"]
    assert r["scale"] < 1 and r["passed"] and not r["explicit"]
    assert rec["loop"]["delay_steps"] == (1 if cfg.sensing.enabled and cfg.sensing.command_delay else 0)
    cfg.inner.k_i = [1.0, 1.0, 1.0]  # one explicit key: report only
    k_i2, K22, rec2 = inner_gains_checked(cfg, coupled, 2e-3)
    g = derive_gains(coupled, 2e-3, bound_margin=cfg.inner.bound_margin)
    assert k_i2 == [1.0, 1.0, 1.0] and K22 == pytest.approx(g.K2.tolist())
    assert rec2["controllers"]["ablf"]["explicit"] and rec2["controllers"]["ablf"]["scale"] == 1.0


# ------------------------------------------------------------------------------------------ MuJoCo


def test_mujoco_hold_diverges_with_the_rule_and_holds_with_the_check(coupled):
    """PD and ABLF (no network) holding home from a 0.02 rad offset on the MuJoCo plant with the sensing
    defaults: the per-joint gains blow up within a fraction of a second, the checked ones settle."""
    from torch_hri.sim import MujocoPlant, SimulationDiverged
    from torch_hri.sim.closed_loop import run_tracking
    from torch_hri.sim.sensing import SensingSection, command_path
    from torch_hri.tasks.circle import JointReference

    plant = MujocoPlant(1, path=str(COUPLED), kinematics=coupled)
    dt, n = plant.dt, coupled.n_dof
    T = int(round(0.6 / dt))
    qh = coupled.q_home.to(torch.float64)
    Z = torch.zeros(T, n, dtype=torch.float64)
    z3 = torch.zeros(T, 3, dtype=torch.float64)
    ref = JointReference(t=torch.arange(T, dtype=torch.float64) * dt, q_r=qh.expand(T, n).clone(), qd_r=Z, qdd_r=Z,
                         x_d=z3, xd_d=z3, xdd_d=z3, ik_residual=torch.zeros(T, dtype=torch.float64), converged=True)
    g = derive_gains(coupled, dt)
    ka, kb = home_bounds(coupled, 0.05)
    out, _ = stable_gains(coupled, dt, {"pd": {"K": g.K, "D": g.D}, "ablf": {"k_i": g.k_i, "K2": g.K2}},
                          k_a=ka, k_b=kb)
    barrier = AsymmetricBarrier.from_joint_limits(coupled.q_min, coupled.q_max, 0.05)
    from torch_hri.inner.baselines import GravityCompensated

    def hold(ctrl):
        sensor, command, _ = command_path(SensingSection(), plant, n)
        return run_tracking(ctrl, plant, ref, lambda t, q, qd: torch.zeros(1, 3, dtype=torch.float64),
                            bounds_fn=lambda q_r: barrier.bounds(q_r), q0=(qh + 0.02).unsqueeze(0),
                            qd0=torch.zeros(1, n, dtype=torch.float64), sensor=sensor, command=command,
                            max_limit_excess=0.5)

    def pd(K, D):
        return PDGravity(coupled, K=K, D=D, torque_limit=coupled.torque_limit, validate=False)

    def ablf(k_i, K2):
        return GravityCompensated(ABLFController(coupled, barrier, k_i=k_i, K2=K2, validate=False), coupled)

    try:
        for build, rule, checked in ((pd, (g.K, g.D), (out["pd"]["K"], out["pd"]["D"])),
                                     (ablf, (g.k_i, g.K2), (out["ablf"]["k_i"], out["ablf"]["K2"]))):
            with pytest.raises((SimulationDiverged, ValueError)):
                hold(build(*rule))
            log = hold(build(*checked))
            e = log.z1.abs()
            assert bool(torch.isfinite(e).all())
            assert float(e[-T // 10:].max()) < 0.5 * float(e[: T // 10].max())  # settling, not growing
    finally:
        plant.close()
