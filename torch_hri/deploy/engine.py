"""The demo's whole 1 ms step but the physics, as one module: what the demo's compiled engine compiles.

:class:`~torch_hri.deploy.controller.DeployedDoubleLoop` is the controller a robot runs: (q, q̇, F, t) → τ, with
the exosystem and the exploration of a deployed apply phase inside. The simulated demo needs more per step:
the true TCP and the forces of the simulated world on it, the demo's own exosystem state and exploration
(:class:`~torch_hri.hri.scenario.DemoScenario`: the collect phase's half-circle episodes, the multisine), the
link-side torque reading of the estimate's sensors (the plant's friction losses are known only after MuJoCo's
step), and every intermediate the demo logs and checks. :class:`DemoStepModule` is that step, on the same
submodules (:meth:`~torch_hri.deploy.controller.DeployedDoubleLoop.loop_step`), so the compiled engine and the
exported controller share one implementation. Per inner step k, in the order of
:meth:`~torch_hri.hri.double_loop.DoubleLoop.run`::

    estimate's sensors:  τ_J,m ← sense(τ_{k−1} + losses_{k−1})        (the previous step's link-side torque)
    world:               x, ẋ = FK(q_k), J(q_k) q̇_k − home;  ẍ = (ẋ − ẋ_{k−1}) / dt
                         F_true, F_meas = environment + h · human at (x, ẋ, ẍ, s_k) (+ σ n_k)   (ScenarioModule.forces_at)
    controller:          sensor, estimate, outer loop (u_k = law + e_k at an outer sample), eq. 5, IK,
                         ABLF + RBF, saturation, command path, adaptation     (DeployedDoubleLoop.loop_step)

The plant step stays outside (MuJoCo). Shapes: q, q̇ (1, 7); s (1, 3, 2); e, n (1, 3); τ, losses (1, 7); k ()
int64; human (). At k = 0 the torque input is ignored (the estimate has no previous sample: its observer output is 0).
"""

from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor, nn

from ..hri.config import HRIDemoConfig
from .controller import DeployedDoubleLoop
from .scenario import ScenarioModule

__all__ = ["DemoStepModule", "STEP_OUTPUTS"]

#: the names of :meth:`DemoStepModule.forward`'s outputs, in order
STEP_OUTPUTS = ("F_true", "x", "xd", "R_tcp", "tau_applied", "tau_sent", "rate_clipped", "tau", "tau_cmd", "F_meas", "y",
                "u", "x_r", "xd_r", "q_r", "z1", "margin", "inside", "nn_out", "q_meas", "ok")


class DemoStepModule(nn.Module):
    """One inner step of the simulated demo (module docstring) around a :class:`DeployedDoubleLoop`.

    Args:
        loop: the deployed double loop (its law, network, sensor, command path and force estimate are used as
            they are; its own exosystem and exploration are not).
        cfg: the demo config (environment, human, outer exosystem keys).
        human_noise_std: σ of the wrist sensor's force noise [N] (the demo's: 0 with the joint-torque estimate).
        q_lower, q_upper: (7,) the joint limits shrunk by ``inner.bound_margin`` that the joint reference must stay
            strictly inside (the loop's barrier limits, ``DoubleLoop.barrier.lower`` / ``upper``).

    ``forward(q, qd, k, s, explore, noise, tau_prev, losses_prev, human, L_u, L_y)`` (human (): the factor on the
    human's force, 1 a person holds the TCP, 0 nobody; L_u, L_y: the law's blocks, :meth:`law_inputs`) returns the tuple of :data:`STEP_OUTPUTS`:
    F_true, x, ẋ (1, 3) and the TCP's orientation (1, 3, 3) of the world, then what :meth:`DeployedDoubleLoop.loop_step` returns,
    then ``ok`` () bool: q_lower < q_r < q_upper on every joint and z1 inside the barrier (the loop's two per-step
    checks folded into the compiled graph, so that the loop reads one flag a step instead of six small ops).
    """

    def __init__(self, loop: DeployedDoubleLoop, cfg: HRIDemoConfig, human_noise_std: float,
                 q_lower: Tensor, q_upper: Tensor) -> None:
        super().__init__()
        self.loop = loop
        self.panda = loop.panda
        self.dt = float(loop.dt)
        dtype = loop.p_home.dtype
        self.world = ScenarioModule(cfg, loop.p_home.reshape(3), self.dt, dtype)
        self.world.noise_std = float(human_noise_std)
        self.register_buffer("xd_prev", torch.zeros(1, 3, dtype=dtype))
        self.register_buffer("q_lower", q_lower.detach().to(dtype).clone().reshape(1, -1))
        self.register_buffer("q_upper", q_upper.detach().to(dtype).clone().reshape(1, -1))

    @torch.jit.unused
    def reset(self) -> None:
        """Every state back to t = 0 (:meth:`DeployedDoubleLoop.reset`, and ẋ_{−1} = 0)."""
        self.loop.reset()
        self.xd_prev.zero_()

    @torch.jit.unused
    def law_inputs(self, L: Tensor) -> Tuple[Tensor, Tensor]:
        """(L_u, L_y): the law (3, 1, 4N − 1) split into the two inputs of :meth:`forward`, in the policy's dtype."""
        policy = self.loop.outer.policy
        m = policy.L_u.shape[-1]
        return L[..., :m].to(policy.L_u.dtype).clone(), L[..., m:].to(policy.L_y.dtype).clone()

    @torch.jit.unused
    def set_law(self, L: Tensor) -> None:
        """The interaction law (3, 1, 4N − 1) of the outer loop, from the next outer sample on (in place)."""
        policy = self.loop.outer.policy
        L_u, L_y = self.law_inputs(L)
        policy.L_u.copy_(L_u)
        policy.L_y.copy_(L_y)

    def forward(self, q: Tensor, qd: Tensor, k: Tensor, s: Tensor, explore: Tensor, noise: Tensor,
                tau_prev: Tensor, losses_prev: Tensor, human: Tensor, L_u: Tensor, L_y: Tensor) -> Tuple[Tensor, ...]:
        """One step (class docstring) under the law (L_u, L_y) (the policy's (3, 1, m) and (3, 1, 4N − 1 − m)
        blocks, copied into its buffers first: an input, so that no compiler takes the law for a constant); every
        rebound state tensor is written back in place (a compiled graph keeps in-place buffer updates), and the
        outputs are fresh tensors."""
        policy = self.loop.outer.policy
        policy.L_u.copy_(L_u)
        policy.L_y.copy_(L_y)
        commit = self.loop._commit
        snap = commit.snapshot()
        # the outputs as arithmetic on an input, not clones: AOTInductor drops a clone of a state buffer and hands
        # back the buffer itself, which the commit below then overwrites (x_r, ẋ_r and q_r came back as the
        # values after the step). v · (0·h + 1) (h finite) and v | (h ≠ h) equal v bit for bit (−0.0 included),
        # as fresh tensors.
        one = human * 0.0 + 1.0
        no = human != human
        with self.panda.shared_frames():
            out = tuple(torch.logical_or(v, no) if v.dtype == torch.bool else v * one
                        for v in self._step(q, qd, k, s, explore, noise, tau_prev, losses_prev, human))
        commit.commit(snap)
        return out

    def _step(self, q: Tensor, qd: Tensor, k: Tensor, s: Tensor, explore: Tensor, noise: Tensor, tau_prev: Tensor,
              losses_prev: Tensor, human: Tensor) -> Tuple[Tensor, ...]:
        estimate = self.loop.force_estimate
        if estimate is not None:
            # the reading of the previous step's torque, as the eager loop takes it right after MuJoCo's step; at
            # k = 0 it is never used (the observer is 0 until it has a previous sample)
            estimate.sense_torque(tau_prev, torch.clamp(k - 1, min=0), losses_prev)
        p, R, J6 = self.panda.fk_jacobian(q)
        x = p - self.loop.p_home
        xd = (J6[..., :3, :] @ qd[..., None])[..., 0]
        xdd = (xd - self.xd_prev) / self.dt
        self.xd_prev.copy_(xd)
        F_true, F_meas = self.world.forces_at(x, xd, xdd, s, noise, human)
        out = self.loop.loop_step(q, qd, F_meas, k, s, explore)
        q_r, inside = out[10], out[13]
        ok = ((q_r > self.q_lower) & (q_r < self.q_upper)).all() & inside.all()
        return (F_true, x, xd, R) + out + (ok,)
