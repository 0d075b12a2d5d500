"""The indirect (certainty-equivalent) OPFB baseline: identify the window model, solve its DARE.

Independent references: scipy's ``solve_discrete_are`` on the true (√γA, √γB) model for the gain, the
true model's output map CΨ_z on consistent windows for the identified predictor, and eq. 32 applied to
the returned P̄ for the layout of L.
"""

import json
import math

import numpy as np
import pytest
import scipy.linalg
import torch

from torch_hri.cli import run_cli
from torch_hri.outer.bellman import RankError, greedy_gain
from torch_hri.outer.config import OPFBConfig, resolved_gamma
from torch_hri.outer.indirect import (identify_window_model, indirect_warnings, recovered_gain_std_err, solve_indirect,
                                      window_cost, window_model)
from torch_hri.outer.metrics import identifiable_metrics, recover_K
from torch_hri.outer.pipeline import generate_data, model_from_config
from torch_hri.outer.windows import theta_matrix, window_maps

pytestmark = pytest.mark.usefixtures("float64_one_thread")

RESULT_KEYS = ("Pbar", "K_model", "K_learned", "iterations", "converged", "rank", "warnings", "value_rel_err",
               "policy_rel_err", "config")


def _setup(batch=1, seed=0, **kw):
    cfg = OPFBConfig(**{"episodes": 4, "steps": 400, **kw})
    model = model_from_config(cfg, batch)
    g = torch.full((batch,), resolved_gamma(cfg))
    ep = generate_data(cfg, model, g, torch.Generator().manual_seed(seed))
    return cfg, model, g, ep


def _scipy_K(model, gamma):
    """K = (R/γ + BᵀPB)⁻¹BᵀPA with P from scipy's DARE of (√γA, √γB, CᵀQC, R), per problem."""
    out = []
    for b in range(model.batch):
        A, B = model.A[b].numpy(), model.B[b].numpy()
        Qx, R = model.state_cost()[b].numpy(), model.R[b].numpy()
        gm = float(gamma[b])
        P = scipy.linalg.solve_discrete_are(math.sqrt(gm) * A, math.sqrt(gm) * B, Qx, R)
        out.append(np.linalg.solve(R / gm + B.T @ P @ B, B.T @ P @ A))
    return torch.tensor(np.stack(out))


def _rel(a, b):
    return float((a - b).flatten(1).norm(dim=-1).max() / b.flatten(1).norm(dim=-1).min())


@pytest.mark.parametrize("id_window", [None, 4], ids=["Ni_default", "Ni_N"])
@pytest.mark.parametrize("estimator", ["iv", "ls"])
@pytest.mark.parametrize("setup", [dict(), dict(h=0.01, discount_rate=1.0), dict(discount_rate=1.0)],
                         ids=["paper_gamma0.3", "h0.01_beta1", "h0.001_beta1"])
def test_clean_data_recovers_the_dare_gain(setup, estimator, id_window):
    cfg, model, g, ep = _setup(batch=2, **setup)
    res = solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N, state_dim=model.n, estimator=estimator,
                         id_window=id_window)
    maps = window_maps(model.A, model.B, model.C, cfg.N)
    K_rec, fb = recover_K(res.L, maps)
    assert bool(res.converged.all())
    assert _rel(K_rec, _scipy_K(model, g)) <= 1e-6
    assert float(fb.max()) < 1e-6                       # the law is a state feedback on consistent windows
    # the identification is exact: y_k = A_w z̄ on every consistent window (z̄ = Φ_z θ, ξ_k = Ψ_z θ)
    idn = res.identification
    assert _rel(idn.A_w @ maps.Phi_z, model.C @ maps.Psi_z) < 1e-8
    assert float(res.residual.max()) < 1e-10
    r = 6 if id_window is None else 8                   # n + mN_i; the default N_i = ⌈n/p⌉ = 2
    assert res.rank.tolist() == [r, r] and res.data_rank.tolist() == [r, r]
    assert float(res.closed_loop_radius.max()) < 1
    assert indirect_warnings(res, 0, noise_std=0.0) == ([], True)
    # layout: eq. 32 applied to the returned P̄ gives L; P̄ carries the model's value on consistent windows
    assert _rel(greedy_gain(res.Pbar, model.R, g, model.m), res.L) < 1e-8
    from torch_hri.outer.riccati import solve_discounted_dare
    dare = solve_discounted_dare(model.A, model.B, model.state_cost(), model.R, g)
    met = identifiable_metrics(res.Pbar, res.L, dare.P, dare.K, theta_matrix(model.A, model.B, model.C, cfg.N), maps)
    assert float(met.P_rel_err.max()) < 1e-6 and float(met.value_rel_err.max()) < 1e-6


def test_window_model_shifts_and_cost_reads_y_k():
    torch.manual_seed(0)
    m, p, N = 1, 3, 4
    A_w = torch.randn(2, p, (m + p) * N)
    F, G = window_model(A_w, m, p, N)
    u = torch.randn(2, N + 1, m)                        # u_{k}, u_{k−1}, … (most recent first)
    y = torch.randn(2, N + 1, p)                        # y_k, y_{k−1}, …
    w = torch.cat([u[:, 1:N].flatten(1), y[:, :N].flatten(1)], -1)          # w_k
    z = torch.cat([u[:, :N].flatten(1), y[:, :N].flatten(1)], -1)           # z̄_{k,k−N+1} = [u_k; w_k]
    y_next = (A_w @ z[..., None])[..., 0]
    w_next = torch.cat([u[:, :N - 1].flatten(1), y_next, y[:, :N - 1].flatten(1)], -1)
    got = (F @ w[..., None] + G @ u[:, 0, :, None])[..., 0]
    assert torch.allclose(got, w_next, atol=1e-12)
    Q = torch.randn(2, p, p)
    Q = Q @ Q.transpose(-1, -2)
    Qw = window_cost(Q, m, N)
    assert torch.allclose((w[:, None] @ Qw @ w[..., None]).flatten(), (y[:, 0, None] @ Q @ y[:, 0, :, None]).flatten())


def test_batched_equals_per_problem():
    cfg, model, g, ep = _setup(batch=2, noise_std=1e-4)
    both = solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N)
    one = solve_indirect(ep.u[1:], ep.y[1:], model.Q[1:], model.R[1:], g[1:], cfg.N)
    assert torch.allclose(both.L[1:], one.L, rtol=1e-9, atol=1e-14)
    assert torch.allclose(both.gain_rel_std_err[1:], one.gain_rel_std_err, rtol=1e-6)


def test_noise_gives_standard_errors_and_warnings():
    cfg, model, g, ep = _setup(noise_std=1e-3)
    res = solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N)
    idn = res.identification
    assert bool(torch.isfinite(idn.param_std_err).all()) and float(idn.param_std_err.min()) >= 0
    assert float(idn.param_rel_std_err[0]) > 0 and float(idn.residual_std.min()) > 0
    assert int(res.data_rank[0]) > 6 and int(res.rank[0]) == 6
    assert float(res.gain_rel_std_err[0]) > 0.1         # 4 short episodes at 1e-3 cannot support the gain
    warns, conv = indirect_warnings(res, 0, noise_std=1e-3)
    assert conv is True
    assert any("numerical rank" in w for w in warns)
    assert any("relative standard error" in w and "uncertain estimate" in w for w in warns), warns
    # the standard error is a sampling error: it scales with the noise (same seed, same excitation)
    _, _, _, ep4 = _setup(noise_std=1e-4)
    res4 = solve_indirect(ep4.u, ep4.y, model.Q, model.R, g, cfg.N)
    ratio = float(res4.identification.param_rel_std_err[0] / idn.param_rel_std_err[0])
    assert 0.05 < ratio < 0.2
    ls = solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N, estimator="ls")
    assert any("biased" in w for w in indirect_warnings(ls, 0, noise_std=1e-3)[0])


def test_predicted_standard_error_matches_the_realised_error():
    cfg, model, g, ep = _setup(batch=8, h=0.01, discount_rate=1.0, noise_std=1e-4, episodes=10, steps=600)
    res = solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N)
    maps = window_maps(model.A, model.B, model.C, cfg.N)
    K_rec, _ = recover_K(res.L, maps)
    K = _scipy_K(model, g)
    err = (K_rec - K).flatten(1).norm(dim=-1)
    se = recovered_gain_std_err(res.L_cov, maps.Phi_w, maps.Psi_w).flatten(1).norm(dim=-1)
    ratio = float((err / se).median())
    assert 0.2 < ratio < 5, (err / se).tolist()


def test_ill_posed_identified_model_is_not_converged():
    # s1 grows (F1 = +1) and the input cannot reach it: at γ = 1 no stabilising solution exists
    cfg = OPFBConfig(gamma=1.0, episodes=4, steps=400)
    cfg.exo.F1 = 1.0
    model = model_from_config(cfg, 2)
    g = torch.ones(2)
    ep = generate_data(cfg, model, g, torch.Generator().manual_seed(0))
    res = solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N)
    assert not bool(res.converged.any())
    assert float(res.reach.max()) < 1e-9
    warns, conv = indirect_warnings(res, 0, noise_std=0.0)
    assert conv is False and any("no stabilising solution" in w for w in warns)
    assert bool(torch.isnan(res.gain_rel_std_err).all())


def test_too_little_excitation_is_a_rank_error():
    cfg, model, g, ep = _setup(episodes=1)
    with pytest.raises(RankError, match="below n \\+ mN_i = 6"):
        identify_window_model(ep.u, ep.y, cfg.N, state_dim=model.n)
    with pytest.raises(ValueError, match="estimator must be one of"):
        identify_window_model(ep.u, ep.y, cfg.N, estimator="tls")
    with pytest.raises(ValueError, match="id_window"):       # 1 sample of 3 outputs cannot hold 4 states
        identify_window_model(ep.u, ep.y, cfg.N, id_window=1)


def test_cli_writes_the_standard_result(tmp_path, capsys):
    from torch_hri.experiments.opfb_train import main as train_main

    out = tmp_path / "run"
    rc = run_cli(train_main, ["--out", str(out), "--no-progress", "--set", "method=indirect",
                              "--set", "episodes=4", "--set", "steps=400"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "result.json").read_text())
    for k in RESULT_KEYS:
        assert k in res, k
    assert res["converged"] is True and res["rank"] == 6 and res["warnings"] == []
    assert res["config"]["method"] == "indirect"
    assert len(res["Pbar"]) == 16 and len(res["L"][0]) == 15
    Km, Kl = torch.tensor(res["K_model"]), torch.tensor(res["K_learned"])
    assert float((Kl - Km).norm() / Km.norm()) < 1e-6
    idn = res["identification"]
    for k in ("residual_std", "cond", "param_std_err", "param_rel_std_err", "gain_rel_std_err", "K_std_err",
              "K_rel_std_err", "closed_loop_radius"):
        assert k in idn, k
    assert idn["estimator"] == "iv" and idn["closed_loop_radius"] < 1
    hist = json.loads((out / "history.json").read_text())
    assert len(hist["p0"]) == 2 and len(hist["dP"]) == 1

    noisy = tmp_path / "noisy"
    rc = run_cli(train_main, ["--out", str(noisy), "--no-progress", "--set", "method=indirect",
                              "--set", "noise_std=1e-3", "--set", "episodes=4", "--set", "steps=400"])
    assert rc == 3  # written, converged, but K_learned is 0.58 (relative) off the model's: not reliable
    res = json.loads((noisy / "result.json").read_text())
    assert res["converged"] is True and res["identification"]["K_rel_std_err"] > 0.1
    assert res["reliable"] is False and res["unreliable_reasons"] == ["far_from_reference"]
    assert any("relative standard error" in w for w in res["warnings"])


def test_cli_errors_name_the_methods_and_reject_ill_posed_models(tmp_path, capsys):
    from torch_hri.experiments.opfb_train import main as train_main

    assert run_cli(train_main, ["--out", str(tmp_path / "a"), "--set", "method=td"]) == 1
    err = capsys.readouterr().err
    assert "'vi'" in err and "'pi'" in err and "'indirect'" in err and err.count("\n") == 1
    out = tmp_path / "b"
    rc = run_cli(train_main, ["--out", str(out), "--no-progress", "--set", "method=indirect", "--set", "exo.F1=1.0",
                              "--set", "gamma=1.0"])
    assert rc == 1 and "has no stabilising solution" in capsys.readouterr().err and not out.exists()


def test_noise_study_smoke(tmp_path):
    from torch_hri.experiments.opfb_noise_study import main

    out = tmp_path / "study"
    assert run_cli(main, ["--out", str(out), "--noise", "0,1e-4", "--episodes", "4", "--steps", "300", "--seeds", "2",
                          "--methods", "pi,indirect"]) == 0
    rep = json.loads((out / "noise_study.json").read_text())
    rows = {(r["noise_std"], r["method"]): r for r in rep["rows"]}
    assert len(rows) == 4 and rep["settings"]["gamma"] == pytest.approx(math.exp(-0.01))
    assert max(rows[(0.0, "indirect")]["K_rel_err"]) < 1e-6 and all(rows[(0.0, "indirect")]["converged"])
    table = (out / "noise_study.md").read_text()
    assert "| noise std | episodes | PI | indirect (IV) |" in table


@pytest.mark.parametrize("estimator", ["iv", "ls"])
def test_intercept_absorbs_constant_offsets_exactly(estimator):
    """y'_k = y_k + c (a sensor bias) satisfies y'_k = A_w z̄' + (I − ΣA_y,j)c: affine with the same slope, so the
    affine fit recovers scipy's DARE gain to round-off, while the linear fit is biased by the offset."""
    cfg, model, g, ep = _setup(batch=2)
    c_glob = torch.tensor([0.3, -0.2, 0.5], dtype=ep.y.dtype)
    c_ep = torch.randn(ep.y.shape[0], ep.y.shape[1], 1, ep.y.shape[-1], generator=torch.Generator().manual_seed(3),
                       dtype=ep.y.dtype)
    K_ref = _scipy_K(model, g)
    maps = window_maps(model.A, model.B, model.C, cfg.N)
    for y, good, bad in ((ep.y + c_glob, ("global", "episode"), "none"), (ep.y + c_ep, ("episode",), "global")):
        for intercept in good:
            res = solve_indirect(ep.u, y, model.Q, model.R, g, cfg.N, state_dim=model.n, estimator=estimator,
                                 intercept=intercept)
            assert bool(res.converged.all())
            assert _rel(recover_K(res.L, maps)[0], K_ref) <= 1e-6, intercept
            assert float(res.residual.max()) < 1e-9, intercept
        res = solve_indirect(ep.u, y, model.Q, model.R, g, cfg.N, state_dim=model.n, estimator=estimator, intercept=bad)
        # the offset is model error to a fit without that constant: far above round-off, and it biases the gain
        assert float(res.residual.min()) > 1e-5 and _rel(recover_K(res.L, maps)[0], K_ref) > 1e-3, bad
    with pytest.raises(ValueError, match="intercept"):
        solve_indirect(ep.u, ep.y, model.Q, model.R, g, cfg.N, intercept="per_axis")
