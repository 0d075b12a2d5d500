"""torch_hri.inner.defaults: the model-derived per-joint settings, from MuJoCo's own M(q_home).

The joint inertias come from ``mj_fullM`` at the home keyframe (independent of our dynamics), the
torque limits from the actuators; every rule of the module docstring is recomputed here in numpy.
"""

import math

import mujoco
import numpy as np
import pytest

from torch_hri.inner.defaults import GainRules, adaptation_gain_scale, derive_gains
from torch_hri.resources import asset_path
from torch_hri.robots.serial_arm import SerialArm
from torch_hri.sim.mujoco_compat import full_mass_matrix


@pytest.mark.parametrize("name", ["panda.xml", "ur5e.xml"])
@pytest.mark.parametrize("dt", [1e-3, 2e-3])
def test_rules_match_an_independent_computation(name, dt):
    arm = SerialArm.from_file(asset_path(name))
    m_model = arm.model
    d = mujoco.MjData(m_model)
    d.qpos[:] = arm.spec.q_home
    mujoco.mj_forward(m_model, d)
    M = np.zeros((arm.n_dof, arm.n_dof))
    full_mass_matrix(m_model, d, M)
    m = np.diag(M)
    tau = arm.spec.torque_limit
    r = GainRules()
    g = derive_gains(arm, dt, bound_margin=0.05)
    K = np.minimum(m * r.omega_k**2, tau / r.e_sat)
    np.testing.assert_allclose(g.K.numpy(), K, rtol=1e-10)
    np.testing.assert_allclose(g.D.numpy(), 2 * np.sqrt(K * m), rtol=1e-10)
    np.testing.assert_allclose(g.K_I.numpy(), 10 * K, rtol=1e-10)
    lag = 2.5 * dt + 1 / (2 * math.pi * 100.0)
    K2 = np.minimum(0.46 * tau, m / (4 * lag))
    np.testing.assert_allclose(g.K2.numpy(), K2, rtol=1e-10)
    ka = arm.spec.q_home - (arm.spec.q_min + 0.05)
    kb = (arm.spec.q_max - 0.05) - arm.spec.q_home
    lam = np.minimum(200.0, (0.3 / lag) ** 2 * m / K2)
    # one z1 gain for both learned laws: the larger of the unmatched rules' (ABLF min(λ, 50 k_a k_b), comparator
    # min(λ, 50)); the ABLF's k_i gives it at home, the comparator's k less 1/K2 (its −z1 term adds the 1 to 1 + K2 k)
    z1 = np.maximum(np.minimum(lam, 50.0 * ka * kb), np.minimum(lam, 50.0))
    np.testing.assert_allclose(g.k.numpy(), z1 - 1.0 / K2, rtol=1e-10)
    np.testing.assert_allclose(g.k_i.numpy(), z1 / (ka * kb), rtol=1e-10)
    # every k_a k_b exceeds 1 rad² at home on both arms: the ABLF's k_i is the unmatched rule's
    assert (ka * kb > 1).all()
    np.testing.assert_allclose(g.k_i.numpy(), np.minimum(50.0, lam / (ka * kb)), rtol=1e-10)
    # the linearised joint loop at home: natural frequency within φ / τ_lag, effective gain ≤ λ_1
    omega = np.sqrt(g.K2.numpy() * g.k_i.numpy() * ka * kb / m)
    assert (omega * lag <= 0.3 + 1e-9).all() and (g.k_i.numpy() * ka * kb <= 200 + 1e-9).all()
    assert (adaptation_gain_scale(arm).numpy() == 1.0).all()  # both arms: every joint at least 0.1 kg m^2


def test_light_joints_adapt_slower_and_bad_inputs(tmp_path):
    arm = SerialArm.from_file(asset_path("ur5e.xml"))
    arm_light = SerialArm.from_file(asset_path("ur5e.xml"))
    arm_light.model.dof_armature[:] = 0.0  # the copy inside SerialArm is what _armature came from
    arm_light._armature = np.zeros(6)
    arm_light._cache.clear()
    s = adaptation_gain_scale(arm_light)
    assert (s < 1).any() and (s > 0).all()
    with pytest.raises(ValueError, match="dt"):
        derive_gains(arm, 0.0)
