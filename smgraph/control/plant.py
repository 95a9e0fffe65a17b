"""The controlled system: a batch of simulated hands stepped one frame at a time.

A :class:`Plant` holds E episodes (hands) of F fingers each. ``reset()`` puts every
hand in the settled rest state of its material and returns the first frame;
``step(commands)`` applies one frame of cable commands ``[E, F]`` (mm of shortening,
the store's ``actions`` unit) and returns the next frame. Observations are the
hand-frame keypoints ``[E, N, 3]`` in millimetres (node ``3 f + phalanx``, as in the
stores) and the cable tensions ``[E, F]`` in newtons.

Frame convention (as :mod:`smgraph.models.base`): the command applied by ``step``
is the command *of* the frame it produces, ``actions[t]`` produces ``positions[t]``;
between frames the simulator interpolates the command linearly.

:class:`ReplayPlant` steps the hands with :meth:`softsim.solver.FingerSimulator.run`,
re-running each hand's whole command history from rest at every step (the simulator
is deterministic and a finger's result does not depend on the rest of its batch, so
this is the trajectory of a stateful simulator, at a cost growing with the episode's
length). Its default simulator takes ``SimSettings.substeps`` steps in every frame, so a
replayed frame never changes with the commands after it (the dataset's adaptive step
count, which reads a trial's fastest command, gives frames within 0.1 mm of these).
:func:`simulate_hands` runs whole command sequences from rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from softsim.hand import N_PHALANGES, HandGeometry, hand_nodes

__all__ = [
    "HandBatch",
    "Observation",
    "Plant",
    "ReplayPlant",
    "simulate_hands",
]


@dataclass(frozen=True)
class HandBatch:
    """The hands of E episodes, all with F fingers.

    slots: int [E, F] dodecagon slot of each finger (distinct per hand).
    youngs_modulus: float [E] Pa. poisson_ratio: float [E].
    geometry: where the slots are (:class:`softsim.hand.HandGeometry`).
    """

    slots: np.ndarray
    youngs_modulus: np.ndarray
    poisson_ratio: np.ndarray
    geometry: HandGeometry = field(default_factory=HandGeometry)

    def __post_init__(self) -> None:
        slots = np.asarray(self.slots)
        if slots.ndim != 2 or slots.shape[0] < 1 or slots.shape[1] < 1:
            raise ValueError(f"slots must be [E >= 1, F >= 1], got shape {slots.shape}")
        e = slots.shape[0]
        for name in ("youngs_modulus", "poisson_ratio"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (e,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be finite [E={e}], got shape {v.shape}")
            object.__setattr__(self, name, v)
        if np.any(self.youngs_modulus <= 0):
            raise ValueError("youngs_modulus must be > 0 Pa (0 marks an unknown material)")
        if np.any((slots < 0) | (slots >= self.geometry.n_slots)):
            raise ValueError(f"slots must be in [0, {self.geometry.n_slots}), got {slots}")
        object.__setattr__(self, "slots", slots.astype(np.int64))

    @property
    def n_episodes(self) -> int:
        return int(self.slots.shape[0])

    @property
    def n_fingers(self) -> int:
        return int(self.slots.shape[1])

    @property
    def n_nodes(self) -> int:
        return N_PHALANGES * self.n_fingers

    def take(self, index: np.ndarray | list[int]) -> HandBatch:
        """The hands at ``index`` (any order, repeats allowed)."""
        idx = np.asarray(index, dtype=np.int64)
        return HandBatch(
            self.slots[idx], self.youngs_modulus[idx], self.poisson_ratio[idx], self.geometry
        )

    def finger_materials(self) -> tuple[np.ndarray, np.ndarray]:
        """Young's modulus and Poisson ratio of every finger trial, [E * F] each."""
        f = self.n_fingers
        return np.repeat(self.youngs_modulus, f), np.repeat(self.poisson_ratio, f)

    def nodes_mm(self, keypoints_m: np.ndarray) -> np.ndarray:
        """Finger-frame keypoints [E * F, T, 3, 3] m -> hand-frame nodes [E, T, N, 3] mm."""
        e, f = self.n_episodes, self.n_fingers
        kp = np.asarray(keypoints_m, dtype=np.float64).reshape(e, f, -1, N_PHALANGES, 3)
        return np.stack([hand_nodes(kp[i], self.slots[i], self.geometry) for i in range(e)]) * 1e3


@dataclass
class Observation:
    """One frame of every episode: keypoints [E, N, 3] mm (hand frame), tension [E, F] N."""

    keypoints: np.ndarray
    tension: np.ndarray


@runtime_checkable
class Plant(Protocol):
    """E hands stepped one frame at a time (see the module docstring)."""

    @property
    def n_episodes(self) -> int: ...

    @property
    def n_fingers(self) -> int: ...

    def reset(self) -> Observation:
        """Every hand at its settled rest state (command 0); the first frame."""
        ...

    def step(self, commands: np.ndarray) -> Observation:
        """Apply commands [E, F] mm for one frame; the frame they produce."""
        ...


def _simulator(sim=None):
    if sim is not None:
        return sim
    from softsim.mesh import FingerGeometry, finger_mesh
    from softsim.solver import FingerSimulator, SimSettings

    # every frame at SimSettings.substeps BDF2 steps: the step count of a replay then does
    # not depend on the commands still to come (the adaptive count reads a trial's
    # fastest command), so the frames a replay returns never change with later steps
    settings = SimSettings(pull_per_step=0.0)
    return FingerSimulator(finger_mesh(FingerGeometry(), resolution=1), settings)


def _check_commands(commands: np.ndarray, e: int, f: int, what: str) -> np.ndarray:
    c = np.asarray(commands, dtype=np.float64)
    if c.ndim != 3 or c.shape[0] != e or c.shape[2] != f or c.shape[1] < 1:
        raise ValueError(f"{what} must be [E={e}, T >= 1, F={f}] mm, got shape {c.shape}")
    if not np.all(np.isfinite(c)) or c.min() < 0:
        raise ValueError(f"{what} must be finite and >= 0 mm (a cable only pulls)")
    return c


def simulate_hands(
    hands: HandBatch, commands: np.ndarray, fps: float = 8.0, sim=None
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate every hand from rest under commands [E, T, F] mm.

    Returns keypoints [E, T, N, 3] mm (hand frame) and tensions [E, T, F] N. ``sim`` is
    a :class:`softsim.solver.FingerSimulator` (default: the dataset's finger mesh).
    """
    e, f = hands.n_episodes, hands.n_fingers
    c = _check_commands(commands, e, f, "commands")
    sim = _simulator(sim)
    ym, nu = hands.finger_materials()
    cable = c.transpose(0, 2, 1).reshape(e * f, -1) * 1e-3
    res = sim.run(ym, nu, cable, fps=fps)
    tension = np.asarray(res.tension, dtype=np.float64).reshape(e, f, -1).transpose(0, 2, 1)
    return hands.nodes_mm(res.keypoints), tension


class ReplayPlant:
    """A :class:`Plant` over :meth:`FingerSimulator.run`: every step re-runs each hand's
    command history from rest and returns its last frame (see the module docstring).

    hands: the E hands. fps: frame rate (Hz). sim: a ``FingerSimulator`` (default: the
    dataset's finger mesh on the CPU).
    """

    def __init__(self, hands: HandBatch, fps: float = 8.0, sim=None) -> None:
        self.hands = hands
        self.fps = float(fps)
        self.sim = _simulator(sim)
        self._commands: np.ndarray | None = None

    @property
    def n_episodes(self) -> int:
        return self.hands.n_episodes

    @property
    def n_fingers(self) -> int:
        return self.hands.n_fingers

    def _frame(self) -> Observation:
        assert self._commands is not None
        kp, ten = simulate_hands(self.hands, self._commands, self.fps, self.sim)
        return Observation(kp[:, -1], ten[:, -1])

    def reset(self) -> Observation:
        self._commands = np.zeros((self.n_episodes, 1, self.n_fingers))
        return self._frame()

    def step(self, commands: np.ndarray) -> Observation:
        if self._commands is None:
            raise RuntimeError("call reset() before step()")
        c = _check_commands(
            np.asarray(commands)[:, None], self.n_episodes, self.n_fingers, "commands [E, F]"
        )
        self._commands = np.concatenate([self._commands, c], axis=1)
        return self._frame()

    def advance(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply commands [E, T, F] mm for T frames in one call; their frames' keypoints
        [E, T, N, 3] mm and tensions [E, T, F] N (the same as T calls of :meth:`step`)."""
        if self._commands is None:
            raise RuntimeError("call reset() before advance()")
        c = _check_commands(commands, self.n_episodes, self.n_fingers, "commands")
        self._commands = np.concatenate([self._commands, c], axis=1)
        kp, ten = simulate_hands(self.hands, self._commands, self.fps, self.sim)
        t = c.shape[1]
        return kp[:, -t:], ten[:, -t:]

    def fork(self, copies: int) -> ReplayPlant:
        """A plant of E * copies hands (episode-major: hand ``e * copies + k``), each in the
        state of its episode's hand here."""
        if self._commands is None:
            raise RuntimeError("call reset() before fork()")
        idx = np.repeat(np.arange(self.n_episodes), copies)
        out = ReplayPlant(self.hands.take(idx), self.fps, self.sim)
        out._commands = self._commands[idx].copy()
        return out
