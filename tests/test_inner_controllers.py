"""ABLF, oracle, PD and adaptive-NN laws against finite differences and Lyapunov identities."""

import math

import pytest
import torch

from torch_hri.inner import (
    ABLFController,
    AdaptiveNNController,
    AsymmetricBarrier,
    ModelBasedABLF,
    PDController,
    RBFCompensator,
)
from torch_hri.inner.controllers import _pinv_terms, virtual_control
from torch_hri.robots.two_link import TwoLinkArm

D = torch.float64


@pytest.fixture(scope="module")
def arm():
    return TwoLinkArm()


@pytest.fixture(scope="module")
def bar():
    return AsymmetricBarrier([1.0, 0.8], [1.2, 0.9])


def _state(B=16, seed=0, zmax=0.7):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: (torch.rand(*s, generator=g, dtype=D) * 2 - 1)  # noqa: E731
    q_r = r(B, 2) * 0.5
    q = q_r + r(B, 2) * zmax
    return q, r(B, 2), q_r, r(B, 2), r(B, 2), r(B, 2) * 2


def _vc(barrier, k, q, qd, q_r, qd_r, qdd_r):
    """virtual_control with the bounds, their motion and p of ``barrier``."""
    ka, kb = barrier.bounds(q_r)
    return virtual_control(q, qd, q_r, qd_r, qdd_r, k, ka, kb, barrier.p, barrier.time_varying)


def _traj(t):
    """A smooth joint path and reference with exact derivatives (independent of the controller)."""
    q = torch.stack((0.3 * torch.sin(1.3 * t) + 0.1, 0.2 * torch.cos(0.7 * t) - 0.2), -1)
    qd = torch.stack((0.39 * torch.cos(1.3 * t), -0.14 * torch.sin(0.7 * t)), -1)
    q_r = torch.stack((0.5 * torch.cos(t), 0.5 * torch.sin(t)), -1)
    qd_r = torch.stack((-0.5 * torch.sin(t), 0.5 * torch.cos(t)), -1)
    return q, qd, q_r, qd_r, -q_r


@pytest.mark.parametrize("time_varying", [False, True])
def test_alpha_dot_matches_finite_difference(bar, time_varying):
    b = AsymmetricBarrier([1.0, 0.8], [1.2, 0.9], lower=[-1.5, -1.2], upper=[1.6, 1.4]) if time_varying else bar
    k = torch.tensor([50.0, 20.0], dtype=D)
    t = torch.linspace(0.1, 3.0, 7, dtype=D)
    h = 1e-6
    alpha = lambda tt: _vc(b, k, *_traj(tt)).alpha  # noqa: E731
    fd = (alpha(t + h) - alpha(t - h)) / (2 * h)
    ad = _vc(b, k, *_traj(t)).alpha_dot
    torch.testing.assert_close(ad, fd, rtol=1e-6, atol=1e-6)
    assert float(ad.abs().max()) > 1.0  # T' contributes, not only q̈_r


@pytest.mark.parametrize("moving", [None, (True, False)])
def test_held_gain_alpha_dot_matches_finite_difference(moving):
    """hold = k_a,0 k_b,0: α̇ (with the held gain's own motion) against central differences of α along a path,
    also with one joint on constant bounds (a continuous joint's barrier)."""
    const = None if moving is None else [not m for m in moving]
    b = AsymmetricBarrier([1.0, 0.8], [1.2, 0.9], lower=[-1.5, -1.2], upper=[1.6, 1.4], constant=const)
    k = torch.tensor([50.0, 20.0], dtype=D)
    q0 = torch.tensor([0.9, -0.4], dtype=D)
    a0, b0 = b.bounds(q0)
    hold = a0 * b0

    def vc(tt):
        q, qd, q_r, qd_r, qdd_r = _traj(tt)
        ka, kb = b.bounds(q_r)
        return virtual_control(q, qd, q_r, qd_r, qdd_r, k, ka, kb, b.p, b.time_varying, b.moving, hold)

    t = torch.linspace(0.1, 3.0, 7, dtype=D)
    h = 1e-6
    fd = (vc(t + h).alpha - vc(t - h).alpha) / (2 * h)
    torch.testing.assert_close(vc(t).alpha_dot, fd, rtol=1e-6, atol=1e-6)
    # the held gain's motion matters: dropping it (the plain eq. 39 Ṫ with the scheduled k) misses the difference
    q, qd, q_r, qd_r, qdd_r = _traj(t)
    ka, kb = b.bounds(q_r)
    plain = virtual_control(q, qd, q_r, qd_r, qdd_r, k * hold / (ka * kb), ka, kb, b.p, b.time_varying, b.moving)
    assert float((plain.alpha_dot - fd).abs().max()) > 1e-3


def test_held_gain_keeps_the_linear_gain_along_the_reference():
    """∂T/∂z1 at z1 = 0 is k_i k_a,0 k_b,0 wherever q_r is (central differences in z1), while eq. 35 as printed
    gives k_i k_a(q_r) k_b(q_r); at q0 itself the two laws are the same."""
    b = AsymmetricBarrier([1.0, 0.8], [1.2, 0.9], lower=[-1.5, -1.2], upper=[1.6, 1.4])
    k = torch.tensor([50.0, 20.0], dtype=D)
    q0 = torch.tensor([0.0, 0.1], dtype=D)
    a0, b0 = b.bounds(q0)
    q_r = torch.tensor([[0.0, 0.1], [1.4, -1.0], [-1.3, 1.2]], dtype=D)
    ka, kb = b.bounds(q_r)
    z = torch.zeros_like(q_r)
    h = 1e-7
    T = lambda z1, hold: virtual_control(q_r + z1, z, q_r, z, z, k, ka, kb, b.p, True, None, hold).T  # noqa: E731
    slope_held = (T(z + h, a0 * b0) - T(z - h, a0 * b0)) / (2 * h)
    slope_paper = (T(z + h, None) - T(z - h, None)) / (2 * h)
    torch.testing.assert_close(slope_held, (k * a0 * b0).expand(3, 2), rtol=1e-7, atol=0)
    torch.testing.assert_close(slope_paper, k * ka * kb, rtol=1e-7, atol=0)
    assert float((slope_paper[1:] / slope_held[1:]).min()) < 0.35  # near a limit eq. 35 loses most of it
    torch.testing.assert_close(slope_held[0], slope_paper[0], rtol=1e-12, atol=0)
    # inside the bounds T keeps the sign of z1 and vanishes on them (the barrier argument needs only k > 0)
    for z1 in (0.5 * kb, -0.5 * ka):
        assert bool((T(z1, a0 * b0) * z1 > 0).all())
    torch.testing.assert_close(T(kb, a0 * b0), torch.zeros_like(kb), atol=1e-12, rtol=0)


def test_held_gain_controller(arm):
    """ABLFController(gain_hold=k_a,0 k_b,0 at q0): the law of virtual_control's hold, the same as k_i constant at
    q_r = q0, different elsewhere; a product that is not > 0 per joint is refused naming the argument."""
    b = AsymmetricBarrier([1.0, 0.8], [1.2, 0.9], lower=[-1.5, -1.2], upper=[1.6, 1.4])
    q0 = torch.tensor([0.2, -0.3], dtype=D)
    ka0, kb0 = b.bounds(q0)
    held = ABLFController(arm, b, k_i=[30.0, 12.0], K2=[3.0, 2.0], gain_hold=ka0 * kb0)
    paper = ABLFController(arm, b, k_i=[30.0, 12.0], K2=[3.0, 2.0])
    g = torch.Generator().manual_seed(3)
    q, qd, f = torch.randn(4, 2, generator=g, dtype=D) * 0.05, torch.randn(4, 2, generator=g, dtype=D), torch.zeros(4, 2, dtype=D)
    z = torch.zeros(4, 2, dtype=D)
    t_same, _ = held(q0 + q, qd, q0.expand(4, 2), z, z, f)
    t_paper, _ = paper(q0 + q, qd, q0.expand(4, 2), z, z, f)
    torch.testing.assert_close(t_same, t_paper, rtol=1e-12, atol=1e-12)
    q_r = torch.tensor([1.3, 1.1], dtype=D).expand(4, 2)
    t_held, _ = held(q_r + q, qd, q_r, z, z, f)
    t_pap2, _ = paper(q_r + q, qd, q_r, z, z, f)
    assert float((t_held - t_pap2).abs().max()) > 1e-3
    for bad in (torch.tensor([0.5, -0.1], dtype=D), torch.tensor([1.0], dtype=D), torch.tensor([1.0, float("nan")], dtype=D)):
        with pytest.raises(ValueError, match="gain_hold"):
            ABLFController(arm, b, gain_hold=bad)


def test_held_gain_survives_state_dicts_and_scripting(arm):
    """gain_hold is how the controller was built, not learned state: a state dict carries no hold (an old one,
    without the key, loads strictly), loading one never switches a hold on or off, and the scripted controller
    gives the eager torque."""
    b = AsymmetricBarrier([1.0, 0.8], [1.2, 0.9], lower=[-1.5, -1.2], upper=[1.6, 1.4])
    ka0, kb0 = b.bounds(torch.tensor([0.2, -0.3], dtype=D))
    held = ABLFController(arm, b, k_i=[30.0, 12.0], K2=[3.0, 2.0], gain_hold=ka0 * kb0)
    plain = ABLFController(arm, b, k_i=[30.0, 12.0], K2=[3.0, 2.0])
    assert "gain_hold" not in held.state_dict() and "gain_hold" not in plain.state_dict()
    q_r = torch.tensor([[1.3, 1.1], [-1.2, 0.4]], dtype=D)
    q, qd, z = q_r + 0.01, torch.full_like(q_r, 0.2), torch.zeros_like(q_r)
    before, _ = held(q, qd, q_r, z, z, z)
    held.load_state_dict(plain.state_dict(), strict=True)
    after, _ = held(q, qd, q_r, z, z, z)
    torch.testing.assert_close(after, before, rtol=0, atol=0)
    torch.testing.assert_close(held.gain_hold, ka0 * kb0, rtol=0, atol=0)
    scripted = torch.jit.script(held)
    torch.testing.assert_close(scripted(q, qd, q_r, z, z, z)[0], before, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(torch.jit.script(plain)(q, qd, q_r, z, z, z)[0], plain(q, qd, q_r, z, z, z)[0],
                               rtol=1e-12, atol=1e-12)


def test_T_prime_and_V1_gradient(bar):
    k = torch.tensor([50.0, 20.0], dtype=D)
    z = torch.tensor([[-0.9, 0.5], [0.3, -0.7], [1.1, 0.85], [-0.2, -0.01]], dtype=D)
    zero = torch.zeros_like(z)
    ka, kb = bar.bounds()
    T = lambda zz: k * (ka + zz) * (kb - zz) * zz  # noqa: E731  eq. 36 written out independently
    h = 1e-6
    Tp = (T(z + h) - T(z - h)) / (2 * h)
    # α̇ with q̈_r = 0 and q̇ − q̇_r = 1 is −T'(z1)
    out = _vc(bar, k, z, torch.ones_like(z), zero, zero, zero)
    torch.testing.assert_close(-out.alpha_dot, Tp, rtol=1e-7, atol=1e-6)
    torch.testing.assert_close(out.T_dot, Tp, rtol=1e-7, atol=1e-6)
    torch.testing.assert_close(out.T, T(z), rtol=1e-14, atol=0.0)
    # c = ∂V1/∂z1 (eq. 41) against finite differences of V1 (eq. 39)
    for j in range(2):
        e = torch.zeros(2, dtype=D)
        e[j] = h
        fd = (bar.value(z + e) - bar.value(z - e)) / (2 * h)
        torch.testing.assert_close(bar.grad(z)[:, j], fd, rtol=1e-6, atol=1e-7)
        torch.testing.assert_close(out.c[:, j], fd, rtol=1e-6, atol=1e-7)


def test_barrier_value_margin_and_check(bar):
    z = torch.tensor([[-0.5, 0.45]], dtype=D)
    v = bar.value(z)
    ref = 0.5 * math.log(1.0 / (1.0 - 0.25)) + 0.5 * math.log(0.81 / (0.81 - 0.2025))
    assert abs(float(v) - ref) < 1e-12
    assert abs(float(bar.margin(z)) - 0.45) < 1e-12
    assert math.isinf(float(bar.value(torch.tensor([[1.3, 0.0]], dtype=D))))
    with pytest.raises(ValueError, match=r"joint 1 .*upper bound k_b = 0.9"):
        bar.check_inside(torch.tensor([[0.0, 0.95]], dtype=D))
    with pytest.raises(ValueError, match=r"joint 0 .*lower bound -k_a = -1"):
        bar.check_inside(torch.tensor([[-1.0, 0.0]], dtype=D))
    with pytest.raises(ValueError, match="k_a"):
        AsymmetricBarrier([-1.0, 1.0], [1.2, 1.2])


def test_oracle_lyapunov_identity(arm, bar):
    """With eq. 44 and the exact pseudo-inverse, V̇2 = −Σ c_i T_i − z2ᵀ K2 z2 (docs/paper_notes.md §2.8)."""
    q, qd, q_r, qd_r, qdd_r, f = _state(32, seed=1)
    K2 = torch.tensor([3.0, 5.0], dtype=D)
    k = torch.tensor([50.0, 20.0], dtype=D)
    ctrl = ModelBasedABLF(arm, bar, k, K2, pinv="exact")
    tau, d = ctrl(q, qd, q_r, qd_r, qdd_r, f)
    z1, z2, alpha_dot = d.z1, d.z2, d.alpha_dot
    qdd = arm.forward_dynamics(q, qd, tau, f)
    c = bar.grad(z1)
    ka, kb = bar.bounds()
    T = k * (ka + z1) * (kb - z1) * z1
    M = arm.mass_matrix(q)
    # V2 = V1 + ½ z2ᵀ M z2, differentiated along the true closed loop, Ṁ by finite differences
    h = 1e-6
    Mdot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
    z2dot = qdd - alpha_dot
    V2dot = (c * (qd - qd_r)).sum(-1) + (z2 * (M @ z2dot.unsqueeze(-1)).squeeze(-1)).sum(-1) \
        + 0.5 * (z2 * (Mdot @ z2.unsqueeze(-1)).squeeze(-1)).sum(-1)
    want = -(c * T).sum(-1) - (K2 * z2 * z2).sum(-1)
    torch.testing.assert_close(V2dot, want, rtol=1e-6, atol=1e-6)
    assert bool((want < 0).all())


def test_oracle_drives_error_to_zero_vertical_plane(arm):
    from torch_hri.sim.rollout import PaperForce, PaperReference, rollout

    bar = AsymmetricBarrier([1.0, 1.0], [1.2, 1.2])
    ctrl = ModelBasedABLF(arm, bar, 50.0, 3.0)
    r = rollout(arm, ctrl, PaperReference(), PaperForce(), torch.tensor([0.4, -0.1], dtype=D), torch.zeros(2, dtype=D),
                1e-3, 3.0)
    assert float(r.z1[0].abs().max()) > 0.19
    assert float(r.z1[-500:].abs().max()) < 1e-5  # ZOH residual; the ABLF without model: ~4e-2


def test_damped_pinv_bounded_and_matches_mp():
    eps = 1e-3
    n = torch.logspace(-8, 2, 200, dtype=D)
    z2 = torch.stack((n, 0.5 * n), -1)
    c = torch.zeros_like(z2)
    s = torch.ones(200, 1, dtype=D)
    P = -_pinv_terms("damped", eps, z2, c, s)  # = (z2ᵀ)⁺ · 1
    assert float(P.norm(dim=-1).max()) <= 1 / (2 * eps) * (1 + 1e-12)
    mp = z2 / (z2 * z2).sum(-1, keepdim=True)
    big = n > 1.0
    torch.testing.assert_close(P[big], mp[big], rtol=1e-5, atol=0)
    exact = -_pinv_terms("exact", eps, z2, c, s)
    torch.testing.assert_close(exact[n > 1e-2], mp[n > 1e-2], rtol=1e-12, atol=0)
    assert float(exact[n < 1e-4].abs().max()) == 0.0


@pytest.mark.parametrize("pinv", ["damped", "exact", "substitute"])
def test_pinv_variants_where_z2_crosses_zero(arm, bar, pinv):
    """z2 passes through 0 while z1 ≠ 0: torques stay finite; damped/substitute stay bounded."""
    ctrl = ABLFController(arm, bar, 50.0, 3.0, pinv=pinv)
    q_r = torch.zeros(101, 2, dtype=D)
    z1 = torch.full((101, 2), 0.3, dtype=D)
    qd_r = torch.zeros_like(q_r)
    ka, kb = bar.bounds()
    T = 50.0 * (ka + z1) * (kb - z1) * z1
    lam = torch.linspace(-1e-2, 1e-2, 101, dtype=D).unsqueeze(-1)
    qd = -T + lam * torch.tensor([1.0, -2.0], dtype=D)  # z2 = q̇ − α = q̇ + T crosses 0 at lam = 0
    tau, d = ctrl(z1, qd, q_r, qd_r, torch.zeros_like(q_r), torch.zeros(101, 2, dtype=D))
    assert float(d.z2[50].abs().max()) < 1e-12
    assert bool(torch.isfinite(tau).all())
    c = bar.grad(z1)
    s = (50.0 * z1 * z1 / (torch.where(z1 > 0, kb, ka) ** 2 - z1 * z1)).sum(-1)
    bound = (s + c.norm(dim=-1) * d.z2.norm(dim=-1)) / (2 * 1e-3) + 3.0 * d.z2.abs().amax(-1) + 1.0
    if pinv == "damped":
        assert bool((tau.abs().amax(-1) <= bound * 1.001).all())
    if pinv == "substitute":
        # cross term replaced by c: continuous in z2 apart from the s-term
        assert float((tau[49] - tau[51]).abs().max()) < float(s[0]) / (2 * 1e-3) * 2 + 1e-6


def test_nn_terms_enter_with_minus_sign_and_jtf_cancelled(arm, bar):
    q, qd, q_r, qd_r, qdd_r, f = _state(8, seed=2)
    comp = RBFCompensator(2, layout="per_joint", inputs="state", centres="grid", grid_points=3, scale=0.6)
    comp.W = torch.randn(comp.W.shape, dtype=D)
    with_nn = ABLFController(arm, bar, 50.0, 3.0, compensator=comp)
    without = ABLFController(arm, bar, 50.0, 3.0)
    t1, d1 = with_nn(q, qd, q_r, qd_r, qdd_r, f)
    t0, _ = without(q, qd, q_r, qd_r, qdd_r, f)
    torch.testing.assert_close(t1, t0 - d1.nn_out)
    assert float(d1.nn_out.abs().max()) > 1e-3
    t_f, _ = without(q, qd, q_r, qd_r, qdd_r, torch.zeros_like(f))
    jtf = (arm.jacobian(q).transpose(-1, -2) @ f.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(t0, t_f - jtf)


def test_pd_and_adaptive_nn_laws(arm, bar):
    q, qd, q_r, qd_r, qdd_r, f = _state(8, seed=3)
    pd = PDController(arm)
    tau, _ = pd(q, qd, q_r, qd_r, qdd_r, f)
    torch.testing.assert_close(tau, -torch.tensor([50.0, 30.0], dtype=D) * (q - q_r) - torch.tensor([30.0, 3.0], dtype=D) * (qd - qd_r))
    an = AdaptiveNNController(arm, None, 10.0, 2.0)
    tau, d = an(q, qd, q_r, qd_r, qdd_r, f)
    z1 = q - q_r
    z2 = qd - (qd_r - 10.0 * z1)
    jtf = (arm.jacobian(q).transpose(-1, -2) @ f.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(tau, -z1 - 2.0 * z2 - jtf)


def test_batched_equals_rowwise_and_float32(arm, bar):
    q, qd, q_r, qd_r, qdd_r, f = _state(5, seed=4)
    comp = RBFCompensator(2, centres="corners")
    comp.W = torch.randn(comp.W.shape, dtype=D)
    ctrl = ABLFController(arm, bar, compensator=comp)
    tau, _ = ctrl(q, qd, q_r, qd_r, qdd_r, f)
    for i in range(5):
        ti, _ = ctrl(q[i], qd[i], q_r[i], qd_r[i], qdd_r[i], f[i])
        torch.testing.assert_close(ti, tau[i])
    arm32, ctrl32 = TwoLinkArm().float(), ABLFController(TwoLinkArm().float(), bar, compensator=comp).float()
    ctrl32.robot = arm32
    t32, _ = ctrl32(*(x.float() for x in (q, qd, q_r, qd_r, qdd_r, f)))
    assert t32.dtype == torch.float32
    torch.testing.assert_close(t32.double(), tau, rtol=1e-4, atol=1e-3)


def test_gains_positive_parametrisation_and_gradients(arm, bar):
    ctrl = ABLFController(arm, bar, [50.0, 40.0], [3.0, 4.0])
    torch.testing.assert_close(ctrl.K2, torch.tensor([3.0, 4.0], dtype=D))
    ctrl.log_K2.requires_grad_(True)
    q, qd, q_r, qd_r, qdd_r, f = _state(4, seed=5)
    tau, _ = ctrl(q, qd, q_r, qd_r, qdd_r, f)
    tau.sum().backward()
    assert ctrl.log_K2.grad is not None and bool(torch.isfinite(ctrl.log_K2.grad).all())
    with pytest.raises(ValueError, match="K2"):
        ABLFController(arm, bar, 50.0, [3.0, -1.0])


def test_bad_inputs(arm, bar):
    ctrl = ABLFController(arm, bar)
    q, qd, q_r, qd_r, qdd_r, f = _state(4, seed=6, zmax=0.5)
    with pytest.raises(ValueError, match=r"joint 1 .*upper bound k_b"):
        ctrl(q_r + torch.tensor([0.0, 0.95], dtype=D), qd, q_r, qd_r, qdd_r, f)
    bad = q.clone()
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match="q: contains NaN"):
        ctrl(bad, qd, q_r, qd_r, qdd_r, f)
    with pytest.raises(ValueError, match=r"qd: expected shape \(\.\.\., 2\)"):
        ctrl(q, qd[:, :1], q_r, qd_r, qdd_r, f)
    with pytest.raises(TypeError, match="f: expected dtype torch.float64"):
        ctrl(q, qd, q_r, qd_r, qdd_r, f.float())
    with pytest.raises(ValueError, match="device"):
        ctrl(q, qd, q_r, qd_r, qdd_r, torch.zeros(4, 2, dtype=D, device="meta"))
    with pytest.raises(ValueError, match="do not broadcast"):
        ctrl(q, qd, q_r[:3], qd_r[:3], qdd_r[:3], f[:3])
    with pytest.raises(TypeError, match="KinematicModel"):
        ABLFController(object(), bar)
    with pytest.raises(ValueError, match="pinv"):
        ABLFController(arm, bar, pinv="magic")


def test_saturation_reports_clipping(arm, bar):
    ctrl = ABLFController(arm, bar, torque_limit=[1.0, 0.5])
    q, qd, q_r, qd_r, qdd_r, f = _state(16, seed=7)
    tau, d = ctrl(q, qd, q_r, qd_r, qdd_r, f)
    free, _ = ABLFController(arm, bar)(q, qd, q_r, qd_r, qdd_r, f)
    assert bool((tau.abs() <= torch.tensor([1.0, 0.5], dtype=D) + 1e-15).all())
    torch.testing.assert_close(tau + d.tau_clipped, free)
    assert float(d.tau_clipped.abs().max()) > 0
