"""The ABLF + NN and the barrier-free adaptive NN get the same gains near z1 = 0 on every arm.

Near z1 = 0 the ABLF's virtual control is α ≈ q̇_r − k_i k_a k_b z1 (eq. 35 with the bounds at home), the
comparator's α = q̇_r − k z1; both share K2 and the ``nn`` block of their settings. These tests check the
match for the derived defaults (:func:`torch_hri.inner.defaults.derive_gains`, the ``tracking --robot`` resolve
path with its stability check) and for the shipped Panda config's ``tuned`` block.
"""

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_hri.config import apply_overrides, load_config
from torch_hri.experiments.arm_tracking import PandaTrackingConfig, resolve_config, robot_agnostic_config
from torch_hri.inner.defaults import derive_gains, home_bounds, z1_gain
from torch_hri.inner.stability import equivalent_pd
from torch_hri.resources import asset_path
from torch_hri.robots.panda import Panda
from torch_hri.robots.serial_arm import SerialArm

ARMS = Path(__file__).parent / "data" / "arms"


def _arm(name):
    if name == "panda":
        return Panda(build_chain=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SerialArm.from_file(asset_path(name) if name.endswith("ur5e.xml") else ARMS / name)


def _resolved_ur5e(t_final: float):
    """(arm, the robot-agnostic config resolved for it, the circle's reference over ``t_final`` s at 2 ms)."""
    from torch_hri.experiments.arm_tracking import make_plant, make_reference

    arm = _arm("ur5e.xml")
    cfg = robot_agnostic_config()
    cfg.sim.t_final = t_final
    plant = make_plant(cfg, kinematics=arm)
    try:
        cfg, _ = resolve_config(cfg, arm, plant.dt)
    finally:
        plant.close()
    return arm, cfg, make_reference(arm, cfg.task, cfg.sim.t_final, 0.002)


def _matched(k_i, k, ka, kb, K2, rtol=1e-12):
    """The same linearised stiffness (torch_hri.inner.stability.equivalent_pd): K2 k_i k_a k_b = 1 + K2 k."""
    k_i, k = torch.as_tensor(k_i, dtype=torch.float64), torch.as_tensor(k, dtype=torch.float64)
    K2 = torch.as_tensor(K2, dtype=torch.float64)
    torch.testing.assert_close(K2 * k_i * ka * kb, 1.0 + K2 * k, rtol=rtol, atol=0.0)


@pytest.mark.parametrize("name", ["panda", "ur5e.xml"])
@pytest.mark.parametrize("dt", [1e-3, 2e-3])
def test_derived_defaults_share_the_z1_gain_at_home(name, dt):
    arm = _arm(name)
    g = derive_gains(arm, dt, bound_margin=0.05)
    ka, kb = home_bounds(arm, 0.05)
    _matched(g.k_i, g.k, ka, kb, g.K2)
    # the comparator is not slowed (k >= the unmatched k_z1 = 50 here, less its 1/K2) and neither is the ABLF
    assert (g.k >= 50.0 - 1.0 / g.K2 - 1e-9).all()
    # the linearised laws: K_p(adaptive NN) = 1 + K2 k (its −z1 term), K_p(ABLF) = K2 k_i k_a k_b, one K_d = K2
    Kp_a, Kd_a, _ = equivalent_pd("ablf", {"k_i": g.k_i, "K2": g.K2}, ka, kb)
    Kp_n, Kd_n, _ = equivalent_pd("adaptive_nn", {"k": g.k, "K2": g.K2})
    torch.testing.assert_close(Kp_n, Kp_a, rtol=1e-12, atol=0)
    torch.testing.assert_close(Kd_n, Kd_a)


@pytest.mark.parametrize("name, dt, radius", [("panda", 1e-3, None), ("ur5e.xml", 1e-3, None),
                                              ("coupled_arm.xml", 2e-3, 0.05), ("continuous_arm.xml", 2e-3, 0.05)])
def test_resolved_config_keeps_the_pair_matched_through_the_stability_check(name, dt, radius):
    """``tracking --robot``'s resolve path: both settings blocks, after the stability check (which slows the
    coupled arm's pair by one common factor)."""
    arm = _arm(name)
    cfg = robot_agnostic_config()
    if radius is not None:  # a 3-joint arm cannot hold the TCP's orientation along the placed circle
        cfg.task.radius = radius
    cfg, derived = resolve_config(cfg, arm, dt)
    rec = derived["stability"]["controllers"]
    for block in ("tuned", "paper"):
        st = getattr(cfg, block)
        ka, kb = home_bounds(arm, st.ablf.bound_margin, st.ablf.continuous_bound)
        assert st.ablf.K2 == pytest.approx(st.adaptive_nn.K2, rel=1e-12)
        a, n = rec[f"{block}.ablf"], rec[f"{block}.adaptive_nn"]
        assert a["joint_scale"] == n["joint_scale"] and a["passed"] and n["passed"]
        # still matched after the check slowed them, per joint (scale_gains scales both stiffnesses by s_i)
        _matched(st.ablf.k_i, st.adaptive_nn.k, ka, kb, st.ablf.K2, rtol=1e-9)
        assert a["tied"] == n["tied"] == [f"{block}.ablf", f"{block}.adaptive_nn"]
        assert derived[f"{block}.adaptive_nn.k"] == pytest.approx(st.adaptive_nn.k, rel=1e-5)
    if name == "coupled_arm.xml":  # the per-joint rules fail on this arm: the check had to slow the pair
        assert rec["tuned.ablf"]["scale"] < 1


def test_one_explicit_gain_of_the_pair_is_followed():
    arm = _arm("ur5e.xml")
    ka, kb = home_bounds(arm, 0.05)
    cfg, derived = resolve_config(apply_overrides(robot_agnostic_config(), ["tuned.ablf.k_i=[1, 2, 3, 4, 5, 6]",
                                                         "tuned.adaptive_nn.K2=[9, 9, 9, 9, 9, 9]"]), arm, 1e-3)
    assert cfg.tuned.ablf.k_i == [1, 2, 3, 4, 5, 6] and cfg.tuned.adaptive_nn.K2 == [9] * 6
    _matched([1, 2, 3, 4, 5, 6], cfg.tuned.adaptive_nn.k, ka, kb, 9.0)
    assert cfg.tuned.ablf.K2 == [9.0] * 6 and "tuned.ablf.K2" in derived and "tuned.adaptive_nn.k" in derived
    cfg, _ = resolve_config(apply_overrides(robot_agnostic_config(), ["tuned.adaptive_nn.k=[40, 40, 40, 40, 40, 40]"]),
                            arm, 1e-3)
    _matched(cfg.tuned.ablf.k_i, [40.0] * 6, ka, kb, cfg.tuned.ablf.K2)
    with pytest.raises(ValueError, match="tuned.ablf.k_i: expected 6 values"):
        resolve_config(apply_overrides(robot_agnostic_config(), ["tuned.ablf.k_i=[1, 2]"]), arm, 1e-3)


def test_z1_gain_rule():
    """The larger of the unmatched gains, min(λ, 50 k_a k_b) and min(λ, 50), per joint; the lag cap λ wins."""
    ka = torch.tensor([2.0, 0.5, 3.0, 0.4], dtype=torch.float64)
    kb = torch.tensor([2.0, 0.5, 3.0, 0.4], dtype=torch.float64)
    lam = torch.tensor([200.0, 200.0, 100.0, 30.0], dtype=torch.float64)
    g = z1_gain(ka, kb, lam)
    torch.testing.assert_close(g, torch.tensor([200.0, 50.0, 100.0, 30.0], dtype=torch.float64))
    # a narrow joint (k_a k_b = 0.25 rad²): the ABLF's k_i rises above 50 instead of the comparator falling to 12.5
    assert float(g[1] / (ka[1] * kb[1])) == pytest.approx(200.0)


def test_shipped_panda_tracking_config_is_matched():
    """configs/panda_tracking.yaml `tuned`: 1 + K2 adaptive_nn.k = K2 ablf.k_i k_a k_b at home per joint (g = k_i k_a
    k_b is the larger of the two tuned gains, 10 k_a k_b and 50), the same K2; one nn block drives both networks."""
    cfg = load_config(PandaTrackingConfig, "configs/panda_tracking.yaml")
    panda = Panda(build_chain=False)
    st = cfg.tuned
    assert st.ablf.bounds == "joint_limits"
    ka, kb = home_bounds(panda, st.ablf.bound_margin)
    _matched(st.ablf.k_i, st.adaptive_nn.k, ka, kb, st.ablf.K2, rtol=2e-6)  # six digits in the file
    np.testing.assert_allclose(st.adaptive_nn.k, np.maximum(10.0 * (ka * kb).numpy(), 50.0) - 1.0 / 40.0, rtol=2e-6)
    assert st.ablf.K2 == st.adaptive_nn.K2
    # the explicit gains pass the stability check with the sensing's lag (only reported, never scaled)
    cfg2, derived = resolve_config(cfg, panda, 1e-3)
    rec = derived["stability"]["controllers"]
    for name in ("tuned.ablf", "tuned.adaptive_nn"):
        assert rec[name]["explicit"] and rec[name]["passed"], rec[name]
    assert cfg2.tuned.adaptive_nn.k == st.adaptive_nn.k and cfg2.tuned.ablf.k_i == st.ablf.k_i


def test_both_networks_scale_alpha_dot_by_the_shared_z1_gain():
    """The network's α̇ input carries the feedback term g ż1 (α̇ = q̈_r − g ż1 near z1 = 0): its scale covers
    g · 0.1 rad/s, the same for both learned laws, and the robot-agnostic ABLF is unbounded like its
    comparator (no t_max, no adaptation gate)."""
    from torch_hri.experiments.arm_tracking import build_controllers
    from torch_hri.inner.builtin_controllers import ALPHA_DOT_VELOCITY_ERROR
    from torch_hri.inner.bounded_ablf import BoundedABLFController

    assert robot_agnostic_config().tuned.ablf.t_max is None and robot_agnostic_config().tuned.ablf.freeze_above is None
    arm, cfg, ref = _resolved_ur5e(0.2)
    ctrls, _ = build_controllers(cfg, arm, ref, cfg.tuned, ["adaptive_nn", "ablf_nn"])
    (na,), (nb,) = ctrls["adaptive_nn"].compensators(), ctrls["ablf_nn"].compensators()
    torch.testing.assert_close(na.rbf.scale, nb.rbf.scale, rtol=0, atol=0)
    torch.testing.assert_close(na.rbf.offset, nb.rbf.offset, rtol=0, atol=0)
    for buf in ("gamma", "sigma", "lf_kappa"):  # one law: the same (scaled) adaptation settings
        torch.testing.assert_close(getattr(na, buf), getattr(nb, buf), rtol=0, atol=0)
    # an explicit K2 with both z1 gains null: the pair is matched on the resolved K2, not the derived one
    cfg2, _ = resolve_config(apply_overrides(robot_agnostic_config(), ["tuned.ablf.K2=[0.5, 0.5, 0.5, 0.5, 0.5, 0.5]"]),
                             arm, 0.002)
    ka, kb = home_bounds(arm, cfg2.tuned.ablf.bound_margin)
    _matched(cfg2.tuned.ablf.k_i, cfg2.tuned.adaptive_nn.k, ka, kb, cfg2.tuned.ablf.K2, rtol=1e-9)
    ka0, kb0 = home_bounds(arm, cfg.tuned.ablf.bound_margin)
    g = torch.tensor(cfg.tuned.ablf.k_i, dtype=torch.float64) * ka0 * kb0  # the ABLF's z1 gain at home
    # = the comparator's k + 1/K2 for the matched pair (what the networks' α̇ scale is computed from)
    torch.testing.assert_close(g, torch.tensor(cfg.tuned.adaptive_nn.k, dtype=torch.float64)
                               + 1.0 / torch.tensor(cfg.tuned.adaptive_nn.K2, dtype=torch.float64), rtol=1e-9, atol=0)
    qdd = ref.qdd_r.abs().amax(0)
    want = torch.maximum(torch.maximum(qdd, torch.full_like(qdd, cfg.tuned.nn.scale_floor[3])),
                         g * ALPHA_DOT_VELOCITY_ERROR)
    torch.testing.assert_close(na.rbf.scale[:, 3], want, rtol=1e-12, atol=0)
    assert bool((na.rbf.scale[:, 3] >= 5.0 - 1e-9).all())  # g >= 50 1/s on every UR5e joint: at least 5 rad/s²
    assert not any(isinstance(m, BoundedABLFController) for m in ctrls["ablf_nn"].modules())


def test_tuned_ablf_holds_the_shared_linear_gain_along_the_task():
    """gain_schedule "home" (the tuned blocks): the built ABLF holds k_i k_a k_b at its home value, which is the
    comparator's stiffness over K2, at every sample of the reference (∂T/∂z1 by central differences through the
    controller's own virtual control); the paper block keeps eq. 35 as printed; an unknown mode is refused by name."""
    from torch_hri.experiments.arm_tracking import build_controllers
    from torch_hri.inner.controllers import ABLFController

    arm, cfg, ref = _resolved_ur5e(0.5)
    assert cfg.tuned.ablf.gain_schedule == "home" and cfg.paper.ablf.gain_schedule == "paper"
    built = {}
    for block in ("tuned", "paper"):
        ctrls, _ = build_controllers(cfg, arm, ref, getattr(cfg, block), ["ablf_nn"])
        built[block] = next(m for m in ctrls["ablf_nn"].modules() if isinstance(m, ABLFController))
    held, paper = built["tuned"], built["paper"]
    assert held.holds_gain and not paper.holds_gain
    ka0, kb0 = home_bounds(arm, cfg.tuned.ablf.bound_margin, cfg.tuned.ablf.continuous_bound)
    torch.testing.assert_close(held.gain_hold, ka0 * kb0, rtol=1e-12, atol=0)
    bar = held.barrier
    q_r = ref.q_r[::25]
    ka, kb = bar.bounds(q_r)
    z, h = torch.zeros_like(q_r), 1e-7
    # through the controller's own terms (its gains, barrier and hold), z1 = ±h about each reference sample
    T = lambda z1: held._ablf_terms(q_r + z1, z, q_r, z, z, torch.zeros(len(q_r), 3, dtype=torch.float64))[1].T  # noqa: E731
    slope = (T(z + h) - T(z - h)) / (2 * h)
    stiff = (1.0 + torch.tensor(cfg.tuned.adaptive_nn.K2, dtype=torch.float64)
             * torch.tensor(cfg.tuned.adaptive_nn.k, dtype=torch.float64)) / held.K2
    torch.testing.assert_close(slope, stiff.expand_as(slope), rtol=1e-6, atol=0)
    assert float((paper.k_i * ka * kb / stiff - 1).abs().max()) > 1e-3  # eq. 35 as printed drifts from it
    with pytest.raises(ValueError, match="tuned.ablf.gain_schedule"):
        apply_overrides(robot_agnostic_config(), ["tuned.ablf.gain_schedule=fixed"]).validate()
