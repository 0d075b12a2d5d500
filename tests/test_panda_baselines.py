"""PD + nominal gravity and PID with anti-windup, in closed loop on the MuJoCo Panda."""

import pytest
import torch

from torch_hri.inner.baselines import FRANKA_D, FRANKA_K, PDGravity, PIDGravity
from torch_hri.robots.panda import Panda
from torch_hri.robots.perturb import PerturbationConfig
from torch_hri.sim import MujocoPlant


@pytest.fixture(scope="module")
def panda():
    return Panda(build_chain=False)


def test_pd_law_and_saturation(panda):
    lim = panda.torque_limit
    pd = PDGravity(panda, torque_limit=lim)
    torch.manual_seed(0)
    q = panda.q_home + 0.01 * torch.randn(3, 7, dtype=torch.float64)
    qd = 0.1 * torch.randn(3, 7, dtype=torch.float64)
    q_r = panda.q_home.expand(3, 7)
    z = torch.zeros(3, 7, dtype=torch.float64)
    tau, diag = pd(q, qd, q_r, z, z, torch.zeros(3, 3, dtype=torch.float64))
    K, D = torch.tensor(FRANKA_K, dtype=torch.float64), torch.tensor(FRANKA_D, dtype=torch.float64)
    expect = -K * (q - q_r) - D * qd + panda.gravity(q)
    assert torch.allclose(tau, expect.clamp(-lim, lim), atol=1e-12)
    big, d2 = pd(q_r + 0.5, z, q_r, z, z, torch.zeros(3, 3, dtype=torch.float64))
    assert torch.equal(big.abs(), lim.expand(3, 7))
    assert bool((d2.tau_clipped != 0).all())
    with pytest.raises(ValueError, match="q: expected shape"):
        pd(q[:, :6], qd, q_r, z, z, z)


def test_gravity_compensation_holds_the_nominal_arm(panda):
    plant = MujocoPlant(1)  # nominal plant
    pd = PDGravity(panda, K=0.0, D=0.0, torque_limit=panda.torque_limit)
    st = plant.reset()
    z = torch.zeros(1, 7, dtype=torch.float64)
    for _ in range(500):
        tau, _ = pd(st.q, st.qd, st.q, z, z, torch.zeros(1, 3, dtype=torch.float64))
        st = plant.step(tau)
    assert (st.q - panda.q_home).abs().max() < 1e-6
    # without it the arm falls
    plant.reset()
    for _ in range(200):
        st = plant.step(torch.zeros(1, 7))
    assert (st.q - panda.q_home).abs().max() > 0.05


def test_pid_removes_the_steady_state_error_of_pd_on_the_perturbed_plant(panda):
    plant = MujocoPlant(1, perturbation=PerturbationConfig(frictionloss=(0.0, 0.0)), seed=1)
    lim = panda.torque_limit
    q_r = panda.q_home[None]
    z = torch.zeros(1, 7, dtype=torch.float64)
    f = torch.zeros(1, 3, dtype=torch.float64)
    errs = {}
    for name, c in {"pd": PDGravity(panda, torque_limit=lim),
                    "pid": PIDGravity(panda, K_I=[5 * k for k in FRANKA_K], torque_limit=lim, i_max=0.05)}.items():
        st = plant.reset(q_r[0])
        c.reset((1,))
        for _ in range(3000):
            tau, diag = c(st.q, st.qd, q_r, z, z, f)
            st = plant.step(tau)
            c.adapt(diag, plant.dt)
        errs[name] = float((st.q - q_r).abs().max())
    assert errs["pd"] > 1e-3  # ±20 % masses: the nominal gravity leaves a visible offset under PD
    assert errs["pid"] < 0.05 * errs["pd"]


def test_pid_anti_windup(panda):
    lim = panda.torque_limit
    pid = PIDGravity(panda, K_I=100.0, torque_limit=lim, i_max=0.05)
    pid.reset((1,))
    q_r = panda.q_home[None]
    z = torch.zeros(1, 7, dtype=torch.float64)
    q = q_r + 1.0  # huge error: every joint saturates
    for _ in range(10):
        tau, diag = pid(q, z, q_r, z, z, z[:, :3])
        pid.adapt(diag, 0.001)
    assert bool((pid.integral == 0).all())  # frozen while saturated in the winding direction
    pid2 = PIDGravity(panda, K_I=1.0, torque_limit=lim, i_max=0.01)
    pid2.reset((1,))
    for _ in range(100):
        _, diag = pid2(q_r + 1e-3, z, q_r, z, z, z[:, :3])
        pid2.adapt(diag, 1.0)
    assert torch.allclose(pid2.integral, torch.full((1, 7), 0.01, dtype=torch.float64))  # clamp


def test_saturation_is_counted_when_the_controller_clips_itself(panda):
    """PD/PID clip inside (anti-windup needs it); the runner must still count those samples."""
    from torch_hri.tasks import CircleTask, run_tracking, tracking_metrics

    ref = CircleTask(panda).joint_reference(torch.arange(0, 0.05, 0.001, dtype=torch.float64))
    plant = MujocoPlant(1, kinematics=panda)
    pd = PDGravity(panda, torque_limit=panda.torque_limit)
    z = lambda t, q, qd: torch.zeros(1, 3, dtype=torch.float64)  # noqa: E731
    log = run_tracking(pd, plant, ref, z, bounds_fn=lambda q_r: (q_r - panda.q_min, panda.q_max - q_r),
                       q0=ref.q_r[0] + 0.5)  # 0.5 rad error x 600 N·m/rad: every big joint saturates
    m = tracking_metrics(log, panda.q_min, panda.q_max)
    assert m["torque_saturation_fraction"] > 0.3
