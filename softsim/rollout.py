"""A batch of fingers advanced one frame at a time: :class:`Rollout`.

What :meth:`softsim.solver.FingerSimulator.run` and :class:`softsim.closed_loop.ClosedLoop`
step: B fingers at one step count, from
their settled state, one output frame per :meth:`Rollout.advance`, with the frame's work
captured once (a CUDA graph, or recorded CPU launches) and replayed.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from softsim import kernels
from softsim.integrator import BDF2Newton, replay
from softsim.material import Material

__all__ = ["Rollout"]


class Rollout:
    """B fingers of ``materials`` at ``steps`` BDF2 steps per frame of ``1 / fps`` s,
    advanced one frame at a time from the settled displacements ``settled`` [B, V, 3] m
    (V: the vertices of the integrator's ``model.mesh``, e.g. from
    :meth:`softsim.solver.FingerSimulator.settled_displacements`).

    Frame k is the state after :meth:`advance` has run k + 1 times; each advance moves
    the cable linearly in time from the last command to the next. On CUDA the first
    frame is captured as a graph and replayed (``SimConfig.cuda_graph``); on the CPU
    its launches are recorded once and replayed. :meth:`reset` starts again from a
    settled state in the same arrays (so the graph and the recorded launches stay
    valid); the state's :data:`softsim.state.CARRIED` fields are all a trajectory needs
    to go on. ``index``: the fingers' numbers in the caller's batch (for errors).
    """

    def __init__(
        self,
        integrator: BDF2Newton,
        materials: list[Material],
        settled: np.ndarray,
        fps: float,
        steps: int,
        index: np.ndarray | None = None,
    ) -> None:
        self.integrator = integrator
        self.steps = int(steps)
        self.fps = float(fps)
        self.h = 1.0 / (fps * steps)
        self.index = index
        self.state = integrator.new_state(len(materials))
        self.frames = 0
        self._graph = None
        self._ops: list | None = None
        self.reset(materials, settled)

    @property
    def batch(self) -> int:
        """B, the fingers."""
        return self.state.batch

    def reset(self, materials: list[Material], settled: np.ndarray) -> None:
        """Back to rest: ``materials`` [B], settled displacements ``settled`` [B, V, 3] m,
        zero velocity, history, tension and command."""
        st, nv = self.state, self.integrator.model.mesh.num_vertices
        if len(materials) != st.batch or np.shape(settled) != (st.batch, nv, 3):
            raise ValueError(
                f"reset takes {st.batch} materials and settled [{st.batch}, {nv}, 3], got "
                f"{len(materials)} and {np.shape(settled)}"
            )
        self.materials = list(materials)
        self.integrator.load_materials(st, self.materials)
        st.u.assign(np.ascontiguousarray(settled, dtype=np.float64).reshape(-1, 3))
        for a in (st.v, st.u_ref, st.tension, st.cmd_from, st.cmd_to, st.target):
            a.zero_()
        for a in (st.iterated, st.inverted, st.not_spd, st.nonfinite):
            a.zero_()
        self.integrator.cable_length(st)
        wp.copy(st.rest_length, st.length)
        # at rest: the history is the settled state
        for dst, src in ((st.u_old, st.u), (st.v_old, st.v), (st.u_hist, st.u)):
            wp.copy(dst, src)
        wp.copy(st.tension_hist, st.tension)
        self.frames = 0

    def advance(self, command: wp.array) -> None:
        """One frame: the cable from the last command to ``command`` (float64 [B] m on the
        device, a view is fine). Raises FloatingPointError if a finger became unstable."""
        st, integ = self.state, self.integrator
        wp.copy(st.cmd_to, command)
        if self._graph is not None:
            wp.capture_launch(self._graph)
        elif self.integrator.device.is_cuda and integ.settings.cuda_graph:
            with wp.ScopedCapture(device=integ.device) as capture:
                integ.frame(st, self.steps, self.h)
            self._graph = capture.graph
            wp.capture_launch(self._graph)
        elif integ.device.is_cuda:
            integ.frame(st, self.steps, self.h)
        else:  # CPU: record the frame's launches once, replay them every frame
            if self._ops is None:
                self._ops = []
                integ.frame(st, self.steps, self.h, self._ops)
            replay(self._ops)
        wp.copy(st.cmd_from, st.cmd_to)
        integ.check(st, self.materials, f"at frame {self.frames}", self.index, self.steps)
        self.frames += 1

    def keypoints(self, out: wp.array, frame: int = 0) -> None:
        """The embedded keypoints [m] into ``out[b, frame, i]`` (vec3 [B, T, 3])."""
        m, a, st = self.integrator.model, self.integrator.model.arrays, self.state
        wp.launch(
            kernels.embedded_points,
            dim=st.batch * 3,
            inputs=[st.u, a.rest, a.tets, a.key_tets, a.key_bary, 3, m.mesh.num_vertices, frame],
            outputs=[out],
            device=self.integrator.device,
        )

    def vertices(self) -> np.ndarray:
        """float64 [B, V, 3]: the positions [m] of the whole mesh's vertices (``model.whole``;
        the mirror half's expanded where the model is one)."""
        model = self.integrator.model
        mesh = model.mesh
        u = self.state.u.numpy().reshape(self.batch, mesh.num_vertices, 3)
        return model.to_whole(u + mesh.vertices)

    def newton_iterations(self) -> np.ndarray:
        """int64 [B]: the Newton iterations each finger ran over the frames so far."""
        s = self.integrator.settings
        iterations = s.iterations_at(self.steps)
        if self.integrator.early_stop(iterations):  # every step's first, and the others
            return self.frames * self.steps + self.state.iterated.numpy().astype(np.int64)
        return np.full(self.batch, self.frames * self.steps * iterations, np.int64)
