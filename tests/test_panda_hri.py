"""Simulated human (spring-damper + sensor noise) and environment contact model."""

import pytest
import torch

from torch_hri.hri import EnvironmentConfig, EnvironmentContact, HumanConfig, SimulatedHuman


def test_human_spring_damper_and_noise():
    h = SimulatedHuman(HumanConfig(stiffness=300.0, damping=30.0, noise_std=0.0, max_force=1e9))
    x = torch.tensor([[0.5, 0.0, 0.5]], dtype=torch.float64)
    xh = x + torch.tensor([[0.01, -0.02, 0.0]], dtype=torch.float64)
    xd = torch.tensor([[0.1, 0.0, 0.0]], dtype=torch.float64)
    F, Fm = h.force(x, xd, xh, torch.zeros_like(xd))
    assert torch.allclose(F, torch.tensor([[3.0 - 3.0, -6.0, 0.0]], dtype=torch.float64))
    assert torch.equal(F, Fm)
    g = torch.Generator().manual_seed(0)
    noisy = SimulatedHuman(HumanConfig(noise_std=0.5, max_force=1e9), generator=g)
    xs = x.expand(20000, 3)
    F, Fm = noisy.force(xs, torch.zeros_like(xs), xs, torch.zeros_like(xs))
    assert F.abs().max() == 0
    assert abs(float(Fm.std()) - 0.5) < 0.01 and abs(float(Fm.mean())) < 0.01
    clip = SimulatedHuman(HumanConfig(max_force=5.0))
    F, _ = clip.force(x, xd, x + 1.0, torch.zeros_like(xd))
    assert float(F.abs().max()) == 5.0
    with pytest.raises(ValueError, match="x_h: expected shape"):
        h.force(x, xd, xh[:, :2], xd)
    with pytest.raises(ValueError, match="stiffness"):
        SimulatedHuman(HumanConfig(stiffness=-1.0))


def test_environment_force():
    env = EnvironmentContact(EnvironmentConfig(x_e=(0.0, 0.0, 0.3), active_axes=(False, False, True)))
    x = torch.tensor([0.5, 0.1, 0.31], dtype=torch.float64)
    xd = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)
    xdd = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    F = env.force(x, xd, xdd)
    # −(M_e ẍ + C_e ẋ + G_e (x − x_e)) = −(2 + 1 + 1) on z, 0 elsewhere
    assert torch.allclose(F, torch.tensor([0.0, 0.0, -4.0], dtype=torch.float64))
    assert torch.allclose(env.force(x, xd), torch.tensor([0.0, 0.0, -2.0], dtype=torch.float64))
