"""Batched implicit (BDF2) solver for cable-driven soft fingers.

Each substep solves the second-order backward differentiation formula with
Rayleigh damping. With ``k = 2h/3``, ``x_r = (4 x_n - x_{n-1}) / 3`` and
``v_r = (4 v_n - v_{n-1}) / 3`` it has the shape of a backward-Euler step,

    M (x - x_r - k v_r) / k^2 + alpha M (x - x_r) / k
        = f_el(x) + f_damp(x) + M g + f_ext - T dL/dx,   L(x) <= L_0 - delta, T >= 0,

(``v = (x - x_r) / k``), solved by Newton iterations (at most
``SimSettings.iterations_at`` a step, fewer once an update is below
``newton_tolerance``). A finger takes ``min_substeps`` to ``substeps`` steps per frame
(2 to 4 by default), as few as its command's largest change in a frame allows
(``SimSettings.pull_per_step``). The system matrix is assembled per finger from the
exact (PSD-projected) Hessian of the corotated energy, the corotated Rayleigh stiffness,
the lumped mass and the cable's geometric stiffness ``T d2L/dx2``, and factored by a
batched banded Cholesky (``softsim.banded``); the cable is an exact unilateral
constraint solved by a Schur complement in every iteration. Warp kernels do all the
element, cable, assembly and solve work on the CPU or a GPU.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch
import warp as wp

from softsim import banded, kernels
from softsim.cable import MAX_PULL, cable_length_kernel, check_command
from softsim.kernels import mat33, real, vec3, vec4
from softsim.material import Material
from softsim.mesh import TetMesh

__all__ = ["FingerSimulator", "SimResult", "SimSettings", "available_cpus"]

#: Band memory per CPU chunk of fingers (``FingerSimulator.cpu_chunk``; 24 fingers at
#: resolution 1): bounds the per-iteration memory of large CPU batches. On a 2-core
#: Xeon chunked and unchunked runs of 16-128 fingers were equally fast within the
#: noise (0.94-1.18x), the chunks being balanced over the threads.
_CPU_CHUNK_BYTES = 8 << 20

#: Stack the CPU factor and solve may use per thread (``band_solver="native"``: two
#: right-hand sides of eight fingers, 128 bytes a dof: 10 922 free vertices; the finger at
#: resolution 4 has 7290 vertices). Threads get 8 MiB; larger meshes take the Warp kernels.
_CPU_STACK_BYTES = 4 << 20
_CPU_STACK_PER_VERTEX = 2 * 8 * 8 * 3  # right-hand sides x lanes x bytes x dofs

#: Choices of ``FingerSimulator``'s ``band_solver`` and ``element_kernel``.
KERNEL_CHOICES = ("auto", "native", "warp")

#: First Newton iterate of a BDF2 step (``SimSettings.predictor``).
PREDICTORS = ("velocity", "linear", "quadratic", "taylor", "bdf2")


def _check_choice(name: str, value: str) -> None:
    """ValueError unless ``value`` is one of ``KERNEL_CHOICES``."""
    if value not in KERNEL_CHOICES:
        *head, last = (repr(c) for c in KERNEL_CHOICES)
        raise ValueError(f"{name} must be {', '.join(head)} or {last}, got {value!r}")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where the
    platform has none), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class SimSettings:
    """Integrator settings shared by every finger of a batch."""

    substeps: int = 4
    """BDF2 steps per output frame (h = 1 / (fps * substeps)) of the fastest commands, >= 1;
    slower ones take fewer (``pull_per_step``)."""
    iterations: int = 2
    """Newton iterations per step at ``substeps`` steps per frame, >= 1 (the convergence
    test checks 4 x 2 against 16 x 8); a finger at fewer steps per frame may take up to
    ``iterations * substeps // steps`` per step, the same budget per frame."""
    pull_per_step: float = 0.06
    """Each finger takes the fewest BDF2 steps per frame (from ``min_substeps`` up to
    ``substeps``) that keep its command's largest change in a frame within this many
    ``MAX_PULL`` per step (>= 0; 0: every finger takes ``substeps``). The default keeps
    the motions it slows to 2 or 3 steps within the bound of the convergence test."""
    min_substeps: int = 2
    """Fewest BDF2 steps per frame of the slowest commands (>= 1; at most ``substeps``)."""
    newton_tolerance: float = 5e-5
    """A finger stops iterating within a step once a Newton update moves no vertex more
    than this [m] (>= 0; 0 always runs all ``iterations``)."""
    density: float = 1070.0
    """Mass density [kg/m^3]."""
    rayleigh_mass: float = 0.1
    """Rayleigh mass damping alpha [1/s]."""
    rayleigh_stiffness: float = 0.1
    """Rayleigh stiffness damping beta [s]."""
    gravity: float = 9.81
    """Gravitational acceleration [m/s^2] along -z, >= 0."""
    cpu_threads: int = field(default_factory=available_cpus)
    """On the CPU, split a batch into this many chunks simulated in parallel threads
    (default :func:`available_cpus`; a finger's result does not depend on it)."""
    cuda_graph: bool = True
    """On CUDA, capture each frame's substeps as a graph and replay it."""
    settle_iterations: int = 200
    """Most iterations of the static solve that settles the rest state."""
    settle_tolerance: float = 1e-9
    """The settle stops when no vertex moves more than this [m] in an iteration."""
    predict_tension: bool = False
    """Start each step's iterations from the linearly extrapolated cable tension."""
    predictor: str = "velocity"
    """First Newton iterate of a step, one of ``PREDICTORS``: "velocity" ``u_n + h v_n``."""

    def __post_init__(self) -> None:
        for name in ("substeps", "iterations", "min_substeps", "cpu_threads", "settle_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"SimSettings.{name} must be an integer >= 1, got {value!r}")
        if not (math.isfinite(self.newton_tolerance) and self.newton_tolerance >= 0):
            raise ValueError(
                f"SimSettings.newton_tolerance must be finite and >= 0 m, "
                f"got {self.newton_tolerance!r}"
            )
        if not (math.isfinite(self.pull_per_step) and self.pull_per_step >= 0):
            raise ValueError(
                f"SimSettings.pull_per_step must be finite and >= 0 (a fraction of MAX_PULL), "
                f"got {self.pull_per_step!r}"
            )
        if not (math.isfinite(self.gravity) and self.gravity >= 0):
            raise ValueError(f"SimSettings.gravity must be finite and >= 0, got {self.gravity!r}")
        if not (math.isfinite(self.settle_tolerance) and self.settle_tolerance > 0):
            raise ValueError(
                f"SimSettings.settle_tolerance must be > 0 m, got {self.settle_tolerance!r}"
            )
        if self.predictor not in PREDICTORS:
            raise ValueError(
                f"SimSettings.predictor must be one of {PREDICTORS}, got {self.predictor!r}"
            )
        # density and damping are validated by Material.
        self.material(6e5, 0.45)

    def steps_per_frame(self, cable: np.ndarray) -> np.ndarray:
        """int64 [B]: the BDF2 steps per frame each finger of ``cable`` [B, T] (shortening
        [m] at the frames, from 0 before frame 0) takes under ``pull_per_step``."""
        return self._steps_for(check_command(cable, len(np.asarray(cable))))

    def _steps_for(self, cmd: np.ndarray) -> np.ndarray:
        """:meth:`steps_per_frame` of a command ``check_command`` has validated."""
        if self.pull_per_step == 0.0:
            return np.full(cmd.shape[0], self.substeps, dtype=np.int64)
        change = np.abs(np.diff(cmd, axis=1, prepend=0.0)).max(axis=1) / MAX_PULL
        steps = np.ceil(change / self.pull_per_step - 1e-9)  # a change of exactly k steps' worth: k
        low = min(self.min_substeps, self.substeps)
        return np.clip(steps, low, self.substeps).astype(np.int64)

    def iterations_at(self, steps: int) -> int:
        """Newton iterations per step at most, for a finger at ``steps`` steps per frame."""
        return max(1, self.iterations * self.substeps // steps)

    def material(self, youngs_modulus: float, poisson_ratio: float) -> Material:
        """The :class:`Material` of a finger with these settings' density and damping."""
        return Material(
            youngs_modulus=float(youngs_modulus),
            poisson_ratio=float(poisson_ratio),
            density=self.density,
            rayleigh_mass=self.rayleigh_mass,
            rayleigh_stiffness=self.rayleigh_stiffness,
        )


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
    step (fewer where ``SimSettings.newton_tolerance`` ended a step's iterations early)."""
    substeps: np.ndarray
    """int64 [B]: BDF2 steps per frame each finger took (``SimSettings.steps_per_frame``)."""


class FingerSimulator:
    """Simulates batches of fingers of one mesh, each with its own material and cable signal.

    ``device`` is a Warp device name ("cpu", "cuda", "cuda:0"); the same code
    runs on both. ``band_solver`` picks the kernels that factor and solve the
    banded system: "native" (vectorised C++ on the CPU, for meshes of up to 10 922 free
    vertices; one warp per finger in CUDA on a GPU, for bands at most 63 wide), "warp"
    (Warp's kernel language, one thread per finger, any device) or "auto" (native where
    the mesh fits it, else warp). They agree to rounding. ``element_kernel`` picks the
    element forces and stiffness the same way: "native" (C++ vectorised across tets, CPU only,
    :func:`softsim.kernels.corotated_element_system_cpu`), "warp"
    (:func:`softsim.kernels.corotated_element_system`) or "auto".
    """

    def __init__(
        self,
        mesh: TetMesh,
        settings: SimSettings | None = None,
        device: str = "cpu",
        band_solver: str = "auto",
        element_kernel: str = "auto",
    ):
        if not isinstance(mesh, TetMesh):
            raise TypeError(f"mesh must be a TetMesh, got {type(mesh)!r}")
        self.mesh = mesh
        self.settings = SimSettings() if settings is None else settings
        if not isinstance(self.settings, SimSettings):
            raise TypeError(f"settings must be SimSettings, got {type(self.settings)!r}")
        _check_choice("band_solver", band_solver)
        wp.init()
        self.device = wp.get_device(device)
        # load every module whose kernels run launches, now: a first launch from run's
        # threads would load one concurrently (measured: a segmentation fault)
        for module in ("softsim.kernels", "softsim.banded", "softsim.cable"):
            wp.load_module(module, device=self.device)
        _check_choice("element_kernel", element_kernel)
        if element_kernel == "native" and self.device.is_cuda:
            raise ValueError("element_kernel='native' runs on the CPU only; use 'warp' or 'auto'")
        self.element_kernel = (
            ("warp" if self.device.is_cuda else "native")
            if element_kernel == "auto"
            else element_kernel
        )
        self.torch_device = wp.device_to_torch(self.device)
        self._setup_mesh()
        # the CUDA band kernels hold a row in two registers per lane of a warp
        fits_cuda = self.bandwidth + 1 <= 64
        if band_solver == "native" and self.device.is_cuda and not fits_cuda:
            raise ValueError(
                f"band_solver='native' on CUDA takes bands at most 63 wide; this mesh's is "
                f"{self.bandwidth}: use 'warp' or 'auto'"
            )
        # the CPU band kernels keep two right-hand sides of eight fingers on the stack
        most = _CPU_STACK_BYTES // _CPU_STACK_PER_VERTEX
        fits_cpu = self.num_free <= most
        if band_solver == "native" and not self.device.is_cuda and not fits_cpu:
            raise ValueError(
                f"band_solver='native' on the CPU takes meshes of at most {most} free "
                f"vertices; this mesh has {self.num_free}: use 'warp' or 'auto'"
            )
        if band_solver == "auto":
            band_solver = "native" if (fits_cuda if self.device.is_cuda else fits_cpu) else "warp"
        self.band_solver = band_solver
        self._settled: dict[tuple[float, float], np.ndarray] = {}

    # ------------------------------------------------------------------ set-up
    def _setup_mesh(self) -> None:
        m = self.mesh
        verts, tets = m.vertices, m.tets
        nv, ne = m.num_vertices, m.num_tets
        corners = verts[tets]
        dm = np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1))
        dm_inv = np.linalg.inv(dm)  # [E, 3, 3]
        vol = np.linalg.det(dm) / 6.0
        grads = np.empty((ne, 4, 3))
        grads[:, 1:] = dm_inv  # rows of Dm^-1 are the gradients of N_1..N_3
        grads[:, 0] = -dm_inv.sum(1)
        self._grads, self._vol = grads, vol
        mass = np.zeros(nv)
        np.add.at(mass, tets.ravel(), np.repeat(self.settings.density * vol / 4.0, 4))
        self._mass = mass
        free = ~m.fixed
        free_index = np.full(nv, -1, dtype=np.int32)
        free_index[free] = np.arange(free.sum(), dtype=np.int32)
        self.num_free = int(free.sum())
        self._free_dofs = (3 * np.flatnonzero(free)[:, None] + np.arange(3)).ravel()
        # vertex -> its elastic force entries: the element corners' forces (flat index
        # e * 4 + k) from the Warp kernel, or the C++ kernel's one summed force per vertex
        if self.element_kernel == "native":
            force_offsets, force_ids = np.arange(nv + 1), np.arange(nv)
        else:
            counts = np.bincount(tets.ravel(), minlength=nv)
            force_offsets = np.concatenate([[0], np.cumsum(counts)])
            force_ids = np.argsort(tets.ravel(), kind="stable")
        # vertex -> (cable point, weight) table
        c = len(m.cable_tets)
        cv = tets[m.cable_tets].ravel()
        cp = np.repeat(np.arange(c), 4)
        cw = m.cable_bary.ravel()
        keep = cw > 0
        cv, cp, cw = cv[keep], cp[keep], cw[keep]
        order = np.argsort(cv, kind="stable")
        ccounts = np.bincount(cv, minlength=nv)
        dev = self.device
        self._w = {
            "tets": wp.array(tets, dtype=wp.vec4i, device=dev),
            "rest": wp.array(verts, dtype=vec3, device=dev),
            "dm_inv": wp.array(dm_inv, dtype=mat33, device=dev),
            "vol": wp.array(vol.astype(np.float64), dtype=real, device=dev),
            "mass": wp.array(mass.astype(np.float64), dtype=real, device=dev),
            "free_index": wp.array(free_index, dtype=wp.int32, device=dev),
            "force_offsets": wp.array(force_offsets.astype(np.int32), device=dev),
            "force_ids": wp.array(force_ids.astype(np.int32), device=dev),
            "cable_offsets": wp.array(
                np.concatenate([[0], np.cumsum(ccounts)]).astype(np.int32),
                dtype=wp.int32,
                device=dev,
            ),
            "cable_points": wp.array(cp[order].astype(np.int32), dtype=wp.int32, device=dev),
            "cable_weights": wp.array(cw[order].astype(np.float64), dtype=real, device=dev),
            "cable_tets": wp.array(m.cable_tets, dtype=wp.int32, device=dev),
            "cable_bary": wp.array(m.cable_bary, dtype=vec4, device=dev),
            "key_tets": wp.array(m.keypoint_tets, dtype=wp.int32, device=dev),
            "key_bary": wp.array(m.keypoint_bary, dtype=vec4, device=dev),
        }
        # Band of the system matrix: element couplings and cable-segment couplings.
        fdof = free_index[tets]  # [E, 4]
        fe = np.where(fdof >= 0, fdof, -1)
        bw = 0
        for a in range(4):
            for c2 in range(4):
                ok = (fe[:, a] >= 0) & (fe[:, c2] >= 0)
                if ok.any():
                    bw = max(bw, int(np.abs(fe[ok, a] - fe[ok, c2]).max()))
        cverts = [
            [free_index[v] for v, wgt in zip(tets[t], bary, strict=True) if wgt > 0]
            for t, bary in zip(m.cable_tets, m.cable_bary, strict=True)
        ]
        for i in range(c):
            for j in (i - 1, i):
                if j >= 0:
                    pairs = [abs(p - q) for p in cverts[i] for q in cverts[j] if p >= 0 and q >= 0]
                    bw = max(bw, *pairs, 0)
        self.bandwidth = int(3 * bw + 2)
        # On the CPU, run splits batches into chunks of at most this many fingers
        # (the band is the largest per-iteration array), simulated one after another
        # in each thread.
        band_bytes = 8 * 3 * self.num_free * (self.bandwidth + 1)
        # (a multiple of 8: the C++ factor takes eight fingers per thread)
        self.cpu_chunk = max(8, _CPU_CHUNK_BYTES // band_bytes // 8 * 8)
        # Envelope: the first column row p couples to (dofs of a shared tet or of
        # neighbouring cable points); the factor keeps it, so the inner products start there.
        nfree = self.num_free
        first = np.arange(nfree)  # free vertex -> lowest free vertex it couples with
        fmin = np.where(fe >= 0, fe, nfree).min(1)
        for a in range(4):
            ok = fe[:, a] >= 0
            np.minimum.at(first, fe[ok, a], fmin[ok])
        for i in range(c):
            near = [q for j in (i - 1, i, i + 1) if 0 <= j < c for q in cverts[j] if q >= 0]
            for p in cverts[i]:
                if p >= 0:
                    first[p] = min(first[p], *near)
        row_start = np.repeat(3 * first, 3)
        self._row_start = row_start
        self._w["row_start"] = wp.array(row_start.astype(np.int32), dtype=wp.int32, device=dev)
        self._w["mass_dofs"] = wp.array(np.repeat(mass[free], 3), dtype=real, device=dev)
        if self.element_kernel == "native":
            slots = kernels.element_band_slots(tets, free_index, self.bandwidth)
            self._w["band_slots"] = wp.array(slots.ravel(), dtype=wp.int32, device=dev)

    @property
    def _forces_per_finger(self) -> int:
        """Elastic force entries per finger: a summed force per vertex from the C++ element
        kernel, one per element corner from the Warp kernel."""
        m = self.mesh
        return m.num_vertices if self.element_kernel == "native" else 4 * m.num_tets

    @property
    def _cpu_native(self) -> bool:
        """The factor and solve run as the eight-fingers-per-thread C++ kernels."""
        return self.band_solver == "native" and not self.device.is_cuda

    @property
    def _cuda_native(self) -> bool:
        """The factor and solve run as the one-warp-per-finger CUDA kernels."""
        return self.band_solver == "native" and self.device.is_cuda

    def _early_stop(self, iterations: int) -> bool:
        """Iterations after a step's first run only the fingers still iterating
        (``SimSettings.newton_tolerance``), counted in ``st["iterated"]``."""
        return self.settings.newton_tolerance > 0.0 and iterations > 1

    # --------------------------------------------------------------- the solve
    def _state(self, batch: int) -> dict:
        dev, nv = self.device, self.mesh.num_vertices
        c = len(self.mesh.cable_tets)
        z3 = lambda size: wp.zeros(size, dtype=vec3, device=dev)  # noqa: E731
        zr = lambda size: wp.zeros(size, dtype=real, device=dev)  # noqa: E731
        n = 3 * self.num_free
        band = n * (self.bandwidth + 1)  # one finger's band
        return {
            "u": z3(batch * nv),
            "u_prev": z3(batch * nv),
            "v_prev": z3(batch * nv),
            "f_ext": z3(batch * nv),
            "forces": z3(batch * self._forces_per_finger),  # kernels.gather_residual's
            "band": zr(batch * band),
            "not_spd": wp.zeros(batch, dtype=wp.int32, device=dev),
            # CUDA native factor: L column-major (zero outside the envelope) and 1 / L[j, j]
            "lcol": zr(batch * band if self._cuda_native else 0),
            "inv_diag": zr(batch * n if self._cuda_native else 0),
            # CPU native factor: L of eight fingers interleaved (banded.band_cholesky_cpu)
            "l8": zr(-(-batch // 8) * 8 * band if self._cpu_native else 0),
            "z": wp.zeros((batch, 2, n), dtype=real, device=dev),
            "inverted": wp.zeros(batch, dtype=wp.int32, device=dev),
            "mu": wp.zeros(batch, dtype=real, device=dev),
            "lam": wp.zeros(batch, dtype=real, device=dev),
            "length": wp.zeros(batch, dtype=real, device=dev),
            "point_grad": z3(batch * c),
            "points": z3(batch * c),
            "tension": wp.zeros(batch, dtype=real, device=dev),
            "rhs": wp.zeros((batch, 2, n), dtype=real, device=dev),
            "step": wp.zeros((batch, n), dtype=real, device=dev),
            "step_max": wp.zeros(batch, dtype=real, device=dev),
            # the fingers that iterate: all, or those whose last update was large
            # (kernels.newton_continue), as flags [B] and as a list [B] with its length [1]
            "all_active": wp.ones(batch, dtype=wp.int32, device=dev),
            "all_fingers": wp.array(np.arange(batch, dtype=np.int32), device=dev),
            "all_count": wp.array([batch], dtype=wp.int32, device=dev),
            "active": wp.ones(batch, dtype=wp.int32, device=dev),
            "fingers": wp.array(np.arange(batch, dtype=np.int32), device=dev),
            "count": wp.array([batch], dtype=wp.int32, device=dev),
            "iterated": wp.zeros(batch, dtype=wp.int32, device=dev),  # narrowed iterations run
        }

    @staticmethod
    def _launch(ops: list | None, kernel, **kwargs) -> None:
        """``wp.launch`` now or, with ``ops`` a list, append the recorded launch to it.

        Replaying a recorded launch skips ``wp.launch``'s argument packing (about
        20 us of Python per launch, 4 us replayed), which on the CPU is a fifth of
        an iteration at batch 1; the kernels and their arguments are the same.
        """
        if ops is None:
            wp.launch(kernel, **kwargs)
        else:
            ops.append(wp.launch(kernel, record_cmd=True, **kwargs).launch)

    @staticmethod
    def _do(ops: list | None, fn) -> None:
        """Call ``fn()`` now or, with ``ops`` a list, append it for replay."""
        if ops is None:
            fn()
        else:
            ops.append(fn)

    def _iterate(
        self,
        st: dict,
        batch: int,
        target: wp.array,
        coeffs: tuple[float, float, float, float],
        ops: list | None = None,
        narrowed: bool = False,
    ) -> None:
        """One Newton iteration of the implicit step (in place on ``st``) for the whole
        batch, or with ``narrowed`` only for the fingers still iterating
        (``st["active"]``, ``st["fingers"]``, ``st["count"]``; see :meth:`_frame`).

        ``coeffs`` = (1/h^2, 1/h, alpha/h, beta/h), all 0 for a static solve.
        With ``ops`` a list, the work is appended to it for replay instead (see
        :meth:`_launch`).
        """
        inertia, velocity, mass_damping, stiffness_damping = coeffs
        w, m, dev = self._w, self.mesh, self.device
        nv, ne, c = m.num_vertices, m.num_tets, len(m.cable_tets)
        n, bw = 3 * self.num_free, self.bandwidth
        band = st["band"]
        which = "" if narrowed else "all_"
        active = st[which + "active"]
        fingers, count = st[which + "fingers"], st[which + "count"]
        native_elements = self.element_kernel == "native"
        if not native_elements:  # the C++ element kernel clears each finger's band itself
            self._do(ops, band.zero_)
        lanes = kernels.ELEMENT_LANES
        self._launch(
            ops,
            kernels.corotated_element_system_cpu
            if native_elements
            else kernels.corotated_element_system,
            dim=batch * (-(-ne // lanes)) if native_elements else batch * ne,
            inputs=[
                st["u"], st["u_prev"], w["tets"], w["dm_inv"], w["vol"], st["mu"], st["lam"],
                stiffness_damping, w["band_slots"] if native_elements else w["free_index"],
                ne, nv, n, bw, active,
            ],
            outputs=[st["forces"], st["inverted"], band],
            device=dev,
        )  # fmt: skip
        self._launch(
            ops,
            cable_length_kernel,
            dim=batch,
            inputs=[
                st["u"], w["rest"], w["tets"], w["cable_tets"], w["cable_bary"],
                vec3(*m.cable_exit), c, nv,
            ],
            outputs=[st["length"], st["point_grad"], st["points"]],
            device=dev,
        )  # fmt: skip
        self._launch(
            ops,
            kernels.gather_residual,
            dim=batch * nv,
            inputs=[
                st["u"], st["u_prev"], st["v_prev"], st["f_ext"], w["mass"],
                vec3(0.0, 0.0, -st["gravity"]), st["forces"],
                w["force_offsets"], w["force_ids"], st["point_grad"], w["cable_offsets"],
                w["cable_points"], w["cable_weights"], st["tension"], w["free_index"],
                inertia, velocity, mass_damping, self._forces_per_finger, nv, c, active,
            ],
            outputs=[st["rhs"]],
            device=dev,
        )  # fmt: skip
        self._factor(st, batch, inertia + mass_damping, active, fingers, count, ops)
        self._do(ops, functools.partial(wp.copy, st["z"], st["rhs"]))
        if self._cuda_native:
            self._launch(
                ops,
                banded.band_solve_cuda,
                dim=batch * 32,
                inputs=[band, st["lcol"], st["inv_diag"], n, bw, active],
                outputs=[st["z"]],
                device=dev,
            )
        elif self._cpu_native:
            self._launch(
                ops,
                banded.band_solve_cpu,
                dim=-(-batch // 8),
                inputs=[st["l8"], n, bw, w["row_start"], fingers, count],
                outputs=[st["z"]],
                device=dev,
            )
        else:
            self._launch(
                ops,
                banded.band_solve,
                dim=batch * 2,
                inputs=[band, n, bw, w["row_start"], 2, active],
                outputs=[st["z"]],
                device=dev,
            )
        self._launch(
            ops,
            kernels.cable_tension_step,
            dim=batch,
            inputs=[st["rhs"], st["z"], st["length"], target, n, active],
            outputs=[st["tension"], st["step"], st["step_max"]],
            device=dev,
        )
        self._launch(
            ops,
            kernels.apply_step,
            dim=batch * nv,
            inputs=[st["step"], w["free_index"], nv, active],
            outputs=[st["u"]],
            device=dev,
        )

    def _factor(
        self,
        st: dict,
        batch: int,
        mass_coeff: float,
        active: wp.array,
        fingers: wp.array,
        count: wp.array,
        ops: list | None = None,
    ) -> None:
        """Complete and factor the banded system matrix of every finger with ``active[b]``
        (also listed as ``fingers[:count[0]]``) at the current state.

        The band holds the element stiffnesses (added by ``corotated_element_system``);
        this adds ``mass_coeff`` M and the cable's T d2L/dx2 (cable points and
        tension as of this iteration) and factors it in place.
        """
        w, m, dev = self._w, self.mesh, self.device
        c = len(m.cable_tets)
        n, bw = 3 * self.num_free, self.bandwidth
        band = st["band"]
        if mass_coeff > 0.0:
            per_thread = 1 if dev.is_cuda else n
            self._launch(
                ops,
                banded.add_diagonal,
                dim=batch * (-(-n // per_thread)),
                inputs=[w["mass_dofs"], mass_coeff, n, bw, per_thread, active],
                outputs=[band],
                device=dev,
            )
        self._launch(
            ops,
            banded.add_cable_stiffness,
            dim=batch,
            inputs=[
                st["points"], vec3(*m.cable_exit), st["tension"], w["tets"], w["cable_tets"],
                w["cable_bary"], w["free_index"], c, n, bw, active,
            ],
            outputs=[band],
            device=dev,
        )  # fmt: skip
        if self._cuda_native:
            self._launch(
                ops,
                banded.band_cholesky_cuda,
                dim=batch * 32,
                inputs=[n, bw, w["row_start"], active],
                outputs=[band, st["lcol"], st["inv_diag"], st["not_spd"]],
                device=dev,
            )
            return
        if self._cpu_native:
            self._launch(
                ops,
                banded.band_cholesky_cpu,
                dim=-(-batch // 8),
                inputs=[n, bw, w["row_start"], fingers, count, band],
                outputs=[st["l8"], st["not_spd"]],
                device=dev,
            )
            return
        self._launch(
            ops,
            banded.band_cholesky,
            dim=batch,
            inputs=[n, bw, w["row_start"], active],
            outputs=[band, st["not_spd"]],
            device=dev,
        )

    def _frame(
        self,
        st: dict,
        batch: int,
        steps: int,
        h: float,
        coeffs,
        ops: list | None = None,
    ) -> None:
        """The ``steps`` BDF2 steps of length ``h`` of one output frame (pure Warp work:
        capturable as a graph, or recorded into ``ops``)."""
        s, nv = self.settings, self.mesh.num_vertices
        k = 2.0 * h / 3.0
        iterations = s.iterations_at(steps)
        narrow = self._early_stop(iterations)
        for sub in range(1, steps + 1):
            self._launch(
                ops,
                kernels.cable_target,
                dim=batch,
                inputs=[st["rest_length"], st["cmd_from"], st["cmd_to"], sub / steps],
                outputs=[st["target"]],
                device=self.device,
            )
            # BDF2 as an implicit-Euler-shaped step about u_ref, v_ref with k = 2h/3
            self._launch(
                ops,
                kernels.bdf2_begin,
                dim=batch * nv,
                inputs=[h, st["u"], st["u_old"], st["v_prev"], st["v_old"]],
                outputs=[st["u_prev"], st["v_prev"]],
                device=self.device,
            )
            mode = PREDICTORS.index(s.predictor)
            if mode > 0:
                self._launch(
                    ops,
                    kernels.predict_step,
                    dim=batch * nv,
                    inputs=[
                        mode, h, k, st["u_old"], st["v_old"], st["u_prev"], st["v_prev"],
                        st["u_hist"],
                    ],
                    outputs=[st["u"]],
                    device=self.device,
                )  # fmt: skip
            if s.predict_tension:
                self._launch(
                    ops,
                    kernels.predict_tension,
                    dim=batch,
                    inputs=[st["tension_hist"]],
                    outputs=[st["tension"]],
                    device=self.device,
                )
            # a finger whose update moved no vertex more than newton_tolerance stops
            # iterating in this step; the others go on (iteration 0 runs them all)
            for it in range(iterations):
                self._iterate(st, batch, st["target"], coeffs, ops, narrowed=narrow and it > 0)
                if narrow and it + 1 < iterations:
                    self._launch(
                        ops,
                        kernels.newton_continue,
                        dim=batch,
                        inputs=[
                            st["step_max"], s.newton_tolerance,
                            st["all_active" if it == 0 else "active"],
                        ],
                        outputs=[st["active"], st["iterated"]],
                        device=self.device,
                    )  # fmt: skip
                    if self._cpu_native:
                        self._launch(
                            ops,
                            kernels.compact_fingers,
                            dim=1,
                            inputs=[st["active"], batch],
                            outputs=[st["fingers"], st["count"]],
                            device=self.device,
                        )
            self._launch(
                ops,
                kernels.bdf2_end,
                dim=batch * nv,
                inputs=[st["u"], st["u_prev"], 1.0 / k],
                outputs=[st["v_prev"]],
                device=self.device,
            )

    def _prepare(self, youngs_modulus, poisson_ratio) -> list[Material]:
        e = np.atleast_1d(np.asarray(youngs_modulus, dtype=np.float64))
        nu = np.atleast_1d(np.asarray(poisson_ratio, dtype=np.float64))
        if e.ndim != 1 or nu.shape != e.shape or len(e) < 1:
            raise ValueError(
                "youngs_modulus and poisson_ratio must be 1-D arrays of the same length B >= 1, "
                f"got shapes {e.shape} and {nu.shape}"
            )
        materials = [self.settings.material(a, b) for a, b in zip(e, nu, strict=True)]
        return materials

    def _load(self, st: dict, materials: list[Material]) -> None:
        lame = np.array([q.lame for q in materials], dtype=np.float64)
        wp.to_torch(st["mu"]).copy_(torch.from_numpy(lame[:, 0]))
        wp.to_torch(st["lam"]).copy_(torch.from_numpy(lame[:, 1]))

    def _check(
        self,
        st: dict,
        materials: list[Material],
        where: str,
        index: np.ndarray | None = None,
        steps: int | None = None,
    ) -> None:
        """Raise FloatingPointError for the first unstable finger (``index``: the fingers'
        numbers in the caller's batch; ``steps``: their steps per frame)."""
        x = wp.to_torch(st["u"])
        nv = self.mesh.num_vertices
        bad_nan = ~torch.isfinite(x.view(len(materials), nv * 3)).all(1)
        bad_inv = (wp.to_torch(st["inverted"]) != 0) | (wp.to_torch(st["not_spd"]) != 0)
        bad = (bad_nan | bad_inv).cpu().numpy()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            number = i if index is None else int(index[i])
            q = materials[i]
            kind = (
                "non-finite positions"
                if bool(bad_nan[i])
                else "an inverted element or a singular step matrix"
            )
            cfg = self.settings
            at = "" if steps is None else f" at {steps} step{'s' * (steps != 1)} per frame"
            fewer = (
                ""
                if steps is None or steps >= cfg.substeps
                else f", lower SimSettings.pull_per_step (now {cfg.pull_per_step:g})"
            )
            raise FloatingPointError(
                f"finger {number} (youngs_modulus={q.youngs_modulus:g} Pa, "
                f"poisson_ratio={q.poisson_ratio:g}) became unstable {where}{at}: {kind}. "
                f"Increase SimSettings.substeps (now {cfg.substeps}) or "
                f"SimSettings.iterations (now {cfg.iterations}){fewer}, or slow the cable."
            )

    def _torch_stream(self):
        """Run torch's ops on Warp's CUDA stream (kernels and tensor ops stay in order)."""
        if self.device.is_cuda:
            return torch.cuda.stream(wp.stream_to_torch(self.device))
        return contextlib.nullcontext()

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
        Newton iterations.
        """
        with self._torch_stream():
            return self._static_equilibrium(youngs_modulus, poisson_ratio, external_force, gravity)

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
        (:meth:`SimSettings.steps_per_frame`); fingers of the same step count run
        as one batch. A finger's result does not depend on the rest of the batch.
        Raises ``ValueError`` for bad inputs and ``FloatingPointError`` (naming the
        finger, its material and the settings to change) if a finger becomes
        unstable.
        """
        materials = self._prepare(youngs_modulus, poisson_ratio)
        batch = len(materials)
        cable = check_command(cable, batch)
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0 Hz, got {fps!r}")
        steps = self.settings._steps_for(cable)
        # CPU: Warp runs a launch on one core; independent chunks of the batch in
        # threads (launches release the GIL) use the others; chunks of at most
        # cpu_chunk fingers bound the memory. Results are per finger, bit for bit.
        threads = 1 if self.device.is_cuda else min(self.settings.cpu_threads, batch)
        work = [
            (int(s), idx)
            for s in np.unique(steps)[::-1]
            for idx in self._chunks(np.flatnonzero(steps == s), threads)
        ]
        for q in materials:  # fill the cache before the threads read it
            self.settled(q.youngs_modulus, q.poisson_ratio)

        def part(item: tuple[int, np.ndarray]) -> SimResult:
            s, idx = item
            mats = [materials[i] for i in idx]
            with self._torch_stream():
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

    def _chunks(self, fingers: np.ndarray, threads: int) -> list[np.ndarray]:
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

    def _static_equilibrium(
        self,
        youngs_modulus,
        poisson_ratio,
        external_force: np.ndarray | None = None,
        gravity: bool = True,
    ) -> np.ndarray:
        materials = self._prepare(youngs_modulus, poisson_ratio)
        batch, nv = len(materials), self.mesh.num_vertices
        st = self._state(batch)
        self._load(st, materials)
        x = wp.to_torch(st["u"]).view(batch, nv, 3)
        if external_force is not None:
            f = np.asarray(external_force, dtype=np.float64)
            if f.shape != (batch, nv, 3) or not np.all(np.isfinite(f)):
                raise ValueError(
                    f"external_force must be finite [B={batch}, V={nv}, 3] N, got shape {f.shape}"
                )
            wp.to_torch(st["f_ext"]).view(batch, nv, 3).copy_(torch.from_numpy(f))
        target = wp.full(batch, 1e3, dtype=real, device=self.device)  # cable slack
        st["gravity"] = self.settings.gravity if gravity else 0.0
        step = wp.to_torch(st["step"])
        for _ in range(self.settings.settle_iterations):
            self._iterate(st, batch, target, (0.0, 0.0, 0.0, 0.0))
            self._check(st, materials, "in the static solve")
            if float(step.abs().max()) < self.settings.settle_tolerance:
                break
        else:
            raise FloatingPointError(
                f"static solve did not converge to {self.settings.settle_tolerance:g} m in "
                f"SimSettings.settle_iterations={self.settings.settle_iterations} iterations"
            )
        return x.cpu().numpy() + self.mesh.vertices

    def settled(self, youngs_modulus: float, poisson_ratio: float) -> np.ndarray:
        """The gravity-settled rest shape [V, 3] (float64 m) of one material (cached)."""
        key = (float(youngs_modulus), float(poisson_ratio))
        if key not in self._settled:
            self._settled[key] = self.static_equilibrium([key[0]], [key[1]])[0]
        return self._settled[key]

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
        batch, nv = len(materials), self.mesh.num_vertices
        frames = cmd.shape[1]
        s = self.settings
        h = 1.0 / (fps * steps)
        tdev = self.torch_device
        w = self._w
        st = self._state(batch)
        self._load(st, materials)
        x = wp.to_torch(st["u"]).view(batch, nv, 3)
        for i, q in enumerate(materials):
            settled = self.settled(q.youngs_modulus, q.poisson_ratio) - self.mesh.vertices
            x[i] = torch.from_numpy(settled)
        wp.launch(
            cable_length_kernel,
            dim=batch,
            inputs=[
                st["u"], w["rest"], w["tets"], w["cable_tets"], w["cable_bary"],
                vec3(*self.mesh.cable_exit), len(self.mesh.cable_tets), nv,
            ],
            outputs=[st["length"], st["point_grad"], st["points"]],
            device=self.device,
        )  # fmt: skip
        st["gravity"] = s.gravity
        alpha = s.rayleigh_mass
        hb = 2.0 * h / 3.0  # BDF2's effective step
        coeffs = (1.0 / hb**2, 1.0 / hb, alpha / hb, s.rayleigh_stiffness / hb)
        keypoints = wp.zeros((batch, frames, 3), dtype=vec3, device=self.device)
        tension_out = torch.zeros((batch, frames), dtype=torch.float64, device=tdev)
        verts_out = np.empty((batch, frames, nv, 3), dtype=np.float32) if record_vertices else None
        tension = wp.to_torch(st["tension"])
        cmd_w = wp.array(np.ascontiguousarray(cmd.T), dtype=real, device=self.device)  # [T, B]
        st["cmd_from"] = wp.zeros(batch, dtype=real, device=self.device)
        st["cmd_to"] = wp.zeros(batch, dtype=real, device=self.device)
        st["target"] = wp.zeros(batch, dtype=real, device=self.device)
        st["rest_length"] = wp.clone(st["length"])
        st["u_old"], st["v_old"] = wp.clone(st["u"]), wp.clone(st["v_prev"])  # at rest
        st["u_hist"] = wp.clone(st["u"])
        st["tension_hist"] = wp.clone(st["tension"])
        frame_graph = None
        frame_ops: list | None = None
        for frame in range(frames):
            wp.copy(st["cmd_to"], cmd_w, src_offset=frame * batch, count=batch)
            if frame_graph is not None:
                wp.capture_launch(frame_graph)
            elif self.device.is_cuda and s.cuda_graph:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._frame(st, batch, steps, h, coeffs)
                frame_graph = capture.graph
                wp.capture_launch(frame_graph)
            elif self.device.is_cuda:
                self._frame(st, batch, steps, h, coeffs)
            else:  # CPU: record the frame's launches once, replay them every frame
                if frame_ops is None:
                    frame_ops = []
                    self._frame(st, batch, steps, h, coeffs, frame_ops)
                for op in frame_ops:
                    op()
            wp.copy(st["cmd_from"], st["cmd_to"])
            self._check(st, materials, f"at frame {frame}", index, steps)
            wp.launch(
                kernels.embedded_points,
                dim=batch * 3,
                inputs=[
                    st["u"],
                    w["rest"],
                    w["tets"],
                    w["key_tets"],
                    self._w["key_bary"],
                    3,
                    nv,
                    frame,
                ],
                outputs=[keypoints],
                device=self.device,
            )
            tension_out[:, frame] = tension
            if verts_out is not None:
                verts_out[:, frame] = x.cpu().numpy() + self.mesh.vertices
        return SimResult(
            keypoints=keypoints.numpy().astype(np.float32),
            tension=tension_out.cpu().numpy().astype(np.float32),
            vertices=verts_out,
            fps=float(fps),
            newton_iterations=self._newton_iterations(st, frames, steps),
            substeps=np.full(batch, steps, dtype=np.int64),
        )

    def _newton_iterations(self, st: dict, frames: int, steps: int) -> np.ndarray:
        """int64 [B]: the Newton iterations each finger ran over ``frames`` frames of
        ``steps`` steps."""
        iterations = self.settings.iterations_at(steps)
        if self._early_stop(iterations):  # the first iteration of every step, and the others
            return frames * steps + st["iterated"].numpy().astype(np.int64)
        return np.full(st["iterated"].shape[0], frames * steps * iterations, np.int64)
