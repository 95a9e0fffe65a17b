"""Closed-loop stepping: E episodes of hands (or of fingers), one cable command a frame.

A controller sees the last frame before it picks the next command, so the trajectory
cannot be given to :meth:`softsim.solver.FingerSimulator.run` in advance. A
:class:`ClosedLoop` holds E episodes of F fingers each (hands placed on slots, or bare
fingers), starts them from the settled state of their materials (:meth:`reset`) and
advances every episode by one frame per :meth:`step`, returning the keypoints and cable
tensions after it. It runs the same integrator as ``run``
(:class:`softsim.rollout.Rollout`, chunked over threads on the CPU like ``run``), so
the same commands give the same trajectory. :meth:`snapshot` and :meth:`restore` save
the episodes' state and put it back, into the same or another :class:`ClosedLoop`,
branching an episode into as many copies as wanted (sampling-based planning with the
simulator as the model).

    sim = ClosedLoop([6e5, 8e5], [0.45, 0.3], slots=[0, 3, 6, 9])  # E = 2 hands, F = 4
    obs = sim.reset()                      # obs.keypoints [2, 12, 3] mm, settled
    obs = sim.step(np.full((2, 4), 5.0))   # every cable 5 mm shorter after one frame
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from softsim import kernels
from softsim.cable import MAX_PULL
from softsim.hand import N_PHALANGES, HandGeometry, slot_transforms
from softsim.kernels import real, vec3
from softsim.material import Material
from softsim.mesh import TetMesh, finger_mesh
from softsim.rollout import Rollout
from softsim.settings import EXECUTION_FIELDS, SimConfig
from softsim.solver import FingerSimulator
from softsim.state import CARRIED

__all__ = ["MAX_PULL_MM", "ClosedLoop", "Observation", "Snapshot"]

#: The largest cable command [mm] (``softsim.cable.MAX_PULL``).
MAX_PULL_MM = MAX_PULL * 1e3

#: Commands may exceed ``max_change`` by this much [mm] (a clipped command's rounding).
_RATE_SLACK_MM = 1e-9


@dataclass(frozen=True, eq=False)
class Observation:
    """What the episodes look like after a frame (or after :meth:`ClosedLoop.reset`)."""

    keypoints: np.ndarray
    """float32 [E, N, 3] mm, N = 3 F, node ``3 f + phalanx``: in the hand frame for hands
    (as a store's positions, without noise or node permutation), else in each finger's
    own frame."""
    tension: np.ndarray
    """float32 [E, F]: cable tension [N], >= 0."""
    commands: np.ndarray
    """float64 [E, F]: the commands [mm] the frame ended at (0 after a reset)."""
    frame: int
    """Frames stepped since the reset (0: the settled state)."""


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The state of every episode of a :class:`ClosedLoop` at one frame, on its device
    (copies: the loop may go on stepping). Restore it with :meth:`ClosedLoop.restore`."""

    arrays: dict[str, wp.array]
    """The carried state (:data:`softsim.state.CARRIED`) of all E F fingers."""
    materials: tuple[Material, ...]
    """[E F] the fingers' materials, episode-major."""
    commands: np.ndarray
    """float64 [E, F]: the last commands [mm]."""
    tension: np.ndarray
    """float32 [E, F]: the last tensions [N]."""
    frame: int
    """Frames stepped since the reset."""
    key: tuple
    """What a restoring loop must match (mesh, settings, fingers, steps, frame rate,
    device)."""

    @property
    def episodes(self) -> int:
        """E, the episodes saved."""
        return self.commands.shape[0]


@dataclass(frozen=True, eq=False)
class _Part:
    """Fingers ``start .. stop - 1`` (episode-major) and the arrays that step them."""

    start: int
    stop: int
    rollout: Rollout
    command: wp.array  # float64 [b] m
    keypoints: wp.array  # vec3 [b, 1, 3] m


def _per_episode(name: str, value, episodes: int | None, fingers: int | None) -> np.ndarray:
    """``value`` [E] or [E, F] as float64 [E, F] (``fingers`` None: it must be [E, F])."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and fingers is not None:
        arr = np.repeat(arr[:, None], fingers, axis=1)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        want = "[E] or [E, F]" if fingers is not None else "[E, F] (no slots: one per finger)"
        raise ValueError(f"{name} must be {want}, got shape {np.shape(value)}")
    if fingers is not None and arr.shape[1] != fingers:
        raise ValueError(f"{name} has {arr.shape[1]} fingers per episode; slots has {fingers}")
    if episodes is not None and arr.shape[0] != episodes:
        raise ValueError(f"{name} has {arr.shape[0]} episodes, expected {episodes}")
    return arr


class ClosedLoop:
    """E episodes of F fingers, stepped one frame (one command per finger) at a time.

    Args:
        youngs_modulus: Pa, [E] (every finger of an episode alike; needs ``slots``) or
            [E, F].
        poisson_ratio: the same shape.
        slots: hands: the slot of each finger, int [F] (every episode the same hand) or
            [E, F] (:mod:`softsim.hand`); keypoints come in the hand frame. None: bare
            fingers, each in its own frame (then the materials are [E, F]).
        geometry: the slot layout (default :class:`softsim.hand.HandGeometry`).
        settings: the integrator's (default :class:`SimConfig`).
        device: a Warp device ("cpu", "cuda", "cuda:0").
        fps: frame rate [Hz]; a step is 1 / fps s.
        max_change: the most a command may change in one frame [mm] (the controller's rate
            limit), or None. Every frame takes the BDF2 steps ``run`` takes for a command
            whose largest change in a frame is this (``SimConfig.steps_for_change``);
            None: ``settings.substeps`` (what ``run`` takes for its fastest commands, and
            for every command with ``pull_per_step=0``).
        mesh: the finger mesh (default :func:`softsim.mesh.finger_mesh`).
        band_solver, element_kernel: the simulator's kernels (:class:`FingerSimulator`).

    Attributes: ``episodes`` (E), ``fingers`` (F), ``nodes`` (N = 3 F), ``steps`` (BDF2
    steps per frame), ``max_change``, ``fps``, ``frame``, ``simulator`` (the
    :class:`FingerSimulator` whose integrator and settled states it uses).

    The trajectory equals ``FingerSimulator.run`` with the same commands (m = mm / 1000)
    whenever ``run`` takes the same steps per frame (bit for bit on the CPU). Bad input
    raises ``ValueError``; a finger that goes unstable raises ``FloatingPointError`` and
    the loop must be reset (or restored) before it steps again.
    """

    def __init__(
        self,
        youngs_modulus,
        poisson_ratio,
        slots=None,
        *,
        geometry: HandGeometry | None = None,
        settings: SimConfig | None = None,
        device: str = "cpu",
        fps: float = 8.0,
        max_change: float | None = None,
        mesh: TetMesh | None = None,
        band_solver: str = "auto",
        element_kernel: str = "auto",
    ) -> None:
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0 Hz, got {fps!r}")
        self.geometry = HandGeometry() if geometry is None else geometry
        if slots is None:
            self.slots = None
            fingers = None
        else:
            s = np.asarray(slots)
            if s.ndim not in (1, 2) or s.shape[-1] < 1:
                raise ValueError(f"slots must be [F] or [E, F], got shape {s.shape}")
            self.slots = s
            fingers = s.shape[-1]
        e = _per_episode("youngs_modulus", youngs_modulus, None, fingers)
        nu = _per_episode("poisson_ratio", poisson_ratio, e.shape[0], fingers)
        if nu.shape != e.shape:
            raise ValueError(
                f"poisson_ratio must match youngs_modulus [E, F] {e.shape}, got {nu.shape}"
            )
        self.episodes, self.fingers = e.shape
        self.nodes = N_PHALANGES * self.fingers
        if self.slots is not None:
            if self.slots.ndim == 1:
                self.slots = np.broadcast_to(self.slots, (self.episodes, self.fingers))
            if self.slots.shape[0] != self.episodes:
                raise ValueError(
                    f"slots has {self.slots.shape[0]} episodes, the materials {self.episodes}"
                )
            placed = [slot_transforms(row, self.geometry) for row in self.slots]
            self._rotations = np.stack([r for r, _ in placed])  # [E, F, 3, 3]
            self._translations = np.stack([t for _, t in placed])  # [E, F, 3]
        self.fps = float(fps)
        mesh = finger_mesh() if mesh is None else mesh
        self.simulator = FingerSimulator(mesh, settings, device, band_solver, element_kernel)
        s = self.simulator.settings
        if max_change is None:
            self.max_change = None
            self.steps = s.substeps
        else:
            if not (
                np.isscalar(max_change) and np.isreal(max_change) and 0 < max_change <= MAX_PULL_MM
            ):
                raise ValueError(
                    f"max_change must be in (0, {MAX_PULL_MM:g}] mm per frame, got {max_change!r}"
                )
            self.max_change = float(max_change)
            self.steps = int(s.steps_for_change(self.max_change * 1e-3))
        materials = self.simulator.materials(e.ravel(), nu.ravel())
        batch = self.episodes * self.fingers
        sim = self.simulator
        ranges = sim.chunks(np.arange(batch), sim.threads(batch))
        settled = sim.settled_displacements(materials)
        self._parts = []
        for idx in ranges:
            a, b = int(idx[0]), int(idx[-1]) + 1
            rollout = Rollout(
                sim.integrator, materials[a:b], settled[a:b], self.fps, self.steps, np.arange(a, b)
            )
            self._parts.append(
                _Part(
                    a,
                    b,
                    rollout,
                    wp.zeros(b - a, dtype=real, device=sim.device),
                    wp.zeros((b - a, 1, 3), dtype=vec3, device=sim.device),
                )
            )
        self._materials = list(materials)
        self._pool = None
        if len(self._parts) > 1 and sim.threads(batch) > 1:
            self._pool = concurrent.futures.ThreadPoolExecutor(sim.threads(batch))
        self._commands = np.zeros((self.episodes, self.fingers))
        self._keypoints = np.zeros((batch, 3, 3), dtype=np.float32)
        self._tension = np.zeros(batch, dtype=np.float32)
        self._broken = False
        self.frame = 0
        self._observe_all()

    # ---------------------------------------------------------------- the loop
    def reset(self, youngs_modulus=None, poisson_ratio=None) -> Observation:
        """Every episode back to the settled state of its materials, command 0; new
        materials if given (the shapes of the constructor's). Returns that state."""
        if (youngs_modulus is None) != (poisson_ratio is None):
            raise ValueError("give both youngs_modulus and poisson_ratio, or neither")
        if youngs_modulus is not None:
            fingers = self.fingers if self.slots is not None else None
            e = _per_episode("youngs_modulus", youngs_modulus, self.episodes, fingers)
            nu = _per_episode("poisson_ratio", poisson_ratio, self.episodes, fingers)
            for name, arr in (("youngs_modulus", e), ("poisson_ratio", nu)):
                if arr.shape[1] != self.fingers:
                    raise ValueError(f"{name} has {arr.shape[1]} fingers, not {self.fingers}")
            self._materials = self.simulator.materials(e.ravel(), nu.ravel())
        settled = self.simulator.settled_displacements(self._materials)
        for p in self._parts:
            p.rollout.reset(self._materials[p.start : p.stop], settled[p.start : p.stop])
        self._commands = np.zeros((self.episodes, self.fingers))
        self._broken = False
        self.frame = 0
        self._observe_all()
        return self.observe()

    def step(self, commands) -> Observation:
        """Advance every episode by one frame, each cable moving linearly in time from its
        last command to ``commands`` [E, F] mm (in [0, MAX_PULL_MM], finite, within
        ``max_change`` of the last). Returns the state after the frame."""
        if self._broken:
            raise RuntimeError("a finger became unstable: reset() or restore() before stepping")
        cmd = self._check_commands(commands)
        flat = (cmd * 1e-3).reshape(-1)  # m, episode-major

        def advance(p: _Part) -> None:
            p.command.assign(flat[p.start : p.stop])
            p.rollout.advance(p.command)
            self._observe(p)

        try:
            if self._pool is None:
                for p in self._parts:
                    advance(p)
            else:
                list(self._pool.map(advance, self._parts))
        except FloatingPointError as exc:
            self._broken = True
            raise FloatingPointError(
                f"{exc} (fingers count episode-major: finger b is finger b % {self.fingers} "
                f"of episode b // {self.fingers})"
            ) from exc
        self._commands = cmd
        self.frame += 1
        return self.observe()

    def observe(self) -> Observation:
        """The episodes' state now (as the last :meth:`reset` or :meth:`step` returned)."""
        e, f = self.episodes, self.fingers
        kp = self._keypoints.reshape(e, f, N_PHALANGES, 3).astype(np.float64)
        if self.slots is not None:
            kp = np.einsum("efij,efkj->efki", self._rotations, kp)
            kp = kp + self._translations[:, :, None, :]
        return Observation(
            keypoints=(kp * 1e3).reshape(e, self.nodes, 3).astype(np.float32),
            tension=self._tension.reshape(e, f).copy(),
            commands=self._commands.copy(),
            frame=self.frame,
        )

    # ------------------------------------------------------- save and branch
    def snapshot(self) -> Snapshot:
        """A copy of every episode's state now."""
        if self._broken:
            raise RuntimeError("a finger became unstable: nothing to save")
        batch, nv = self.episodes * self.fingers, self.simulator.model.mesh.num_vertices
        arrays = {}
        for name in CARRIED:
            first = getattr(self._parts[0].rollout.state, name)
            per = nv if first.dtype == vec3 else 1
            out = wp.empty(batch * per, dtype=first.dtype, device=self.simulator.device)
            for p in self._parts:
                src = getattr(p.rollout.state, name)
                wp.copy(out, src, dest_offset=p.start * per, count=(p.stop - p.start) * per)
            arrays[name] = out
        return Snapshot(
            arrays=arrays,
            materials=tuple(self._materials),
            commands=self._commands.copy(),
            tension=self._tension.reshape(self.episodes, self.fingers).copy(),
            frame=self.frame,
            key=self._key(),
        )

    def restore(self, snapshot: Snapshot, source=None) -> Observation:
        """Put saved episodes back: episode j takes episode ``source[j]`` of ``snapshot``
        (int [E] in [0, snapshot.episodes); default: each its own, for a snapshot of as
        many episodes). An episode repeated in ``source`` branches into copies that go on
        independently. The snapshot may come from another loop with the same mesh,
        settings, fingers per episode, steps per frame, frame rate and device; the
        episodes take its materials. Returns the restored state."""
        if not isinstance(snapshot, Snapshot):
            raise TypeError(f"snapshot must be a Snapshot, got {type(snapshot)!r}")
        if snapshot.key != self._key():
            raise ValueError(
                "snapshot comes from a loop with other mesh, settings, fingers per episode, "
                f"steps per frame, frame rate or device: {snapshot.key} vs {self._key()}"
            )
        if source is None:
            if snapshot.episodes != self.episodes:
                raise ValueError(
                    f"snapshot has {snapshot.episodes} episodes, this loop {self.episodes}: "
                    "give source, the snapshot episode of each"
                )
            source = np.arange(self.episodes)
        src = np.asarray(source)
        if src.shape != (self.episodes,) or not np.issubdtype(src.dtype, np.integer):
            raise ValueError(
                f"source must be int [{self.episodes}] (a snapshot episode per episode), "
                f"got {src.dtype} {src.shape}"
            )
        if src.min() < 0 or src.max() >= snapshot.episodes:
            raise ValueError(f"source must be in [0, {snapshot.episodes}), got {src.tolist()}")
        f = self.fingers
        fingers = (src[:, None] * f + np.arange(f)).reshape(-1)  # snapshot finger of each
        nv = self.simulator.model.mesh.num_vertices
        dev = self.simulator.device
        for p in self._parts:
            index = wp.array(fingers[p.start : p.stop].astype(np.int32), device=dev)
            st = p.rollout.state
            for name in CARRIED:
                dst = getattr(st, name)
                vector = dst.dtype == vec3
                wp.launch(
                    kernels.copy_fingers,
                    dim=dst.shape[0],
                    inputs=[snapshot.arrays[name], index, nv if vector else 1],
                    outputs=[dst],
                    device=dev,
                )
            for flag in (st.iterated, st.inverted, st.not_spd, st.nonfinite):
                flag.zero_()
            p.rollout.materials = [snapshot.materials[i] for i in fingers[p.start : p.stop]]
            p.rollout.frames = snapshot.frame
        self._materials = [snapshot.materials[i] for i in fingers]
        self._commands = snapshot.commands[src].copy()
        self._tension = snapshot.tension[src].reshape(-1).copy()
        self.frame = snapshot.frame
        self._broken = False
        for p in self._parts:
            p.rollout.keypoints(p.keypoints)
            self._keypoints[p.start : p.stop] = p.keypoints.numpy()[:, 0]
        return self.observe()

    def close(self) -> None:
        """Stop the worker threads (the loop cannot step afterwards with more than one)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> ClosedLoop:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- helpers
    def _key(self) -> tuple:
        m, s = self.simulator.mesh, self.simulator.settings
        physics = tuple(
            (f.name, getattr(s, f.name))
            for f in dataclasses.fields(s)
            if f.name not in EXECUTION_FIELDS
        )
        return (
            m.num_vertices,
            m.num_tets,
            physics,
            self.fingers,
            self.steps,
            self.fps,
            str(self.simulator.device),
        )

    def _check_commands(self, commands) -> np.ndarray:
        cmd = np.asarray(commands, dtype=np.float64)
        if cmd.shape != (self.episodes, self.fingers):
            raise ValueError(
                f"commands must be [E={self.episodes}, F={self.fingers}] mm, got shape {cmd.shape}"
            )
        if not np.all(np.isfinite(cmd)):
            raise ValueError("commands must be finite (cable shortening, mm)")
        if cmd.min() < 0.0 or cmd.max() > MAX_PULL_MM:
            raise ValueError(
                f"commands must be in [0, {MAX_PULL_MM:g}] mm (MAX_PULL), got "
                f"[{cmd.min():g}, {cmd.max():g}]"
            )
        if self.max_change is not None:
            change = np.abs(cmd - self._commands).max()
            if change > self.max_change + _RATE_SLACK_MM:
                raise ValueError(
                    f"commands change by up to {change:g} mm in a frame, more than "
                    f"max_change={self.max_change:g} mm"
                )
        return cmd

    def _observe(self, p: _Part) -> None:
        """Part ``p``'s keypoints and tension into the loop's host arrays."""
        p.rollout.keypoints(p.keypoints)
        self._keypoints[p.start : p.stop] = p.keypoints.numpy()[:, 0]
        self._tension[p.start : p.stop] = p.rollout.state.tension.numpy()

    def _observe_all(self) -> None:
        for p in self._parts:
            self._observe(p)
