"""The collect phase's exploration (``outer.exploration``): Sec. 4.2's series and the per-axis multisine,
checked with numpy's FFT and sample statistics, not with the formula that made them."""

import math

import numpy as np
import pytest
import torch

from torch_hri.config import apply_overrides
from torch_hri.hri.config import HRIDemoConfig, validate_config
from torch_hri.hri.scenario import DemoScenario


def _signal(cfg, n):
    scen = DemoScenario(cfg, 1e-3)
    return torch.stack([scen.exploration(k) for k in range(n)]).numpy()     # (n, 3)


def test_paper_series_is_the_same_on_every_axis_and_mostly_above_11_hz():
    cfg = HRIDemoConfig()
    e = _signal(cfg, 3000)
    assert e.shape == (3000, 3) and np.array_equal(e[:, 0], e[:, 1]) and np.array_equal(e[:, 0], e[:, 2])
    assert e[7, 0] == pytest.approx(sum(math.sin(7 * w) / w for w in range(1, 11)), abs=1e-12)
    f = np.fft.rfftfreq(3000, cfg.outer.h)
    P = np.abs(np.fft.rfft(e[:, 0])) ** 2
    assert P[f > 11].sum() / P.sum() > 0.8      # ω = 1..10 rad per sample at h = 10 ms: 11-48 Hz but one alias


def test_multisine_rms_band_and_uncorrelated_axes():
    cfg = apply_overrides(HRIDemoConfig(), ["outer.exploration=multisine", "outer.explore_band_hz=[0.2,3.0]",
                                            "outer.explore_components=10", "outer.explore_scale=1.8"])
    validate_config(cfg)
    n = 3000                                      # 30 s at h = 10 ms, the default collect
    e = _signal(cfg, n)
    rms = np.sqrt((e ** 2).mean(0))
    np.testing.assert_allclose(rms, 1.8, rtol=0.03)
    assert np.abs(e).max() < 3.0 * 1.8            # Schroeder's phases: crest factor well below √(2n) = 4.5
    f = np.fft.rfftfreq(n, cfg.outer.h)
    P = np.abs(np.fft.rfft(e, axis=0)) ** 2
    inband = (f >= 0.15) & (f <= 3.2)
    assert (P[inband].sum(0) / P.sum(0) > 0.97).all()
    C = np.corrcoef(e.T)
    assert np.abs(C[np.triu_indices(3, 1)]).max() < 0.05


@pytest.mark.parametrize("bad, key", [("outer.explore_band_hz=[0,3]", "outer.explore_band_hz"),
                                      ("outer.explore_band_hz=[2,60]", "outer.explore_band_hz"),
                                      ("outer.explore_band_hz=[3,2]", "outer.explore_band_hz"),
                                      ("outer.explore_band_hz=[1,1]", "outer.explore_band_hz"),
                                      ("outer.explore_components=0", "outer.explore_components"),
                                      ("outer.exploration=chirp", "outer.exploration"),
                                      ("outer.intercept=per_axis", "outer.intercept")])
def test_bad_exploration_keys_name_the_key(bad, key):
    cfg = apply_overrides(HRIDemoConfig(), ["outer.exploration=multisine", bad])
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        validate_config(cfg)


def test_the_force_noise_the_flags_assume_follows_the_source():
    """The outer loop's honesty flags take the wrist sensor's noise as given, and the joint-torque estimate's as
    nonzero and of unknown size (its error is bias and model mismatch, no std the learner knows)."""
    from torch_hri.hri.outer_learning import claimed_force_noise
    from torch_hri.outer.diagnostics import assess_bellman

    cfg = HRIDemoConfig()
    assert claimed_force_noise(cfg) == cfg.human.noise_std == 0.1
    on = apply_overrides(cfg, ["sensing.enabled=true", "sensing.f_noise_std=0.05"])
    assert claimed_force_noise(on) == pytest.approx(0.15)
    jte = apply_overrides(cfg, ["sensing.enabled=true", "sensing.force_source=joint_torque_estimate"])
    assert claimed_force_noise(jte) == math.inf
    a = assess_bellman(8, 8, 1e-3, torch.zeros(1, 11), n=4, m=1, N=4, noise_std=math.inf, converged=True)
    assert any("of unknown size" in w for w in a.warnings) and "noise_bias" in a.reasons
