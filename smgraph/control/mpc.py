"""Model-predictive control: plan H frames ahead with a dynamics model, apply the first
command, re-plan at the next frame (receding horizon).

At every control step :meth:`MPC.act` reads the episodes' :class:`History` (the last
``history`` frames of keypoints and commands), lets its :class:`Dynamics` prepare the
step (e.g. infer the NRI's edges), plans the next H commands with its planner
(:class:`~smgraph.control.gradient.GradientPlanner` or
:class:`~smgraph.control.sampling.CEMPlanner`) against an
:class:`~smgraph.control.objective.Objective`, within the
:class:`~smgraph.control.limits.CommandLimits`, and returns the first planned command
of every episode. The plan, shifted by one frame, warm-starts the next step.

Offset-free correction (``correction="drift"``, the default): a learned model's
one-frame prediction misses by a small, slowly varying amount, and over H frames the
miss adds up to a steady offset at the target. The controller compares each observed
frame with the model's prediction of it (made when its command was chosen), keeps
an exponential average ``d`` of the miss [E, N, 3] mm, and adds ``(h + 1) d`` to the
model's prediction of the frame h + 1 ahead. It uses measured keypoints only (the
hand's material stays unknown); ``"none"`` plans on the raw predictions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from smgraph.config import check_int_fields
from smgraph.control.dynamics import Dynamics, History
from smgraph.control.gradient import GradientPlanner
from smgraph.control.limits import CommandLimits
from smgraph.control.objective import Objective, check_targets
from smgraph.control.sampling import CEMPlanner

__all__ = ["CORRECTIONS", "MPC", "MPCConfig"]

CORRECTIONS = ("drift", "none")


@dataclass(frozen=True)
class MPCConfig:
    """Settings of :class:`MPC`.

    horizon: H, planned frames (>= 1). history: frames of history read (>= the
    dynamics' own need). correction: ``"drift"`` or ``"none"`` (module docstring).
    correction_gain: weight of the newest miss in the average, in (0, 1].
    integral: integral action, >= 0 (0: off): the controlled nodes' targets are shifted
    by ``integral`` times the running sum of their observed misses (target - observed,
    mm), so a steady offset that the model leaves is driven to zero as a PID's integral
    term drives it; a node's miss is summed only while it is within ``integral_zone`` mm
    of its target (no wind-up during the approach).
    """

    horizon: int = 10
    history: int = 50
    correction: str = "drift"
    correction_gain: float = 0.5
    integral: float = 0.0
    integral_zone: float = 2.0

    def __post_init__(self) -> None:
        check_int_fields(self, {"horizon": 1, "history": 1}, "MPCConfig.")
        if self.correction not in CORRECTIONS:
            raise ValueError(f"MPCConfig.correction must be one of {CORRECTIONS}")
        if not (isinstance(self.integral, int | float) and 0.0 <= self.integral < 10.0):
            raise ValueError(f"MPCConfig.integral must be in [0, 10), got {self.integral!r}")
        if not 0.0 < self.correction_gain <= 1.0:
            raise ValueError(
                f"MPCConfig.correction_gain must be in (0, 1], got {self.correction_gain}"
            )


class MPC:
    """Receding-horizon control of E episodes with a model (see the module docstring).

    dynamics: the model. planner: a ``GradientPlanner`` or a ``CEMPlanner``.
    objective: the controlled nodes and cost weights. limits: command bounds and rate.
    name: a label for tables.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        planner: GradientPlanner | CEMPlanner,
        objective: Objective,
        limits: CommandLimits | None = None,
        config: MPCConfig | None = None,
        name: str | None = None,
    ) -> None:
        self.config = config or MPCConfig()
        self.dynamics = dynamics
        self.planner = planner
        self.objective = objective
        self.limits = limits or CommandLimits()
        if getattr(planner, "needs_gradient", False) and not dynamics.differentiable:
            raise ValueError(
                f"the {type(planner).__name__} needs a differentiable model; "
                f"{type(dynamics).__name__} is not (use the CEMPlanner)"
            )
        if self.config.history < dynamics.history_frames:
            raise ValueError(
                f"MPCConfig.history={self.config.history} frames, but the model reads "
                f"{dynamics.history_frames}"
            )
        self.name = name or "mpc"
        self._plan: Tensor | None = None
        self._expected: np.ndarray | None = None
        self._drift: np.ndarray | None = None
        self._offset: np.ndarray | None = None
        self.last_prediction: np.ndarray | None = None

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def reset(self) -> None:
        """Forget the warm start and the correction (a new batch of episodes)."""
        self._plan = None
        self._expected = None
        self._drift = None
        self._offset = None
        self.last_prediction = None
        reset = getattr(self.planner, "reset", None)
        if callable(reset):
            reset()

    def _update_drift(self, observed: np.ndarray) -> None:
        if self.config.correction == "none" or self._expected is None:
            return
        miss = observed - self._expected
        g = self.config.correction_gain
        self._drift = miss if self._drift is None else (1 - g) * self._drift + g * miss

    def act(self, history: History, targets: np.ndarray) -> np.ndarray:
        """The next command of every episode, [E, F] mm.

        history: the episodes' recent frames (at least ``config.history``).
        targets: [E, H, M, 3] mm, the controlled nodes' targets for the next H frames.

        A planner that needs no gradient (CEM) plans under ``torch.inference_mode``:
        less bookkeeping per tensor op than ``no_grad``.
        """
        if getattr(self.planner, "needs_gradient", False):
            return self._act(history, targets)
        with torch.inference_mode():
            return self._act(history, targets)

    def _act(self, history: History, targets: np.ndarray) -> np.ndarray:
        h = self.config.horizon
        hist = history.last(self.config.history)
        latest = hist.positions[:, -1]
        tgt_np = check_targets(targets, latest, self.objective, h)
        if self.config.integral > 0:
            # the miss now: the target of the frame just observed is the one the last step
            # aimed at, approximated by the first target ahead
            miss = tgt_np[:, 0] - latest[:, self.objective.nodes]
            near = np.linalg.norm(miss, axis=-1, keepdims=True) < self.config.integral_zone
            step = self.config.integral * miss * near
            self._offset = step if self._offset is None else self._offset + step
            tgt_np = tgt_np + self._offset[:, None]
        tgt = torch.as_tensor(tgt_np)
        previous = torch.as_tensor(hist.commands[:, -1], dtype=torch.float64)
        previous2 = torch.as_tensor(
            hist.commands[:, -2 if hist.n_frames > 1 else -1], dtype=torch.float64
        )
        e, f = previous.shape
        if f != self.objective.n_fingers:
            raise ValueError(
                f"the history has {f} fingers, the objective {self.objective.n_fingers}"
            )
        self._update_drift(latest.astype(np.float64))
        if self._plan is not None and self._plan.shape != (e, h, f):
            raise ValueError(
                f"the episodes changed shape ({tuple(self._plan.shape)} -> {(e, h, f)}) "
                "without reset()"
            )
        context = self.dynamics.prepare(hist)
        steps = torch.arange(1, h + 1, dtype=torch.float64).view(1, 1, h, 1, 1)
        drift = None
        if self._drift is not None:
            drift = torch.as_tensor(self._drift)[:, None, None] * steps  # [E, 1, H, N, 3]

        def cost_fn(plans: Tensor) -> Tensor:
            pred = self.dynamics.rollout(context, plans).to(torch.float64)
            if drift is not None:
                pred = pred + drift
            return self.objective.per_finger(
                pred, tgt, plans.to(torch.float64), previous, previous2
            )

        if self._plan is None:
            init = previous[:, None].expand(e, h, f).clone()
        else:
            init = torch.cat([self._plan[:, 1:], self._plan[:, -1:]], dim=1)
        plan, _ = self.planner.plan(cost_fn, init, previous, self.limits)
        plan = self.limits.project(plan.to(torch.float64), previous)
        self._plan = plan
        with torch.no_grad():
            pred = self.dynamics.rollout(context, plan[:, None]).to(torch.float64)[:, 0]
        self._expected = pred[:, 0].numpy()
        if drift is not None:
            pred = pred + drift[:, 0]
        self.last_prediction = pred.numpy()  # [E, H, N, 3], corrected
        return plan[:, 0].numpy()
