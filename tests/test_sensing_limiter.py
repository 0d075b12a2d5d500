"""The command path (libfranka-like low-pass, rate limiter, clip, velocity guard, delay) against a
hand-written reference, the sensor's quantisation and noise statistics, and the stream metrics."""

import math

import pytest
import torch

from torch_hri.torchscript import script as quiet_jit_script
from torch import nn
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torch_hri.sim.libfranka import (JointVelocityGuard, TorqueRateLimiter, high_frequency_rms, lowpass_gain,
                                     torque_rate_metrics, velocity_limit_violations)
from torch_hri.sim.sensing import CommandPath, JointSensor, SensingSection, resolve_per_joint


def reference_limiter(cmds, rate, lim, dt, cutoff):
    """libfranka's torque path written out per scalar: lowpassFilter, limitRate, then the clip."""
    out, last = [], None
    for c in cmds:
        if last is None:
            y = c
        else:
            x = c
            if cutoff is not None:
                a = dt / (dt + 1.0 / (2 * math.pi * cutoff))
                x = last + a * (c - last)
            d = (x - last) / dt
            y = last + max(min(d, rate), -rate) * dt
        y = max(min(y, lim), -lim)
        out.append(y)
        last = y
    return out


@pytest.mark.parametrize("cutoff", [None, 100.0, 10.0])
def test_limiter_matches_the_reference(cutoff):
    g = torch.Generator().manual_seed(1)
    T, B, n = 200, 3, 2
    cmds = 30 * torch.randn(T, B, n, generator=g, dtype=torch.float64).cumsum(0) / 5
    rate, lim, dt = 1000.0, 40.0, 1e-3
    L = TorqueRateLimiter(n, rate, lim, dt, cutoff)
    L.reset([B])
    got = torch.stack([L(c)[0] for c in cmds])
    for b in range(B):
        for j in range(n):
            ref = reference_limiter(cmds[:, b, j].tolist(), rate, lim, dt, cutoff)
            assert torch.allclose(got[:, b, j], torch.tensor(ref, dtype=torch.float64), atol=1e-12, rtol=0)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(-500, 500), min_size=2, max_size=40), st.floats(10.0, 5000.0), st.floats(1.0, 100.0),
       st.sampled_from([torch.float32, torch.float64]))
def test_limiter_properties(cmds, rate, lim, dtype):
    """Every sent torque is within the magnitude limit and moves at most ρ·dt; a command that keeps
    within both passes unchanged."""
    dt = 1e-3
    L = TorqueRateLimiter(1, rate, lim, dt, dtype=dtype)
    L.reset([1])
    prev = None
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    for c in cmds:
        x = torch.tensor([[c]], dtype=dtype)
        y, clipped = L(x)
        assert y.dtype == dtype
        v = float(y)
        assert abs(v) <= lim * (1 + tol)
        if prev is not None:
            assert abs(v - prev) <= rate * dt * (1 + tol) + tol
            feasible = abs(c - prev) <= rate * dt and abs(c) <= lim
            if feasible:
                assert v == pytest.approx(c, abs=tol * max(1.0, abs(c)))
            if abs(c - prev) > rate * dt * 1.001:
                assert bool(clipped)
            elif abs(c - prev) < rate * dt * 0.999:
                assert not bool(clipped)
        prev = v


def test_limiter_first_sample_and_reset():
    L = TorqueRateLimiter(2, 1000.0, [87.0, 12.0])
    L.reset([1])
    y, c = L(torch.tensor([[50.0, 50.0]], dtype=torch.float64))
    assert y.tolist() == [[50.0, 12.0]] and not c.any()  # no predecessor: the clip only
    y, c = L(torch.tensor([[0.0, 0.0]], dtype=torch.float64))
    assert y.tolist() == [[49.0, 11.0]] and c.all()
    L.reset([1])
    y, _ = L(torch.tensor([[0.0, 0.0]], dtype=torch.float64))
    assert y.tolist() == [[0.0, 0.0]]
    assert lowpass_gain(1e-3, 100.0) == pytest.approx(1e-3 / (1e-3 + 1 / (200 * math.pi)))
    with pytest.raises(ValueError, match="max_rate"):
        TorqueRateLimiter(2, [1.0, -1.0])
    with pytest.raises(ValueError, match="cutoff_hz"):
        TorqueRateLimiter(2, cutoff_hz=0.0)


def test_velocity_guard():
    G = JointVelocityGuard(2, [2.0, 1.0], [10.0, 0.0], soft_ratio=0.5)
    tau = torch.tensor([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    qd = torch.tensor([[0.9, 3.0], [1.5, 0.0], [-3.0, -2.0]], dtype=torch.float64)
    out = G(tau, qd)
    # joint 1: soft limit 1 rad/s, D = 10: brake only on the excess; joint 2: D = 0, untouched
    assert torch.allclose(out, torch.tensor([[1.0, 1.0], [1.0 - 5.0, 1.0], [1.0 + 20.0, 1.0]], dtype=torch.float64))
    assert G.violations(qd).tolist() == [[False, True], [False, False], [True, True]]
    assert velocity_limit_violations(qd[None], G.max_velocity) == 3
    # continuous in q̇ at the soft limit (adds no torque step)
    a, b = G(tau[:1], torch.tensor([[1.0 - 1e-9, 0.0]], dtype=torch.float64)), G(tau[:1], torch.tensor([[1.0 + 1e-9, 0.0]], dtype=torch.float64))
    assert (a - b).abs().max() < 1e-7


def test_command_path_delay_and_scripting():
    path = CommandPath(1, TorqueRateLimiter(1, 1000.0, 10.0), None, delay=True)
    path.reset([1])
    seq = [path(torch.tensor([[v]], dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64)) for v in (5.0, 7.0, 20.0)]
    assert [float(s[0]) for s in seq] == [5.0, 7.0, 20.0]  # sent: before the limiter
    assert [float(s[1]) for s in seq] == [5.0, 5.0, 6.0]  # applied: limited, one sample late
    scripted = quiet_jit_script(CommandPath(1, TorqueRateLimiter(1, 1000.0, 10.0), JointVelocityGuard(1, 2.0, 5.0), True))
    scripted.reset([1])
    s = scripted(torch.tensor([[5.0]], dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64))
    assert float(s[1]) == 5.0
    sensor = quiet_jit_script(JointSensor(2, 3, q_resolution=1e-3, q_noise_std=1e-4, seed=3))
    sensor.reset([4])
    qm, dqm, fm = sensor(torch.zeros(4, 2, dtype=torch.float64), torch.zeros(4, 2, dtype=torch.float64),
                         torch.zeros(4, 3, dtype=torch.float64))
    assert qm.shape == (4, 2) and fm.shape == (4, 3)


def test_sensor_quantisation_and_noise_statistics():
    n, B, T = 3, 2000, 5
    s = JointSensor(n, 3, q_resolution=[1e-3, 0.0, 1e-4], q_noise_std=0.0, dq_noise_std=[0.01, 0.02, 0.0],
                    f_noise_std=0.5, seed=7)
    s.reset([B])
    g = torch.Generator().manual_seed(0)
    q = torch.rand(B, n, generator=g, dtype=torch.float64)
    qd = torch.randn(B, n, generator=g, dtype=torch.float64)
    f = torch.zeros(B, 3, dtype=torch.float64)
    qm, dqm, fm = s(q, qd, f)
    # quantised to the grid, error at most half a step, uniform (std Δ/√12)
    assert torch.allclose(qm[:, 0] / 1e-3, torch.round(qm[:, 0] / 1e-3), atol=1e-9)
    assert (qm[:, 0] - q[:, 0]).abs().max() <= 0.5e-3 + 1e-12
    assert float((qm[:, 0] - q[:, 0]).std()) == pytest.approx(1e-3 / math.sqrt(12), rel=0.1)
    assert torch.equal(qm[:, 1], q[:, 1])
    e = dqm - qd
    assert float(e[:, 0].std()) == pytest.approx(0.01, rel=0.08) and float(e[:, 1].std()) == pytest.approx(0.02, rel=0.08)
    assert float(e[:, 2].abs().max()) == 0.0 and abs(float(e[:, 0].mean())) < 0.01 * 4 / math.sqrt(B)
    assert float(fm.std()) == pytest.approx(0.5, rel=0.05)
    # reproducible: a reset restarts the stream; another seed differs; float32 sees the same sequence
    s.reset([B])
    again = s(q, qd, f)
    assert torch.equal(again[1], dqm) and torch.equal(again[2], fm)
    other = JointSensor(n, 3, dq_noise_std=0.01, seed=8)
    other.reset([B])
    assert not torch.allclose(other(q, qd, f)[1], dqm)
    s32 = JointSensor(n, 3, q_resolution=[1e-3, 0.0, 1e-4], dq_noise_std=[0.01, 0.02, 0.0], f_noise_std=0.5, seed=7,
                      dtype=torch.float32)
    s32.reset([B])
    out32 = s32(q.float(), qd.float(), f.float())
    assert out32[1].dtype == torch.float32 and torch.allclose(out32[1].double(), dqm, atol=1e-5)
    del T


def test_sensor_difference_velocity():
    s = JointSensor(1, 1, dt=1e-3, q_resolution=1e-4, dq_source="difference")
    s.reset([1])
    q = torch.tensor([[0.0]], dtype=torch.float64)
    _, dq0, _ = s(q, torch.tensor([[0.3]], dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64))
    assert float(dq0) == 0.3  # the first reading has no predecessor
    _, dq1, _ = s(q + 0.00123, torch.zeros(1, 1, dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64))
    assert float(dq1) == pytest.approx(0.0012 / 1e-3)  # the quantised difference


def test_metrics_and_section():
    tau = torch.zeros(4, 1, 2, dtype=torch.float64)
    tau[1, 0, 0], tau[2, 0, 0], tau[3, 0, 1] = 0.5, 2.0, -1.5
    m = torque_rate_metrics(tau, 1e-3)
    assert m["max_torque_rate"] == pytest.approx([2000.0, 1500.0])
    assert m["torque_rate_violations"] == 3  # 1.5 and 2 N·m steps on joint 1, the −1.5 step on joint 2
    t = torch.arange(4000, dtype=torch.float64) * 1e-3
    x = (2.0 + torch.sin(2 * math.pi * 1.0 * t) + 0.3 * torch.sin(2 * math.pi * 20.0 * t))[:, None]
    assert float(high_frequency_rms(x, 1e-3, 5.0)[0]) == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert float(high_frequency_rms(x, 1e-3, 30.0)[0]) == pytest.approx(0.0, abs=1e-12)
    assert resolve_per_joint("k", None, 3, lambda: torch.tensor([1.0, 2.0, 3.0])) == [1.0, 2.0, 3.0]
    assert resolve_per_joint("k", 2.0, 2) == [2.0, 2.0] and resolve_per_joint("k", None, 2) is None
    with pytest.raises(ValueError, match="k: expected a scalar or 3 values"):
        resolve_per_joint("k", [1.0], 3)
    with pytest.raises(ValueError, match="sensing.dq_source"):
        SensingSection(dq_source="magic").validate()
    with pytest.raises(ValueError, match="sensing.velocity_limit"):
        SensingSection(velocity_limit=[1.0, -2.0]).validate()
    sensor, path = SensingSection(velocity_limit=2.0).build(2, 3, 1e-3)
    assert path.guard is not None and path.limiter is not None and path.delay
    assert SensingSection(enabled=False).build(2, 3, 1e-3) == (None, None)


def test_sensor_noise_is_the_counter_stream_and_exports():
    """The documented draw (sample k: normals of counters k·c … k·c + c − 1 of stream STREAM_SENSOR, q's then
    q̇'s then f's) is what the module adds; a reset restarts it; scripted and ``torch.export``-ed modules
    (branch-free on ``primed``) give the eager numbers, also through the difference velocity and a delay."""
    from torch_hri.deploy.controller import StateCommit
    from torch_hri.prng import counter_normal, stream_key
    from torch_hri.sim.sensing import STREAM_SENSOR

    n, m, B = 3, 2, 4
    std_q, std_dq, std_f = torch.tensor([1e-3, 2e-3, 0.0]), torch.tensor([0.1, 0.0, 0.3]), torch.tensor([0.5, 0.7])
    s = JointSensor(n, m, q_noise_std=std_q.tolist(), dq_noise_std=std_dq.tolist(), f_noise_std=std_f.tolist(), seed=11)
    s.reset([B])
    g = torch.Generator().manual_seed(2)
    xs = [tuple(torch.randn(B, k, generator=g, dtype=torch.float64) for k in (n, n, m)) for _ in range(5)]
    out = [s(*x) for x in xs]
    key, c = stream_key(11, STREAM_SENSOR), 2 * B * n + B * m
    for k in (0, 4):
        z = counter_normal(key, k * c + torch.arange(c))
        q, qd, f = xs[k]
        torch.testing.assert_close(out[k][0], q + z[:B * n].reshape(B, n) * std_q, rtol=0, atol=1e-15)
        torch.testing.assert_close(out[k][1], qd + z[B * n:2 * B * n].reshape(B, n) * std_dq, rtol=0, atol=1e-15)
        torch.testing.assert_close(out[k][2], f + z[2 * B * n:].reshape(B, m) * std_f, rtol=0, atol=1e-15)
    s.reset([B])
    assert torch.equal(s(*xs[0])[1], out[0][1])

    def make():
        sensor = JointSensor(n, m, q_resolution=1e-4, q_noise_std=1e-4, f_noise_std=0.2, dq_source="difference",
                             dq_cutoff_hz=50.0, seed=5)
        path = CommandPath(n, TorqueRateLimiter(n, 1000.0, 5.0, cutoff_hz=100.0),
                           JointVelocityGuard(n, 1.0, 10.0), delay=True)

        class Both(nn.Module):
            def __init__(self):
                super().__init__()
                self.sensor, self.path = sensor, path

            def forward(self, q, qd, f, tau):
                q_m, qd_m, f_m = self.sensor(q, qd, f)
                sent, applied, clipped = self.path(tau * (1 + q_m.sum(-1, keepdim=True)), qd_m)
                return q_m, qd_m, f_m, applied, clipped

        mod = Both()
        mod.sensor.reset([B])
        mod.path.reset([B])
        return mod

    seq = [x + (30 * torch.randn(B, n, generator=g, dtype=torch.float64),) for x in xs]
    eager = make()
    ref = [eager(*x) for x in seq]
    assert any(bool(r[4].any()) for r in ref)  # the rate limit acts on these commands
    scripted = quiet_jit_script(make())

    class Committed(nn.Module):  # how the deployed step exports rebound state (torch_hri.deploy.controller)
        def __init__(self, inner):
            super().__init__()
            self.inner = inner
            self._commit = StateCommit(inner)

        def forward(self, *x):
            snap = self._commit.snapshot()
            out = tuple(o.clone() for o in self.inner(*x))
            self._commit.commit(snap)
            return out

    prog = torch.export.export(Committed(make()), seq[0]).module()
    for name, mod in (("script", scripted), ("export", prog)):
        for i, (x, r) in enumerate(zip(seq, ref)):
            for j, (a, b) in enumerate(zip(mod(*x), r)):
                torch.testing.assert_close(a, b, rtol=0, atol=1e-13, msg=f"{name} step {i} output {j}")


def test_state_of_another_batch_shape():
    """Unprimed, a state sized for another batch stands aside (the where discards it); primed, it is an error."""
    lim = TorqueRateLimiter(2, 1000.0, 10.0)
    lim.reset([4])
    out, clipped = lim(torch.full((3, 2), 20.0, dtype=torch.float64))
    assert out.shape == (3, 2) and float(out.max()) == 10.0 and not bool(clipped.any())
    with pytest.raises(ValueError, match="TorqueRateLimiter: input of shape"):
        lim(torch.zeros(2, dtype=torch.float64))
    s = JointSensor(2, 3, dq_source="difference")
    s.reset([4])
    qm, dqm, _ = s(torch.zeros(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
    assert dqm.shape == (2,) and torch.equal(dqm, torch.ones(2, dtype=torch.float64))


def test_eager_block_draws_equal_the_per_sample_draws():
    """Eager calls serve the noise from blocks of samples (the generator is stateless): across block
    boundaries, after a reset and for a new batch shape they give the bits of the scripted per-sample draw."""
    import copy

    from torch_hri.prng import counter_normal, stream_key
    from torch_hri.sim import sensing

    B, n, m = 100, 7, 3
    c = 2 * B * n + B * m
    assert sensing._BLOCK_ENTRIES // c < 25  # the run below crosses block boundaries
    eager = JointSensor(n, m, q_noise_std=1e-3, dq_noise_std=1e-2, f_noise_std=0.1, seed=4)
    scripted = quiet_jit_script(copy.deepcopy(eager))
    g = torch.Generator().manual_seed(3)
    for shape in ([B], [B], [2]):
        eager.reset(shape)
        scripted.reset(shape)
        for k in range(25):
            x = tuple(torch.randn(shape + [d], generator=g, dtype=torch.float64) for d in (n, n, m))
            a, b = eager(*x), scripted(*x)
            assert all(torch.equal(u, v) for u, v in zip(a, b)), (shape, k)
    key, c2 = stream_key(4, sensing.STREAM_SENSOR), 2 * 2 * n + 2 * m
    z = counter_normal(key, 24 * c2 + torch.arange(c2))
    torch.testing.assert_close(a[2] - x[2], z[2 * 2 * n:].reshape(2, m) * 0.1, rtol=0, atol=1e-15)


def test_command_metrics_report_the_network_torque_rate_on_its_own():
    """p99_network_torque_rate and network_torque_rate_violations are of the network's torque ŴᵀS alone
    (numpy's percentile as the reference), next to the command's; a log without it reports null."""
    import types

    import numpy as np

    from torch_hri.sim.sensing import command_metrics

    g = torch.Generator().manual_seed(5)
    T, n, dt = 400, 3, 1e-3
    nn_out = torch.cumsum(torch.randn(T, 1, n, generator=g, dtype=torch.float64) * 0.3, 0)  # |Δ| ~ 0.3 N·m
    fb = torch.cumsum(torch.randn(T, 1, n, generator=g, dtype=torch.float64) * 0.05, 0)
    log = types.SimpleNamespace(tau_cmd=fb + nn_out, nn_out=nn_out, qd=torch.zeros(T, 1, n, dtype=torch.float64),
                                rate_clipped=None)
    m = command_metrics(log, dt, {"max_torque_rate": [1000.0] * n, "velocity_limit": None})
    r = np.abs(np.diff(nn_out[:, 0].numpy(), axis=0)) / dt
    assert m["p99_network_torque_rate"] == pytest.approx(np.percentile(r, 99), rel=1e-12)
    assert m["network_torque_rate_violations"] == int((r > 1000.0).sum()) > 0
    rc = np.abs(np.diff((fb + nn_out)[:, 0].numpy(), axis=0)) / dt
    assert m["p99_torque_rate"] == pytest.approx(np.percentile(rc, 99), rel=1e-12)
    del log.nn_out
    m = command_metrics(log, dt, {"max_torque_rate": [1000.0] * n, "velocity_limit": None})
    assert m["p99_network_torque_rate"] is None and m["network_torque_rate_violations"] is None
