"""Baseline: open loop, replaying the command that reached the target when it was made.

A task records, with its targets, the commands that produced them on the same hand
(:mod:`smgraph.control.tasks`): for *reach* the constant command whose settled pose
is the target, for *track* the command sequence whose motion is the reference. The
open-loop controller applies that command at every control frame, moved toward it
within the rate limit; it never looks at the hand. Its error is what the hand's own
motion (its state when control starts, the transient to the held command) leaves.
"""

from __future__ import annotations

import numpy as np

from smgraph.control.dynamics import History
from smgraph.control.limits import CommandLimits

__all__ = ["OpenLoop"]


class OpenLoop:
    """Replays ``reference`` [E, T, F] mm: the command of control frame k + 1 is
    ``reference[:, k]`` (limited), for k = 0 .. T - 1."""

    horizon = 1

    def __init__(
        self, reference: np.ndarray, limits: CommandLimits | None = None, name: str = "open loop"
    ) -> None:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim != 3 or ref.shape[1] < 1:
            raise ValueError(f"reference must be [E, T >= 1, F] mm, got shape {ref.shape}")
        self.reference = ref
        self.limits = limits or CommandLimits()
        self.name = name
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def act(self, history: History, targets: np.ndarray) -> np.ndarray:
        """The next command [E, F] mm (``targets`` is not read)."""
        ref = self.reference
        if history.n_episodes != ref.shape[0] or history.n_fingers != ref.shape[2]:
            raise ValueError(
                f"reference is for {ref.shape[0]} episodes of {ref.shape[2]} fingers, the "
                f"history has {history.n_episodes} of {history.n_fingers}"
            )
        k = min(self._k, ref.shape[1] - 1)
        self._k += 1
        return self.limits.toward(ref[:, k], history.commands[:, -1])
