"""The fixed circle task: IK references consistent with the Cartesian circle, the paper's force."""

import math

import pytest
import torch

from torch_hri.robots.panda import Panda
from torch_hri.tasks import CircleTask, CircleTaskConfig, paper_disturbance


@pytest.fixture(scope="module")
def task_ref():
    panda = Panda(build_chain=False)
    task = CircleTask(panda)
    t = torch.arange(0.0, 5.0, 0.01, dtype=torch.float64)
    return panda, task, task.joint_reference(t)


def test_cartesian_circle_geometry(task_ref):
    panda, task, ref = task_ref
    c = task.centre
    assert torch.allclose(c, torch.tensor([0.5545, 0.0, 0.5211], dtype=c.dtype), atol=1e-4)
    d = ref.x_d - c
    assert d[:, 0].abs().max() < 1e-15  # the y-z plane
    assert ((d.norm(dim=-1) - 0.1).abs().max()) < 1e-12
    # period 5 s: the point returns, and the speed is r·ω
    x5, xd5, _ = task.cartesian(torch.tensor([5.0], dtype=torch.float64))
    assert (x5[0] - ref.x_d[0]).abs().max() < 1e-12
    assert abs(float(ref.xd_d.norm(dim=-1).mean()) - 0.1 * 2 * math.pi / 5) < 1e-12


def test_ik_reference_tracks_the_circle(task_ref):
    panda, task, ref = task_ref
    assert ref.converged and float(ref.ik_residual.max()) < 1e-9
    p, R = panda.fk(ref.q_r)
    assert (p - ref.x_d).abs().max() < 1e-9
    assert (R - task.rotation).abs().max() < 1e-9
    assert bool(((ref.q_r > panda.q_min) & (ref.q_r < panda.q_max)).all())


def test_reference_derivatives_are_consistent(task_ref):
    panda, task, ref = task_ref
    J = panda.jacobian6(ref.q_r)
    v = (J @ ref.qd_r[..., None])[..., 0]
    assert (v[:, :3] - ref.xd_d).abs().max() < 1e-9 and v[:, 3:].abs().max() < 1e-9
    Jd = panda.jacobian_dot(ref.q_r, ref.qd_r)
    a = (J @ ref.qdd_r[..., None])[..., 0] + (Jd @ ref.qd_r[..., None])[..., 0]
    assert (a[:, :3] - ref.xdd_d).abs().max() < 1e-8 and a[:, 3:].abs().max() < 1e-8
    # and they are the time derivatives of q_r itself (null-space motion included): central differences
    fd = (ref.q_r[2:] - ref.q_r[:-2]) / 0.02
    assert (fd - ref.qd_r[1:-1]).abs().max() < 2e-4  # O(h²) with h = 10 ms
    fdd = (ref.qd_r[2:] - ref.qd_r[:-2]) / 0.02
    assert (fdd - ref.qdd_r[1:-1]).abs().max() < 1e-3
    assert ref.qd_r.abs().max() > 0.1  # the reference really moves


def test_paper_disturbance_and_bad_config():
    t = torch.tensor([0.0, math.pi / 2])
    f = paper_disturbance(t)
    assert torch.allclose(f, torch.tensor([[1.0, 1.5, 0.0], [2.0, 0.5, 0.0]]), atol=1e-7)
    with pytest.raises(ValueError, match="radius"):
        CircleTask(Panda(build_chain=False), CircleTaskConfig(radius=-1.0))
    with pytest.raises(ValueError, match="t: expected a 1-D"):
        CircleTask(Panda(build_chain=False)).joint_reference(torch.zeros(2, 2))
