"""What the offline fit learns, from logged data only, and the network input it learns it on.

Both targets use the plant's inverse dynamics as seen in the log (eq. 1 plus the plant's joint
damping D and Coulomb friction, which the controller's model does not know)::

    τ + Jᵀ f = M q̈ + C(q, q̇) q̇ + G + D q̇ + τ_fric           (q̈ from the SG filter over q̇)

and follow the network's sign convention in every controller here (the output ŴᵀS is *subtracted*
from the torque, eq. 46):

* ``"eq47"`` — the full compensation term of eq. 47, W*ᵀS + ε = −(C α + G + M α̇), with the plant's
  damping/friction folded into "C α" (the plant of eq. 1 has none)::

      y = −(τ + Jᵀ f)     learned on the input slice α = q̇, α̇ = q̈

  On that slice −(C α + G + M α̇ + D α) equals −(τ + Jᵀ f) exactly (up to friction, which is a function
  of q̇ = α there). In the ABLF loop α = q̇ − z2 and α̇ differ from q̇, q̈ only by the small tracking
  terms, so the network is evaluated next to the slice it was fitted on.

* ``"residual"`` — what a model-based controller lacks: the plant's inverse dynamics minus the
  nominal model's (rigid body + armature + the nominal file's joint damping D̂), again negated::

      y = τ̂_nom(q, q̇, q̈) + D̂ q̇ − (τ + Jᵀ f)

  The nominal model includes MuJoCo's armature (0.1 kg·m², it is in the same MJCF), so the residual
  holds only the unknown ±20 % inertials, the plant-only extra damping and the friction.

Network input (the existing ``RBFCompensator`` input mode ``"paper"``, single layout)::

    Z = [q, q̇, α, α̇] ∈ R^28,   training rows: [q, q̇, q̇, q̈]

The target depends on q̈ as well as (q, q̇), so the acceleration slot is what lets the network carry
over to a motion with other accelerations. In the computed-torque controller the residual network
is evaluated at [q, q̇, q̇, q̈_r] (the acceleration it commands).
"""

from __future__ import annotations

import torch

from .dataset import RolloutDataset

__all__ = ["TARGETS", "network_signals", "network_input", "plant_inverse_dynamics", "target"]

TARGETS = ("eq47", "residual")


def network_signals(q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor) -> dict[str, torch.Tensor]:
    """Signals of the ``"paper"`` input mode on the training slice: α = q̇, α̇ = q̈ (each (..., 7))."""
    return {"q": q, "qd": qd, "alpha": qd, "alpha_dot": qdd}


def network_input(q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor) -> torch.Tensor:
    """Z = [q, q̇, q̇, q̈]: (..., 28) (the single-layout order of RBFCompensator.build_input)."""
    return torch.cat([q, qd, qd, qdd], -1)


def plant_inverse_dynamics(panda, ds: RolloutDataset, chunk: int = 65536) -> torch.Tensor:
    """τ + Jᵀ f from the log: (N, 7)."""
    out = []
    for i in range(0, len(ds), chunk):
        q, f = ds.q[i:i + chunk], ds.f[i:i + chunk]
        JT_f = (f.unsqueeze(-2) @ panda.jacobian(q)).squeeze(-2)
        out.append(ds.tau[i:i + chunk] + JT_f)
    return torch.cat(out)


def target(name: str, panda, ds: RolloutDataset, chunk: int = 65536) -> torch.Tensor:
    """The fit target ``y: (N, 7)`` for ``name`` in :data:`TARGETS` (module docstring)."""
    if name not in TARGETS:
        raise ValueError(f"target: expected one of {TARGETS}, got {name!r}")
    tid = plant_inverse_dynamics(panda, ds, chunk)
    if name == "eq47":
        return -tid
    nom = []
    damping = panda.damping.to(ds.q)
    for i in range(0, len(ds), chunk):
        q, qd, qdd = ds.q[i:i + chunk], ds.qd[i:i + chunk], ds.qdd[i:i + chunk]
        nom.append(panda.inverse_dynamics(q, qd, qdd) + damping * qd)
    return torch.cat(nom) - tid
