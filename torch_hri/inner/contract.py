"""The one controller contract every joint controller and wrapper of torch_hri follows.

In the spirit of Polymetis torchcontrol's ``ControlModule``: a controller is an ``nn.Module`` whose
step is plain tensor code, so the same object runs eagerly, under ``torch.jit.trace`` /
``torch.compile`` / ``torch.export``, and through ``torch.jit.script`` (a test scripts every class)::

    tau, diag = controller(q, qd, q_r, qd_r, qdd_r, f)
        q, qd            : (*B, n)  measured joint position / velocity
        q_r, qd_r, qdd_r : (*B, n)  reference and its first two derivatives (may broadcast, e.g. (n,))
        f                : (*B, m)  measured end-effector force, m = robot.force_dim
                                    (eq. 1: M q̈ + C q̇ + G = τ + Jᵀ f); ignored by the PD-type laws
        tau              : (*B, n)  joint torque (after the controller's own saturation, if any)
        diag             : ControlDiag (typed NamedTuple, fields below)

    controller.adapt(diag, dt)     # one sample of the adaptive law with forward's diag, eq. 48:
                                   # Ŵ ← Ŵ + dt Ŵ̇(S, z2); PID: ∫z1 += dt z1; else a no-op
    controller.reset(batch_shape)  # per-robot state of shape (*batch_shape, ...): Ŵ ← Ŵ(0), ∫z1 ← 0
    controller.compensators()      # the RBF networks it applies (ŴᵀS(Z)), [] if none

The sampled-data loops (``torch_hri.sim.rollout``, ``torch_hri.sim.closed_loop``, the double loop) call
``forward`` at t_k, hold τ over the step, then call ``adapt(diag, dt)``.

Robot models are injected (``torch_hri.robots.base``: ``KinematicModel`` / ``DynamicModel``), and
the controller calls them inside ``forward``. Scripting a controller therefore scripts its robot's
methods too, so it needs a robot that is itself a scriptable ``nn.Module`` (``TwoLinkArm``,
:class:`~torch_hri.robots.panda_module.PandaModule` for the Panda, or a test's fake model). We chose
this over passing precomputed J, M, C, G into ``forward``: the contract
stays the same for every controller (PD needs no model, the oracle needs all of it), the fused
robot-specific kernels (Jᵀf without J, the Panda's one FK pass shared by G(q), Jᵀ(q)f and M(q))
stay inside the robot, and callers never have to know which terms a law uses. The Panda model is a
plain Python object built from MuJoCo (not an ``nn.Module``): controllers built on it run eager,
traced or compiled; built on ``PandaModule(panda)`` (the same numbers) they also script and export.
"""


from typing import List, NamedTuple, Optional, Tuple

import torch
from torch import Tensor, nn

from ..validation import check_finite, check_tensor
from .rbf import RBFCompensator

__all__ = ["ControlModule", "ControlDiag", "diag_with", "tracking_diag", "DIAG_FIELDS"]


class ControlDiag(NamedTuple):
    """Diagnostics of one control step. Shapes with the batch ``*B`` of the inputs (fields that
    come from the reference may keep its broadcast shape, e.g. ``alpha = q_r`` of shape (n,)).

    Always present:
        z1          (*B, n)  tracking error z1 = q − q_r (eq. 36 context)
        z2          (*B, n)  z2 = q̇ − α (eq. 36); the PD-type laws report q̇ − q̇_r (α = q̇_r)
        alpha       (*B, n)  virtual control α = q̇_r − T(z1) (eq. 35); q̇_r for the PD-type laws
        alpha_dot   (*B, n)  α̇ (analytic); q̈_r for the PD-type laws
        nn_out      (*B, n)  network output ŴᵀS(Z) subtracted from τ (zeros without a network)
        tau_clipped (*B, n)  τ − τ_sat of the controller's own saturation (zeros without one)
    Optional (``None`` when the controller has no such term):
        V1          (*B,)    barrier Lyapunov value, eq. 39
        margin      (*B,)    distance of z1 to the nearest barrier bound [rad] (< 0 outside)
        inside      (*B,)    bool, z1 strictly inside the barrier on every joint
        S           (*B, G, l)  basis S(Z) of the network, the input of ``adapt`` (eq. 48)
        model_terms (*B, n)  C α + G + M α̇ of the model-based law (eq. 44)
        gravity     (*B, n)  Ĝ(q) added by :class:`~torch_hri.inner.baselines.GravityCompensated`
        feedforward (*B, n)  M̂(q) q̈_r added by :class:`~torch_hri.inner.baselines.NominalFeedforward`
        integral    (*B, n)  ∫z1 dt of :class:`~torch_hri.inner.baselines.PIDGravity` (before this step's update)
    """

    z1: Tensor
    z2: Tensor
    alpha: Tensor
    alpha_dot: Tensor
    nn_out: Tensor
    tau_clipped: Tensor
    V1: Optional[Tensor] = None
    margin: Optional[Tensor] = None
    inside: Optional[Tensor] = None
    S: Optional[Tensor] = None
    model_terms: Optional[Tensor] = None
    gravity: Optional[Tensor] = None
    feedforward: Optional[Tensor] = None
    integral: Optional[Tensor] = None


DIAG_FIELDS: Tuple[str, ...] = ControlDiag._fields


def diag_with(d: ControlDiag, gravity: Optional[Tensor] = None, feedforward: Optional[Tensor] = None) -> ControlDiag:
    """``d`` with the wrapper terms set (the given ones replace ``d``'s); TorchScript has no ``_replace``."""
    return ControlDiag(
        d.z1, d.z2, d.alpha, d.alpha_dot, d.nn_out, d.tau_clipped, d.V1, d.margin, d.inside, d.S, d.model_terms,
        d.gravity if gravity is None else gravity, d.feedforward if feedforward is None else feedforward, d.integral,
    )


def tracking_diag(z1: Tensor, z2: Tensor, alpha: Tensor, alpha_dot: Tensor,
                  tau_clipped: Optional[Tensor] = None) -> ControlDiag:
    """The diagnostics of a law without a network or barrier: ``z1 = q − q_r``, ``z2``, ``α``, ``α̇`` as
    given (a PD-type law: ``z2 = q̇ − q̇_r``, ``α = q̇_r``, ``α̇ = q̈_r``), ``nn_out`` zeros, and
    ``tau_clipped`` zeros unless given. Shapes ``(*B, n)`` (``alpha``, ``alpha_dot`` may broadcast)."""
    zeros = torch.zeros_like(z1)
    return ControlDiag(z1, z2, alpha, alpha_dot, zeros, zeros if tau_clipped is None else tau_clipped)


class ControlModule(nn.Module):
    """Base class of every controller and wrapper (module docstring: the contract).

    Subclasses implement ``forward`` and, where they carry state, ``adapt`` and ``reset``; overrides
    of those two are decorated ``@torch.jit.export`` so a scripted controller keeps them.

    Attributes:
        n_dof: n, the joint count.
        validate: check the inputs in eager ``forward`` (shapes, dtypes, devices, NaN/inf, and for
            the barrier laws z1 inside the barrier) and raise before any state changes; the
            rollouts and benchmarks switch it off. Never compiled: scripted code skips the checks.
    """

    def __init__(self, n_dof: int, validate: bool = True) -> None:
        super().__init__()
        self.n_dof = int(n_dof)
        self.validate = bool(validate)

    def forward(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor,
                f: Tensor) -> Tuple[Tensor, ControlDiag]:
        """(τ: (*B, n), diag) for one sample; shapes in the module docstring."""
        raise NotImplementedError(f"{type(self).__name__}.forward")

    @torch.jit.export
    def adapt(self, diag: ControlDiag, dt: float) -> None:
        """Advance the internal state over one sample of length ``dt`` using ``forward``'s diag; no-op here."""

    @torch.jit.export
    def reset(self, batch_shape: List[int] = ()) -> None:
        """Reset per-robot state to its initial value with batch shape ``batch_shape``; no-op here."""

    def check_inputs(self, q: Tensor, qd: Tensor, q_r: Tensor, qd_r: Tensor, qdd_r: Tensor, f: Tensor) -> None:
        """Raise ValueError naming the input for a bad shape (…, n), dtype, device or NaN/inf (f unchecked)."""
        for name, x in (("q", q), ("qd", qd), ("q_r", q_r), ("qd_r", qd_r), ("qdd_r", qdd_r)):
            check_tensor(name, x, (self.n_dof,))
            check_finite(name, x)

    def compensators(self) -> List[RBFCompensator]:
        """The RBF networks (:class:`~torch_hri.inner.rbf.RBFCompensator`) this controller applies,
        outermost first, found among its submodules (a wrapper reports its inner controller's);
        ``[]`` without a network. Use this instead of probing attributes."""
        return [m for m in self.modules() if isinstance(m, RBFCompensator)]
