"""The generator's work units: chunks of samples, their packing into simulator calls,
and a chunk's pipeline inputs -> simulate -> assemble (store arrays).

A chunk (:class:`Chunk`) is a run of samples of one split; it is written to its
store whole. :func:`pack_chunks` groups consecutive chunks, possibly of several
splits, into packs whose finger trials go to the simulator together, in calls of
at most a given number of fingers. :func:`chunk_inputs` gives a chunk's finger
trials, :func:`simulate_fingers` runs a pack's calls and :func:`assemble_chunk`
places a chunk's simulated fingers on its hands.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from softsim.hand import HandGeometry, hand_edges, hand_nodes, node_finger, node_phalanx
from softsim.protocol import (
    ProtocolConfig,
    SampleSpec,
    permute_sample,
    sample_actions,
    sample_noise,
)

__all__ = [
    "Chunk",
    "ChunkInputs",
    "Pack",
    "UnstableFinger",
    "assemble_chunk",
    "calls_per_chunk",
    "chunk_inputs",
    "locate_finger",
    "pack_chunks",
    "simulate_fingers",
]


@dataclass(frozen=True)
class Chunk:
    """A pending work unit: samples ``start..stop-1`` of one split, F fingers per hand."""

    split: str
    start: int
    stop: int
    n_fingers: int

    @property
    def fingers(self) -> int:
        """Finger trials of the chunk, (stop - start) * n_fingers."""
        return (self.stop - self.start) * self.n_fingers

    def __str__(self) -> str:
        return f"{self.split} samples {self.start}..{self.stop - 1}"


@dataclass(frozen=True)
class Pack:
    """Chunks simulated together: their finger trials, concatenated in order, go to the
    simulator in ``calls`` (finger ranges ``[a, b)`` of that concatenation)."""

    chunks: tuple[int, ...]
    calls: tuple[tuple[int, int], ...]


def pack_chunks(fingers: Sequence[int], limit: int) -> list[Pack]:
    """Pack consecutive chunks into simulator calls of at most ``limit`` finger trials.

    ``fingers[i]`` (>= 1) is chunk i's finger trials. Chunks are taken in order and
    added to the current pack while its total stays <= ``limit`` (next fit: a pack
    is closed by the first chunk that does not fit); each pack is one call. A chunk
    of more than ``limit`` trials is a pack alone, simulated in consecutive calls of
    ``limit`` (the last one shorter). ``limit`` 0: one pack and one call per chunk.
    Every chunk index appears in exactly one pack, in increasing order.
    """
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 0:
        raise ValueError(f"limit must be an integer >= 0, got {limit!r}")
    for i, n in enumerate(fingers):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"fingers[{i}] must be an integer >= 1, got {n!r}")
    groups: list[list[int]] = []
    total = 0
    for i, n in enumerate(fingers):
        if groups and limit > 0 and total + n <= limit:
            groups[-1].append(i)
            total += n
        else:
            groups.append([i])
            total = n
    packs = []
    for g in groups:
        n = int(sum(fingers[i] for i in g))
        step = n if limit == 0 else limit
        calls = tuple((a, min(a + step, n)) for a in range(0, n, step))
        packs.append(Pack(tuple(g), calls))
    return packs


class UnstableFinger(FloatingPointError):
    """A simulator call failed; ``finger`` is the failing trial's index in the batch
    given to :func:`simulate_fingers` (None when the simulator did not name it)."""

    def __init__(self, message: str, finger: int | None) -> None:
        super().__init__(message)
        self.finger = finger


@dataclass(frozen=True)
class ChunkInputs:
    """The simulator inputs of S hands of F fingers over T frames."""

    actions_mm: np.ndarray
    """float64 [S, F, T]: cable shortening, mm."""
    youngs_modulus: np.ndarray
    """float64 [S * F] Pa, hand-major (trial s * F + f)."""
    poisson_ratio: np.ndarray
    """float64 [S * F]."""
    cable_m: np.ndarray
    """float64 [S * F, T]: cable shortening, m."""


def chunk_inputs(samples: Sequence[SampleSpec], protocol: ProtocolConfig) -> ChunkInputs:
    """The finger trials of ``samples`` (hands of one split, F fingers each)."""
    n_f = samples[0].n_fingers
    actions_mm = np.stack([sample_actions(s, protocol) for s in samples])  # [S, F, T]
    return ChunkInputs(
        actions_mm=actions_mm,
        youngs_modulus=np.repeat([s.youngs_modulus for s in samples], n_f).astype(np.float64),
        poisson_ratio=np.repeat([s.poisson_ratio for s in samples], n_f).astype(np.float64),
        cable_m=actions_mm.reshape(-1, protocol.frames) * 1e-3,
    )


_FINGER = re.compile(r"\bfinger (\d+)\b")


def simulate_fingers(
    sim,
    youngs_modulus: np.ndarray,
    poisson_ratio: np.ndarray,
    cable_m: np.ndarray,
    fps: float,
    calls: Sequence[tuple[int, int]],
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Run B finger trials through ``sim.run``, one call per range of ``calls``.

    ``youngs_modulus``, ``poisson_ratio`` [B], ``cable_m`` [B, T]; ``calls`` cover
    ``[0, B)`` in order. Returns keypoints float64 [B, T, 3, 3] m, tension float64
    [B, T] N, the Newton iterations the B trials ran in all and their BDF2 steps in all
    (trials x frames x each one's steps per frame). Raises
    :class:`UnstableFinger` naming the failing trial's index in B.
    """
    kps, tens, iterations, steps = [], [], 0, 0
    for a, b in calls:
        try:
            res = sim.run(youngs_modulus[a:b], poisson_ratio[a:b], cable_m[a:b], fps=fps)
        except FloatingPointError as exc:
            # "finger N" of a frame counts from the call's start; the static solve
            # settles one material at a time, so its finger number is no trial's
            m = _FINGER.search(str(exc))
            static = "static solve" in str(exc)
            finger = None if m is None or static else a + int(m.group(1))
            raise UnstableFinger(str(exc), finger) from exc
        kps.append(np.asarray(res.keypoints, dtype=np.float64))
        tens.append(np.asarray(res.tension, dtype=np.float64))
        iterations += int(res.newton_iterations.sum())
        steps += int(res.substeps.sum()) * res.keypoints.shape[1]
    return np.concatenate(kps), np.concatenate(tens), iterations, steps


def assemble_chunk(
    samples: Sequence[SampleSpec],
    inputs: ChunkInputs,
    keypoints: np.ndarray,
    tension: np.ndarray,
    protocol: ProtocolConfig,
    geometry: HandGeometry | None = None,
) -> dict[str, np.ndarray]:
    """Place the simulated fingers of ``samples`` on their hands -> store arrays.

    ``keypoints`` [S * F, T, 3, 3] m and ``tension`` [S * F, T] N in the order of
    ``inputs``. Adds the sample's position noise and node permutation.
    """
    geometry = HandGeometry() if geometry is None else geometry
    n, n_f, t = len(samples), samples[0].n_fingers, protocol.frames
    keypoints = keypoints.reshape(n, n_f, t, 3, 3)
    tension = tension.reshape(n, n_f, t)
    edges0 = hand_edges(n_f)
    nf0, nph0 = node_finger(n_f), node_phalanx(n_f)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("positions", "edges", "nf", "nph")}
    for i, s in enumerate(samples):
        pos = hand_nodes(keypoints[i], s.slots, geometry) * 1e3  # [T, N, 3] mm
        pos = pos + sample_noise(s, protocol, pos.shape)
        pos, e, nf, nph = permute_sample(s.permutation, pos, edges0, nf0, nph0)
        out["positions"].append(pos)
        out["edges"].append(e)
        out["nf"].append(nf)
        out["nph"].append(nph)
    return {
        "positions": np.stack(out["positions"]).astype(np.float32),
        "actions": inputs.actions_mm.transpose(0, 2, 1).astype(np.float32),
        "edges": np.stack(out["edges"]).astype(np.uint8),
        "node_finger": np.stack(out["nf"]).astype(np.int16),
        "node_phalanx": np.stack(out["nph"]).astype(np.int8),
        "node_permutation": np.stack([s.permutation for s in samples]).astype(np.int16),
        "slots": np.array([s.slots for s in samples], dtype=np.int16).reshape(n, n_f),
        "youngs_modulus": np.array([s.youngs_modulus for s in samples], dtype=np.float32),
        "poisson_ratio": np.array([s.poisson_ratio for s in samples], dtype=np.float32),
        "motion_family": np.array([s.motion_family for s in samples], dtype=np.int16),
        "amplitude": np.stack([s.amplitude for s in samples]).astype(np.float32),
        "frequency": np.stack([s.frequency for s in samples]).astype(np.float32),
        "phase": np.stack([s.phase for s in samples]).astype(np.float32),
        "tension": tension.transpose(0, 2, 1).astype(np.float32),
        "config_index": np.array([s.config_index for s in samples], dtype=np.int16),
        "elasticity_index": np.array([s.elasticity_index for s in samples], dtype=np.int16),
        "draw": np.array([s.draw for s in samples], dtype=np.int16),
        "noise_std": np.array([s.noise_std for s in samples], dtype=np.float32),
    }


def locate_finger(chunks: Sequence[Chunk], index: int) -> tuple[str, int, int]:
    """(split, sample, finger) of trial ``index`` of the chunks' concatenated trials."""
    if not 0 <= index < sum(c.fingers for c in chunks):
        raise ValueError(f"index must be in 0..{sum(c.fingers for c in chunks) - 1}, got {index}")
    for c in chunks:
        if index < c.fingers:
            return c.split, c.start + index // c.n_fingers, index % c.n_fingers
        index -= c.fingers
    raise AssertionError("unreachable")


def calls_per_chunk(packs: Sequence[Pack], chunks: Sequence[Chunk]) -> list[set[int]]:
    """For each chunk, the global indices of the simulator calls holding its trials."""
    out: list[set[int]] = [set() for _ in chunks]
    call = 0
    for pack in packs:
        offset = 0
        for i in pack.chunks:
            lo, hi = offset, offset + chunks[i].fingers
            out[i].update(call + k for k, (a, b) in enumerate(pack.calls) if a < hi and b > lo)
            offset = hi
        call += len(pack.calls)
    return out
