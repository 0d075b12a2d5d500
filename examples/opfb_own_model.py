"""OPFB on your own model: learn the optimal output-feedback gain of a system that is not the paper's
interaction model from input/output data only, and compare it with the model-based discounted DARE gain.

    python examples/opfb_own_model.py [--out runs/example_opfb_own_model] [--episodes 10] [--steps 400]
                                      [--method vi|pi] [--gamma 0.95] [--seed 0]

The system: a two-mass flexible drive (motor J1 -- torsion spring k -- load J2), torque u on the motor,
only the load angle measured (y = θ2), ZOH at h = 50 ms, ξ = [θ1, ω1, θ2, ω2], cost Σ γ^k (10 y² + 0.1 u²).
The learner sees windows of N = 4 past (u, y); its gain L acts on them, and K_learned = L Φ_w Ψ_w⁺ is
the state feedback it equals on the model's windows (torch_hri.outer.metrics.recover_K).
Writes OUT/result.json (matrices and gains); tests/test_examples.py checks K_dare against scipy.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from torch_hri.outer import (DiscreteModel, exploration_signal, form_sums, greedy_gain, identifiable_metrics,
                             random_initial_states, simulate_episodes, solve_discounted_dare, solve_opfb, theta_matrix,
                             window_maps, zoh)


def two_mass_model(h: float, J1=1.0, J2=2.0, k=50.0, c1=0.1, c2=0.2) -> DiscreteModel:
    """The flexible drive as a batch of one: continuous (A, B) → ZOH, C = [0, 0, 1, 0], Q = 10, R = 0.1."""
    A = torch.tensor([[0, 1, 0, 0], [-k / J1, -c1 / J1, k / J1, 0], [0, 0, 0, 1], [k / J2, 0, -k / J2, -c2 / J2]],
                     dtype=torch.float64)[None]
    B = torch.tensor([[0.0], [1 / J1], [0], [0]], dtype=torch.float64)[None]
    Ad, Bd = zoh(A, B, h)
    C = torch.tensor([[[0.0, 0, 1, 0]]], dtype=torch.float64)
    return DiscreteModel(Ad, Bd, C, torch.full((1, 1, 1), 10.0, dtype=torch.float64),
                         torch.full((1, 1, 1), 0.1, dtype=torch.float64), h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/example_opfb_own_model", help="output directory")
    ap.add_argument("--episodes", type=int, default=10, help="behaviour episodes")
    ap.add_argument("--steps", type=int, default=400, help="samples per episode")
    ap.add_argument("--method", choices=["vi", "pi"], default="vi", help="value or policy iteration")
    ap.add_argument("--gamma", type=float, default=0.95, help="per-sample discount γ in (0, 1]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0, N = time.perf_counter(), 4
    model = two_mass_model(0.05)
    g = torch.full((1,), args.gamma, dtype=torch.float64)
    dare = solve_discounted_dare(model.A, model.B, model.state_cost(), model.R, g)  # the model-based answer
    # behaviour data: the greedy policy of P̄0 = 0.01·ones plus a sum of sines (as torch_hri.outer.pipeline)
    gen = torch.Generator().manual_seed(args.seed)
    l = (model.m + model.p) * N
    L0 = greedy_gain(torch.full((1, l, l), 0.01, dtype=torch.float64), model.R, g, model.m)
    xi0 = random_initial_states(1, args.episodes, model.n, generator=gen)
    eps = simulate_episodes(model, L0, N, xi0, exploration_signal(args.steps, model.m, scale=0.5))
    # learning: only eps.u, eps.y (never eps.xi, A, B or C) enter the Bellman sums and the iteration
    data = form_sums(eps.u, eps.y, N)
    res = solve_opfb(data, model.Q, model.R, g, method=args.method, tol=1e-9, rel_tol=1e-9, max_iter=2000,
                     state_dim=model.n)
    # evaluation against the model: the only use of A, B, C besides simulating the data
    maps = window_maps(model.A, model.B, model.C, N)
    met = identifiable_metrics(res.Pbar, res.L, dare.P, dare.K, theta_matrix(model.A, model.B, model.C, N), maps,
                               generator=gen)
    K_l, K_d = met.K_rec[0, 0], dare.K[0, 0]
    rho = lambda K: float(torch.linalg.eigvals(model.A[0] - model.B[0] @ K[None]).abs().max())  # noqa: E731
    (out := Path(args.out)).mkdir(parents=True, exist_ok=True)
    result = {"A": model.A[0].tolist(), "B": model.B[0].tolist(), "C": model.C[0].tolist(), "Q": model.Q[0].tolist(),
              "R": model.R[0].tolist(), "h": model.h, "gamma": args.gamma, "N": N, "method": args.method,
              "K_learned": K_l.tolist(), "K_dare": K_d.tolist(), "L": res.L[0].tolist(),
              "K_rel_err": float(met.K_rel_err[0]), "converged": bool(res.converged[0]),
              "iterations": int(res.iterations[0]), "rank": int(res.rank[0]), "dare_converged": bool(dare.converged[0])}
    (out / "result.json").write_text(json.dumps(result, indent=1))
    print(f"OPFB {args.method}, two-mass drive, load angle only, γ = {args.gamma:g}, "
          f"{args.episodes}x{args.steps} samples:")
    print(f"  converged = {result['converged']} after {result['iterations']} iterations (rank {result['rank']}); "
          f"DARE converged = {result['dare_converged']}")
    print(f"  K_learned = {[round(x, 6) for x in K_l.tolist()]}  (from u, y windows only)")
    print(f"  K_dare    = {[round(x, 6) for x in K_d.tolist()]}  (model-based discounted DARE)")
    print(f"  relative gain error ‖K_learned − K_dare‖/‖K_dare‖ = {result['K_rel_err']:.2e}")
    print(f"  spectral radius of A − BK: open loop (K = 0) {rho(0 * K_l):.4f} (a free rigid-body mode), "
          f"learned {rho(K_l):.4f}, DARE {rho(K_d):.4f}")
    print(f"  {time.perf_counter() - t0:.1f} s; wrote {out / 'result.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
