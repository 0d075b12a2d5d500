"""Held-out replays under the initial, learned and optimal laws (torch_hri.hri.replay).

The mechanics are proved, not the ranking (with noise and short episodes cost_optimal <= cost_learned is not
guaranteed): the optimal window law applies K*; the per-episode discounted cost of the exact model matches the
DARE value function; two replays of the same law are identical bit for bit; the three replays share s(0) and
the noise sample for sample; under K* the closed double loop costs what the DARE predicts for its start states.
"""

from __future__ import annotations

import copy

import pytest
import torch

from torch_hri.hri.admittance import OPFBAdmittance
from torch_hri.hri.builders import build_admittance
from torch_hri.hri.config import HRIDemoConfig, resolved_gamma, validate_config
from torch_hri.hri.double_loop import DoubleLoop
from torch_hri.hri.outer_learning import true_outer_model
from torch_hri.hri.replay import (episode_costs, held_out_episodes, optimal_window_law, predicted_costs,
                                  replay_laws)
from torch_hri.outer.metrics import recover_K
from torch_hri.outer.riccati import solve_discounted_dare
from torch_hri.outer.windows import window_maps

SEG = 0.3  # s per replayed episode: 30 outer samples, the shortest the demo's validation allows for indirect


def short_cfg(noise: float) -> HRIDemoConfig:
    cfg = HRIDemoConfig()
    cfg.phases.collect, cfg.phases.learn, cfg.phases.apply, cfg.phases.segment = 2 * SEG, 0.0, 0.0, SEG
    cfg.human.noise_std = noise
    cfg.output.progress = False
    return cfg


def model_and_dare(cfg):
    model = true_outer_model(cfg)
    g = torch.full((3,), resolved_gamma(cfg.outer), dtype=torch.float64)
    return model, solve_discounted_dare(model.A, model.B, model.state_cost(), model.R, g)


def test_optimal_window_law_applies_the_dare_gain():
    cfg = HRIDemoConfig()
    model, dare = model_and_dare(cfg)
    L = optimal_window_law(model, dare.K, cfg.outer.N)
    assert L.shape == build_admittance(cfg).L.shape
    K, res = recover_K(L, window_maps(model.A, model.B, model.C, cfg.outer.N))
    torch.testing.assert_close(K, dare.K, rtol=0, atol=1e-10)
    assert float(res.max()) < 1e-12
    # the behaviour law is far from it (the test can tell the laws apart)
    K0, _ = recover_K(build_admittance(cfg).L, window_maps(model.A, model.B, model.C, cfg.outer.N))
    assert float((K0 - dare.K).abs().max()) > 1.0


def test_episode_costs_restart_the_discount_per_episode():
    g, T = 0.9, 5
    c = torch.ones(3 * T, 3, dtype=torch.float64)
    c[T:2 * T] *= 2.0
    out = episode_costs(c, T, g)
    geo = (1 - g ** T) / (1 - g)  # Σ_{k<T} γ^k
    torch.testing.assert_close(out, torch.tensor([[geo] * 3, [2 * geo] * 3, [geo] * 3], dtype=torch.float64),
                               rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="whole episodes"):
        episode_costs(c[:-1], T, g)


def simulate_exact(model, L, xi0, T, N):
    """The exact ZOH model under the window law L through OPFBAdmittance's own windows (u = 0 until a window
    exists), per axis: xi0 (3, 4) -> stage costs (T, 3) with the demo's Q, R."""
    adm = OPFBAdmittance(L, N)
    Qx, R = model.state_cost(), model.R
    x, cost = xi0[..., None].clone(), []
    for _ in range(T):
        y = (model.C @ x)[..., 0]  # (3, 3)
        u = adm.outer_step(y[None])[0]  # (3,)
        cost.append((x.transpose(-1, -2) @ Qx @ x)[:, 0, 0] + R[:, 0, 0] * u ** 2)
        x = model.A @ x + model.B * u[:, None, None]
    return torch.stack(cost)


def test_predicted_cost_is_the_value_function_on_the_exact_model():
    """x0ᵀPx0 (less the first N − 1 uncontrolled samples and the tail past T) against a brute simulation of the
    exact model under K*'s window law, per episode and axis."""
    cfg = HRIDemoConfig()
    N, T, g = cfg.outer.N, 200, resolved_gamma(cfg.outer)
    model, dare = model_and_dare(cfg)
    L = optimal_window_law(model, dare.K, N)
    xi0 = torch.tensor([[0.01, 0.02, 0.08, -0.03], [-0.02, 0.0, -0.05, 0.04], [0.0, -0.01, 0.1, 0.05]],
                       dtype=torch.float64)
    sim = episode_costs(simulate_exact(model, L, xi0, T, N), T, g)  # (1, 3)
    pred = predicted_costs(model, dare.K, dare.P, xi0[None], T, N, g)
    torch.testing.assert_close(sim, pred, rtol=1e-9, atol=0)
    # the full infinite-horizon value from k = 0 is not it (the first N − 1 samples are uncontrolled, T is finite)
    v0 = (xi0[:, None] @ dare.P @ xi0[..., None])[:, 0, 0]
    assert float(((v0 - pred[0]).abs() / pred[0]).max()) > 5e-3  # 1e6× the agreement above
    # and the behaviour law costs more than K* from the same states (K* is optimal on the exact model)
    sim0 = episode_costs(simulate_exact(model, build_admittance(cfg).L, xi0, T, N), T, g)
    assert bool((sim0 > pred * 1.01).all())


def test_held_out_episodes_are_seeded_and_not_the_collect_design():
    cfg = HRIDemoConfig()
    a, b = held_out_episodes(cfg, 4), held_out_episodes(cfg, 4)
    assert torch.equal(a, b) and a.shape == (4, 3, 2)
    assert float(a[..., 0].abs().max()) <= cfg.outer.s1_scale and float(a[..., 1].abs().max()) <= cfg.outer.s2_scale
    cfg1 = copy.deepcopy(cfg)
    cfg1.seed = 1
    assert not torch.equal(a, held_out_episodes(cfg1, 4))
    from torch_hri.hri.scenario import DemoScenario

    scen = DemoScenario(cfg, 1e-3)
    collect = torch.cat([scen.new_segment(j, 5) for j in range(5)])  # (5, 3, 2)
    assert float((a[:, None] - collect[None]).abs().amax((-1, -2)).min()) > 1e-3


def test_replay_key_is_validated():
    cfg = HRIDemoConfig()
    for v, msg in ((-2.0, ">= 0"), (3.0, "multiple of phases.segment"), (float("nan"), ">= 0"), (4e5, "at most")):
        c = copy.deepcopy(cfg)
        c.phases.replay = v
        with pytest.raises(ValueError, match=rf"'phases.replay'.*{msg}"):
            validate_config(c)


class NoiseTap:
    """Records the human model's measured-minus-true force (the sensor noise) at every inner step."""

    def __init__(self, human):
        self.human, self.inner, self.draws = human, human.force, []

    def __call__(self, *a):
        F, Fm = self.inner(*a)
        self.draws.append(Fm - F)
        return F, Fm


@pytest.fixture(scope="module")
def noisy_replays():  # ~2 s of simulated closed loop: the tests using it are marked slow
    """Initial, learned (set to K*'s law) and optimal on two held-out episodes with 0.1 N force noise."""
    cfg = short_cfg(0.1)
    loop = DoubleLoop(cfg)
    model, dare = model_and_dare(cfg)
    L_opt = optimal_window_law(model, dare.K, cfg.outer.N)
    L0 = loop.admittance.L.clone()
    W0 = loop.compensator.W.clone()
    gstate = loop.scenario.generator.get_state()
    s0 = held_out_episodes(cfg, 2)
    tap = NoiseTap(loop.scenario.human)
    loop.scenario.human.force = tap
    noise = {}
    out = {}
    for name, L in (("initial", L0), ("learned", L_opt.clone()), ("optimal", L_opt)):
        tap.draws = []
        out.update(replay_laws(loop, {name: L}, s0, 1234))
        noise[name] = torch.stack(tap.draws)
    after = (loop.admittance.L.clone(), loop.compensator.W.clone(), loop.scenario.generator.get_state())
    loop.plant.close()
    return out, noise, s0, (L0, W0, gstate), after


@pytest.mark.slow
def test_learned_equal_to_optimal_costs_exactly_the_same(noisy_replays):
    out, *_ = noisy_replays
    assert torch.equal(out["learned"].cost, out["optimal"].cost)
    assert torch.equal(out["learned"].episode_costs, out["optimal"].episode_costs)
    assert torch.equal(out["learned"].result.logs["F"], out["optimal"].result.logs["F"])
    # the behaviour law's replay is another trajectory
    assert float((out["initial"].cost - out["optimal"].cost).abs().max()) > 1e-3
    assert out["optimal"].episode_costs.shape == (2, 3)
    torch.testing.assert_close(out["optimal"].episode_costs.sum(0), out["optimal"].cost, rtol=0, atol=0)


@pytest.mark.slow
def test_the_three_replays_share_targets_environment_and_noise(noisy_replays):
    out, noise, s0, *_ = noisy_replays
    T = out["initial"].result.logs["s_outer"].shape[0] // 2
    for name in ("initial", "learned", "optimal"):
        s = out[name].result.logs["s_outer"]
        assert torch.equal(s, out["initial"].result.logs["s_outer"])
        torch.testing.assert_close(s[::T], s0, rtol=0, atol=0)  # each episode starts at its held-out s(0)
        # (F + σn) − F: the same draws n, to the round-off of forces that differ between the laws
        torch.testing.assert_close(noise[name], noise["initial"], rtol=0, atol=1e-13)
        assert (out[name].result.logs["phase_outer"] == 2).all()
    assert float(noise["initial"].std()) == pytest.approx(0.1, rel=0.05)  # the noise was on
    # exploration off: under the same law the input is the law's alone, u = 0 until the first window
    assert float(out["optimal"].result.logs["u_outer"][:3].abs().max()) == 0.0


@pytest.mark.slow
def test_replays_leave_the_loop_as_they_found_it(noisy_replays):
    *_, (L0, W0, gstate), (L1, W1, gstate1) = noisy_replays
    assert torch.equal(L0, L1) and torch.equal(W0, W1) and torch.equal(gstate, gstate1)


@pytest.mark.slow
def test_replayed_cost_under_k_star_matches_the_dare_prediction():
    """Noise off, the closed double loop under K*'s window law costs what the exact discrete model predicts
    from each episode's measured start state ξ0 = [ẋ_r, x_r, s1, s2] (to 1.5 %: the admittance is integrated at
    1 kHz by semi-implicit Euler where the model is the exact ZOH at h, and the TCP tracks x_r within µm)."""
    cfg = short_cfg(0.0)
    loop = DoubleLoop(cfg)
    try:
        model, dare = model_and_dare(cfg)
        L = optimal_window_law(model, dare.K, cfg.outer.N)
        rep = replay_laws(loop, {"optimal": L}, held_out_episodes(cfg, 2), 99)["optimal"]
    finally:
        loop.plant.close()
    logs, T, g = rep.result.logs, int(round(SEG / cfg.outer.h)), resolved_gamma(cfg.outer)
    xi0 = torch.cat([logs["y_outer"][::T], logs["s_outer"][::T][..., 1:2]], -1)  # (E, 3, 4)
    pred = predicted_costs(model, dare.K, dare.P, xi0, T, cfg.outer.N, g)
    rel = (rep.episode_costs - pred).abs() / pred
    assert float(rel.max()) < 1.5e-2, rel
    # a discount that ran on across episodes instead of restarting would miss episode 2 by γ^T ≈ 0.86
    assert float(((g ** T * rep.episode_costs[1] - pred[1]).abs() / pred[1]).min()) > 0.1


@pytest.mark.slow
def test_demo_replay_adds_keys_and_a_figure_and_changes_nothing_else(tmp_path):
    """``phases.replay`` on: the cost keys, the replay block and its figure are added; every number of the run
    itself is the one of the same run without it (the replays come after it and restore the loop)."""
    import json

    from torch_hri.experiments import hri_demo

    tiny = ["--config", "configs/hri_demo_ideal.yaml", "--set", "phases.collect=0.6", "--set", "phases.segment=0.3", "--set", "phases.learn=0", "--set",
            "phases.apply=0.3", "--set", "output.tensorboard=false", "--set", "output.progress=false"]
    runs = {}
    for name, extra in (("off", []), ("on", ["--set", "phases.replay=0.3", "--set", "output.plots=true"])):
        hri_demo.main(["--out", str(tmp_path / name)] + tiny + extra)
        runs[name] = json.loads((tmp_path / name / "result.json").read_text())
    off, on = runs["off"], runs["on"]
    assert "cost_initial" not in off and "replay" not in off
    for key in ("cost_initial", "cost_learned", "cost_optimal"):
        assert len(on[key]) == 3 and all(v > 0 for v in on[key])
    assert on["replay"]["episodes"] == 1 and "replay_interaction_force.png" in on["figures"]
    assert (tmp_path / "on" / "replay_interaction_force.png").is_file()
    for key in ("K_learned", "K_rel_err", "phases", "impedance", "max_abs_torque"):
        assert on[key] == off[key], key
    assert "Does learning pay off?" in (tmp_path / "on" / "report.md").read_text()
    torch.testing.assert_close(torch.load(tmp_path / "on" / "checkpoint.pt", weights_only=True)["compensator"]["W"],
                               torch.load(tmp_path / "off" / "checkpoint.pt", weights_only=True)["compensator"]["W"],
                               rtol=0, atol=0)
