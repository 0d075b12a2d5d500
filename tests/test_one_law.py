"""One form of each law: the adaptive law's rate (``RBFCompensator.rate``, the controllers'
``adapt_rate``) is the law ``adapt`` steps, low-frequency term and adaptation gate included, so the
RK4 cross-check, the 1 kHz loop and the benchmark's traced step integrate the same closed loop."""

import copy
import warnings

import pytest
import torch

from torch_hri.experiments.inner_bench import _Step
from torch_hri.inner import ABLFController, AsymmetricBarrier, RBFCompensator, WeightRate, virtual_control
from torch_hri.inner.bounded_ablf import BoundedABLFController
from torch_hri.robots.two_link import TwoLinkArm
from torch_hri.sim.rollout import PaperForce, PaperReference, rollout, rollout_continuous

D = torch.float64
T_FINAL = 0.3
DT_RK4 = 1e-3  # the RK4 cross-check's step: its error is far below the ZOH gap of the stepped loop


@pytest.fixture(scope="module", autouse=True)
def _threads(one_thread):
    yield


@pytest.fixture(scope="module")
def arm():
    return TwoLinkArm()


@pytest.fixture(scope="module")
def bar():
    return AsymmetricBarrier([1.0, 1.0], [1.2, 1.2])


def _net(adaptation="low_frequency", leakage="e", layout="per_joint"):
    """Our 2-DOF network (configs/inner_2dof_ours.yaml: 25 nodes per joint on [q_i, q̇_i], κ = 1, λ = 2)."""
    return RBFCompensator(2, layout=layout, inputs="state", centres="grid", grid_points=5, variance=0.25, offset=0.0,
                          scale=0.6, gamma=300.0, sigma=0.01, leakage=leakage, adaptation=adaptation, lf_gain=1.0,
                          lf_bandwidth=2.0)


def _bounded(arm, bar, adaptation="low_frequency", freeze_above=0.05):
    """k_i = 20 and t_max = 1 rad/s: T saturates on both joints from z1(0) = (0.2, 0.1)."""
    return BoundedABLFController(arm, bar, 20.0, 3.0, _net(adaptation), eps=0.1, t_max=1.0, freeze_above=freeze_above)


def _gap(a, b):
    return float((a - b).abs().max())


# ------------------------------------------------------------------------ the rate is the step's law


@pytest.mark.parametrize("adaptation", ["standard", "low_frequency"])
@pytest.mark.parametrize("leakage", ["e", "sigma", "none"])
@pytest.mark.parametrize("layout", ["single", "per_joint"])
def test_euler_on_rate_is_the_step(adaptation, leakage, layout):
    """(Ŵ, Ŵ_f) + dt · rate equals ``step`` to round-off (4e-16 of |Ŵ|), κ term and filter included; the
    rate matches the law written out independently. The eq. 48 rate alone (today's ``rate`` before this
    change) misses the step by dt κ Γ |Ŵ − Ŵ_f| ~ 0.1."""
    g = torch.Generator().manual_seed(1)
    comp = _net(adaptation, leakage, layout)
    B = 5
    comp.W = torch.randn((B,) + tuple(comp.W.shape), generator=g, dtype=D)
    comp.W_f = torch.randn(comp.W.shape, generator=g, dtype=D)
    W0, Wf0 = comp.W.clone(), comp.W_f.clone()
    _, S = comp({"q": torch.randn(B, 2, generator=g, dtype=D), "qd": torch.randn(B, 2, generator=g, dtype=D)})
    z2 = torch.randn(B, 2, generator=g, dtype=D)
    dt = 1e-3
    r = comp.rate(S, z2)
    assert isinstance(r, WeightRate)
    assert torch.equal(comp.rate(S, z2, W0, Wf0).W, r.W)
    comp.step(S, z2, dt)
    tol = 4e-16 * float(W0.abs().max())
    assert _gap(W0 + dt * r.W, comp.W) <= tol
    if adaptation == "low_frequency":
        assert _gap(Wf0 + dt * r.W_f, comp.W_f) <= tol
        torch.testing.assert_close(r.W_f, 2.0 * (W0 - Wf0), rtol=1e-15, atol=0)
    else:
        assert r.W_f is None and torch.equal(comp.W_f, Wf0)
    # the law written out: Γ (S z2 − leak − κ (Ŵ − Ŵ_f)) per output row
    z2g = z2.reshape(B, comp.G, comp.k, 1)
    leak = {"e": 0.01 * z2g.abs() * W0, "sigma": 0.01 * W0, "none": torch.zeros_like(W0)}[leakage]
    lf = (W0 - Wf0) if adaptation == "low_frequency" else torch.zeros_like(W0)
    want = 300.0 * (S.unsqueeze(-2) * z2g - leak - 1.0 * lf)
    torch.testing.assert_close(r.W, want, rtol=1e-13, atol=1e-12)
    if adaptation == "low_frequency":
        eq48_only = 300.0 * (S.unsqueeze(-2) * z2g - leak)
        assert _gap(W0 + dt * eq48_only, comp.W) > 1e3 * tol + 0.05


def test_rate_needs_the_filter_state_for_low_frequency():
    comp = _net("low_frequency")
    comp.reset([2])
    _, S = comp({"q": torch.zeros(2, 2, dtype=D), "qd": torch.ones(2, 2, dtype=D)})
    with pytest.raises(ValueError, match="W_f"):
        comp.rate(S, torch.ones(2, 2, dtype=D), comp.W)
    assert _net("standard").rate(S, torch.ones(2, 2, dtype=D), comp.W).W_f is None


def test_adapt_rate_and_adapt_share_the_gate(arm, bar):
    """For the bounded controller with freeze_above active: Euler on ``adapt_rate`` is ``adapt`` (eager and
    scripted), the frozen joints' rate is the κ term alone, and without the gate the step would differ."""
    ref = PaperReference()
    q_r, qd_r, qdd_r = ref(torch.tensor([0.0, 0.4, 0.9], dtype=D))
    q = q_r + torch.tensor([[0.2, 0.01], [0.01, 0.3], [0.02, -0.01]], dtype=D)
    f = PaperForce()(torch.zeros(3, dtype=D))
    eager = _bounded(arm, bar)
    # α depends on z1 only: q̇ = α + Δ gives z2 = Δ, frozen where |Δ| > 0.05
    alpha = eager(q, qd_r, q_r, qd_r, qdd_r, f)[1].alpha
    qd = alpha + torch.tensor([[0.2, 0.01], [-0.02, 0.3], [0.04, -0.6]], dtype=D)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scripted = torch.jit.script(copy.deepcopy(eager))
    dt = 1e-3
    for c in (eager, scripted):
        c.reset([3])
        net = c.compensator
        net.W_f = 0.1 * torch.ones_like(net.W)  # a filter state apart from Ŵ, so the κ term acts
        _, d = c(q, qd, q_r, qd_r, qdd_r, f)
        frozen = d.z2.abs() > 0.05
        assert bool(frozen.any()) and bool((~frozen).any())
        W0, Wf0 = net.W.clone(), net.W_f.clone()
        r = c.adapt_rate(d)
        c.adapt(d, dt)
        tol = 4e-16 * max(float(W0.abs().max()), 1.0)
        assert _gap(W0 + dt * r.W, net.W) <= tol and _gap(Wf0 + dt * r.W_f, net.W_f) <= tol
        # per-joint layout: row i is joint i; frozen rows only bleed towards Ŵ_f (κ Γ (Ŵ − Ŵ_f))
        Wrow = r.W[:, :, 0, :]
        torch.testing.assert_close(Wrow[frozen], (-300.0 * (W0 - Wf0))[:, :, 0, :][frozen], rtol=1e-15, atol=0)
        ungated = net.rate(d.S, d.z2, W0, Wf0).W
        assert _gap(W0 + dt * ungated, net.W) > 1e-4
    torch.testing.assert_close(scripted.compensator.W, eager.compensator.W, rtol=0, atol=1e-15)


def test_benchmark_traced_step_is_the_controllers_adapt(arm, bar):
    """The benchmark's trace mode advances (Ŵ, Ŵ_f) by the controller's own ``adapt``: equal to the eager step."""
    ref = PaperReference()
    q_r, qd_r, qdd_r = ref(torch.tensor([0.0, 0.4, 0.9, 1.3], dtype=D))
    q = q_r + torch.tensor([[0.2, 0.01], [0.01, 0.3], [0.02, -0.01], [-0.3, 0.2]], dtype=D)
    f = PaperForce()(torch.zeros(4, dtype=D))
    c = _bounded(arm, bar)
    qd = c(q, qd_r, q_r, qd_r, qdd_r, f)[1].alpha + torch.tensor([[0.2, 0.01], [-0.02, 0.3], [0.04, -0.6], [0.0, 0.1]],
                                                                 dtype=D)  # z2: frozen where |z2| > 0.05
    x = (q, qd, q_r, qd_r, qdd_r, f)
    c.validate = False
    c.reset([4])
    comp = c.compensators()[0]
    W, W_f = comp.W, comp.W_f
    step = _Step(c, 1e-3)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(step, (*x, W, W_f), check_trace=False)
    ref_c = _bounded(arm, bar)
    ref_c.reset([4])
    for _ in range(3):
        with torch.no_grad():
            tau, W, W_f = traced(*x, W, W_f)
        tau_e, d = ref_c(*x)
        ref_c.adapt(d, 1e-3)
        torch.testing.assert_close(tau, tau_e, rtol=0, atol=1e-13)
    assert torch.equal(W, ref_c.compensator.W) and torch.equal(W_f, ref_c.compensator.W_f)
    assert float(W_f.abs().max()) > 0  # the filter state moved: the κ term was traced
    assert float(W[:, :, 0, :].abs().amax(-1)[d.z2.abs() > 0.05].max()) == 0.0  # and the gate


# ------------------------------------------------------------------------ continuous vs stepped


def _stepped_vs_continuous(arm, make, q0, qd0, make_old=None):
    """(gaps at dt = 1e-3 and 5e-4 between the sampled-data loop and RK4 of the same closed loop at DT_RK4,
    gap of the "old" continuous loop to the 5e-4 stepped one); gaps are (|Δq|, |ΔŴ|, |ΔŴ_f|) at t_f."""
    ref, force = PaperReference(), PaperForce()
    c = make()
    _, qc, _ = rollout_continuous(arm, c, ref, force, q0, qd0, DT_RK4, T_FINAL)
    comp = c.compensators()[0]
    Wc, Wfc = comp.W.clone(), comp.W_f.clone()
    gaps = []
    for dt in (1e-3, 5e-4):
        r = rollout(arm, c, ref, force, q0, qd0, dt, T_FINAL)
        gaps.append((_gap(r.q_final, qc[-1]), _gap(comp.W, Wc), _gap(comp.W_f, Wfc)))
    old = None
    if make_old is not None:
        c_old = make_old()
        _, qo, _ = rollout_continuous(arm, c_old, ref, force, q0, qd0, DT_RK4, T_FINAL)
        old = (_gap(r.q_final, qo[-1]), _gap(comp.W, c_old.compensators()[0].W))
    return gaps, old


def test_continuous_and_stepped_follow_the_same_low_frequency_law(arm, bar):
    """ABLF + our network with low-frequency learning, 0.3 s from q(0) = (0.4, −0.1): the stepped loop
    converges to the RK4 loop at first order in dt (dt = 1e-3 → 5e-4: |Δq| ≈ 2.1e-3 → 1.0e-3 rad,
    |ΔŴ| ≈ 5.2e-2 → 2.6e-2, |ΔŴ_f| ≈ 7e-3 at 5e-4). RK4 of the eq. 48 rate alone (the cross-check before
    this change) ends |ΔŴ| ≈ 10.7, |Δq| ≈ 1.7e-2 away."""
    q0, qd0 = torch.tensor([0.4, -0.1], dtype=D), torch.zeros(2, dtype=D)
    gaps, old = _stepped_vs_continuous(
        arm, lambda: ABLFController(arm, bar, 50.0, 3.0, _net("low_frequency"), eps=0.1), q0, qd0,
        make_old=lambda: ABLFController(arm, bar, 50.0, 3.0, _net("standard"), eps=0.1))
    (dq1, dW1, dWf1), (dq2, dW2, dWf2) = gaps
    assert dq2 < 1.5e-3 and dW2 < 4e-2 and dWf2 < 1.5e-2, gaps
    assert 1.6 < dq1 / dq2 < 2.4 and 1.6 < dW1 / dW2 < 2.4, gaps  # first order: the gap is the ZOH's
    assert old[0] > 5 * dq2 and old[1] > 50 * dW2, (gaps, old)


@pytest.mark.parametrize("adaptation, freeze_above, W_tol, W_factor",
                         [("low_frequency", 0.05, 1e-4, 100.0), ("standard", 0.2, 2e-2, 20.0)])
def test_continuous_and_stepped_apply_the_same_adaptation_gate(arm, bar, adaptation, freeze_above, W_tol, W_factor):
    """BoundedABLFController with T saturated and freeze_above active (joint 1 frozen on ~90–98 % of the
    samples, joint 2 on ~10–70 %, switching): the stepped loop converges to the RK4 loop at first order
    (|Δq| ≈ 5.5e-4 rad at dt = 5e-4; |ΔŴ| ≈ 2e-5 with low-frequency learning, 1.1e-2 without); RK4 without
    the gate (the cross-check before this change integrated the raw rate) ends ≥ 10× farther in q and
    ``W_factor``× in Ŵ (measured: 18× / 37× in q, 1e4× / 56× in Ŵ). With eq. 48 alone and a threshold
    as low as 0.05 rad/s, z2 slides along the gate's switching surface and the two integrators part
    by O(1e-2) at any dt, so that case is not a test of the law."""
    ref = PaperReference()
    q0, qd0 = ref(0.0)[0] + torch.tensor([0.2, 0.1], dtype=D), torch.zeros(2, dtype=D)
    gaps, old = _stepped_vs_continuous(arm, lambda: _bounded(arm, bar, adaptation, freeze_above), q0, qd0,
                                       make_old=lambda: _bounded(arm, bar, adaptation, freeze_above=None))
    (dq1, dW1, _), (dq2, dW2, _) = gaps
    assert dq2 < 1e-3 and dW2 < W_tol, gaps
    assert 1.6 < dq1 / dq2 < 2.4, gaps
    assert old[0] > 10 * dq2 and old[1] > W_factor * dW2, (gaps, old)


# ------------------------------------------------------------------------ the virtual control


def test_bounded_law_is_the_saturated_virtual_control(arm, bar):
    """The bounded controller's α, α̇, z2 are eq. 35's with T saturated, bit for bit, and eq. 46's where |T| < t."""
    g = torch.Generator().manual_seed(4)
    q_r = 0.3 * torch.randn(64, 2, generator=g, dtype=D)
    q = q_r + 0.4 * (torch.rand(64, 2, generator=g, dtype=D) * 2 - 1)
    qd, qd_r, qdd_r = (torch.randn(64, 2, generator=g, dtype=D) for _ in range(3))
    f = torch.zeros(64, 2, dtype=D)
    bounded = BoundedABLFController(arm, bar, 20.0, 3.0, t_max=1.0)
    v = virtual_control(q, qd, q_r, qd_r, qdd_r, bounded.k_i, *bar.bounds(), bar.p, bar.time_varying)
    _, d = bounded(q, qd, q_r, qd_r, qdd_r, f)
    sat = v.T.abs() >= 1.0
    assert bool(sat.any()) and bool((~sat).any())
    assert torch.equal(d.alpha, qd_r - v.T.clamp(-1.0, 1.0))
    assert torch.equal(d.alpha_dot, torch.where(sat, qdd_r, v.alpha_dot))
    assert torch.equal(d.z2, qd - d.alpha)
    _, d46 = ABLFController(arm, bar, 20.0, 3.0)(q, qd, q_r, qd_r, qdd_r, f)
    assert torch.equal(d46.alpha, v.alpha) and torch.equal(d46.z2, v.z2) and torch.equal(d46.alpha_dot, v.alpha_dot)
    assert torch.equal(d.alpha[~sat], d46.alpha[~sat])
