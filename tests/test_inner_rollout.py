"""Closed-loop checks: gradients through the rollout, integrator agreement, stress starts,
randomized constraint trials (small), NN ablation (ours vs paper layout), CLI contract."""

import json
import math
from pathlib import Path

import pytest
import torch

from torch_hri.config import load_config
from torch_hri.inner import ABLFController, AsymmetricBarrier, RBFCompensator
from torch_hri.inner.config import InnerLoopConfig, build_arm, build_controller
from torch_hri.robots.two_link import TwoLinkArm
from torch_hri.sim.rollout import PaperForce, PaperReference, rollout, rollout_continuous, summarize

ROOT = Path(__file__).resolve().parents[1]
D = torch.float64
Q0 = torch.tensor([0.4, -0.1], dtype=D)
QD0 = torch.zeros(2, dtype=D)


@pytest.fixture(scope="module")
def ours():
    return load_config(InnerLoopConfig, ROOT / "configs" / "inner_2dof_ours.yaml")


@pytest.fixture(scope="module")
def paper():
    return load_config(InnerLoopConfig, ROOT / "configs" / "inner_2dof_paper.yaml")


def _nn_ablf(arm):
    comp = RBFCompensator(2, layout="per_joint", inputs="state", centres="grid", grid_points=3, scale=0.6,
                          variance=0.25, gamma=300.0, sigma=0.01)
    return ABLFController(arm, AsymmetricBarrier([1.0, 1.0], [1.2, 1.2]), 50.0, 3.0, comp)


def test_gradcheck_through_closed_loop_rollout():
    """Autograd through 0.2 s of the sampled-data loop (ABLF + adapting NN) vs finite differences."""
    arm = TwoLinkArm()
    ctrl = _nn_ablf(arm)
    ref, force = PaperReference(), PaperForce()

    def run(q0, qd0):
        r = rollout(arm, ctrl, ref, force, q0, qd0, 2e-3, 0.2)
        return torch.cat([r.q_final, r.qd_final, ctrl.compensator.W.sum().reshape(1)])

    inputs = (Q0.clone().requires_grad_(True), torch.tensor([0.1, -0.2], dtype=D, requires_grad=True))
    assert torch.autograd.gradcheck(run, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_gain_and_width_gradients_match_finite_differences():
    arm = TwoLinkArm()
    ctrl = _nn_ablf(arm)
    ref, force = PaperReference(), PaperForce()
    params = [ctrl.log_K2, ctrl.log_k_i, ctrl.compensator.rbf.log_variance]

    def loss():
        r = rollout(arm, ctrl, ref, force, Q0, QD0, 2e-3, 0.2)
        return (r.z1 ** 2).mean() + 1e-4 * (r.tau ** 2).mean()

    for p in params:
        p.requires_grad_(True)
    L = loss()
    grads = torch.autograd.grad(L, params)
    h = 1e-6
    with torch.no_grad():
        for p, g in zip(params, grads):
            for j in range(p.numel()):
                base = p.detach().clone()
                p.view(-1)[j] += h
                up = loss()
                p.copy_(base)
                p.view(-1)[j] -= h
                dn = loss()
                p.copy_(base)
                fd = float((up - dn) / (2 * h))
                assert abs(fd - float(g.view(-1)[j])) <= 1e-5 * max(abs(fd), 1e-3), (p.shape, j, fd, float(g.view(-1)[j]))
    assert float(grads[0].abs().max()) > 1e-5


@pytest.mark.parametrize("name", ["ablf_no_nn", "model_based", pytest.param("ablf_nn", marks=pytest.mark.slow)])
def test_sampled_data_matches_continuous_and_converges_in_dt(paper, name):
    arm = build_arm(paper)
    ctrl = build_controller(name, paper, arm)
    ref, force = PaperReference(), PaperForce()
    finals = [rollout(arm, ctrl, ref, force, Q0, QD0, dt, 0.3).q_final for dt in (2e-3, 1e-3, 5e-4)]
    e1, e2 = float((finals[0] - finals[2]).abs().max()), float((finals[1] - finals[2]).abs().max())
    assert e2 < 0.6 * e1  # first order in dt (zero-order hold): halving dt roughly halves the gap
    _, qc, _ = rollout_continuous(arm, ctrl, ref, force, Q0, QD0, 5e-4, 0.3)
    assert float((qc[-1] - finals[2]).abs().max()) < 2e-3
    assert float((qc[-1] - finals[1]).abs().max()) < 2 * float((qc[-1] - finals[0]).abs().max())


def test_stress_start_near_bounds_keeps_z1_inside(ours):
    """z1(0) = [−0.9, 1.1] (90 % of k_a, 92 % of k_b) with 3× force and 30 % heavier links."""
    arm = build_arm(ours, m1=ours.plant.m1 * 1.3, m2=ours.plant.m2 * 1.3)
    ref = PaperReference()
    q0 = ref(0.0)[0] + torch.tensor([-0.9, 1.1], dtype=D)
    for name in ("ablf_nn", "ablf_no_nn", "model_based"):
        ctrl = build_controller(name, ours, arm, oracle_model=arm)
        r = rollout(arm, ctrl, ref, PaperForce(3.0), q0, QD0, 1e-3, 1.5)
        assert bool(r.bounds_held), name
        assert float(r.min_margin) > 0.0 and bool(torch.isfinite(r.V1).all()), name
        assert float(r.V1[0]) > 1.0  # started close to the barrier: V1(0) = ½ log(1/(1 − 0.81)) + …
        assert float(r.z1[-1].abs().max()) < 0.05, name  # and converged away from it


class _Disturbed:
    """The arm with an unmeasured constant joint torque d added to τ (a disturbance)."""

    def __init__(self, arm, d):
        self.arm, self.d, self.n_dof = arm, d, 2

    def forward_dynamics(self, q, qd, tau, f=None):
        return self.arm.forward_dynamics(q, qd, tau + self.d, f)


def test_barrier_holds_where_a_non_barrier_controller_leaves():
    """An unmeasured 45 N m disturbance on joint 2: the PD baseline is pushed across k_b = 1.2
    (static offset ≈ 45/30 rad); the ABLF without any model stays inside with V1 finite."""
    arm = TwoLinkArm()
    plant = _Disturbed(arm, torch.tensor([0.0, 45.0], dtype=D))
    ref = PaperReference()
    bar = AsymmetricBarrier([1.0, 1.0], [1.2, 1.2])
    from torch_hri.inner import PDController

    r_pd = rollout(plant, PDController(arm, barrier=bar), ref, PaperForce(), Q0, QD0, 1e-3, 1.0)
    assert not bool(r_pd.bounds_held) and float(r_pd.z1[:, 1].max()) > 1.2
    r = rollout(plant, ABLFController(arm, bar, 50.0, 3.0), ref, PaperForce(), Q0, QD0, 1e-3, 1.0)
    assert bool(r.bounds_held) and float(r.z1[:, 1].max()) < 1.2 and bool(torch.isfinite(r.V1).all())
    assert float(r.z1[:, 1].max()) > 0.1  # the disturbance did push the ABLF too


def test_randomized_trials_small(ours):
    from torch_hri.experiments.inner_eval import randomized_trials

    out = randomized_trials(ours, 24, ["ablf_nn", "ablf_no_nn", "model_based"], t_final=1.0, seed=3, progress=False)
    assert out["max_initial_abs_fraction_drawn"] > 0.7
    for name, res in out["controllers"].items():
        assert res["violations"] == 0 and res["nonfinite"] == 0, (name, res)
        assert res["min_margin"] > 0.0
        assert math.isfinite(res["peak_torque"])


def test_initial_state_outside_barrier_is_an_error(paper):
    arm = build_arm(paper)
    ctrl = build_controller("ablf_nn", paper, arm)
    ref = PaperReference()
    q0 = ref(0.0)[0] + torch.tensor([0.0, -1.05], dtype=D)
    with pytest.raises(ValueError, match=r"joint 1 .*lower bound -k_a = -1"):
        rollout(arm, ctrl, ref, PaperForce(), q0, QD0, 1e-3, 0.1)
    with pytest.raises(ValueError, match="q: contains NaN"):
        rollout(arm, ctrl, ref, PaperForce(), torch.tensor([float("nan"), 0.0], dtype=D), QD0, 1e-3, 0.1)
    with pytest.raises(ValueError, match="sim.dt"):
        rollout(arm, ctrl, ref, PaperForce(), Q0, QD0, 0.0, 0.1)


@pytest.mark.slow
def test_nn_ablation_ours_vs_paper_layout(ours, paper):
    """Ours: removing ŴᵀS makes the late error clearly worse on every joint. Paper layout: the
    network is inert (docs/paper_notes.md §2.6), removing it changes practically nothing."""
    T = {"ours": 7.0, "paper": 2.0}
    ref, force = PaperReference(), PaperForce()
    arm = build_arm(ours)
    late = {}
    for tag, cfg in (("ours", ours), ("paper", paper)):
        for name in ("ablf_nn", "ablf_no_nn"):
            r = rollout(arm, build_controller(name, cfg, arm), ref, force, Q0, QD0, 1e-3, T[tag])
            late[(tag, name)] = summarize(r)
    ratio = late[("ours", "ablf_no_nn")]["mean_abs_z1_late"] / late[("ours", "ablf_nn")]["mean_abs_z1_late"]
    assert bool((ratio > 5.0).all()), ratio
    assert bool((late[("ours", "ablf_nn")]["nn_output_rms"] > 0.5).all())  # real torque, N m
    rel = (late[("paper", "ablf_nn")]["mean_abs_z1_late"] / late[("paper", "ablf_no_nn")]["mean_abs_z1_late"] - 1).abs()
    assert bool((rel < 1e-2).all()), rel
    assert bool((late[("paper", "ablf_nn")]["nn_output_rms"] < 1e-2).all())


def test_cli_contract(tmp_path):
    from torch_hri.experiments.inner_eval import main

    out = tmp_path / "run"
    rc = main(["--config", str(ROOT / "configs" / "inner_2dof_paper.yaml"), "--out", str(out), "--no-progress",
               "--set", "sim.t_final=0.3", "--set", "sim.q0=[0.45,-0.1]", "--set", "sim.qd0=[0.0,0.1]",
               "--set", "plant.gravity=0.0", "--set", "ablf.k_a=[1.0,0.9]", "--set", "ablf.k_b=[1.2,1.1]",
               "--set", "seed=1", "--set", "sim.dt=0.002", "--set", "tb_every=50"])
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    assert set(res["controllers"]) == {"pd", "adaptive_nn", "ablf_nn", "ablf_no_nn", "model_based"}
    for m in res["controllers"].values():
        for k in ("mean_abs_z1", "rms_z1", "max_abs_z1", "mean_abs_z1_late"):
            assert len(m[k]) == 2 and all(math.isfinite(x) for x in m[k])
        assert isinstance(m["bounds_held"], bool) and m["min_margin"] > 0
        assert "peak_torque" in m and "nn_output_rms" in m
    assert res["config"]["plant"]["gravity"] == 0.0 and res["config"]["sim"]["q0"] == [0.45, -0.1]
    for f in ("fig3_tracking.png", "fig4_errors.png", "fig5_torques.png"):
        assert (out / f).stat().st_size > 10_000
    assert any((out / "tb").iterdir())


def test_cli_errors(tmp_path, capsys):
    from torch_hri.cli import run_cli

    from torch_hri.experiments.inner_eval import main

    cfg = str(ROOT / "configs" / "inner_2dof_paper.yaml")
    assert run_cli(main, ["--config", cfg, "--out", str(tmp_path), "--set", "sim.nope=1"]) == 1
    assert "unknown config key 'sim.nope'" in capsys.readouterr().err
    assert run_cli(main, ["--config", cfg, "--out", str(tmp_path), "--set", "sim.q0=[0.5,1.5]", "--no-progress"]) == 1
    assert "outside the barrier" in capsys.readouterr().err
    assert run_cli(main, ["--config", cfg, "--out", str(tmp_path), "--set", "controllers=[pd,lqr]"]) == 1
    assert "unknown controller 'lqr'" in capsys.readouterr().err


def test_train_cli_checkpoint_and_resume(tmp_path):
    from torch_hri.experiments.inner_train import main

    out = tmp_path / "tr"
    common = ["--config", str(ROOT / "configs" / "inner_2dof_ours.yaml"), "--out", str(out),
              "--set", "train.horizon=0.05", "--set", "train.batch=2", "--set", "train.eval_t_final=0.05",
              "--set", "train.checkpoint_every=1"]
    assert main(common + ["--set", "train.steps=2"]) == 0
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ck["step"] == 2
    assert main(common + ["--set", "train.steps=3", "--resume"]) == 0
    res = json.loads((out / "result.json").read_text())
    assert [h["step"] for h in res["history"]] == [1, 2, 3]
    assert all(v > 0 for v in res["learned"]["K2"] + res["learned"]["k_i"])  # positive by parametrisation
    assert res["learned"]["K2"] != res["initial"]["K2"]  # the gradient did move the gains
    assert res["eval"]["learned_gains"]["loss"] > 0
    with pytest.raises(ValueError, match="different config"):
        main(common + ["--set", "train.steps=4", "--set", "train.lr=0.5", "--resume"])
    with pytest.raises(ValueError, match="train.learn"):
        main(["--config", str(ROOT / "configs" / "inner_2dof_ours.yaml"), "--out", str(tmp_path / "x"),
              "--set", "train.learn=[mass]"])
