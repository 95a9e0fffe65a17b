"""The true simulator as the planner's model: the upper bound of model-predictive control.

:class:`SimulatorDynamics` predicts a plan's keypoints by branching the live plant,
every episode's hand copied K times in its current state, and simulating the K
candidate plans on the copies (the plant must offer ``fork(copies)``, as
:class:`~smgraph.control.plant.SoftsimPlant` does, from snapshots of
:class:`softsim.closed_loop.ClosedLoop`). Planning with it, the sampling
planner sees exactly what the hand will do, material included: no learned model can
predict better, so its errors are what the planner and horizon themselves leave. It
is not differentiable (use the :class:`~smgraph.control.sampling.CEMPlanner`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from smgraph.control.dynamics import History

__all__ = ["SimulatorDynamics"]


class SimulatorDynamics:
    """A :class:`~smgraph.control.dynamics.Dynamics` that simulates plans on forks of
    ``plant`` (the plant the episodes run on; see the module docstring)."""

    differentiable = False
    history_frames = 1

    def __init__(self, plant: Any, name: str = "true simulator") -> None:
        if not callable(getattr(plant, "fork", None)):
            raise TypeError(f"{type(plant).__name__} cannot fork its state (no fork method)")
        self.plant = plant
        self.name = name

    def prepare(self, history: History) -> Any:
        if history.n_episodes != self.plant.n_episodes:
            raise ValueError(
                f"the history has {history.n_episodes} episodes, the plant {self.plant.n_episodes}"
            )
        return None

    @torch.no_grad()
    def rollout(self, context: Any, plans: Tensor) -> Tensor:
        e, k, h, f = plans.shape
        branch = self.plant.fork(k)
        p = plans.detach().to(torch.float64).numpy().reshape(e * k, h, f)
        kp = np.stack([branch.step(p[:, i]).keypoints for i in range(h)], axis=1)
        return torch.from_numpy(np.asarray(kp).reshape(e, k, h, -1, 3))
