"""Sampling-based planning: the cross-entropy method (CEM) over command sequences.

Each iteration draws K plans ``[E, K, H, F]`` (mm) per episode around a Gaussian
(mean [E, H, F], spread [E, H, F]; the noise may be correlated over the horizon, AR(1)
with coefficient ``correlation``, default 0: independent per frame; correlated noise
finds smooth deviations but not a plan's sharp turns), projects them onto the command
limits, scores them all in one batched rollout and refits the Gaussian to the
cheapest ``elites``. The first sample of every iteration is the current mean itself,
so the returned plan is never worse than the warm start.

``per_finger`` (default): the cost is a sum over fingers (the hand's fingers never
touch), so each finger's elites are chosen on its own cost term, and the returned
plan takes each finger's commands from the candidate that was cheapest for that
finger. Every candidate still moves all fingers at once through the model, so one
rollout of K candidates scores K plans of every finger. ``per_finger=False`` ranks
whole plans by their total cost.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from smgraph.control.limits import CommandLimits

__all__ = ["CEMConfig", "CEMPlanner"]

CostFn = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class CEMConfig:
    """Settings of :class:`CEMPlanner`.

    samples: K plans per episode and iteration (>= 2). elites: plans the Gaussian is
    refitted to (1 <= elites <= samples). iterations: >= 1. init_std: the initial
    spread, mm. min_std: the smallest spread kept, mm. correlation: AR(1) coefficient
    of the noise along the horizon, in [0, 1). per_finger: see the module docstring.
    seed: seeds the samples.
    """

    samples: int = 64
    elites: int = 8
    iterations: int = 3
    init_std: float = 2.0
    min_std: float = 0.05
    correlation: float = 0.0
    per_finger: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        for name, lo in (("samples", 2), ("elites", 1), ("iterations", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"CEMConfig.{name} must be an int >= {lo}, got {v!r}")
        if self.elites > self.samples:
            raise ValueError(
                f"CEMConfig.elites ({self.elites}) must be at most samples ({self.samples})"
            )
        if not (self.init_std > 0 and self.min_std >= 0):
            raise ValueError("CEMConfig.init_std must be > 0 and min_std >= 0 (mm)")
        if not 0.0 <= self.correlation < 1.0:
            raise ValueError(f"CEMConfig.correlation must be in [0, 1), got {self.correlation}")


class CEMPlanner:
    """The cross-entropy method over K candidate plans per episode (module docstring)."""

    needs_gradient = False

    def __init__(self, config: CEMConfig | None = None) -> None:
        self.config = config or CEMConfig()
        self._gen = torch.Generator().manual_seed(self.config.seed)

    def _noise(self, e: int, k: int, h: int, f: int, dtype: torch.dtype) -> Tensor:
        rho = self.config.correlation
        w = torch.randn((e, k, h, f), generator=self._gen, dtype=dtype)
        if rho == 0:
            return w
        out = torch.empty_like(w)
        out[:, :, 0] = w[:, :, 0]
        s = (1.0 - rho * rho) ** 0.5
        for i in range(1, h):
            out[:, :, i] = rho * out[:, :, i - 1] + s * w[:, :, i]
        return out

    @torch.no_grad()
    def plan(
        self, cost_fn: CostFn, init: Tensor, previous: Tensor, limits: CommandLimits
    ) -> tuple[Tensor, Tensor]:
        """The cheapest plan found: [E, H, F] mm and its cost [E] (the sum of the per-finger
        costs of the candidates it was assembled from).

        cost_fn: plans [E, K, H, F] -> per-finger cost [E, K, F].
        init: the warm start [E, H, F]; previous: the last applied commands [E, F].
        """
        cfg = self.config
        e, h, f = init.shape
        k, n_el = cfg.samples, cfg.elites
        prev = previous[:, None]
        mean = limits.project(init, previous)
        std = torch.full_like(mean, cfg.init_std)
        best = mean.clone()
        best_cost = torch.full((e, f), float("inf"), dtype=init.dtype)
        for _ in range(cfg.iterations):
            samples = mean[:, None] + std[:, None] * self._noise(e, k, h, f, init.dtype)
            samples[:, 0] = mean
            samples = limits.project(samples, prev)
            cost = cost_fn(samples).to(init.dtype)  # [E, K, F]
            if not cfg.per_finger:
                cost = cost.sum(-1, keepdim=True).expand(e, k, f)
            # the cheapest candidate of each finger so far
            c, i = cost.min(1)  # [E, F]
            better = c < best_cost
            pick = samples.gather(1, i[:, None, None, :].expand(e, 1, h, f))[:, 0]  # [E, H, F]
            best = torch.where(better[:, None], pick, best)
            best_cost = torch.where(better, c, best_cost)
            # refit to each finger's elites
            idx = cost.topk(n_el, dim=1, largest=False).indices  # [E, n_el, F]
            el = samples.gather(1, idx[:, :, None, :].expand(e, n_el, h, f))  # [E, n_el, H, F]
            mean = el.mean(1)
            std = el.std(1, unbiased=False).clamp_min(cfg.min_std) if n_el > 1 else std
        total = best_cost[:, :1] if not cfg.per_finger else best_cost
        return best, total.sum(-1)
