"""Sampling-based planning: the cross-entropy method (CEM) over command sequences.

Each iteration draws K plans ``[E, K, H, F]`` (mm) per episode around a Gaussian
(mean [E, H, F], spread [E, H, F]; the noise may be correlated over the horizon, AR(1)
with coefficient ``correlation``, default 0: independent per frame; correlated noise
finds smooth deviations but not a plan's sharp turns), projects them onto the command
limits, scores them all in one batched rollout and refits the Gaussian to the
cheapest ``elites``. The first sample of every iteration is the current mean itself.
The plan returned is the last refitted mean (default) or the cheapest sample seen.

``per_finger`` (default): the cost is a sum over fingers (the hand's fingers never
touch), so each finger's elites are chosen on its own cost term (and with
``result="best"`` the returned plan takes each finger's commands from the candidate
that was cheapest for that finger). Every candidate still moves all fingers at once
through the model, so one rollout of K candidates scores K plans of every finger.
``per_finger=False`` ranks whole plans by their total cost.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from smgraph.config import check_int_fields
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
    result: ``"mean"`` returns the Gaussian refitted after the last iteration (the
    elites' mean: it averages out which samples happened to score best on a model's
    small errors), ``"best"`` the cheapest sample seen. warm_std: from the second call
    on (until :meth:`CEMPlanner.reset`) the spread starts from the last call's final
    spread, shifted by a frame like the plan, kept within ``[warm_std, 1] x init_std``
    (0: always ``init_std``): a plan that has converged is refined, not searched for
    anew, so successive commands do not jitter. seed: seeds the samples.
    """

    samples: int = 32
    elites: int = 6
    iterations: int = 3
    init_std: float = 2.0
    min_std: float = 0.05
    correlation: float = 0.0
    per_finger: bool = True
    result: str = "mean"
    warm_std: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.result not in ("mean", "best"):
            raise ValueError(f"CEMConfig.result must be 'mean' or 'best', got {self.result!r}")
        check_int_fields(self, {"samples": 2, "elites": 1, "iterations": 1}, "CEMConfig.")
        if self.elites > self.samples:
            raise ValueError(
                f"CEMConfig.elites ({self.elites}) must be at most samples ({self.samples})"
            )
        if not (self.init_std > 0 and self.min_std >= 0):
            raise ValueError("CEMConfig.init_std must be > 0 and min_std >= 0 (mm)")
        if not 0.0 <= self.warm_std <= 1.0:
            raise ValueError(f"CEMConfig.warm_std must be in [0, 1], got {self.warm_std}")
        if not 0.0 <= self.correlation < 1.0:
            raise ValueError(f"CEMConfig.correlation must be in [0, 1), got {self.correlation}")


class CEMPlanner:
    """The cross-entropy method over K candidate plans per episode (module docstring)."""

    needs_gradient = False

    def __init__(self, config: CEMConfig | None = None) -> None:
        self.config = config or CEMConfig()
        self._gen = torch.Generator().manual_seed(self.config.seed)
        self._std: Tensor | None = None

    def reset(self) -> None:
        """Forget the last spread (a new batch of episodes)."""
        self._std = None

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
        """The plan [E, H, F] mm (``config.result``) and the cost [E] of the cheapest
        samples seen (the sum of each finger's cheapest).

        cost_fn: plans [E, K, H, F] -> per-finger cost [E, K, F].
        init: the warm start [E, H, F]; previous: the last applied commands [E, F].
        """
        cfg = self.config
        e, h, f = init.shape
        k, n_el = cfg.samples, cfg.elites
        prev = previous[:, None]
        mean = limits.project(init, previous)
        std = torch.full_like(mean, cfg.init_std)
        if cfg.warm_std > 0 and self._std is not None and self._std.shape == mean.shape:
            shifted = torch.cat([self._std[:, 1:], self._std[:, -1:]], dim=1)
            std = shifted.clamp(cfg.warm_std * cfg.init_std, cfg.init_std)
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
        self._std = std
        if cfg.result == "mean":  # its cost stays the best sample's: no extra rollout
            best = limits.project(mean, previous)
        total = best_cost[:, :1] if not cfg.per_finger else best_cost
        return best, total.sum(-1)
