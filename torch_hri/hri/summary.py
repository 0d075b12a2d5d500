"""Summary numbers of a double-loop run from its logs (what result.json and the report print)."""

from __future__ import annotations

import torch

from .config import PHASES

__all__ = ["summarize_run"]


def summarize_run(L: dict, q_min: torch.Tensor, q_max: torch.Tensor) -> dict:
    """Bounds, joint limits, saturation and per-phase errors of the logs ``L`` of a run.

    ``L`` holds the :class:`~torch_hri.hri.double_loop.DoubleLoopResult` logs; q_min, q_max: (7,)
    joint limits [rad]. Margins in rad, TCP errors in m, forces in N.
    """
    ph = L["phase"]
    out: dict = {}
    z1 = L["z1"]
    margin = torch.minimum(z1 + L["k_a"], L["k_b"] - z1)
    qmin, qmax = q_min.to(L["q"]), q_max.to(L["q"])
    out["bounds_held"] = bool((margin > 0).all())
    out["min_margin_rad"] = float(margin.min())
    out["joint_limit_violations"] = int(((L["q"] < qmin) | (L["q"] > qmax)).sum())
    # over the limited joints only (a continuous joint's ±inf limits have no margin); null when there are none
    margin = torch.minimum(L["q"] - qmin, qmax - L["q"])
    limited = torch.isfinite(torch.as_tensor(qmin)) & torch.isfinite(torch.as_tensor(qmax))
    out["min_joint_limit_margin_rad"] = float(margin[..., limited].min()) if bool(limited.any()) else None
    out["torque_saturation_fraction"] = float(L["saturated"].float().mean())
    out["max_abs_torque"] = L["tau"].abs().amax(0).tolist()
    out["finite"] = bool(all(torch.isfinite(v.float()).all() for v in L.values()))
    cp = L["phase_outer"]
    per_phase = {}
    for i, name in enumerate(PHASES):
        m = ph == i
        mo = cp == i
        if not bool(m.any()):
            continue
        per_phase[name] = {
            "joint_error_mean_abs_rad": float(z1[m].abs().mean()),
            "joint_error_max_abs_rad": float(z1[m].abs().max()),
            "tcp_tracking_error_rms_m": float((L["x"][m] - L["x_r"][m]).pow(2).sum(-1).mean().sqrt()),
            "force_rms_N": L["F"][m].pow(2).mean(0).sqrt().tolist(),
            "force_max_abs_N": L["F"][m].abs().amax(0).tolist(),
            "position_error_to_x_d_rms_m": (L["x"][m] - L["x_d"][m]).pow(2).mean(0).sqrt().tolist(),
            "stage_cost_mean": L["cost_outer"][mo].mean(0).tolist() if bool(mo.any()) else None,
        }
    out["phases"] = per_phase
    return out
