"""Integrator settings of the finger simulator (:class:`SimConfig`).

The settings decide what is simulated: a store records them (``attrs["simulator"]``,
all fields but :data:`EXECUTION_FIELDS`), and the same settings give the same data on
any device (``docs/simulator.md``, Devices). :data:`EXECUTION_FIELDS` change only how
fast it runs. Importing this module loads no Warp.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from softsim.cable import MAX_PULL, check_command
from softsim.material import Material

__all__ = ["EXECUTION_FIELDS", "PREDICTORS", "SimConfig", "available_cpus"]

#: First Newton iterate of a BDF2 step (``SimConfig.predictor``).
PREDICTORS = ("velocity", "linear", "quadratic", "taylor", "bdf2")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where the
    platform has none), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class SimConfig:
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
    fused_multiply_add: bool = True
    """The C++ element kernel (the CPU's) fuses multiplications and additions into
    multiply-adds, one rounding instead of two, as CUDA's kernels do: faster, and the same
    physics to rounding (False: each operation rounded on its own, the bits of the code
    before)."""
    mirror: bool = True
    """Simulate the y >= 0 half of a mesh that is mirror-symmetric about y = 0, cable and
    keypoints on the plane (the finger's; :mod:`softsim.mirror`): it moves as the whole
    does, to rounding, at about half the cost. A mesh without that symmetry, and a static
    solve with an external force, run whole."""

    def __post_init__(self) -> None:
        for name in ("substeps", "iterations", "min_substeps", "cpu_threads", "settle_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"SimConfig.{name} must be an integer >= 1, got {value!r}")
        if not (math.isfinite(self.newton_tolerance) and self.newton_tolerance >= 0):
            raise ValueError(
                f"SimConfig.newton_tolerance must be finite and >= 0 m, "
                f"got {self.newton_tolerance!r}"
            )
        if not (math.isfinite(self.pull_per_step) and self.pull_per_step >= 0):
            raise ValueError(
                f"SimConfig.pull_per_step must be finite and >= 0 (a fraction of MAX_PULL), "
                f"got {self.pull_per_step!r}"
            )
        if not (math.isfinite(self.gravity) and self.gravity >= 0):
            raise ValueError(f"SimConfig.gravity must be finite and >= 0, got {self.gravity!r}")
        if not (math.isfinite(self.settle_tolerance) and self.settle_tolerance > 0):
            raise ValueError(
                f"SimConfig.settle_tolerance must be > 0 m, got {self.settle_tolerance!r}"
            )
        for name in ("mirror", "fused_multiply_add"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SimConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.predictor not in PREDICTORS:
            raise ValueError(
                f"SimConfig.predictor must be one of {PREDICTORS}, got {self.predictor!r}"
            )
        # density and damping are validated by Material.
        self.material(6e5, 0.45)

    def steps_per_frame(self, cable: np.ndarray) -> np.ndarray:
        """int64 [B]: the BDF2 steps per frame each finger of ``cable`` [B, T] (shortening
        [m] at the frames, from 0 before frame 0) takes under ``pull_per_step``."""
        return self._steps_for(check_command(cable, len(np.asarray(cable))))

    def steps_for_change(self, change) -> np.ndarray:
        """int64, the shape of ``change``: the BDF2 steps per frame of a command whose
        largest change in a frame (from 0 before frame 0) is ``change`` [m] (>= 0)."""
        change = np.asarray(change, dtype=np.float64)
        if not (np.all(np.isfinite(change)) and np.all(change >= 0)):
            raise ValueError(f"change must be finite and >= 0 m, got {change!r}")
        if self.pull_per_step == 0.0:
            return np.full(change.shape, self.substeps, dtype=np.int64)
        # a change of exactly k steps' worth: k
        steps = np.ceil(change / MAX_PULL / self.pull_per_step - 1e-9)
        low = min(self.min_substeps, self.substeps)
        return np.clip(steps, low, self.substeps).astype(np.int64)

    def _steps_for(self, cmd: np.ndarray) -> np.ndarray:
        """:meth:`steps_per_frame` of a command ``check_command`` has validated."""
        return self.steps_for_change(np.abs(np.diff(cmd, axis=1, prepend=0.0)).max(axis=1))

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


#: :class:`SimConfig` fields that change how fast, not what, is simulated.
EXECUTION_FIELDS = ("cpu_threads", "cuda_graph")
