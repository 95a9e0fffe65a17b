"""Gradient-based planning: optimise the command sequence through the differentiable model.

Projected Adam on the plan ``[E, K, H, F]`` (mm): K candidates per episode start
from the warm start (the previous plan shifted by a frame) and K - 1 perturbations
of it; every iteration back-propagates the summed cost through the model's rollout,
takes an Adam step and projects every candidate back onto the command limits
(:meth:`~smgraph.control.limits.CommandLimits.project`). Every evaluated plan is
feasible; the planner returns, per episode, the cheapest plan it evaluated.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from smgraph.config import check_int_fields
from smgraph.control.limits import CommandLimits

__all__ = ["GradientConfig", "GradientPlanner"]

CostFn = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class GradientConfig:
    """Settings of :class:`GradientPlanner`.

    iterations: Adam steps per control step (>= 1). lr: Adam's step size, mm.
    candidates: plans optimised side by side per episode (>= 1). init_std: the spread
    (mm) of the perturbed starts. seed: seeds the perturbations.
    """

    iterations: int = 10
    lr: float = 0.4
    candidates: int = 4
    init_std: float = 1.5
    seed: int = 0

    def __post_init__(self) -> None:
        check_int_fields(self, {"iterations": 1, "candidates": 1}, "GradientConfig.")
        if not self.lr > 0:
            raise ValueError(f"GradientConfig.lr must be > 0 mm, got {self.lr}")
        if not self.init_std >= 0:
            raise ValueError(f"GradientConfig.init_std must be >= 0 mm, got {self.init_std}")


class GradientPlanner:
    """Projected Adam over K candidate plans per episode (see the module docstring)."""

    needs_gradient = True

    def __init__(self, config: GradientConfig | None = None) -> None:
        self.config = config or GradientConfig()
        self._gen = torch.Generator().manual_seed(self.config.seed)

    def plan(
        self, cost_fn: CostFn, init: Tensor, previous: Tensor, limits: CommandLimits
    ) -> tuple[Tensor, Tensor]:
        """The cheapest plan found: [E, H, F] mm and its cost [E].

        cost_fn: plans [E, K, H, F] -> per-finger cost [E, K, F], differentiable.
        init: the warm start [E, H, F]; previous: the last applied commands [E, F].
        """
        cfg = self.config
        e, h, f = init.shape
        k = cfg.candidates
        start = init[:, None].expand(e, k, h, f).clone()
        if k > 1 and cfg.init_std > 0:
            noise = torch.randn((e, k - 1, h, f), generator=self._gen, dtype=init.dtype)
            start[:, 1:] += cfg.init_std * noise
        prev = previous[:, None]
        u = limits.project(start, prev).detach().requires_grad_(True)
        adam = _Adam(u, cfg.lr)
        best = init.clone()
        best_cost = torch.full((e,), float("inf"), dtype=init.dtype)
        for it in range(cfg.iterations + 1):
            cost = cost_fn(u).sum(-1)  # [E, K]
            with torch.no_grad():
                c, i = cost.min(1)
                better = c < best_cost
                best_cost = torch.where(better, c.to(best_cost.dtype), best_cost)
                best[better] = u.detach()[better, i[better]]
            if it == cfg.iterations:
                break
            (grad,) = torch.autograd.grad(cost.sum(), u)
            with torch.no_grad():
                u.copy_(limits.project(adam.step(u, grad), prev))
        return best, best_cost


class _Adam:
    """Adam (Kingma and Ba, default betas) on one tensor, without torch.optim's start-up
    cost (its first step loads the compiler stack: seconds)."""

    def __init__(self, x: Tensor, lr: float, b1: float = 0.9, b2: float = 0.999) -> None:
        self.lr, self.b1, self.b2, self.t = lr, b1, b2, 0
        self.m = torch.zeros_like(x)
        self.v = torch.zeros_like(x)

    def step(self, x: Tensor, grad: Tensor) -> Tensor:
        """x moved by one Adam step along -grad (a new tensor)."""
        self.t += 1
        self.m.mul_(self.b1).add_(grad, alpha=1 - self.b1)
        self.v.mul_(self.b2).addcmul_(grad, grad, value=1 - self.b2)
        m_hat = self.m / (1 - self.b1**self.t)
        v_hat = self.v / (1 - self.b2**self.t)
        return x - self.lr * m_hat / (v_hat.sqrt() + 1e-8)
