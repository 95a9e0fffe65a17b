"""The BDF2-Newton integrator of a batch of fingers.

Each substep solves the second-order backward differentiation formula with Rayleigh
damping. With ``k = 2h/3``, ``x_r = (4 x_n - x_{n-1}) / 3`` and
``v_r = (4 v_n - v_{n-1}) / 3`` it has the shape of a backward-Euler step,

    M (x - x_r - k v_r) / k^2 + alpha M (x - x_r) / k
        = f_el(x) + f_damp(x) + M g + f_ext - T dL/dx,   L(x) <= L_0 - delta, T >= 0,

(``v = (x - x_r) / k``), solved by Newton iterations (at most
``SimConfig.iterations_at`` a step, fewer once an update is below
``newton_tolerance``). The system matrix is assembled per finger from the exact
(PSD-projected) Hessian of the corotated energy, the corotated Rayleigh stiffness, the
lumped mass and the cable's geometric stiffness ``T d2L/dx2``, and factored by a batched
banded Cholesky (:mod:`softsim.banded`); the cable is an exact unilateral constraint
solved by a Schur complement in every iteration. Warp kernels do all the element, cable,
assembly and solve work on the CPU or a GPU.

:class:`BDF2Newton` is the integrator over a :class:`softsim.model.FingerModel` (which
kernels, one iteration, one frame, the static solve) on a :class:`softsim.state.SimState`
of any batch size; :class:`softsim.rollout.Rollout` advances a batch frame by frame.
"""

from __future__ import annotations

import functools

import numpy as np
import warp as wp

from softsim import banded, elements, kernels
from softsim.kernels import real, vec3
from softsim.material import Material
from softsim.model import FingerModel
from softsim.settings import PREDICTORS
from softsim.state import SimState

__all__ = ["KERNEL_CHOICES", "MODULES", "BDF2Newton", "SkipIfIdle", "replay"]

#: Choices of the ``band_solver`` and ``element_kernel`` of :class:`BDF2Newton`.
KERNEL_CHOICES = ("auto", "native", "warp")

#: Stack the CPU factor and solve may use per thread (``band_solver="native"``: two
#: right-hand sides of eight fingers, 128 bytes a dof: 10 922 free vertices; the finger at
#: resolution 4 has 7290 vertices). Threads get 8 MiB; larger meshes take the Warp kernels.
_CPU_STACK_BYTES = 4 << 20
_CPU_STACK_PER_VERTEX = 2 * 8 * 8 * 3  # right-hand sides x lanes x bytes x dofs

#: The Warp modules whose kernels the integrator launches.
MODULES = ("softsim.kernels", "softsim.elements", "softsim.banded")


def _check_choice(name: str, value: str) -> None:
    """ValueError unless ``value`` is one of ``KERNEL_CHOICES``."""
    if value not in KERNEL_CHOICES:
        *head, last = (repr(c) for c in KERNEL_CHOICES)
        raise ValueError(f"{name} must be {', '.join(head)} or {last}, got {value!r}")


def _do(ops: list | None, fn) -> None:
    """Call ``fn()`` now or, with ``ops`` a list, append it for replay."""
    if ops is None:
        fn()
    else:
        ops.append(fn)


class SkipIfIdle:
    """A mark in a recorded frame (:meth:`BDF2Newton.frame`): where no finger iterates any
    more in this step (``count[0] == 0``, or no ``active`` flag set), the replay goes on at
    ``end``, past the step's remaining iterations, which would change nothing."""

    def __init__(self, count: np.ndarray | None, active: np.ndarray) -> None:
        self.count, self.active = count, active  # host views of the device arrays
        self.end = -1  # set once the step's iterations are recorded

    def idle(self) -> bool:
        """No finger is still iterating."""
        return self.count[0] == 0 if self.count is not None else not self.active.any()


def replay(ops: list) -> None:
    """Run a frame recorded by :meth:`BDF2Newton.frame`: its launches and calls in order,
    skipping a step's remaining iterations where a :class:`SkipIfIdle` finds no finger
    iterating."""
    i, n = 0, len(ops)
    while i < n:
        op = ops[i]
        if type(op) is SkipIfIdle:
            i = op.end if op.idle() else i + 1
        else:
            op()
            i += 1


class BDF2Newton:
    """The integrator over ``model``: the kernels it runs, a Newton iteration, a frame of
    BDF2 steps and the static solve, on states of any batch size.

    ``band_solver`` picks the kernels that factor and solve the banded system: "native"
    (vectorised C++ on the CPU, for meshes of up to 10 922 free vertices; one warp per
    finger in CUDA on a GPU, for bands at most 63 wide), "warp" (Warp's kernel language,
    one thread per finger, any device) or "auto" (native where the mesh fits it, else
    warp). ``element_kernel`` picks the element forces and stiffness: "native" (C++
    vectorised across tets, CPU only), "warp" or "auto" (native on the CPU). They agree
    to rounding (docs/simulator.md, Fast twins).
    """

    def __init__(
        self, model: FingerModel, band_solver: str = "auto", element_kernel: str = "auto"
    ) -> None:
        _check_choice("band_solver", band_solver)
        _check_choice("element_kernel", element_kernel)
        self.model = model
        self.settings = model.settings
        self.device = model.device
        cuda = self.device.is_cuda
        if element_kernel == "native" and cuda:
            raise ValueError("element_kernel='native' runs on the CPU only; use 'warp' or 'auto'")
        self.element_kernel = (
            ("warp" if cuda else "native") if element_kernel == "auto" else element_kernel
        )
        # the CUDA band kernels hold a row in two registers per lane of a warp
        fits_cuda = model.bandwidth + 1 <= 64
        if band_solver == "native" and cuda and not fits_cuda:
            raise ValueError(
                f"band_solver='native' on CUDA takes bands at most 63 wide; this mesh's is "
                f"{model.bandwidth}: use 'warp' or 'auto'"
            )
        # the CPU band kernels keep two right-hand sides of eight fingers on the stack
        most = _CPU_STACK_BYTES // _CPU_STACK_PER_VERTEX
        fits_cpu = model.num_free <= most
        if band_solver == "native" and not cuda and not fits_cpu:
            raise ValueError(
                f"band_solver='native' on the CPU takes meshes of at most {most} free "
                f"vertices; this mesh has {model.num_free}: use 'warp' or 'auto'"
            )
        if band_solver == "auto":
            band_solver = "native" if (fits_cuda if cuda else fits_cpu) else "warp"
        self.band_solver = band_solver

    @property
    def _element_kernel_cpu(self):
        """The C++ element kernel of the settings (fused multiply-adds or not)."""
        if self.settings.fused_multiply_add:
            return elements.corotated_element_system_cpu
        return elements.corotated_element_system_cpu_unfused

    @property
    def native_elements(self) -> bool:
        """The element forces and stiffness run as the C++ kernel (8 tets per thread)."""
        return self.element_kernel == "native"

    @property
    def cpu_native(self) -> bool:
        """The factor and solve run as the eight-fingers-per-thread C++ kernels."""
        return self.band_solver == "native" and not self.device.is_cuda

    @property
    def cuda_native(self) -> bool:
        """The factor and solve run as the one-warp-per-finger CUDA kernels."""
        return self.band_solver == "native" and self.device.is_cuda

    @property
    def forces_per_finger(self) -> int:
        """Elastic force entries per finger: a summed force per vertex from the C++ element
        kernel, one per element corner from the Warp kernel."""
        m = self.model.mesh
        return m.num_vertices if self.native_elements else 4 * m.num_tets

    def _launch(self, ops: list | None, kernel, dim, inputs: list, outputs: list) -> None:
        """``wp.launch`` on the integrator's device now or, with ``ops`` a list, append the
        recorded launch to it.

        Replaying a recorded launch skips ``wp.launch``'s argument packing (about 20 us of
        Python per launch, 4 us replayed), which on the CPU is a fifth of an iteration at
        batch 1; the kernels and their arguments are the same.
        """
        kwargs = {"dim": dim, "inputs": inputs, "outputs": outputs, "device": self.device}
        if ops is None:
            wp.launch(kernel, **kwargs)
        else:
            ops.append(wp.launch(kernel, record_cmd=True, **kwargs).launch)

    def early_stop(self, iterations: int) -> bool:
        """Iterations after a step's first run only the fingers still iterating
        (``SimConfig.newton_tolerance``), counted in ``SimState.iterated``."""
        return self.settings.newton_tolerance > 0.0 and iterations > 1

    # ------------------------------------------------------------------ states
    def new_state(self, batch: int) -> SimState:
        """A zeroed :class:`SimState` of ``batch`` fingers for these kernels."""
        m = self.model
        return SimState.allocate(
            batch,
            num_vertices=m.mesh.num_vertices,
            num_dofs=m.num_dofs,
            bandwidth=m.bandwidth,
            num_cable_points=m.num_cable_points,
            forces_per_finger=self.forces_per_finger,
            cuda_factor=self.cuda_native,
            cpu_factor=self.cpu_native,
            device=self.device,
        )

    @staticmethod
    def load_materials(state: SimState, materials: list[Material]) -> None:
        """Each finger's Lame parameters into ``state`` (``materials`` [B])."""
        lame = np.array([q.lame for q in materials], dtype=np.float64)
        state.mu.assign(lame[:, 0])
        state.lam.assign(lame[:, 1])

    def cable_length(self, state: SimState, ops: list | None = None) -> None:
        """The cable's length, points and dL/dp at ``state.u``."""
        m, a = self.model, self.model.arrays
        self._launch(
            ops, kernels.cable_length_kernel, state.batch,
            [state.u, a.rest, a.tets, a.cable_tets, a.cable_bary, m.cable_exit,
             m.num_cable_points, m.mesh.num_vertices],
            [state.length, state.point_grad, state.points],
        )  # fmt: skip

    # --------------------------------------------------------------- the solve
    def iterate(
        self,
        st: SimState,
        target: wp.array,
        coeffs: tuple[float, float, float, float],
        gravity: float,
        ops: list | None = None,
        narrowed: bool = False,
    ) -> None:
        """One Newton iteration of the implicit step (in place on ``st``) for the whole
        batch, or with ``narrowed`` only for the fingers still iterating (``st.active``,
        ``st.fingers``, ``st.count``; see :meth:`frame`).

        ``coeffs`` = (1/h^2, 1/h, alpha/h, beta/h), all 0 for a static solve; ``gravity``
        [m/s^2] along -z. With ``ops`` a list, the work is appended to it for replay
        instead (see :meth:`_launch`).
        """
        inertia, velocity, mass_damping, stiffness_damping = coeffs
        m, a = self.model, self.model.arrays
        nv, ne = m.mesh.num_vertices, m.mesh.num_tets
        n, bw, batch = m.num_dofs, m.bandwidth, st.batch
        if narrowed:
            active, fingers, count = st.active, st.fingers, st.count
        else:
            active, fingers, count = st.all_active, st.all_fingers, st.all_count
        native = self.native_elements
        if not native:  # the C++ element kernel clears each finger's band itself
            _do(ops, st.band.zero_)
        lanes = elements.ELEMENT_LANES
        self._launch(
            ops,
            self._element_kernel_cpu if native else elements.corotated_element_system,
            batch * (-(-ne // lanes)) if native else batch * ne,
            [st.u, st.u_ref, a.tets, a.dm_inv, a.vol, st.mu, st.lam, stiffness_damping,
             *((m.band_slots,) if native else (a.free_index, a.dofs)), ne, nv, n, bw, active],
            [st.forces, st.inverted, st.band],
        )  # fmt: skip
        self.cable_length(st, ops)
        self._launch(
            ops, kernels.gather_residual, batch * nv,
            [st.u, st.u_ref, st.v, st.f_ext, a.mass, vec3(0.0, 0.0, -gravity), st.forces,
             a.vertex_force_offsets if native else a.corner_force_offsets,
             a.vertex_force_ids if native else a.corner_force_ids,
             st.point_grad, a.cable_offsets, a.cable_points, a.cable_weights, st.tension,
             a.dofs, inertia, velocity, mass_damping, self.forces_per_finger, nv,
             m.num_cable_points, active],
            [st.rhs],
        )  # fmt: skip
        self.factor(st, inertia + mass_damping, active, fingers, count, ops)
        _do(ops, functools.partial(wp.copy, st.z, st.rhs))
        if self.cuda_native:
            self._launch(
                ops,
                banded.band_solve_cuda,
                batch * 32,
                [st.band, st.lcol, st.inv_diag, n, bw, active],
                [st.z],
            )
        elif self.cpu_native:
            self._launch(
                ops,
                banded.band_solve_cpu,
                -(-batch // 8),
                [st.l8, n, bw, a.row_start, fingers, count],
                [st.z],
            )
        else:
            self._launch(
                ops, banded.band_solve, batch * 2, [st.band, n, bw, a.row_start, 2, active], [st.z]
            )
        self._launch(
            ops,
            kernels.cable_tension_step,
            batch,
            [st.rhs, st.z, st.length, target, n, active],
            [st.tension, st.step, st.step_max],
        )
        self._launch(ops, kernels.apply_step, batch * nv, [st.step, a.dofs, nv, active], [st.u])

    def factor(
        self,
        st: SimState,
        mass_coeff: float,
        active: wp.array,
        fingers: wp.array,
        count: wp.array,
        ops: list | None = None,
    ) -> None:
        """Complete and factor the banded system matrix of every finger with ``active[b]``
        (also listed as ``fingers[:count[0]]``) at the current state.

        The band holds the element stiffnesses (added by the element kernel); this adds
        ``mass_coeff`` M and the cable's T d2L/dx2 (cable points and tension as of this
        iteration) and factors it.
        """
        m, a, dev = self.model, self.model.arrays, self.device
        n, bw, batch = m.num_dofs, m.bandwidth, st.batch
        if mass_coeff > 0.0:
            per_thread = 1 if dev.is_cuda else n
            self._launch(
                ops,
                banded.add_diagonal,
                batch * (-(-n // per_thread)),
                [a.mass_dofs, mass_coeff, n, bw, per_thread, active],
                [st.band],
            )
        self._launch(
            ops,
            banded.add_cable_stiffness,
            batch,
            [st.points, m.cable_exit, st.tension, a.tets, a.cable_tets, a.cable_bary,
             a.dofs, m.num_cable_points, n, bw, active],
            [st.band],
        )  # fmt: skip
        if self.cuda_native:
            self._launch(
                ops,
                banded.band_cholesky_cuda,
                batch * 32,
                [n, bw, a.row_start, active],
                [st.band, st.lcol, st.inv_diag, st.not_spd],
            )
        elif self.cpu_native:
            self._launch(
                ops,
                banded.band_cholesky_cpu,
                -(-batch // 8),
                [n, bw, a.row_start, fingers, count, st.band],
                [st.l8, st.not_spd],
            )
        else:
            self._launch(
                ops,
                banded.band_cholesky,
                batch,
                [n, bw, a.row_start, active],
                [st.band, st.not_spd],
            )

    def frame(self, st: SimState, steps: int, h: float, ops: list | None = None) -> None:
        """The ``steps`` BDF2 steps of length ``h`` of one output frame, the cable going
        from ``st.cmd_from`` to ``st.cmd_to`` (pure Warp work: capturable as a graph, or
        recorded into ``ops`` and run by :func:`replay`). Recorded on the CPU, each step's
        iterations after its first are preceded by a :class:`SkipIfIdle`: once no finger
        iterates, the replay skips to the step's end (its later iterations would launch
        kernels that every finger skips)."""
        s, batch = self.settings, st.batch
        nv = self.model.mesh.num_vertices
        k = 2.0 * h / 3.0  # BDF2's effective step
        coeffs = (1.0 / k**2, 1.0 / k, s.rayleigh_mass / k, s.rayleigh_stiffness / k)
        iterations = s.iterations_at(steps)
        narrow = self.early_stop(iterations)
        mode = PREDICTORS.index(s.predictor)
        for sub in range(1, steps + 1):
            self._launch(
                ops,
                kernels.cable_target,
                batch,
                [st.rest_length, st.cmd_from, st.cmd_to, sub / steps],
                [st.target],
            )
            # BDF2 as an implicit-Euler-shaped step about u_ref, v_ref with k = 2h/3
            self._launch(
                ops,
                kernels.bdf2_begin,
                batch * nv,
                [h, st.u, st.u_old, st.v, st.v_old],
                [st.u_ref, st.v],
            )
            if mode > 0:
                self._launch(
                    ops,
                    kernels.predict_step,
                    batch * nv,
                    [mode, h, k, st.u_old, st.v_old, st.u_ref, st.v, st.u_hist],
                    [st.u],
                )
            if s.predict_tension:
                self._launch(ops, kernels.predict_tension, batch, [st.tension_hist], [st.tension])
            # a finger whose update moved no vertex more than newton_tolerance stops
            # iterating in this step; the others go on (iteration 0 runs them all)
            skips = []
            for it in range(iterations):
                if narrow and it > 0 and ops is not None and not self.device.is_cuda:
                    skips.append(
                        SkipIfIdle(st.count.numpy() if self.cpu_native else None, st.active.numpy())
                    )
                    ops.append(skips[-1])
                self.iterate(st, st.target, coeffs, s.gravity, ops, narrowed=narrow and it > 0)
                if narrow and it + 1 < iterations:
                    self._launch(
                        ops,
                        kernels.newton_continue,
                        batch,
                        [st.step_max, s.newton_tolerance, st.all_active if it == 0 else st.active],
                        [st.active, st.iterated],
                    )
                    if self.cpu_native:
                        self._launch(
                            ops,
                            kernels.compact_fingers,
                            1,
                            [st.active, batch],
                            [st.fingers, st.count],
                        )
            for mark in skips:
                mark.end = len(ops)
            self._launch(ops, kernels.bdf2_end, batch * nv, [st.u, st.u_ref, 1.0 / k], [st.v])

    def flag_nonfinite(self, st: SimState) -> None:
        """Set ``st.nonfinite[b]`` where finger b's displacement is NaN or infinite."""
        nv = self.model.mesh.num_vertices
        wp.launch(
            kernels.flag_nonfinite,
            dim=st.batch * nv,
            inputs=[st.u, nv],
            outputs=[st.nonfinite],
            device=self.device,
        )

    def check(
        self,
        st: SimState,
        materials: list[Material],
        where: str,
        index: np.ndarray | None = None,
        steps: int | None = None,
    ) -> None:
        """Raise FloatingPointError for the first unstable finger of ``st`` (``index``: the
        fingers' numbers in the caller's batch; ``steps``: their steps per frame)."""
        self.flag_nonfinite(st)
        bad_nan = st.nonfinite.numpy() != 0
        bad = bad_nan | (st.inverted.numpy() != 0) | (st.not_spd.numpy() != 0)
        if not bad.any():
            return
        i = int(np.flatnonzero(bad)[0])
        number = i if index is None else int(index[i])
        q = materials[i]
        kind = (
            "non-finite positions"
            if bad_nan[i]
            else "an inverted element or a singular step matrix"
        )
        cfg = self.settings
        at = "" if steps is None else f" at {steps} step{'s' * (steps != 1)} per frame"
        fewer = (
            ""
            if steps is None or steps >= cfg.substeps
            else f", lower SimConfig.pull_per_step (now {cfg.pull_per_step:g})"
        )
        raise FloatingPointError(
            f"finger {number} (youngs_modulus={q.youngs_modulus:g} Pa, "
            f"poisson_ratio={q.poisson_ratio:g}) became unstable {where}{at}: {kind}. "
            f"Increase SimConfig.substeps (now {cfg.substeps}) or "
            f"SimConfig.iterations (now {cfg.iterations}){fewer}, or slow the cable."
        )

    def static_equilibrium(
        self,
        materials: list[Material],
        external_force: np.ndarray | None = None,
        gravity: bool = True,
    ) -> np.ndarray:
        """Static equilibrium displacements float64 [B, V, 3] m of fingers of ``materials``
        under gravity (if ``gravity``) and ``external_force`` [B, V, 3] N (see
        :meth:`softsim.solver.FingerSimulator.static_equilibrium`)."""
        batch, nv = len(materials), self.model.mesh.num_vertices
        s = self.settings
        st = self.new_state(batch)
        self.load_materials(st, materials)
        if external_force is not None:
            f = np.asarray(external_force, dtype=np.float64)
            if f.shape != (batch, nv, 3) or not np.all(np.isfinite(f)):
                raise ValueError(
                    f"external_force must be finite [B={batch}, V={nv}, 3] N, got shape {f.shape}"
                )
            st.f_ext.assign(f.reshape(-1, 3))
        target = wp.full(batch, 1e3, dtype=real, device=self.device)  # cable slack
        g = s.gravity if gravity else 0.0
        for _ in range(s.settle_iterations):
            self.iterate(st, target, (0.0, 0.0, 0.0, 0.0), g)
            self.check(st, materials, "in the static solve")
            # step_max: each finger's largest update entry (every finger iterates here)
            if float(st.step_max.numpy().max()) < s.settle_tolerance:
                break
        else:
            raise FloatingPointError(
                f"static solve did not converge to {s.settle_tolerance:g} m in "
                f"SimConfig.settle_iterations={s.settle_iterations} iterations"
            )
        return st.u.numpy().reshape(batch, nv, 3).copy()
