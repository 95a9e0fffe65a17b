"""Batched simulation of cable-driven soft fingers: :class:`FingerSimulator`.

A finger takes ``min_substeps`` to ``substeps`` BDF2 steps per frame (2 to 4 by
default), as few as its command's largest change in a frame allows
(``SimConfig.pull_per_step``). :class:`FingerSimulator` schedules a batch: it groups
the fingers by step count, splits a CPU batch into chunks simulated in parallel threads,
settles each material's rest state once (cached), and advances each part frame by frame
(:class:`softsim.rollout.Rollout`) with the BDF2-Newton integrator
(:class:`softsim.integrator.BDF2Newton`) over the static model of the mesh
(:class:`softsim.model.FingerModel`), collecting the keypoints and tension of every frame.
"""

from __future__ import annotations

import concurrent.futures
import math
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from softsim.cable import check_command
from softsim.integrator import KERNEL_CHOICES, MODULES, BDF2Newton
from softsim.kernels import real, vec3
from softsim.material import Material
from softsim.mesh import TetMesh
from softsim.model import FingerModel
from softsim.rollout import Rollout
from softsim.settings import PREDICTORS, SimConfig, available_cpus

__all__ = [
    "KERNEL_CHOICES",
    "PREDICTORS",
    "FingerSimulator",
    "SimConfig",
    "SimResult",
    "available_cpus",
]

#: Band memory per CPU chunk of fingers (``FingerSimulator.cpu_chunk``; 24 fingers at
#: resolution 1): bounds the per-iteration memory of large CPU batches. On a 2-core
#: Xeon chunked and unchunked runs of 16-128 fingers were equally fast within the
#: noise (0.94-1.18x), the chunks being balanced over the threads.
_CPU_CHUNK_BYTES = 8 << 20


@dataclass(frozen=True, eq=False)
class SimResult:
    """Trajectories of a batch of B fingers over T output frames (finger frame, SI units)."""

    keypoints: np.ndarray
    """float32 [B, T, 3, 3]: (trial, frame, phalanx proximal/middle/distal, xyz) [m]."""
    tension: np.ndarray
    """float32 [B, T]: cable tension [N], >= 0."""
    vertices: np.ndarray | None
    """float32 [B, T, V, 3] [m], or None unless ``record_vertices``."""
    fps: float
    """Output frame rate [Hz]; frame k is at time k / fps."""
    newton_iterations: np.ndarray
    """int64 [B]: Newton iterations each finger ran, at most T x steps x its iterations per
    step (fewer where ``SimConfig.newton_tolerance`` ended a step's iterations early)."""
    substeps: np.ndarray
    """int64 [B]: BDF2 steps per frame each finger took (``SimConfig.steps_per_frame``)."""


class FingerSimulator:
    """Simulates batches of fingers of one mesh, each with its own material and cable signal.

    ``device`` is a Warp device name ("cpu", "cuda", "cuda:0"); the same code runs on
    both. ``band_solver`` and ``element_kernel`` pick the kernels
    (:class:`softsim.integrator.BDF2Newton`: "native", "warp" or "auto"); they agree to
    rounding. Attributes: ``mesh``, ``settings``, ``device``, ``model``
    (:class:`softsim.model.FingerModel`), ``integrator``, ``band_solver``,
    ``element_kernel``, ``bandwidth``, ``num_free`` and ``cpu_chunk`` (the most fingers
    of a CPU part; settable).
    """

    def __init__(
        self,
        mesh: TetMesh,
        settings: SimConfig | None = None,
        device: str = "cpu",
        band_solver: str = "auto",
        element_kernel: str = "auto",
    ):
        if not isinstance(mesh, TetMesh):
            raise TypeError(f"mesh must be a TetMesh, got {type(mesh)!r}")
        self.mesh = mesh
        self.settings = SimConfig() if settings is None else settings
        if not isinstance(self.settings, SimConfig):
            raise TypeError(f"settings must be SimConfig, got {type(self.settings)!r}")
        wp.init()
        self.device = wp.get_device(device)
        # load every module whose kernels run launches, now: a first launch from run's
        # threads would load one concurrently (measured: a segmentation fault)
        for module in MODULES:
            wp.load_module(module, device=self.device)
        self.model = FingerModel(mesh, self.settings, self.device)
        self.integrator = BDF2Newton(self.model, band_solver, element_kernel)
        self._kernels = (band_solver, element_kernel)
        self._whole: BDF2Newton | None = None  # the whole mesh's, for asymmetric loads
        self.band_solver = self.integrator.band_solver
        self.element_kernel = self.integrator.element_kernel
        self.bandwidth = self.model.bandwidth
        self.num_free = self.model.num_free
        # On the CPU, run splits batches into chunks of at most this many fingers
        # (the band is the largest per-iteration array), simulated one after another
        # in each thread (a multiple of 8: the C++ factor takes eight fingers per thread).
        self.cpu_chunk = max(8, _CPU_CHUNK_BYTES // self.model.band_bytes // 8 * 8)
        self._settled: dict[tuple[float, float], np.ndarray] = {}

    def materials(self, youngs_modulus, poisson_ratio) -> list[Material]:
        """The validated materials of a batch (``youngs_modulus`` [B] Pa, ``poisson_ratio``
        [B]) with the settings' density and damping."""
        return self.model.materials(youngs_modulus, poisson_ratio)

    def static_equilibrium(
        self,
        youngs_modulus,
        poisson_ratio,
        external_force: np.ndarray | None = None,
        gravity: bool = True,
    ) -> np.ndarray:
        """Static equilibrium shape under gravity and ``external_force`` [B, V, 3] N.

        ``youngs_modulus`` [B] Pa, ``poisson_ratio`` [B]. Returns float64
        [B, V, 3] m. Raises ``FloatingPointError`` if the static solve does not
        reach ``settings.settle_tolerance`` in ``settings.settle_iterations``
        Newton iterations. With an external force the whole mesh is solved, also where
        ``run`` simulates its mirror half (``SimConfig.mirror``).
        """
        materials = self.materials(youngs_modulus, poisson_ratio)
        if external_force is not None and self.model.mirror is not None:
            if self._whole is None:
                whole = FingerModel(self.mesh, replace(self.settings, mirror=False), self.device)
                self._whole = BDF2Newton(whole, *self._kernels)
            u = self._whole.static_equilibrium(materials, external_force, gravity)
        else:
            u = self.model.to_whole(
                self.integrator.static_equilibrium(materials, external_force, gravity)
            )
        return u + self.mesh.vertices

    def settled(self, youngs_modulus: float, poisson_ratio: float) -> np.ndarray:
        """The gravity-settled rest shape [V, 3] (float64 m) of one material (cached)."""
        key = (float(youngs_modulus), float(poisson_ratio))
        if key not in self._settled:
            self._settled[key] = self.static_equilibrium([key[0]], [key[1]])[0]
        return self._settled[key]

    def settled_displacements(self, materials: list[Material]) -> np.ndarray:
        """float64 [B, Vm, 3]: each finger's settled displacement from the rest shape [m]
        (:meth:`settled`, cached per material) at the vertices of the model's mesh
        (``model.mesh``: the mirror half's where ``run`` simulates one), as
        :class:`softsim.rollout.Rollout` starts from."""
        return self.model.from_whole(
            np.stack(
                [
                    self.settled(q.youngs_modulus, q.poisson_ratio) - self.mesh.vertices
                    for q in materials
                ]
            )
        )

    def run(
        self,
        youngs_modulus,
        poisson_ratio,
        cable,
        fps: float = 8.0,
        record_vertices: bool = False,
    ) -> SimResult:
        """Simulate B fingers from their settled (gravity-sagged) rest state.

        ``youngs_modulus`` [B] Pa, ``poisson_ratio`` [B], ``cable`` [B, T]
        shortening [m] at the output frames (linear in time between frames).
        Frame k is the state at time k / fps; the cable ramps from 0 to
        ``cable[:, 0]`` over one frame before frame 0 (a no-op when it is 0).
        Each finger takes the BDF2 steps per frame its command needs
        (:meth:`SimConfig.steps_per_frame`); fingers of the same step count run
        as one batch. A finger's result does not depend on the rest of the batch.
        Raises ``ValueError`` for bad inputs and ``FloatingPointError`` (naming the
        finger, its material and the settings to change) if a finger becomes
        unstable.
        """
        materials = self.materials(youngs_modulus, poisson_ratio)
        batch = len(materials)
        cable = check_command(cable, batch)
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0 Hz, got {fps!r}")
        steps = self.settings._steps_for(cable)
        # CPU: Warp runs a launch on one core; independent chunks of the batch in
        # threads (launches release the GIL) use the others; chunks of at most
        # cpu_chunk fingers bound the memory. Results are per finger, bit for bit.
        threads = self.threads(batch)
        work = [
            (int(s), idx)
            for s in np.unique(steps)[::-1]
            for idx in self.chunks(np.flatnonzero(steps == s), threads)
        ]
        for q in materials:  # fill the cache before the threads read it
            self.settled(q.youngs_modulus, q.poisson_ratio)

        def part(item: tuple[int, np.ndarray]) -> SimResult:
            s, idx = item
            mats = [materials[i] for i in idx]
            return self._run(mats, cable[idx], fps, s, record_vertices, idx)

        if threads <= 1 or len(work) == 1:
            parts = [part(item) for item in work]
        else:
            with concurrent.futures.ThreadPoolExecutor(threads) as pool:
                parts = list(pool.map(part, work))
        if len(parts) == 1:
            return parts[0]
        order = np.argsort(np.concatenate([idx for _, idx in work]), kind="stable")

        def joined(name: str) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in parts])[order]

        return SimResult(
            keypoints=joined("keypoints"),
            tension=joined("tension"),
            vertices=joined("vertices") if record_vertices else None,
            fps=float(fps),
            newton_iterations=joined("newton_iterations"),
            substeps=joined("substeps"),
        )

    def threads(self, batch: int) -> int:
        """The threads a batch of ``batch`` fingers is simulated in (1 on CUDA)."""
        return 1 if self.device.is_cuda else min(self.settings.cpu_threads, batch)

    def chunks(self, fingers: np.ndarray, threads: int) -> list[np.ndarray]:
        """``fingers`` (indices into a batch) split into the parts ``run`` simulates: at
        most ``cpu_chunk`` each on the CPU, the same number for every thread (so that
        none waits for another), whole groups of eight for the C++ factor where they
        fit; all of them at once on CUDA."""
        n = len(fingers)
        if self.device.is_cuda or (threads <= 1 and n <= self.cpu_chunk):
            return [fingers]
        threads = min(threads, n)
        rounds = -(-n // (threads * self.cpu_chunk))
        parts_wanted = threads * rounds
        if n >= 8 * parts_wanted:
            groups = np.array_split(np.arange(-(-n // 8)), parts_wanted)
            return [fingers[8 * g[0] : min(n, 8 * g[-1] + 8)] for g in groups]
        return [p for p in np.array_split(fingers, parts_wanted) if len(p)]

    def _run(
        self,
        materials: list[Material],
        cmd: np.ndarray,
        fps: float,
        steps: int,
        record_vertices: bool,
        index: np.ndarray,
    ) -> SimResult:
        """``run`` for fingers ``index`` of its batch (``materials`` and ``cmd`` [B, T]
        validated by it), all at ``steps`` BDF2 steps per frame."""
        batch, frames = cmd.shape
        nv = self.mesh.num_vertices
        rollout = Rollout(
            self.integrator, materials, self.settled_displacements(materials), fps, steps, index
        )
        keypoints = wp.zeros((batch, frames, 3), dtype=vec3, device=self.device)
        tension = wp.zeros(frames * batch, dtype=real, device=self.device)  # [T, B]
        verts_out = np.empty((batch, frames, nv, 3), dtype=np.float32) if record_vertices else None
        cmd_w = wp.array(np.ascontiguousarray(cmd.T), dtype=real, device=self.device)  # [T, B]
        for frame in range(frames):
            rollout.advance(cmd_w[frame])
            rollout.keypoints(keypoints, frame)
            wp.copy(tension, rollout.state.tension, dest_offset=frame * batch, count=batch)
            if verts_out is not None:
                verts_out[:, frame] = rollout.vertices()
        return SimResult(
            keypoints=keypoints.numpy().astype(np.float32),
            tension=tension.numpy().reshape(frames, batch).T.astype(np.float32),
            vertices=verts_out,
            fps=float(fps),
            newton_iterations=rollout.newton_iterations(),
            substeps=np.full(batch, steps, dtype=np.int64),
        )
