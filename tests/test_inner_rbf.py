"""GaussianRBF / RBFCompensator against direct numpy formulas, the e-modification law and the
Lyapunov cancellation of eqs 48–50; checkpoints and input composition."""

import numpy as np
import pytest
import math

import torch

from torch_hri.inner import GaussianRBF, RBFCompensator, corner_centres, grid_centres

D = torch.float64


def test_centre_layouts():
    c = corner_centres(8)
    assert c.shape == (256, 8)
    assert set(np.unique(c.numpy()).tolist()) == {-1.0, 1.0}
    assert len({tuple(r) for r in c.tolist()}) == 256
    g = grid_centres(2, 3)
    assert g.shape == (9, 2) and set(np.unique(g.numpy()).tolist()) == {-1.0, 0.0, 1.0}
    with pytest.raises(ValueError, match="too many"):
        grid_centres(8, 5)


def test_gaussian_matches_direct_formula():
    rng = np.random.default_rng(0)
    off = rng.normal(size=(2, 3))
    sc = rng.uniform(0.3, 2.0, size=(2, 3))
    var = np.array([0.5, 1.3])
    C = rng.normal(size=(7, 3))
    rbf = GaussianRBF(3, groups=2, centres=torch.tensor(C), variance=torch.tensor(var), offset=torch.tensor(off),
                      scale=torch.tensor(sc))
    Z = rng.normal(size=(5, 2, 3)) * 2
    S = rbf(torch.tensor(Z)).numpy()
    ref = np.empty((5, 2, 7))
    for b in range(5):
        for g in range(2):
            u = (Z[b, g] - off[g]) / sc[g]
            for j in range(7):
                ref[b, g, j] = np.exp(-np.sum((u - C[j]) ** 2) / (2 * var[g]))
    np.testing.assert_allclose(S, ref, rtol=1e-12, atol=1e-300)


def test_paper_layout_is_inert_at_the_box_centre():
    # docs/paper_notes.md §2.6: at the centre of [−1, 1]^8 every corner is at squared distance 8 → S_j = e^{−8}
    rbf = GaussianRBF(8, centres="corners", variance=0.5)
    S = rbf(torch.zeros(1, 1, 8, dtype=D))
    torch.testing.assert_close(S, torch.full((1, 1, 256), np.exp(-8.0), dtype=D))


def _comp(layout, **kw):
    kw.setdefault("centres", "grid")
    kw.setdefault("grid_points", 3)
    return RBFCompensator(2, layout=layout, inputs="state", gamma=[100.0, 50.0], sigma=[0.2, 0.1], **kw)


def test_single_layout_input_order_and_output():
    comp = RBFCompensator(2, layout="single", inputs="paper", centres="corners")
    sig = {n: torch.randn(3, 2, dtype=D) for n in ("q", "qd", "alpha", "alpha_dot")}
    Z = comp.build_input(sig)
    assert Z.shape == (3, 1, 8)
    torch.testing.assert_close(Z[:, 0], torch.cat([sig["q"], sig["qd"], sig["alpha"], sig["alpha_dot"]], -1))
    W = torch.randn(256, 2, dtype=D)  # the paper's Ŵ ∈ R^{l×n}; stored transposed (G, k, l)
    comp.W = W.t().reshape(1, 2, 256)
    out, S = comp(sig)
    torch.testing.assert_close(out, S[:, 0] @ W)


def test_per_joint_layout_uses_own_signals():
    comp = RBFCompensator(2, layout="per_joint", inputs="reference", centres="grid", grid_points=2)
    sig = {n: torch.randn(4, 2, dtype=D) for n in ("q_r", "qd_r", "qdd_r")}
    Z = comp.build_input(sig)
    assert Z.shape == (4, 2, 3)
    torch.testing.assert_close(Z[:, 1], torch.stack([sig["q_r"][:, 1], sig["qd_r"][:, 1], sig["qdd_r"][:, 1]], -1))
    comp.W = torch.randn(comp.W.shape, dtype=D)
    out, S = comp(sig)
    for i in range(2):
        torch.testing.assert_close(out[:, i], S[:, i] @ comp.W[i, 0, :])


@pytest.mark.parametrize("layout", ["single", "per_joint"])
@pytest.mark.parametrize("leakage", ["e", "sigma"])
def test_adaptive_law_matches_explicit_formula(layout, leakage):
    comp = _comp(layout, leakage=leakage)
    comp.W = torch.randn((3,) + tuple(comp.W.shape), dtype=D)  # per-robot weights
    sig = {"q": torch.randn(3, 2, dtype=D), "qd": torch.randn(3, 2, dtype=D)}
    _, S = comp(sig)
    z2 = torch.randn(3, 2, dtype=D)
    W0 = comp.W.clone()
    comp.step(S, z2, 1e-3)
    gam, sig_ = [100.0, 50.0], [0.2, 0.1]
    for b in range(3):
        for i in range(2):
            g = 0 if layout == "single" else i
            kk = i if layout == "single" else 0
            Wi = W0[b, g, kk, :].numpy()
            Si = S[b, g].numpy()
            leak = sig_[i] * (abs(z2[b, i].item()) if leakage == "e" else 1.0) * Wi
            want = Wi + 1e-3 * gam[i] * (Si * z2[b, i].item() - leak)
            np.testing.assert_allclose(comp.W[b, g, kk, :].numpy(), want, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("layout", ["single", "per_joint"])
def test_lyapunov_nn_terms_cancel_without_leakage(layout):
    """z2ᵀ(W*ᵀS − ŴᵀS) + Σ_i W̃_iᵀ Γ_i⁻¹ Ŵ̇_i = 0 for σ = 0 (docs/paper_notes.md §2.5, eqs 49–51)."""
    comp = RBFCompensator(2, layout=layout, inputs="state", centres="grid", grid_points=3, gamma=[100.0, 7.0],
                          sigma=0.0)
    B = 6
    comp.W = torch.randn((B,) + tuple(comp.W.shape), dtype=D)
    Wstar = torch.randn_like(comp.W)
    sig = {"q": torch.randn(B, 2, dtype=D), "qd": torch.randn(B, 2, dtype=D)}
    out_hat, S = comp(sig)
    out_star = comp.output(S, Wstar)
    z2 = torch.randn(B, 2, dtype=D)
    Wdot = comp.rate(S, z2).W
    gam = torch.tensor([100.0, 7.0], dtype=D).reshape(comp.gamma.shape)
    term_w = ((comp.W - Wstar) * Wdot / gam).sum((-3, -2, -1))
    term_z = (z2 * (out_star - out_hat)).sum(-1)
    torch.testing.assert_close(term_w + term_z, torch.zeros(B, dtype=D), rtol=0, atol=1e-10)
    assert float(term_z.abs().max()) > 1e-2
    # a flipped sign in the law breaks the cancellation
    assert float((term_z - term_w).abs().max()) > 1e-2


def test_frozen_and_reset():
    comp = _comp("per_joint", adapt=False)
    comp.W = torch.ones(comp.W.shape, dtype=D)
    sig = {"q": torch.randn(2, 2, dtype=D), "qd": torch.randn(2, 2, dtype=D)}
    _, S = comp(sig)
    comp.step(S, torch.randn(2, 2, dtype=D), 1e-3)
    assert bool((comp.W == 1).all())
    comp.reset((5,))
    assert comp.W.shape == (5, 2, 1, 9) and float(comp.W.abs().max()) == 0.0


def test_state_dict_roundtrip_and_mismatch_errors(tmp_path):
    comp = _comp("per_joint", scale=0.6, variance=0.25)
    comp.W = torch.randn((4,) + tuple(comp.W.shape), dtype=D)
    path = tmp_path / "c.pt"
    torch.save(comp.state_dict(), path)
    sd = torch.load(path)
    other = _comp("per_joint", scale=0.6, variance=0.25)
    other.load_state_dict(sd)
    torch.testing.assert_close(other.W, comp.W)
    with pytest.raises(ValueError, match="input scale"):
        _comp("per_joint", scale=0.7, variance=0.25).load_state_dict(sd)
    with pytest.raises(ValueError, match="variance"):
        _comp("per_joint", scale=0.6, variance=0.5).load_state_dict(sd)
    with pytest.raises(ValueError, match="num_nodes"):
        _comp("per_joint", scale=0.6, variance=0.25, grid_points=4).load_state_dict(sd)
    with pytest.raises(ValueError, match="layout"):
        _comp("single", scale=0.6, variance=0.25).load_state_dict(sd)
    with pytest.raises(ValueError, match="n_dof"):
        RBFCompensator(3, layout="per_joint", inputs="state", centres="grid", grid_points=3, scale=0.6,
                       variance=0.25).load_state_dict(sd)
    # a failed load leaves the network untouched
    fresh = _comp("per_joint", scale=0.7, variance=0.25)
    try:
        fresh.load_state_dict(sd)
    except ValueError:
        pass
    assert float(fresh.W.abs().max()) == 0.0


def test_bad_arguments():
    with pytest.raises(ValueError, match="layout"):
        RBFCompensator(2, layout="tree")
    with pytest.raises(ValueError, match="inputs"):
        RBFCompensator(2, inputs="everything")
    with pytest.raises(ValueError, match="leakage"):
        RBFCompensator(2, leakage="x")
    with pytest.raises(ValueError, match="gamma"):
        RBFCompensator(2, gamma=[1.0, -1.0])
    with pytest.raises(ValueError, match="scale"):
        GaussianRBF(2, scale=[1.0, 0.0])
    with pytest.raises(ValueError, match="centres"):
        GaussianRBF(2, centres=torch.zeros(3, 4))


def test_width_and_normalisation_are_differentiable():
    comp = _comp("per_joint")
    comp.W = torch.randn(comp.W.shape, dtype=D)
    for p in (comp.rbf.log_variance, comp.rbf.log_scale, comp.rbf.offset):
        p.requires_grad_(True)
    sig = {"q": torch.randn(3, 2, dtype=D), "qd": torch.randn(3, 2, dtype=D)}

    out = comp(sig)[0].sum()
    out.backward()
    g_lv = comp.rbf.log_variance.grad.clone()
    h = 1e-6
    base = comp.rbf.log_variance.detach().clone()
    for gi in range(2):
        e = torch.zeros_like(base)
        e[gi] = h
        with torch.no_grad():
            comp.rbf.log_variance.copy_(base + e)
            up = comp(sig)[0].sum()
            comp.rbf.log_variance.copy_(base - e)
            dn = comp(sig)[0].sum()
            comp.rbf.log_variance.copy_(base)
        assert abs(float((up - dn) / (2 * h)) - float(g_lv[gi])) < 1e-6 * max(1.0, abs(float(g_lv[gi])))


def test_step_rejects_nan_inputs_and_bad_dt_without_touching_the_weights():
    c = RBFCompensator(2, layout="per_joint", gamma=10.0)
    c.reset([3])
    sig = {k: 0.1 * torch.ones(3, 2, dtype=torch.float64) for k in c.signal_names}
    _, S = c(sig)
    c.step(S, 0.1 * torch.ones(3, 2, dtype=torch.float64), 1e-3)
    W0 = c.W.clone()
    nan = torch.tensor([[float("nan"), 0.0]] * 3, dtype=torch.float64)
    ok = 0.1 * torch.ones(3, 2, dtype=torch.float64)
    for z2, dt, err, msg in ((nan, 1e-3, ValueError, "z2: contains NaN"), (ok, -1e-3, ValueError, "dt: must be"),
                             (ok, float("nan"), ValueError, "dt: must be"), (ok, 0.0, ValueError, "dt: must be"),
                             (ok, "1e-3", TypeError, "dt: expected a number")):
        with pytest.raises(err, match=msg):
            c.step(S, z2, dt)
    with pytest.raises(ValueError, match="S: contains NaN"):
        c.step(torch.full_like(S, float("inf")), ok, 1e-3)
    big = RBFCompensator(2, layout="per_joint", gamma=1e308)
    big.reset((3,))
    with pytest.raises(ValueError, match="non-finite"):
        big.step(S, 1e10 * ok, 1.0)
    assert bool(torch.isfinite(big.W).all())
    assert torch.equal(c.W, W0)


def test_controller_with_nan_weights_raises_instead_of_nan_torque():
    from torch_hri.inner import ABLFController, AsymmetricBarrier
    from torch_hri.robots.two_link import TwoLinkArm

    arm = TwoLinkArm()
    comp = RBFCompensator(2, layout="per_joint")
    ctrl = ABLFController(arm, AsymmetricBarrier(k_a=1.0, k_b=1.2, n_dof=2), compensator=comp)
    comp.W = torch.full_like(comp.W, float("nan"))
    z = torch.zeros(1, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="network weights are not finite"):
        ctrl(z, z, z, z, z, z)


def test_one_robots_data_never_updates_another_robots_weights():
    """Batch shapes of the update and of the per-robot weights must agree: batch-1 data against
    batch-4 weights, or batched data against unbatched weights (which used to grow them silently),
    is a ValueError naming both shapes, and the weights are untouched."""
    c = RBFCompensator(2, layout="per_joint", gamma=10.0)
    c.reset([4])
    sig = {k: 0.1 * torch.ones(1, 2, dtype=torch.float64) for k in c.signal_names}
    _, S = c(sig)
    W0 = c.W.clone()
    with pytest.raises(ValueError, match=r"batch shapes \(1,\), \(1,\) do not match the weights' batch shape \(4,\)"):
        c.step(S, 0.1 * torch.ones(1, 2, dtype=torch.float64), 1e-3)
    assert torch.equal(c.W, W0)
    c.reset()
    with pytest.raises(ValueError, match=r"call reset\(\[1\]\)"):
        c.step(S, 0.1 * torch.ones(1, 2, dtype=torch.float64), 1e-3)
    assert c.W.shape == (2, 1, c.num_nodes) or c.W.dim() == 3


def test_scaled_low_frequency_network_is_the_output_times_r():
    """Γ_i ← r_i Γ_i, σ_i = σ / r_i, κ_i = κ / r_i (make_compensator's torque scaling) is the same network with its
    weights, hence its output, multiplied by r_i: Ŵ' = r Ŵ under any S, z2 sequence (e-modification and the
    low-frequency term are both linear in Ŵ with these factors)."""
    from torch_hri.inner.rbf import RBFCompensator

    n = 3
    r = torch.tensor([1.0, 0.3, 0.02], dtype=torch.float64)
    kw = dict(layout="per_joint", centres="corners", variance=1.5, leakage="e", adaptation="low_frequency",
              lf_bandwidth=20.0)
    base = RBFCompensator(n, gamma=500.0, sigma=0.02, lf_gain=0.1, **kw)
    scaled = RBFCompensator(n, gamma=(500.0 * r).tolist(), sigma=(0.02 / r).tolist(), lf_gain=(0.1 / r).tolist(), **kw)
    g = torch.Generator().manual_seed(3)
    for _ in range(200):
        Z = {k: torch.randn(n, generator=g, dtype=torch.float64) for k in ("q", "qd", "alpha", "alpha_dot")}
        _, S = base(Z)
        z2 = 0.05 * torch.randn(n, generator=g, dtype=torch.float64)
        base.step(S, z2, 1e-3)
        scaled.step(S, z2, 1e-3)
    torch.testing.assert_close(scaled.W, base.W * r.reshape(n, 1, 1), rtol=1e-10, atol=1e-15)
    torch.testing.assert_close(scaled.W_f, base.W_f * r.reshape(n, 1, 1), rtol=1e-10, atol=1e-15)
    out_b, _ = base(Z)
    out_s, _ = scaled(Z)
    torch.testing.assert_close(out_s, out_b * r, rtol=1e-10, atol=1e-15)
    assert float(base.W.abs().max()) > 1e-3  # the weights moved: the comparison is not between zeros
    # a per-joint kappa equal on every joint is the scalar law, to round-off
    same = RBFCompensator(n, gamma=500.0, sigma=0.02, lf_gain=[0.1, 0.1, 0.1], **kw)
    W = torch.randn(n, 1, 16, generator=g, dtype=torch.float64)
    Wf = torch.randn(n, 1, 16, generator=g, dtype=torch.float64)
    a, b = base.rate(S, z2, W, Wf), same.rate(S, z2, W, Wf)
    torch.testing.assert_close(a.W, b.W, rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="lf_gain"):
        RBFCompensator(n, lf_gain=[0.1, -1.0, 0.1], **kw)


def test_network_z2_gain_is_the_sup_of_the_basis_energy_over_kappa():
    """network_z2_gain = sup‖S‖² / κ: no input gives a larger ‖S‖² (random search, inputs beyond [−1, 1]
    included), and a local search from the best sample reaches it to 1e-6."""
    from torch_hri.experiments.arm_tracking import NNConfig
    from torch_hri.inner.builtin_controllers import network_z2_gain

    for centres in ("corners", "grid"):
        cfg = NNConfig(adaptation="low_frequency", lf_gain=0.1, variance=1.5, centres=centres, grid_points=3)
        gain = network_z2_gain(cfg, 7)
        rbf = GaussianRBF(4, 1, centres, 3, 1.5, 0.0, 1.0, torch.float64)
        u = 4.0 * (torch.rand(20000, 1, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64) - 0.5)
        s2 = (rbf(u) ** 2).sum(-1)[:, 0]
        assert float(s2.max()) / 0.1 <= gain * (1 + 1e-9)
        x = u[int(torch.argmax(s2))].clone().requires_grad_(True)
        opt = torch.optim.LBFGS([x], max_iter=200, tolerance_grad=1e-14, tolerance_change=1e-16)

        def closure():
            opt.zero_grad()
            loss = -(rbf(x) ** 2).sum()
            loss.backward()
            return loss
        opt.step(closure)
        assert float((rbf(x) ** 2).sum()) / 0.1 == pytest.approx(gain, rel=1e-6)
