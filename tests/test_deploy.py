"""Deployable modules (torch_hri.robots.panda_module, torch_hri.deploy): the scriptable Panda equals the Panda;
every controller of the contract scripts and exports on it with the eager τ; the whole double-loop step equals
a step-by-step run of the demo's own eager components; the scenario equals the demo's forces; the generator
is the reference hash; the export CLI writes files whose Python replay reproduces itself and rejects a
tampered trajectory."""

import copy
import math

import numpy as np
import pytest
import torch

from torch_hri.inner.baselines import GravityCompensated, NominalFeedforward, PDGravity, PIDGravity
from torch_hri.deploy import DeployedDoubleLoop, ScenarioModule, counter_normal, counter_uniform, hash32, stream_key
from torch_hri.deploy.plant import closed_loop, read_trajectory_csv, write_trajectory_csv
from torch_hri.experiments import export as export_cli
from torch_hri.hri.builders import build_admittance, build_inner
from torch_hri.hri.config import HRIDemoConfig
from torch_hri.hri.reference import CartesianReference
from torch_hri.hri.scenario import DemoScenario
from torch_hri.inner import ABLFController, AdaptiveNNController, AsymmetricBarrier, ModelBasedABLF, PDController
from torch_hri.inner import RBFCompensator, TorqueSaturation
from torch_hri.robots.panda import Panda
from torch_hri.robots.panda_module import PandaModule

pytestmark = [pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning"),
              pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning"),
              pytest.mark.filterwarnings("ignore::UserWarning"), pytest.mark.usefixtures("one_thread")]

D = torch.float64


@pytest.fixture(scope="module")
def panda():
    return Panda(build_chain=False)


@pytest.fixture(scope="module")
def pm(panda):
    return PandaModule(panda)


def _states(panda, B=(5,), seed=0, dtype=D):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=D)  # noqa: E731
    q = panda.q_home + 0.4 * r(*B, 7)
    return [x.to(dtype) for x in (q, r(*B, 7), r(*B, 7), r(*B, 3))]


@pytest.mark.parametrize("B", [(), (3,), (2, 6)])
def test_panda_module_equals_the_panda_and_scripts(panda, pm, B):
    """Every method equals the Panda's (bitwise where the op sequence is the same; Coriolis, closed form
    vs forward-mode AD, to 1e-12), scripted as eager; batch 12 > 8 takes the batched FK branch."""
    s = torch.jit.script(copy.deepcopy(pm))
    q, qd, qdd, f = _states(panda, B)
    for m in (pm, s):
        for got, ref in ((m.fk(q)[0], panda.fk(q)[0]), (m.jacobian(q), panda.jacobian(q)),
                         (m.jacobian_transpose_times(q, f), panda.jacobian_transpose_times(q, f)),
                         (m.jacobian_dot(q, qd), panda.jacobian_dot(q, qd)), (m.gravity(q), panda.gravity(q)),
                         (m.mass_matrix(q), panda.mass_matrix(q)), (m.rnea(q, qd, qdd, True), panda.rnea(q, qd, qdd)),
                         (m.bias(q, qd), panda.bias(q, qd))):
            torch.testing.assert_close(got, ref, rtol=0, atol=0)
        torch.testing.assert_close(m.coriolis(q, qd), panda.coriolis(q, qd), rtol=0, atol=1e-12)


def test_panda_module_coriolis_is_a_valid_factorisation(panda, pm):
    """C q̇ = bias − G (RNEA) and Ṁ − 2C is skew (Ṁ by central differences along q̇)."""
    q, qd, _, _ = _states(panda, (4,), seed=3)
    C = pm.coriolis(q, qd)
    torch.testing.assert_close((C @ qd[..., None])[..., 0], pm.bias(q, qd) - pm.gravity(q), rtol=0, atol=1e-11)
    h = 1e-6
    Md = (pm.mass_matrix(q + h * qd) - pm.mass_matrix(q - h * qd)) / (2 * h)
    S = Md - 2 * C
    torch.testing.assert_close(S, -S.transpose(-1, -2), rtol=0, atol=1e-7)


def test_panda_module_float32_follows_to(panda, pm):
    m32 = copy.deepcopy(pm).to(torch.float32)
    q, qd, _, f = _states(panda, (3,), dtype=torch.float32)
    assert m32.mass.dtype == torch.float32
    torch.testing.assert_close(m32.mass_matrix(q), panda.mass_matrix(q), rtol=0, atol=0)
    torch.testing.assert_close(torch.jit.script(m32).gravity(q), panda.gravity(q), rtol=0, atol=0)


def _barrier(panda, tv=False):
    if tv:
        return AsymmetricBarrier(torch.ones(7), torch.ones(7), lower=panda.q_min + 0.05, upper=panda.q_max - 0.05)
    return AsymmetricBarrier([1.0] * 7, [1.2] * 7)


def _net():
    return RBFCompensator(7, layout="per_joint", centres="corners", variance=1.5, scale=[0.3, 0.5, 0.5, 3.0],
                          gamma=200.0, sigma=0.02)


K7, D7 = [60.0] * 4 + [30.0] * 3, [6.0] * 4 + [3.0] * 3
#: name -> builder(robot): every class of the contract that runs on the Panda
PANDA_CONTROLLERS = {
    "pd": lambda r, p: PDController(r, Kp=K7, Kd=D7, barrier=_barrier(p), validate=False),
    "pd_gravity": lambda r, p: PDGravity(r, torque_limit=[87.0] * 4 + [12.0] * 3, validate=False),
    "pid_gravity": lambda r, p: PIDGravity(r, K_I=[20.0] * 7, i_max=0.02, validate=False),
    "adaptive_nn": lambda r, p: AdaptiveNNController(r, _net(), k_i=5.0, K2=2.0, barrier=_barrier(p), validate=False),
    "ablf_nn": lambda r, p: ABLFController(r, _barrier(p, True), k_i=5.0, K2=2.0, compensator=_net(),
                                           torque_limit=[87.0] * 7, validate=False),
    "ablf_no_nn": lambda r, p: ABLFController(r, _barrier(p), k_i=5.0, K2=2.0, validate=False),
    "model_based": lambda r, p: ModelBasedABLF(r, _barrier(p), k_i=5.0, K2=2.0, include_s=True, validate=False),
    "gravity_ff_ablf": lambda r, p: NominalFeedforward(GravityCompensated(
        ABLFController(r, _barrier(p), k_i=5.0, K2=2.0, compensator=_net(), validate=False), r), r),
}


def _ctrl_inputs(panda, seed, dtype=D):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: (torch.rand(*s, generator=g, dtype=D) * 2 - 1)  # noqa: E731
    q_r = panda.q_home + 0.3 * r(4, 7)
    return tuple(x.to(dtype) for x in (q_r + 0.2 * r(4, 7), r(4, 7), q_r, r(4, 7), r(4, 7), 5 * r(4, 3)))


class _Step(torch.nn.Module):
    """forward + adapt as one call (what a deployed step does)."""

    def __init__(self, c):
        super().__init__()
        self.c = c

    def forward(self, q, qd, q_r, qd_r, qdd_r, f):
        tau, d = self.c(q, qd, q_r, qd_r, qdd_r, f)
        self.c.adapt(d, 1e-3)
        return tau


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", list(PANDA_CONTROLLERS))
def test_panda_controllers_script_and_export_with_the_eager_torque(panda, pm, name, dtype):
    """On the PandaModule every controller scripts and exports (forward, float64); the scripted step
    (forward + adapt) follows the eager controller on the Panda over a few steps, float64 to 1e-12 and
    float32 to 1e-4 relative, including the adapted state."""
    eager = PANDA_CONTROLLERS[name](panda, panda)
    on_module = PANDA_CONTROLLERS[name](copy.deepcopy(pm), panda)
    eager.to(dtype)
    on_module.to(dtype)
    for c in (eager, on_module):
        c.reset([4])
    scripted = torch.jit.script(copy.deepcopy(on_module))
    # torch.export traces the same tensor code in either dtype: once (float64) keeps the file fast
    exported = None
    if dtype == D:
        exported = torch.export.export(copy.deepcopy(on_module), _ctrl_inputs(panda, 0, dtype)).module()
    tol = dict(rtol=0, atol=1e-12) if dtype == D else dict(rtol=1e-4, atol=1e-3)
    for k in range(3):
        x = _ctrl_inputs(panda, k, dtype)
        t_e, d_e = eager(*x)
        t_s, d_s = scripted(*x)
        torch.testing.assert_close(t_s, t_e, **tol)
        if exported is not None:
            torch.testing.assert_close(exported(*x)[0], on_module(*x)[0], rtol=0, atol=0)
        eager.adapt(d_e, 1e-3)
        scripted.adapt(d_s, 1e-3)
    for a, b in zip(eager.compensators(), [m for m in scripted.modules() if m.original_name == "RBFCompensator"]):
        torch.testing.assert_close(b.W, a.W, **tol)


def test_exported_step_keeps_adapting(panda, pm):
    """torch.export of forward + adapt: the weights and the PID integral change in the exported program as
    in eager (the rebound state is written back in place by DeployedDoubleLoop's StateCommit)."""
    from torch_hri.deploy.controller import StateCommit

    for name in ("ablf_nn", "pid_gravity"):
        c = PANDA_CONTROLLERS[name](copy.deepcopy(pm), panda)
        c.reset([4])
        step = _Step(c)
        ref = copy.deepcopy(step)

        class Committed(torch.nn.Module):
            def __init__(self, s):
                super().__init__()
                self.s = s
                self.__dict__["commit"] = StateCommit(s)

            def forward(self, *x):
                snap = self.commit.snapshot()
                tau = self.s(*x)
                self.commit.commit(snap)
                return tau

        prog = torch.export.export(Committed(copy.deepcopy(step)), _ctrl_inputs(panda, 0)).module()
        for k in range(4):
            x = _ctrl_inputs(panda, 10 + k)
            torch.testing.assert_close(prog(*x), ref(*x), rtol=0, atol=1e-12, msg=name)


def _small_cfg(noise=0.0, **outer):
    cfg = HRIDemoConfig()
    cfg.phases.segment = 0.1  # a new episode every 100 steps, so the test crosses one
    cfg.phases.collect, cfg.phases.learn, cfg.phases.apply = 0.1, 0.0, 0.1
    cfg.human.noise_std = noise
    for k, v in outer.items():
        setattr(cfg.outer, k, v)
    return cfg


def _reference_parts(cfg, panda, L=None):
    """The demo's own eager parts at t = 0: admittance (with law L), inner controller, saturation, home TCP, IK,
    and the deployed module's exosystem (the segment draws)."""
    adm = build_admittance(cfg)
    if L is not None:
        adm.set_law(L)
    ctrl, _, _, _ = build_inner(cfg, panda)
    ctrl.reset((1,))
    sat = TorqueSaturation(panda.torque_limit, 7)
    q0 = panda.q_home[None].clone()
    p_home, R_home = panda.fk(q0)
    ik = CartesianReference(panda, cfg.ik, q0, R_home)
    return adm, ctrl, sat, p_home, ik, DeployedDoubleLoop(cfg).exo


def _reference_run(cfg, panda, inputs, L=None, explore_scale=0.0, est=None, forces=None):
    """The demo's own eager objects stepped exactly as DoubleLoop.run steps them (apply-phase rules). With a
    joint-torque estimate ``est``: the sensing section's sensor on the true (q, q̇, F), the estimate replacing F
    (each appended to ``forces``), and after the saturation the command path, then the estimate's torque sensors
    on the applied torque; the returned τ is then the applied one."""
    o, dt = cfg.outer, 1e-3
    adm, ctrl, sat, p_home, ik, exo = _reference_parts(cfg, panda, L)
    if est is not None:
        sensor, command = _sensing_parts(panda)
        for part in (sensor, command):
            part.reset([1])
        est.reset()
    x_r = torch.zeros(1, 3, dtype=D)
    xd_r, u = torch.zeros_like(x_r), torch.zeros_like(x_r)
    n_hold, n_seg = round(o.h / dt), round(cfg.phases.segment / dt)
    taus = []
    for k, (q, qd, F, _) in enumerate(inputs):
        if k % n_seg == 0 and k > 0:
            adm.reset_history()
        s = exo(torch.tensor(k))
        if est is not None:
            q, qd, F = sensor(q, qd, F)
            F = est(q, qd)
            forces.append(F)
        if k % n_hold == 0:
            if o.output == "reference":
                y = torch.stack([xd_r, x_r, s[..., 0]], -1)
            else:
                p, _, J6 = panda.fk_jacobian(q)
                y = torch.stack([(J6[..., :3, :] @ qd[..., None])[..., 0], p - p_home, s[..., 0]], -1)
            w = torch.arange(1, 11, dtype=D)
            e = float((explore_scale / w * torch.sin((k // n_hold) * w)).sum())
            u = adm.outer_step(y, torch.full((1, 3), e, dtype=D))
        x_r_k, xd_r_k = x_r, xd_r
        x_r, xd_r, xdd_r = adm.admittance.step(x_r, xd_r, F, u, dt)
        q_r, qd_r, qdd_r = ik.step(p_home + x_r_k, xd_r_k, xdd_r, dt)
        tau_cmd, diag = ctrl(q, qd, q_r, qd_r, qdd_r, F)
        tau = sat(tau_cmd)[0]
        if est is not None:
            _, tau, _ = command(tau, qd)
            est.sense_torque(tau)
        taus.append(tau)
        ctrl.adapt(diag, dt)
    return torch.cat(taus)


def _loop_inputs(panda, steps=230):
    out = []
    for k in range(steps):
        ph = torch.arange(7, dtype=D)
        q = panda.q_home[None] + 0.003 * torch.sin(0.3 * ph + 0.02 * k)
        qd = 0.05 * torch.cos(0.2 * ph + 0.02 * k)[None]
        F = torch.tensor([[3.0, -2.0, 1.5]], dtype=D) * math.sin(0.01 * k)
        out.append((q, qd, F, torch.tensor(k * 1e-3, dtype=D)))
    return out


@pytest.mark.parametrize("variant", ["reference", "measured_explore", "learned_law"])
def test_deployed_double_loop_equals_the_demo_components(panda, variant):
    """230 steps (outer samples every 10, a new episode at step 100): DeployedDoubleLoop (eager, scripted,
    exported) gives the τ of the demo's OPFBAdmittance + CartesianReference + build_inner controller +
    saturation stepped as DoubleLoop.run steps them."""
    cfg = _small_cfg(output="measured") if variant == "measured_explore" else _small_cfg()
    explore = 1.0 if variant == "measured_explore" else 0.0
    L = None
    if variant == "learned_law":
        L = build_admittance(cfg).L * 1.7 + 0.01
    inputs = _loop_inputs(panda)
    ref = _reference_run(cfg, panda, inputs, L, explore)
    dl = DeployedDoubleLoop(cfg, L=L, panda=PandaModule(panda), explore_scale=explore)
    mods = {"eager": copy.deepcopy(dl), "script": torch.jit.script(copy.deepcopy(dl))}
    if variant == "reference":
        mods["export"] = torch.export.export(copy.deepcopy(dl), inputs[0]).module()
    for name, m in mods.items():
        with torch.no_grad():
            got = torch.cat([m(*x) for x in inputs])
        torch.testing.assert_close(got, ref, rtol=0, atol=1e-10, msg=f"{variant}/{name}")
    assert float(ref.abs().max()) > 1.0  # the inputs drive the loop, not a trivial zero torque


def test_deployed_double_loop_carries_the_sensor_and_the_command_path(panda):
    """The sensing section's JointSensor (counter-based noise) and CommandPath (velocity guard, libfranka rate
    limiter, one-sample delay) inside the deployed step: scripted equals eager, torch.export equals eager to
    round-off over a run (the state advances), the delay holds τ back one sample, and each part changes τ."""
    from torch_hri.sim.sensing import SensingSection

    class Limits:
        torque_limit, velocity_limit = panda.torque_limit, panda.velocity_limit

    def build(sensing=True, command=True, seed=0):
        sensor, path = SensingSection(enabled=True, seed=seed, q_noise_std=1e-4).build(7, 3, 1e-3, model=Limits(), dtype=D)
        return DeployedDoubleLoop(_small_cfg(), panda=PandaModule(panda), sensor=sensor if sensing else None,
                                  command=path if command else None)

    inputs = _loop_inputs(panda, 40)
    dl = build()
    with torch.no_grad():
        first = copy.deepcopy(dl)(*inputs[0])
        e, s = copy.deepcopy(dl), torch.jit.script(copy.deepcopy(dl))
        p = torch.export.export(copy.deepcopy(dl), inputs[0]).module()
        te = torch.cat([e(*x) for x in inputs])
        ts = torch.cat([s(*x) for x in inputs])
        tp = torch.cat([p(*x) for x in inputs])
        plain = build(False, False)
        t0 = torch.cat([plain(*x) for x in inputs])
        cmd_only = build(False, True)
        tc = torch.cat([cmd_only(*x) for x in inputs])
        other_seed = build(seed=1)
        t1 = torch.cat([other_seed(*x) for x in inputs])
    torch.testing.assert_close(ts, te, rtol=0, atol=0)
    torch.testing.assert_close(tp, te, rtol=0, atol=1e-9)
    torch.testing.assert_close(first, te[:1], rtol=0, atol=0)  # the first sample passes (nothing held yet)
    assert float((tc - t0).abs().max()) > 1.0  # the command path acts
    assert float((te - tc).abs().max()) > 1e-3  # the sensor noise reaches the torque
    assert float((t1 - te).abs().max()) > 1e-3  # and is the seed's


def test_deployed_double_loop_float32_scripts_and_exports_like_eager(panda):
    dl = DeployedDoubleLoop(_small_cfg(), panda=PandaModule(panda)).to(torch.float32)
    inputs = [tuple(v.to(torch.float32) if i < 3 else v for i, v in enumerate(x)) for x in _loop_inputs(panda, 60)]
    s = torch.jit.script(copy.deepcopy(dl))
    p = torch.export.export(copy.deepcopy(dl), inputs[0]).module()
    e = copy.deepcopy(dl)
    with torch.no_grad():
        a = torch.cat([e(*x) for x in inputs])
        b = torch.cat([s(*x) for x in inputs])
        c = torch.cat([p(*x) for x in inputs])
    assert a.dtype == torch.float32
    torch.testing.assert_close(b, a, rtol=0, atol=0)
    torch.testing.assert_close(c, a, rtol=1e-5, atol=1e-4)  # the exported IK solves by Cholesky (round-off)
    ref = torch.cat([DeployedDoubleLoop(_small_cfg(), panda=PandaModule(panda))(*x) for x in _loop_inputs(panda, 1)])
    torch.testing.assert_close(a[:1].double(), ref, rtol=1e-4, atol=1e-3)


def test_spd_solve_is_the_linear_solve():
    from torch_hri.deploy.controller import spd_solve

    g = torch.Generator().manual_seed(0)
    M = torch.randn(5, 6, 6, generator=g, dtype=D)
    A = M @ M.transpose(-1, -2) + 0.1 * torch.eye(6, dtype=D)
    b = torch.randn(5, 6, 7, generator=g, dtype=D)
    x = spd_solve(A, b)
    torch.testing.assert_close(A @ x, b, rtol=0, atol=1e-11)
    torch.testing.assert_close(x, torch.linalg.solve(A, b), rtol=1e-10, atol=1e-12)


def test_hash_is_lowbias32_and_draws_look_random():
    def ref(x):
        m = 0xFFFFFFFF
        x &= m
        x ^= x >> 16
        x = (x * 0x7FEB352D) & m
        x ^= x >> 15
        x = (x * 0x846CA68B) & m
        return x ^ (x >> 16)

    xs = [0, 1, 2, 12345, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF] + list(range(1000, 100000, 997))
    assert hash32(torch.tensor(xs)).tolist() == [ref(x) for x in xs]
    key = stream_key(7, 2)
    c = torch.arange(100000)
    u, n = counter_uniform(key, c), counter_normal(key, c)
    assert 0 < float(u.min()) and float(u.max()) < 1 and abs(float(u.mean()) - 0.5) < 0.01
    assert abs(float(n.mean())) < 0.02 and abs(float(n.std()) - 1) < 0.02
    assert abs(float(torch.corrcoef(torch.stack([n[:-1], n[1:]]))[0, 1])) < 0.02
    assert not torch.equal(counter_normal(stream_key(8, 2), c[:10]), n[:10])
    torch.testing.assert_close(torch.jit.script(counter_normal)(key, c[:50]), n[:50], rtol=0, atol=0)


def test_scenario_forces_equal_the_demo_scenario(panda):
    """Same x, ẋ, ẍ, s and no noise: the demo's DemoScenario forces, bitwise; per-axis environments too."""
    per_axis = _small_cfg()
    per_axis.environment.C_e = [10.0, 20.0, 5.0]
    per_axis.environment.M_e = [0.0, 1.0, 0.5]
    for cfg in (_small_cfg(), per_axis):
        demo = DemoScenario(cfg, 1e-3)
        scen = ScenarioModule(cfg, torch.zeros(3, dtype=D), 1e-3)
        g = torch.Generator().manual_seed(1)
        x, xd, xdd = (0.05 * torch.randn(1, 3, generator=g, dtype=D) for _ in range(3))
        s = 0.1 * torch.randn(1, 3, 2, generator=g, dtype=D)
        ref = demo.forces(x, xd, xdd, s)
        got = scen.forces_at(x, xd, xdd, s, torch.zeros(1, 3, dtype=D))
        for a, b in zip(got, ref):
            torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_scenario_noise_and_segments_are_seeded_and_scripted():
    cfg = _small_cfg(noise=0.5)
    p0 = torch.tensor([0.3, 0.0, 0.5], dtype=D)
    runs = []
    for m in (ScenarioModule(cfg, p0, 1e-3), torch.jit.script(ScenarioModule(cfg, p0, 1e-3))):
        out = [m(torch.tensor(k * 1e-3, dtype=D), p0[None] + 0.01, torch.zeros(1, 3, dtype=D)) for k in range(400)]
        runs.append(torch.cat([torch.cat(o, -1) for o in out]))
    torch.testing.assert_close(runs[1], runs[0], rtol=0, atol=0)
    F_true, F_meas = runs[0][:, :3], runs[0][:, 3:]
    noise = (F_meas - F_true) / 0.5
    assert abs(float(noise.std()) - 1) < 0.1 and float(noise.abs().max()) > 0
    # a new segment every 100 steps: the true force jumps there (new target and environment position)
    jumps = (F_true[1:] - F_true[:-1]).abs().amax(-1)
    assert float(jumps[99]) > 10 * float(jumps[:99].max())
    cfg2 = _small_cfg(noise=0.5)
    cfg2.seed = 1
    other = ScenarioModule(cfg2, p0, 1e-3)(torch.tensor(0.0, dtype=D), p0[None], torch.zeros(1, 3, dtype=D))
    assert not torch.equal(other[1], runs[0][:1, 3:])


@pytest.mark.slow
def test_export_cli_writes_replayable_modules_and_check_rejects_a_tampered_csv(tmp_path, capsys):
    out = tmp_path / "exp"
    argv = ["--out", str(out), "--set", "phases.segment=0.1", "--set", "phases.collect=0.1",
            "--set", "phases.learn=0.0", "--set", "phases.apply=0.1", "--verify-steps", "30"]
    assert export_cli.main(argv) == 0
    meta = __import__("json").loads((out / "meta.json").read_text())
    assert meta["plant_xml"]["exact"] and meta["checks"]["script_vs_eager_max_abs_tau"] == 0.0
    assert meta["checks"]["export_vs_eager_max_abs_tau"] < 1e-9 and meta["dtype"] == "float64"
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(out / "plant.xml"))
    traj = closed_loop(torch.jit.load(str(out / "controller.ts")), torch.jit.load(str(out / "scenario.ts")), model, 150)
    csv = tmp_path / "trajectory.csv"
    write_trajectory_csv(csv, traj)
    back = read_trajectory_csv(csv)
    assert np.array_equal(back["q"], traj["q"]) and np.array_equal(back["tau"], traj["tau"])  # %.17g round-trips
    assert export_cli.main(["--out", str(out), "--check", str(csv)]) == 0
    assert "OK" in capsys.readouterr().out
    text = csv.read_text().splitlines()
    row = text[100].split(",")
    row[3] = repr(float(row[3]) + 1e-8)
    text[100] = ",".join(row)
    csv.write_text("\n".join(text) + "\n")
    assert export_cli.main(["--out", str(out), "--check", str(csv)]) == 1
    cap = capsys.readouterr()
    assert "FAILED" in cap.out
    err = [l for l in cap.err.splitlines() if l.startswith("error:")]
    assert len(err) == 1 and "--check" in err[0] and "departs from the Python replay" in err[0], cap.err
    with pytest.raises(ValueError, match="already holds"):
        export_cli.main(argv)
    with pytest.raises(ValueError, match="not a trajectory.csv"):
        export_cli.main(["--out", str(out), "--check", str(out / "meta.json")])


def test_deployed_double_loop_reset_restarts_the_sensor_and_the_command_path(panda):
    """reset() returns every state to t = 0, the sensor's noise stream and the delay line included."""
    from torch_hri.sim.sensing import SensingSection

    class Limits:
        torque_limit, velocity_limit = panda.torque_limit, panda.velocity_limit

    sensor, path = SensingSection(enabled=True, q_noise_std=1e-4).build(7, 3, 1e-3, model=Limits(), dtype=D)
    dl = DeployedDoubleLoop(_small_cfg(), panda=PandaModule(panda), sensor=sensor, command=path)
    inputs = _loop_inputs(panda, 5)
    with torch.no_grad():
        first = torch.cat([dl(*x) for x in inputs])
        dl.reset()
        again = torch.cat([dl(*x) for x in inputs])
    torch.testing.assert_close(again, first, rtol=0, atol=0)


# ---------------------------------------------------------------- the joint-torque force estimate inside the module

def _torque_estimate(panda, **kw):
    """The demo's eager estimate with every part on: noise, steps, offsets, clip, observer and output filter."""
    from torch_hri.sim.force_estimate import JointTorqueForceEstimate

    args = dict(tau_noise_std=0.05, tau_resolution=0.02, tau_offset=[0.3, -0.2, 0.1, 0.0, 0.5, -0.4, 0.2],
                observer_gain=150.0, cutoff_hz=30.0, pinv_damping=1e-3, torque_limit=panda.torque_limit, seed=3)
    args.update(kw)
    return JointTorqueForceEstimate(panda, 1e-3, **args)


class _EstimateStep(torch.nn.Module):
    """One sample as DoubleLoop.run makes it: the estimate at (q, q̇), then the torque sensors read τ."""

    def __init__(self, est):
        super().__init__()
        self.est = est

    def forward(self, q, qd, tau, k):
        F = self.est(q, qd)
        self.est.sense_torque(tau, k)
        return F


def _estimate_inputs(panda, steps=300):
    """Varied (q, q̇, τ, k): a swept posture, velocities with the sensing default's white noise (1e-3 rad/s), torques
    around gravity with every 37th sample beyond the wrist joints' 12 N·m clip (forces of tens of N: the
    tolerance is absolute)."""
    g = torch.Generator().manual_seed(0)
    ph = torch.arange(7, dtype=D)
    spike = torch.tensor([0.0] * 4 + [20.0] * 3, dtype=D)
    out = []
    for k in range(steps):
        q = panda.q_home[None] + 0.2 * torch.sin(0.3 * ph + 0.01 * k)
        qd = 0.5 * torch.cos(0.2 * ph + 0.01 * k)[None] + 1e-3 * torch.randn(1, 7, generator=g, dtype=D)
        tau = panda.gravity(q) + 5.0 * torch.randn(1, 7, generator=g, dtype=D) + (k % 37 == 36) * spike
        out.append((q, qd, tau, torch.tensor(k)))
    return out


@pytest.mark.parametrize("variant", ["all_on", "raw"])
def test_force_estimate_module_equals_the_eager_estimate(panda, pm, variant):
    """JointTorqueForceEstimateModule.from_estimate gives the F̂ of JointTorqueForceEstimate over 300 samples
    (eager and TorchScript bitwise, torch.export to 1e-12: its Cholesky solve), drawing the same torque noise
    from the step index as the eager estimate from its own count; a reset replays the run."""
    from torch_hri.deploy.force_estimate import JointTorqueForceEstimateModule

    kw = {} if variant == "all_on" else dict(observer_gain=1e3, cutoff_hz=None, pinv_damping=0.0)
    est = _torque_estimate(panda, **kw)
    module = JointTorqueForceEstimateModule.from_estimate(est, copy.deepcopy(pm))
    inputs = _estimate_inputs(panda)
    ref = []
    for q, qd, tau, _ in inputs:
        ref.append(est(q, qd))
        est.sense_torque(tau)
    ref = torch.cat(ref)
    step = _EstimateStep(copy.deepcopy(module))
    mods = {"eager": step, "script": torch.jit.script(_EstimateStep(copy.deepcopy(module))),
            "export": torch.export.export(_EstimateStep(copy.deepcopy(module)), inputs[0]).module()}
    for name, m in mods.items():
        with torch.no_grad():
            got = torch.cat([m(*x) for x in inputs])
        if name == "export":
            torch.testing.assert_close(got, ref, rtol=0, atol=1e-12, msg=name)
        else:
            torch.testing.assert_close(got, ref, rtol=0, atol=0, msg=name)
    # the module's own count (no k given) draws as the index does
    own = copy.deepcopy(module)
    with torch.no_grad():
        F_own = []
        for q, qd, tau, _ in inputs[:50]:
            F_own.append(own(q, qd))
            own.sense_torque(tau)
        step.est.reset()
        again = torch.cat([step(*x) for x in inputs[:50]])
    torch.testing.assert_close(torch.cat(F_own), ref[:50], rtol=0, atol=0)
    torch.testing.assert_close(again, ref[:50], rtol=0, atol=0)
    assert torch.equal(ref[0], torch.zeros(3, dtype=D))  # r starts at 0
    assert float(ref.abs().max()) > 1.0  # the inputs drive the observer


def _sensing_parts(panda, seed=0):
    """(JointSensor, CommandPath) of the sensing section with the Panda's limits, fresh."""
    from torch_hri.sim.sensing import SensingSection

    class Limits:
        torque_limit, velocity_limit = panda.torque_limit, panda.velocity_limit

    return SensingSection(enabled=True, seed=seed, q_noise_std=1e-4).build(7, 3, 1e-3, model=Limits(), dtype=D)


def _sensed_loop(cfg, panda, est=None, seed=0):
    """DeployedDoubleLoop with the sensing section's sensor and command path and, given, the estimate's module."""
    from torch_hri.deploy.force_estimate import JointTorqueForceEstimateModule

    pm = PandaModule(panda)
    sensor, path = _sensing_parts(panda, seed)
    fe = None if est is None else JointTorqueForceEstimateModule.from_estimate(est, pm)
    return DeployedDoubleLoop(cfg, panda=pm, sensor=sensor, command=path, force_estimate=fe)


def _reference_run_sensed(cfg, panda, inputs, est):
    """:func:`_reference_run` with sensing on and the joint-torque estimate: (τ applied, the estimates F̂)."""
    forces = []
    return _reference_run(cfg, panda, inputs, est=est, forces=forces), torch.cat(forces)


@pytest.mark.parametrize("output", ["reference", "measured"])
def test_deployed_double_loop_carries_the_joint_torque_force_estimate(panda, output):
    """Sensor + command path + joint-torque estimate inside the deployed step: eager == scripted (bitwise) ==
    torch.export (round-off) == the demo's eager components stepped in DoubleLoop.run's order, over 120 steps
    (outer samples every 10, a new episode at 100); the estimate reaches the torque, and reset() replays it."""
    cfg = _small_cfg(output=output)
    inputs = _loop_inputs(panda, 120)
    ref, F_hat = _reference_run_sensed(cfg, panda, inputs, _torque_estimate(panda))
    dl = _sensed_loop(cfg, panda, _torque_estimate(panda))
    mods = {"eager": copy.deepcopy(dl), "script": torch.jit.script(copy.deepcopy(dl))}
    if output == "reference":  # one export keeps the file fast (the traced code is the same for both)
        mods["export"] = torch.export.export(copy.deepcopy(dl), inputs[0]).module()
    for name, m in mods.items():
        with torch.no_grad():
            got = torch.cat([m(*x) for x in inputs])
        torch.testing.assert_close(got, ref, rtol=0, atol=0 if name == "script" else 1e-10, msg=f"{output}/{name}")
    with torch.no_grad():
        again = mods["eager"]
        again.reset()
        torch.testing.assert_close(torch.cat([again(*x) for x in inputs]), ref, rtol=0, atol=1e-10)
        wrist = torch.cat([_sensed_loop(cfg, panda)(*x) for x in inputs])
    assert float(F_hat.abs().max()) > 1.0  # a real force reading ...
    assert float((wrist - ref).abs().max()) > 1e-3  # ... that the loop acts on instead of the input F


def test_deployed_double_loop_ignores_the_force_input_with_the_estimate(panda):
    """With the estimate on, the input F does not change τ (eager and scripted, bitwise); without it, it does."""
    cfg = _small_cfg()
    inputs = _loop_inputs(panda, 60)
    g = torch.Generator().manual_seed(5)
    other = [(q, qd, 50.0 * torch.randn(1, 3, generator=g, dtype=D), t) for q, qd, _, t in inputs]
    dl = _sensed_loop(cfg, panda, _torque_estimate(panda))
    plain = _sensed_loop(cfg, panda)
    with torch.no_grad():
        for make in (copy.deepcopy, lambda m: torch.jit.script(copy.deepcopy(m))):
            a, b = make(dl), make(dl)
            torch.testing.assert_close(torch.cat([b(*x) for x in other]), torch.cat([a(*x) for x in inputs]),
                                       rtol=0, atol=0)
        c, d = copy.deepcopy(plain), copy.deepcopy(plain)
        diff = torch.cat([c(*x) for x in inputs]) - torch.cat([d(*x) for x in other])
    assert float(diff.abs().max()) > 1e-3  # the wrist reading does drive the loop without the estimate


def test_build_modules_puts_the_force_estimate_inside_and_says_so():
    """build_modules: sensing.force_source = joint_torque_estimate puts the demo's estimate (build_force_estimate
    on the same Panda and plant) inside the controller; wrist_ft leaves it out; the metadata wording follows."""
    from torch_hri.deploy.force_estimate import JointTorqueForceEstimateModule
    from torch_hri.sim.force_estimate import build_force_estimate

    cfg = _small_cfg()
    cfg.sensing.enabled = True
    _, ctrl, _, _, _, _ = export_cli.build_modules(cfg)
    assert ctrl.force_estimate is None and not cfg.sensing.estimates_force
    cfg.sensing.force_source = "joint_torque_estimate"
    cfg2, ctrl, _, _, _, _ = export_cli.build_modules(cfg)
    fe = ctrl.force_estimate
    assert isinstance(fe, JointTorqueForceEstimateModule) and cfg2.sensing.estimates_force
    assert fe.panda is ctrl.panda  # the controller's nominal model
    from torch_hri.sim.mujoco_plant import MujocoPlant

    panda = Panda(build_chain=False)
    plant = MujocoPlant(1, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed, kinematics=panda)
    est = build_force_estimate(cfg.sensing, panda, plant)
    for name in ("sigma", "resolution", "offset", "damping", "torque_limit"):
        torch.testing.assert_close(getattr(fe, name), getattr(est, name), rtol=0, atol=0, msg=name)
    assert (fe.a_obs, fe.a_f, fe.lam2, fe.key, fe.clip) == (est.a_obs, est.a_f, est.lam2, est.key, True)
