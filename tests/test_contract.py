"""The controller contract (torch_hri.inner.contract): every controller and wrapper scripts, the
scripted module computes the same τ as eager, ``adapt`` is eq. 48 / the PID integral, ``reset`` makes
per-robot state of the asked batch shape. Robots are injected fakes: no MuJoCo model is built."""

import copy

import pytest
import torch
from torch import Tensor, nn

from torch_hri.inner.baselines import GravityCompensated, NominalFeedforward, PDGravity, PIDGravity
from torch_hri.inner import (
    ABLFController,
    AdaptiveNNController,
    AsymmetricBarrier,
    ControlDiag,
    ControlModule,
    ModelBasedABLF,
    PDController,
    RBFCompensator,
)
from torch_hri.inner import registry
from torch_hri.inner.bounded_ablf import BoundedABLFController
from torch_hri.inner.computed_torque import NominalComputedTorque
from torch_hri.learning.pretrained import PretrainedRBF
from torch_hri.memo import memo_clear
from torch_hri.robots.base import DynamicModel
from torch_hri.robots.two_link import TwoLinkArm

# torch 2.13 deprecates torch.jit.script in favour of torch.compile/torch.export; the contract keeps
# all three working, and this file checks scripting and export
pytestmark = [pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning"),
              pytest.mark.filterwarnings("ignore:`torch.jit.trace` is deprecated:DeprecationWarning")]

D = torch.float64
N = 3  # joints of the fake arm


class FakeArm(nn.Module):
    """A planar 3-link arm written for the tests: exactly the DynamicModel protocol (no fused Jᵀf, no
    RNEA, no damping), so the controllers' generic paths are the ones scripted. M is SPD and C
    satisfies Ṁ = C + Cᵀ for M = m0 I + m JᵀJ (C = m JᵀJ̇); G = −m Jᵀ g with g along −y."""

    def __init__(self) -> None:
        super().__init__()
        self.n_dof, self.force_dim = N, 2
        self.register_buffer("lengths", torch.tensor([0.4, 0.3, 0.2], dtype=D))
        self.register_buffer("g", torch.tensor([0.0, -9.81], dtype=D))
        self.m0, self.m = 0.05, 1.5

    def jacobian(self, q: Tensor) -> Tensor:
        """J(q): (..., 2, 3); column j = Σ_{i≥j} l_i [−sin θ_i, cos θ_i], θ_i = q_1 + … + q_i."""
        th = torch.cumsum(q, -1)
        parts = self.lengths * torch.stack((-torch.sin(th), torch.cos(th)), -2)  # (..., 2, 3)
        return parts.flip(-1).cumsum(-1).flip(-1)

    def _jacobian_dot(self, q: Tensor, qd: Tensor) -> Tensor:
        th, thd = torch.cumsum(q, -1), torch.cumsum(qd, -1)
        parts = (self.lengths * thd).unsqueeze(-2) * torch.stack((-torch.cos(th), -torch.sin(th)), -2)
        return parts.flip(-1).cumsum(-1).flip(-1)

    def mass_matrix(self, q: Tensor) -> Tensor:
        J = self.jacobian(q)
        return self.m0 * torch.eye(self.n_dof, dtype=q.dtype) + self.m * J.transpose(-1, -2) @ J

    def coriolis(self, q: Tensor, qd: Tensor) -> Tensor:
        return self.m * self.jacobian(q).transpose(-1, -2) @ self._jacobian_dot(q, qd)

    def gravity(self, q: Tensor) -> Tensor:
        return -self.m * (self.jacobian(q).transpose(-1, -2) @ self.g)


def _barrier(n: int = N, time_varying: bool = False) -> AsymmetricBarrier:
    if time_varying:
        return AsymmetricBarrier([1.0] * n, [1.2] * n, lower=[-2.0] * n, upper=[2.2] * n)
    return AsymmetricBarrier([1.0, 0.8, 0.9][:n], [1.2, 0.9, 1.1][:n])


def _net(n: int = N, layout: str = "per_joint", **kw) -> RBFCompensator:
    return RBFCompensator(n, layout=layout, centres="grid", grid_points=3, scale=[0.8, 1.5, 1.5, 8.0], gamma=50.0,
                          sigma=0.1, **kw)


def _residual() -> PretrainedRBF:
    net = PretrainedRBF(N, layout="per_joint", centres="corners", scale=[0.8, 1.5, 1.5, 8.0], adapt=False)
    net.W = 0.3 * torch.randn(net.W.shape, generator=torch.Generator().manual_seed(5), dtype=D)
    net.set_initial_weights()
    return net


K, Dg = [30.0, 20.0, 10.0], [3.0, 2.0, 1.0]

#: name -> builder; the classes of the contract, each with and without its optional parts
CONTROLLERS = {
    "pd": lambda arm: PDController(arm, Kp=K, Kd=Dg, barrier=_barrier()),
    "pd_no_barrier": lambda arm: PDController(arm, Kp=K, Kd=Dg),
    "pd_gravity": lambda arm: PDGravity(arm, K=K, D=Dg, torque_limit=[5.0, 4.0, 3.0]),
    "pid_gravity": lambda arm: PIDGravity(arm, K_I=[20.0, 10.0, 5.0], K=K, D=Dg, i_max=0.02, torque_limit=[5.0, 4.0, 3.0]),
    "gravity_wrapper": lambda arm: GravityCompensated(PDController(arm, Kp=K, Kd=Dg, barrier=_barrier()), arm),
    "adaptive_nn": lambda arm: AdaptiveNNController(arm, _net(), k_i=5.0, K2=2.0, barrier=_barrier()),
    "ablf_nn": lambda arm: ABLFController(arm, _barrier(), k_i=5.0, K2=2.0, compensator=_net(), torque_limit=20.0),
    "ablf_nn_single": lambda arm: ABLFController(arm, _barrier(), k_i=5.0, K2=2.0, pinv="exact",
                                                 compensator=RBFCompensator(N, inputs="state", scale=1.5, gamma=20.0)),
    "ablf_no_nn": lambda arm: ABLFController(arm, _barrier(time_varying=True), k_i=5.0, K2=2.0, pinv="substitute"),
    "model_based": lambda arm: ModelBasedABLF(arm, _barrier(), k_i=5.0, K2=2.0, include_s=True),
    "bounded_ablf": lambda arm: BoundedABLFController(arm, _barrier(), k_i=5.0, K2=2.0, compensator=_net(),
                                                      t_max=[0.5, 0.4, 0.3], freeze_above=1.0),
    "nominal_ct": lambda arm: NominalComputedTorque(arm, K, Dg, torque_limit=[5.0, 4.0, 3.0]),
    "nominal_ct_frozen_nn": lambda arm: NominalComputedTorque(arm, K, Dg, residual=_residual()),
    "nominal_feedforward": lambda arm: NominalFeedforward(
        GravityCompensated(ABLFController(arm, _barrier(), k_i=5.0, K2=2.0, compensator=_net()), arm), arm),
}
STATEFUL = {"pid_gravity", "adaptive_nn", "ablf_nn", "ablf_nn_single", "bounded_ablf", "nominal_feedforward"}


@pytest.fixture(scope="module")
def arm():
    return FakeArm()


def _nets(c) -> list:
    """The RBF networks of an eager or a scripted controller (a scripted one has no compensators())."""
    if isinstance(c, torch.jit.ScriptModule):
        return [m for m in c.modules() if m.original_name in ("RBFCompensator", "PretrainedRBF")]
    return c.compensators()


def _inputs(B=(4,), n=N, m=2, seed=0, zmax=0.6):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=D) * 2 - 1  # noqa: E731
    q_r = 0.5 * r(*B, n)
    return q_r + zmax * r(*B, n), r(*B, n), q_r, r(*B, n), r(*B, n), 2 * r(*B, m)


def test_fake_arm_implements_the_protocol(arm):
    assert isinstance(arm, DynamicModel)
    q, qd = _inputs()[:2]
    h = 1e-6
    Md = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
    C = arm.coriolis(q, qd)
    torch.testing.assert_close(Md, C + C.transpose(-1, -2), rtol=1e-7, atol=1e-7)
    assert bool((torch.linalg.eigvalsh(arm.mass_matrix(q)) > 0).all())


def test_every_controller_derives_from_the_contract(arm):
    for name, build in CONTROLLERS.items():
        c = build(arm)
        assert isinstance(c, ControlModule), name
        tau, d = c(*_inputs())
        assert isinstance(d, ControlDiag) and tau.shape == (4, N), name
        for field in ("z1", "z2", "alpha", "alpha_dot", "nn_out", "tau_clipped"):
            assert getattr(d, field).shape[-1] == N, (name, field)
    with pytest.raises(TypeError, match="ControlModule"):
        GravityCompensated(nn.Linear(N, N), arm)


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_scripted_controller_matches_eager(arm, name):
    """torch.jit.script succeeds and the scripted τ (and state after adapt) equals eager to 1e-12 over
    a few closed-loop-like steps; the robot model is scripted with the controller."""
    eager = CONTROLLERS[name](arm)
    scripted = torch.jit.script(copy.deepcopy(eager))
    for c in (eager, scripted):
        c.reset((4,))
    for k in range(4):
        x = _inputs(seed=k)
        t0, d0 = eager(*x)
        t1, d1 = scripted(*x)
        torch.testing.assert_close(t1, t0, rtol=0, atol=1e-12)
        for field in ControlDiag._fields:
            a, b = getattr(d0, field), getattr(d1, field)
            assert (a is None) == (b is None), (name, field)
            if a is not None:
                torch.testing.assert_close(b, a, rtol=0, atol=1e-12, msg=f"{name}: diag.{field}")
        eager.adapt(d0, 1e-2)
        scripted.adapt(d1, 1e-2)
    assert len(_nets(eager)) == len(_nets(scripted))
    for ce, cs in zip(_nets(eager), _nets(scripted)):
        torch.testing.assert_close(cs.W, ce.W, rtol=0, atol=1e-12)
    if name == "pid_gravity":
        torch.testing.assert_close(scripted.integral, eager.integral, rtol=0, atol=1e-12)


def test_scripted_two_link_ablf_uses_the_fused_jacobian_transpose():
    """TwoLinkArm (the paper's arm) scripts too; its fused Jᵀf is chosen statically."""
    arm2 = TwoLinkArm()
    c = ABLFController(arm2, _barrier(2, time_varying=True), compensator=_net(2))
    s = torch.jit.script(copy.deepcopy(c))
    assert "jacobian_transpose_times" in s.code or "jacobian_transpose_times" in s._jt_f.code
    x = _inputs(n=2, seed=3)
    torch.testing.assert_close(s(*x)[0], c(*x)[0], rtol=0, atol=1e-12)


def _eq48(comp: RBFCompensator, W: Tensor, S: Tensor, z2: Tensor, dt: float) -> Tensor:
    """Ŵ_i + dt Γ_i (S(Z) z2i − σ_i |z2i| Ŵ_i) per group, written out independently (e-modification)."""
    G, k = comp.G, comp.k
    z2g = z2.reshape(z2.shape[:-1] + (G, k))
    gamma, sigma = comp.gamma[..., 0], comp.sigma[..., 0]  # (G, k)
    rate = gamma[..., None] * (S[..., :, None, :] * z2g[..., None] - (sigma * z2g.abs())[..., None] * W)
    return W + dt * rate


@pytest.mark.parametrize("name", ["adaptive_nn", "ablf_nn", "ablf_nn_single", "nominal_feedforward"])
@pytest.mark.parametrize("scripted", [False, True])
def test_adapt_with_forward_diag_is_eq48(arm, name, scripted):
    c = CONTROLLERS[name](arm)
    if scripted:
        c = torch.jit.script(c)
    c.reset((4,))
    net = _nets(c)[0]
    dt = 1e-2
    for k in range(3):
        W0 = net.W.clone()
        _, d = c(*_inputs(seed=10 + k))
        assert d.S is not None
        c.adapt(d, dt)
        torch.testing.assert_close(net.W, _eq48(net, W0.expand_as(net.W), d.S, d.z2, dt), rtol=1e-12, atol=1e-14)
    assert float(net.W.abs().max()) > 0


def test_adapt_leaves_frozen_and_networkless_controllers_alone(arm):
    for name in ("nominal_ct_frozen_nn", "ablf_no_nn", "pd", "model_based"):
        c = CONTROLLERS[name](arm)
        c.reset((4,))
        before = [m.W.clone() for m in c.compensators()]
        _, d = c(*_inputs())
        c.adapt(d, 1e-2)
        for W0, m in zip(before, c.compensators()):
            assert torch.equal(W0, m.W), name
    frozen = CONTROLLERS["nominal_ct_frozen_nn"](arm)
    frozen.reset((4,))
    assert torch.equal(frozen.compensators()[0].W[0], frozen.compensators()[0].W0)  # reset restores Ŵ0


def test_pid_adapt_is_the_clamped_integral(arm):
    for c in (CONTROLLERS["pid_gravity"](arm), torch.jit.script(CONTROLLERS["pid_gravity"](arm))):
        c.reset((4,))
        q, qd, q_r, qd_r, qdd_r, f = _inputs(zmax=0.01)
        _, d = c(q, qd, q_r, qd_r, qdd_r, f)
        c.adapt(d, 0.5)
        unclipped = d.tau_clipped == 0
        expect = torch.clamp((q - q_r) * 0.5, -0.02, 0.02)
        torch.testing.assert_close(c.integral[unclipped], expect[unclipped])


@pytest.mark.parametrize("scripted", [False, True])
def test_reset_gives_per_robot_state_of_the_batch_shape(arm, scripted):
    shapes = {"pid_gravity": lambda c: c.integral.shape}
    for name in sorted(STATEFUL):
        c = CONTROLLERS[name](arm)
        if scripted:
            c = torch.jit.script(c)
        for batch in ((), (5,), (2, 3)):
            c.reset(batch)
            nets = _nets(c)
            states = [m.W.shape for m in nets] + ([shapes[name](c)] if name in shapes else [])
            assert states, name
            for st in states:
                assert tuple(st[:len(batch)]) == batch and len(st) == len(batch) + (1 if name in shapes else 3), \
                    (name, batch, st)
            if batch:
                tau, d = c(*_inputs(B=batch))
                c.adapt(d, 1e-3)
                assert tau.shape == batch + (N,)
                for m in nets:
                    assert tuple(m.W.shape[:len(batch)]) == batch


def test_compensators_reports_the_networks(arm):
    assert CONTROLLERS["ablf_no_nn"](arm).compensators() == []
    assert CONTROLLERS["pd_gravity"](arm).compensators() == []
    c = CONTROLLERS["ablf_nn"](arm)
    assert c.compensators() == [c.compensator]
    wrapped = CONTROLLERS["nominal_feedforward"](arm)
    assert wrapped.compensators() == [wrapped.inner.inner.compensator]
    nct = CONTROLLERS["nominal_ct_frozen_nn"](arm)
    assert nct.compensators() == [nct.residual]


def test_optional_diag_fields_are_none_without_the_term(arm):
    _, d = CONTROLLERS["pd_no_barrier"](arm)(*_inputs())
    assert d.V1 is None and d.margin is None and d.inside is None and d.S is None
    _, d = CONTROLLERS["nominal_feedforward"](arm)(*_inputs())
    assert d.gravity is not None and d.feedforward is not None and d.S is not None and d.V1 is not None
    _, d = CONTROLLERS["model_based"](arm)(*_inputs())
    assert d.model_terms is not None and d.S is None
    _, d = CONTROLLERS["pid_gravity"](arm)(*_inputs())
    assert d.integral is not None


@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning")
def test_memoised_terms_follow_in_place_parameter_edits(arm):
    """The eager memo (torch_hri.memo) never serves stale gains or RBF coefficients."""
    c = CONTROLLERS["ablf_nn"](arm)
    c.reset((4,))
    c.compensator.W = torch.randn(c.compensator.W.shape, dtype=D, generator=torch.Generator().manual_seed(1))
    x = _inputs()
    t0, d0 = c(*x)
    with torch.no_grad():
        c.log_K2.add_(0.5)
    t1, _ = c(*x)
    assert not torch.allclose(t0, t1)
    torch.testing.assert_close(t1, torch.jit.script(copy.deepcopy(c))(*x)[0], rtol=0, atol=1e-12)
    c.compensator.rbf.set_normalisation(0.1, 2.0)
    _, d2 = c(*x)
    assert not torch.allclose(d0.S, d2.S)
    fresh = copy.deepcopy(c)
    for m in fresh.modules():
        memo_clear(m)
    torch.testing.assert_close(d2.S, fresh(*x)[1].S, rtol=0, atol=0)
    # a trace records the tensor code, not a memoised constant (the memo is warm here): later
    # in-place edits reach the traced function
    c.validate = False
    c.compensator.rbf.log_variance.requires_grad_(False)
    with torch.no_grad():
        traced = torch.jit.trace(lambda *a: c(*a)[0], x, check_trace=False)
    with torch.no_grad():
        c.log_k_i.mul_(0.5)
    torch.testing.assert_close(traced(*x), c(*x)[0])



def test_memo_follows_every_way_of_editing_a_parameter(arm):
    """The controller never returns a torque of parameters it no longer has: after an edit through
    ``.data`` (which bumps no version counter), ``load_state_dict``, ``.to()`` and an optimizer step,
    the torque equals a fresh controller's with the same parameters."""
    def fresh_tau(c, x):
        f = copy.deepcopy(c)
        for m in f.modules():
            memo_clear(m)
        return f(*x)[0]

    c = CONTROLLERS["ablf_nn"](arm)
    c.reset((4,))
    c.compensator.W = torch.randn(c.compensator.W.shape, dtype=D, generator=torch.Generator().manual_seed(1))
    x = _inputs()
    t0, _ = c(*x)
    c.log_K2.data.add_(0.5)  # research code's in-place edit
    t1, _ = c(*x)
    assert not torch.allclose(t0, t1)
    torch.testing.assert_close(t1, fresh_tau(c, x), rtol=0, atol=0)
    c.compensator.rbf.log_variance.data.clamp_(max=-0.5)  # a projection through .data
    torch.testing.assert_close(c(*x)[0], fresh_tau(c, x), rtol=0, atol=0)
    sd = copy.deepcopy(c.state_dict())
    sd["log_k_i"] = sd["log_k_i"] + 0.3
    c.load_state_dict(sd)
    torch.testing.assert_close(c(*x)[0], fresh_tau(c, x), rtol=0, atol=0)
    c32 = copy.deepcopy(c).to(torch.float32)
    x32 = tuple(t.float() for t in x)
    torch.testing.assert_close(c32(*x32)[0], fresh_tau(c, x).float(), rtol=1e-5, atol=1e-5)
    c.log_k_i.requires_grad_(True)
    opt = torch.optim.SGD([c.log_k_i], lr=0.1)
    tau, _ = c(*x)
    tau.square().sum().backward()
    opt.step()
    with torch.no_grad():
        torch.testing.assert_close(c(*x)[0], fresh_tau(c, x), rtol=0, atol=0)


def test_gradients_flow_through_the_gains_and_widths(arm):
    c = CONTROLLERS["ablf_nn"](arm)
    c.reset((4,))
    c.compensator.W = torch.randn(c.compensator.W.shape, dtype=D, generator=torch.Generator().manual_seed(2))
    for p in (c.log_K2, c.log_k_i, c.compensator.rbf.log_variance):
        p.requires_grad_(True)
    x = _inputs()
    c(*x)  # eager memo filled without gradients must not hide the graph afterwards
    tau, _ = c(*x)
    tau.sum().backward()
    for p in (c.log_K2, c.log_k_i, c.compensator.rbf.log_variance):
        assert p.grad is not None and float(p.grad.abs().max()) > 0


def test_torch_export_sees_plain_tensor_code():
    arm2 = TwoLinkArm()
    c = ABLFController(arm2, _barrier(2), compensator=_net(2), validate=False)
    c.reset((4,))
    x = _inputs(n=2)
    ep = torch.export.export(c, x)
    tau, d = ep.module()(*x)
    torch.testing.assert_close(tau, c(*x)[0], rtol=0, atol=1e-12)
    assert isinstance(d, ControlDiag)


# ------------------------------------------------------------------------------------------ the registry
# Every registered controller (the shipped ones and docs/extending.md's plugin) is built through the
# registry, as the commands build it, and held to the contract: no class can be left off a hand list.


def _load_docs_plugin() -> None:
    import re
    import tempfile
    from pathlib import Path

    import os

    doc = (Path(__file__).resolve().parents[1] / "docs" / "extending.md").read_text()
    # one path per test process, shared with tests/test_extending.py: a plugin loads once per path, and
    # the same name from a second file would be refused as taken
    path = Path(tempfile.gettempdir()) / f"torch_hri_docs_plugin_{os.getpid()}" / "my_laws.py"
    path.parent.mkdir(exist_ok=True)
    path.write_text(re.findall(r"```python\n(.*?)```", doc, re.S)[0])
    registry.load_plugins([str(path)])


_load_docs_plugin()
REGISTERED = registry.controller_names()


class LimitedFakeArm(FakeArm):
    """The fake arm with the limits the arm builders read (q_min, q_max, q_home, torque_limit)."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("q_min", torch.tensor([-2.5, -2.0, -2.2], dtype=D))
        self.register_buffer("q_max", torch.tensor([2.5, 2.1, 2.2], dtype=D))
        self.register_buffer("q_home", torch.tensor([0.2, 0.4, -0.3], dtype=D))
        self.register_buffer("torque_limit", torch.tensor([20.0, 15.0, 10.0], dtype=D))


def _arm_context(arm: LimitedFakeArm) -> registry.ControllerContext:
    """An arm-dialect context for the 3-joint fake: the shipped config with 3-joint values, the tuned
    settings with the bounded virtual control on (so BoundedABLFController is what ablf_nn builds)."""
    from types import SimpleNamespace

    from torch_hri.experiments.arm_tracking import PandaTrackingConfig, make_barrier

    cfg = PandaTrackingConfig()
    cfg.pd.K, cfg.pd.D, cfg.pid.K_I = list(K), list(Dg), [20.0, 10.0, 5.0]
    for st in (cfg.tuned, cfg.paper):
        st.ablf.k_i, st.ablf.K2 = [5.0] * N, [2.0] * N
        st.adaptive_nn.k, st.adaptive_nn.K2 = [5.0] * N, [2.0] * N
    cfg.tuned.ablf.t_max, cfg.tuned.ablf.freeze_above = 0.5, 1.0
    t = torch.arange(200, dtype=D) * 1e-3
    w = torch.tensor([1.0, 2.0, 3.0], dtype=D)
    q_r = arm.q_home + 0.2 * torch.sin(t[:, None] * w)
    ref = SimpleNamespace(t=t, q_r=q_r, qd_r=0.2 * w * torch.cos(t[:, None] * w),
                          qdd_r=-0.2 * w**2 * torch.sin(t[:, None] * w))
    return registry.ControllerContext(robot=arm, dialect="arm", config=cfg, settings=cfg.tuned, reference=ref,
                                      barrier=make_barrier(arm, cfg.tuned.ablf, ref), dt=1e-3)


def _two_link_context() -> registry.ControllerContext:
    from torch_hri.inner.config import InnerLoopConfig, build_arm, build_barrier

    cfg = InnerLoopConfig()
    arm = build_arm(cfg)
    return registry.ControllerContext(robot=arm, dialect="two_link", config=cfg, barrier=build_barrier(cfg), dt=1e-3,
                                      oracle_model=arm)


def test_the_registry_holds_the_shipped_controllers_and_the_docs_plugin():
    for name in ("pd", "pid", "adaptive_nn", "ablf_nn", "ablf_no_nn", "model_based", "ablf_frozen_nn", "my_pd"):
        assert name in REGISTERED


@pytest.mark.parametrize("dialect", registry.DIALECTS)
@pytest.mark.parametrize("name", REGISTERED)
def test_every_registered_controller_keeps_the_contract(name, dialect):
    spec = registry.controller_spec(name)
    if not spec.supports(dialect):
        pytest.skip(f"{name} is not built in the {dialect} dialect")
    ctx = _arm_context(LimitedFakeArm()) if dialect == "arm" else _two_link_context()
    n = ctx.robot.n_dof
    build = lambda: registry.build_controller(name, ctx)  # noqa: E731
    ctrl = build()
    assert isinstance(ctrl, ControlModule) and ctrl.n_dof == n
    q, qd, q_r, qd_r, qdd_r, f = _inputs(B=(4,), n=n, m=ctx.robot.force_dim, zmax=0.3)
    ctrl.reset([4])
    tau, diag = ctrl(q, qd, q_r, qd_r, qdd_r, f)
    assert isinstance(diag, ControlDiag)
    assert tau.shape == (4, n) and tau.dtype == D and bool(torch.isfinite(tau).all())
    torch.testing.assert_close(diag.z1, q - q_r, rtol=0, atol=0)
    for field in ("z2", "alpha", "alpha_dot", "nn_out", "tau_clipped"):
        assert torch.broadcast_shapes(getattr(diag, field).shape, (4, n)) == (4, n), field
    # one robot of the batch alone gives that robot's torque (no coupling across the batch)
    other = build()
    other.reset([1])
    tau1, _ = other(q[1:2], qd[1:2], q_r[1:2], qd_r[1:2], qdd_r[1:2], f[1:2])
    torch.testing.assert_close(tau1, tau[1:2], rtol=1e-12, atol=1e-12)
    # adapt with forward's diag, then reset: a fresh controller's torque again
    ctrl.adapt(diag, 1e-3)
    tau2, _ = ctrl(q, qd, q_r, qd_r, qdd_r, f)
    assert bool(torch.isfinite(tau2).all())
    ctrl.reset([4])
    torch.testing.assert_close(ctrl(q, qd, q_r, qd_r, qdd_r, f)[0], tau, rtol=0, atol=0)


def test_per_robot_weights_accept_a_shared_reference_and_a_single_robot(arm):
    """The batch rule is the robots' own state against the per-robot weights: a network on the shared
    reference (unbatched S) adapts every robot's weights from its own z2; reset([1]) with unbatched
    inputs is one robot; only a state of another batch is refused."""
    bar = _barrier()
    ref_net = RBFCompensator(N, inputs="reference", scale=1.5, gamma=5.0)
    c = ABLFController(arm, bar, k_i=5.0, K2=2.0, compensator=ref_net)
    c.reset([4])
    q, qd, q_r, qd_r, qdd_r, f = _inputs(B=(4,), zmax=0.3)
    tau, d = c(q, qd, q_r[0], qd_r[0], qdd_r[0], f[0])
    c.adapt(d, 1e-3)
    assert ref_net.W.shape[0] == 4 and tau.shape == (4, N)
    one = ABLFController(arm, bar, k_i=5.0, K2=2.0, compensator=_net())
    one.reset([1])
    t1, d1 = one(q[0], qd[0], q_r[0], qd_r[0], qdd_r[0], f[0])
    one.adapt(d1, 1e-3)
    assert one.compensator.W.shape[0] == 1
    with pytest.raises(ValueError, match=r"q, qd: batch shape \(2,\) does not match the network weights' batch shape \(4,\)"):
        c(q[:2], qd[:2], q_r[:2], qd_r[:2], qdd_r[:2], f[:2])
