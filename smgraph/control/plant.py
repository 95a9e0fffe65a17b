"""The controlled system: a batch of simulated hands stepped one frame at a time.

A :class:`Plant` holds E episodes (hands) of F fingers each. ``reset()`` puts every
hand in the settled rest state of its material and returns the first frame;
``step(commands)`` applies one frame of cable commands ``[E, F]`` (mm of shortening,
the store's ``actions`` unit) and returns the next frame. Observations are the
hand-frame keypoints ``[E, N, 3]`` in millimetres (node ``3 f + phalanx``, as in the
stores) and the cable tensions ``[E, F]`` in newtons.

Frame convention (as :mod:`smgraph.models.base`): the command applied by ``step``
is the command *of* the frame it produces, ``actions[t]`` produces ``positions[t]``;
during a frame the simulator moves each cable linearly from its last command.

:class:`SoftsimPlant` is the hands in :class:`softsim.closed_loop.ClosedLoop` (the
dataset's integrator, stepped); :func:`simulate_hands` runs whole command sequences
from rest with :meth:`softsim.solver.FingerSimulator.run`.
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
    "SoftsimPlant",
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
    from softsim.mesh import finger_mesh
    from softsim.solver import FingerSimulator

    return FingerSimulator(finger_mesh())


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
    """Simulate every hand from rest under commands [E, T, F] mm
    (:meth:`softsim.solver.FingerSimulator.run`, the integrator of the plant).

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


def _observation(obs) -> Observation:
    return Observation(
        np.asarray(obs.keypoints, dtype=np.float64), np.asarray(obs.tension, dtype=np.float64)
    )


class _LoopPlant:
    """A :class:`Plant` stepping a :class:`softsim.closed_loop.ClosedLoop` as it stands."""

    def __init__(self, loop) -> None:
        self.loop = loop

    @property
    def n_episodes(self) -> int:
        return int(self.loop.episodes)

    @property
    def n_fingers(self) -> int:
        return int(self.loop.fingers)

    def reset(self) -> Observation:
        return _observation(self.loop.reset())

    def step(self, commands: np.ndarray) -> Observation:
        return _observation(self.loop.step(np.asarray(commands, dtype=np.float64)))


class SoftsimPlant(_LoopPlant):
    """The hands in :class:`softsim.closed_loop.ClosedLoop`, stepped one frame at a time.

    hands: the E hands (slots and materials). fps: frame rate (Hz). rate: the command
    limit per frame (mm; the loop refuses faster commands and takes the BDF2 steps per
    frame the dataset's simulator takes for commands of that pace). device: a Warp
    device ("cpu", "cuda"). settings: :class:`softsim.settings.SimConfig` (default
    the dataset's).

    :meth:`fork` branches every episode into copies in its current state (a second loop
    of E x copies hands, made once per number of copies and restored from a snapshot at
    every call): the true simulator as a planner's model.
    """

    def __init__(
        self,
        hands: HandBatch,
        fps: float = 8.0,
        rate: float | None = None,
        device: str = "cpu",
        settings=None,
    ) -> None:
        from softsim.closed_loop import ClosedLoop

        self.hands = hands
        self._make = lambda h: ClosedLoop(
            h.youngs_modulus, h.poisson_ratio, h.slots, geometry=h.geometry,
            settings=settings, device=device, fps=fps, max_change=rate,
        )  # fmt: skip
        super().__init__(self._make(hands))
        self._branches: dict[int, _LoopPlant] = {}

    def fork(self, copies: int) -> _LoopPlant:
        """A plant of E * copies hands (episode-major: hand ``e * copies + k``), each in
        the state of its episode's hand now."""
        if copies not in self._branches:
            idx = np.repeat(np.arange(self.n_episodes), copies)
            self._branches[copies] = _LoopPlant(self._make(self.hands.take(idx)))
        branch = self._branches[copies]
        source = np.repeat(np.arange(self.n_episodes), copies)
        branch.loop.restore(self.loop.snapshot(), source=source)
        return branch
