"""The dataset protocol of the paper: configurations, elasticities, motions and splits.

Everything here is pure bookkeeping (no simulation): which hands a split holds and
every parameter of each, derived deterministically from a seed.

Configurations
    A configuration is the set of dodecagon slots that hold fingers, up to rotation
    of the hand. Its canonical representative is the lexicographically smallest
    rotation (slots sorted ascending). 4 of 12 slots give 43 configurations, 3 of 12
    give 19 (necklace counting, Burnside). The 43 are split into 30 training and 13
    unseen (``test_config``) ones by a fixed shuffle: ``numpy.random.default_rng(
    CONFIG_SPLIT_SEED).permutation(43)`` of the sorted canonical list, the first 30
    for training; both lists are then sorted.

Elasticities
    Training: Young's modulus {500, 700} kPa x Poisson ratio {0.40, 0.45} (around
    SOFA's 600 kPa / 0.45). ``test_base`` uses four values seen in no training
    combination, two between and two just outside the training values.

Motions
    One family per hand; amplitude (mm of cable shortening), frequency (Hz) and phase
    (rad) drawn per finger. With ``theta = 2 pi f t + phase`` each family maps to a
    unit signal ``u(t)`` in [0, 1] (the cable only pulls), and the command is
    ``amplitude * u(t) * ramp(t)``, where ``ramp`` rises smoothly from 0 to 1 over
    the first ``ramp_s`` seconds so every trial starts from the rest shape.

Splits (sizes with all 30 configurations, 4 elasticities, 3 draws)
    ``train`` 1080, ``valid`` 120, ``test_base`` 208, ``test_motion`` 360,
    ``test_config`` 468, ``test_fingers`` 228 (3 fingers, 9 nodes), ``test_shuffle``
    360 (node order permuted per sample).

Every random number of sample ``i`` of split ``s`` comes from
``numpy.random.default_rng([seed, split_id(s), i, stream])``, so a sample does not
depend on chunking, resuming or which other samples are generated.
"""

from __future__ import annotations

import itertools
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

import numpy as np

from softsim.cable import MAX_PULL

__all__ = [
    "CONFIG_SPLIT_SEED",
    "ELASTICITIES_TRAIN",
    "ELASTICITIES_UNSEEN",
    "MOTION_FAMILIES",
    "N_SLOTS",
    "N_TEST_CONFIGS",
    "N_TRAIN_CONFIGS",
    "SPLITS",
    "Elasticity",
    "MotionRanges",
    "ProtocolConfig",
    "SampleSpec",
    "SplitSpec",
    "actuation",
    "configuration_split",
    "configurations",
    "permute_sample",
    "sample_actions",
    "split_plan",
    "split_spec",
    "unit_signal",
]

N_SLOTS = 12
"""Slots of the palm's dodecagon."""

N_TRAIN_CONFIGS = 30
N_TEST_CONFIGS = 13
CONFIG_SPLIT_SEED = 20_231
"""Seed of the fixed shuffle that splits the 43 four-finger configurations 30 / 13."""


# ------------------------------------------------------------------------ configurations


def _canonical(slots: tuple[int, ...], n_slots: int) -> tuple[int, ...]:
    return min(tuple(sorted((s + r) % n_slots for s in slots)) for r in range(n_slots))


def configurations(n_fingers: int, n_slots: int = N_SLOTS) -> list[tuple[int, ...]]:
    """All ``n_fingers``-subsets of ``n_slots`` slots up to rotation, as canonical
    representatives (smallest rotation; ascending slots), sorted lexicographically."""
    if isinstance(n_fingers, bool) or not isinstance(n_fingers, int) or n_fingers < 1:
        raise ValueError(f"n_fingers must be an integer >= 1, got {n_fingers!r}")
    if isinstance(n_slots, bool) or not isinstance(n_slots, int) or n_slots < n_fingers:
        raise ValueError(f"n_slots must be an integer >= n_fingers ({n_fingers}), got {n_slots!r}")
    reps = {_canonical(c, n_slots) for c in itertools.combinations(range(n_slots), n_fingers)}
    return sorted(reps)


def configuration_split() -> tuple[list[tuple[int, ...]], list[tuple[int, ...]]]:
    """The 43 four-finger configurations split into 30 training and 13 unseen ones
    (each list sorted); see the module docstring for the rule."""
    canon = configurations(4)
    order = np.random.default_rng(CONFIG_SPLIT_SEED).permutation(len(canon))
    train = sorted(canon[i] for i in order[:N_TRAIN_CONFIGS])
    unseen = sorted(canon[i] for i in order[N_TRAIN_CONFIGS:])
    return train, unseen


# -------------------------------------------------------------------------- elasticities


@dataclass(frozen=True)
class Elasticity:
    """A finger material: Young's modulus (Pa) and Poisson ratio."""

    youngs_modulus: float
    poisson_ratio: float


ELASTICITIES_TRAIN: tuple[Elasticity, ...] = (
    Elasticity(500e3, 0.40),
    Elasticity(500e3, 0.45),
    Elasticity(700e3, 0.40),
    Elasticity(700e3, 0.45),
)
ELASTICITIES_UNSEEN: tuple[Elasticity, ...] = (
    Elasticity(600e3, 0.425),
    Elasticity(550e3, 0.43),
    Elasticity(650e3, 0.41),
    Elasticity(800e3, 0.44),
)


# ------------------------------------------------------------------------------- motions


def _sine(th: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 - np.cos(th))


def _abs_sine(th: np.ndarray) -> np.ndarray:
    return np.abs(np.sin(0.5 * th))


def _two_sines(th: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 - (0.6 * np.cos(th) + 0.4 * np.cos(2.3 * th)))


def _smooth_square(th: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(3.0 * np.sin(th)) / math.tanh(3.0))


def _cos_product(th: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 - np.cos(th) * np.cos(0.37 * th))


def _sine_cubed(th: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.sin(th) ** 3)


def _three_sines(th: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 - (0.5 * np.cos(th) + 0.3 * np.sin(1.9 * th) + 0.2 * np.cos(3.1 * th)))


_FAMILY_FUNCS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "sine": _sine,  # (1 - cos)/2
    "abs_sine": _abs_sine,  # |sin(theta/2)|: same period, cusps at rest
    "two_sines": _two_sines,  # two incommensurate cosines
    "smooth_square": _smooth_square,  # test_base's different signal
    "cos_product": _cos_product,  # test_motion
    "sine_cubed": _sine_cubed,  # test_motion
    "three_sines": _three_sines,  # test_motion
}
MOTION_FAMILIES: tuple[str, ...] = tuple(_FAMILY_FUNCS)
"""All motion families; a store's ``motion_family`` indexes this tuple."""

TRAIN_FAMILIES = (0, 1, 2)
BASE_FAMILIES = (0, 1, 2, 3)
MOTION_TEST_FAMILIES = (4, 5, 6)


def unit_signal(family: int | str, theta: np.ndarray) -> np.ndarray:
    """The family's unit signal in [0, 1] at phase angles ``theta`` (any shape)."""
    name = MOTION_FAMILIES[family] if isinstance(family, int | np.integer) else family
    if name not in _FAMILY_FUNCS:
        raise ValueError(f"motion family must be one of {MOTION_FAMILIES} or 0..6, got {family!r}")
    return _FAMILY_FUNCS[name](np.asarray(theta, dtype=np.float64))


def actuation(
    family: int | str,
    amplitude: np.ndarray,
    frequency: np.ndarray,
    phase: np.ndarray,
    n_frames: int,
    fps: float,
    ramp_s: float = 1.5,
) -> np.ndarray:
    """Cable shortening at the output frames, float64 [F, T] (unit of ``amplitude``).

    ``amplitude``, ``frequency`` (Hz) and ``phase`` (rad) are [F]; frame ``k`` is at
    ``t = k / fps``; the first ``ramp_s`` seconds are scaled by a smoothstep ramp.
    """
    amp, freq, ph = (
        np.asarray(x, dtype=np.float64)[:, None] for x in (amplitude, frequency, phase)
    )
    t = np.arange(n_frames, dtype=np.float64)[None, :] / fps
    signal = unit_signal(family, 2.0 * np.pi * freq * t + ph)
    if ramp_s > 0:
        x = np.clip(t / ramp_s, 0.0, 1.0)
        signal = signal * (x * x * (3.0 - 2.0 * x))
    return amp * signal


@dataclass(frozen=True)
class MotionRanges:
    """Ranges of the per-finger motion parameters (drawn uniformly).

    ``amplitude`` is a fraction of the maximum pull; ``frequency`` in Hz; phases are
    uniform in [0, 2 pi).
    """

    amplitude: tuple[float, float] = (0.7, 1.0)
    frequency: tuple[float, float] = (0.04, 0.16)

    def __post_init__(self) -> None:
        lo, hi = self.amplitude
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError(
                f"amplitude range must satisfy 0 < low <= high <= 1, got {self.amplitude}"
            )
        lo, hi = self.frequency
        if not 0.0 < lo <= hi:
            raise ValueError(
                f"frequency range must satisfy 0 < low <= high (Hz), got {self.frequency}"
            )


# -------------------------------------------------------------------------------- splits

SPLITS: tuple[str, ...] = (
    "train",
    "valid",
    "test_base",
    "test_motion",
    "test_config",
    "test_fingers",
    "test_shuffle",
)


@dataclass(frozen=True)
class ProtocolConfig:
    """Parameters of the whole protocol.

    Attributes:
        n_configs: training configurations used (1..30); every other split's
            configuration pool is capped at the same number.
        n_elasticities: training elasticities used (1..4).
        draws: motion draws per (configuration, elasticity, family) in ``train`` and
            ``test_config`` (>= 1).
        frames: frames per trial (>= 2); fps: frame rate (Hz, > 0).
        seed: the master seed.
        max_pull_mm: the largest cable shortening (mm, > 0; default
            :data:`softsim.cable.MAX_PULL`).
        noise_std_mm: Gaussian position noise of ``test_motion`` (mm, >= 0).
        ramp_s: duration of the smooth start of every command (s, >= 0).
        motion: the ranges of amplitude and frequency.
    """

    n_configs: int = N_TRAIN_CONFIGS
    n_elasticities: int = len(ELASTICITIES_TRAIN)
    draws: int = 3
    frames: int = 100
    fps: float = 8.0
    seed: int = 0
    max_pull_mm: float = MAX_PULL * 1e3
    noise_std_mm: float = 0.1
    ramp_s: float = 1.5
    motion: MotionRanges = field(default_factory=MotionRanges)

    def __post_init__(self) -> None:
        def integer(name: str, low: int, high: int | None = None) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise TypeError(f"{name} must be an int, got {type(v).__name__}")
            if v < low or (high is not None and v > high):
                rng = f"{low}..{high}" if high is not None else f">= {low}"
                raise ValueError(f"{name} must be {rng}, got {v}")

        if isinstance(self.n_configs, int) and self.n_configs > N_TRAIN_CONFIGS:
            raise ValueError(
                f"n_configs must be 1..{N_TRAIN_CONFIGS}, got {self.n_configs}: 4 fingers on 12 "
                f"slots give 43 configurations up to rotation, and {N_TEST_CONFIGS} of them are "
                "kept unseen for test_config"
            )
        integer("n_configs", 1, N_TRAIN_CONFIGS)
        integer("n_elasticities", 1, len(ELASTICITIES_TRAIN))
        integer("draws", 1)
        integer("frames", 2)
        integer("seed", 0)
        for name, low, strict in (
            ("fps", 0.0, True),
            ("max_pull_mm", 0.0, True),
            ("noise_std_mm", 0.0, False),
            ("ramp_s", 0.0, False),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise TypeError(f"{name} must be a finite number, got {v!r}")
            if v < low or (strict and v == low):
                raise ValueError(f"{name} must be {'>' if strict else '>='} {low}, got {v}")

    def to_attrs(self) -> dict:
        """The configuration as JSON-ready attributes."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "motion"}
        out["motion"] = {
            "amplitude": list(self.motion.amplitude),
            "frequency": list(self.motion.frequency),
        }
        return out


@dataclass(frozen=True)
class SplitSpec:
    """What a split draws from (indices into the module's tables)."""

    name: str
    n_fingers: int
    configs: tuple[tuple[int, ...], ...]
    elasticities: tuple[Elasticity, ...]
    families: tuple[int, ...]
    draws: int
    family_cycle: bool  # one family per (config, elasticity), cycling, instead of all
    noise: bool
    shuffle: bool
    unseen_elasticities: bool = False


def split_spec(split: str, cfg: ProtocolConfig) -> SplitSpec:
    """The recipe of ``split`` under ``cfg``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    train_c, unseen_c = configuration_split()
    k = cfg.n_configs
    # Every split is this one (seen configurations and elasticities, the training
    # families, one draw, no noise, no shuffle) with a few fields changed.
    base = SplitSpec(
        split,
        n_fingers=4,
        configs=tuple(train_c[:k]),
        elasticities=ELASTICITIES_TRAIN[: cfg.n_elasticities],
        families=TRAIN_FAMILIES,
        draws=1,
        family_cycle=False,
        noise=False,
        shuffle=False,
    )
    if split == "train":
        return replace(base, draws=cfg.draws)
    if split == "valid":
        return replace(base, family_cycle=True)
    if split == "test_base":
        return replace(
            base,
            configs=tuple(unseen_c[:k]),
            elasticities=ELASTICITIES_UNSEEN[: cfg.n_elasticities],
            families=BASE_FAMILIES,
            unseen_elasticities=True,
        )
    if split == "test_motion":
        return replace(base, families=MOTION_TEST_FAMILIES, noise=True)
    if split == "test_config":
        return replace(base, configs=tuple(unseen_c[:k]), draws=cfg.draws)
    if split == "test_fingers":
        return replace(base, n_fingers=3, configs=tuple(configurations(3)[:k]))
    return replace(base, shuffle=True)


def split_id(split: str) -> int:
    """A stable integer for a split name (CRC-32), part of every sample's RNG key."""
    return zlib.crc32(split.encode("utf-8"))


@dataclass(frozen=True)
class SampleSpec:
    """Every parameter of one hand. Arrays are [F]; amplitude in mm."""

    split: str
    index: int
    config_index: int
    slots: tuple[int, ...]
    elasticity_index: int
    youngs_modulus: float
    poisson_ratio: float
    motion_family: int
    draw: int
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    noise_std: float
    permutation: np.ndarray  # int [N], identity unless the split shuffles

    @property
    def n_fingers(self) -> int:
        return len(self.slots)


def rng_for(cfg: ProtocolConfig, split: str, index: int, stream: int) -> np.random.Generator:
    """The random generator of ``stream`` (0 motion, 1 noise, 2 permutation) of a sample."""
    return np.random.default_rng([cfg.seed, split_id(split), index, stream])


def split_plan(split: str, cfg: ProtocolConfig) -> list[SampleSpec]:
    """All samples of ``split``: the combinatorial layout in a fixed order (config,
    elasticity, family, draw), each with its motion parameters drawn from its own RNG."""
    spec = split_spec(split, cfg)
    layout: list[tuple[int, int, int, int]] = []
    for ci in range(len(spec.configs)):
        for ei in range(len(spec.elasticities)):
            if spec.family_cycle:
                fam = spec.families[(ci + ei) % len(spec.families)]
                layout.extend((ci, ei, fam, d) for d in range(spec.draws))
            else:
                for fam in spec.families:
                    layout.extend((ci, ei, fam, d) for d in range(spec.draws))
    n_nodes = 3 * spec.n_fingers
    out = []
    amp_lo, amp_hi = cfg.motion.amplitude
    f_lo, f_hi = cfg.motion.frequency
    for index, (ci, ei, fam, d) in enumerate(layout):
        rng = rng_for(cfg, split, index, 0)
        amp = rng.uniform(amp_lo, amp_hi, spec.n_fingers) * cfg.max_pull_mm
        freq = rng.uniform(f_lo, f_hi, spec.n_fingers)
        phase = rng.uniform(0.0, 2.0 * np.pi, spec.n_fingers)
        if spec.shuffle:
            perm = rng_for(cfg, split, index, 2).permutation(n_nodes)
        else:
            perm = np.arange(n_nodes)
        el = spec.elasticities[ei]
        out.append(
            SampleSpec(
                split=split,
                index=index,
                config_index=ci,
                slots=spec.configs[ci],
                elasticity_index=ei,
                youngs_modulus=el.youngs_modulus,
                poisson_ratio=el.poisson_ratio,
                motion_family=fam,
                draw=d,
                amplitude=amp,
                frequency=freq,
                phase=phase,
                noise_std=cfg.noise_std_mm if spec.noise else 0.0,
                permutation=perm,
            )
        )
    return out


def sample_actions(sample: SampleSpec, cfg: ProtocolConfig) -> np.ndarray:
    """The sample's cable commands, float64 [F, T] millimetres."""
    return actuation(
        sample.motion_family,
        sample.amplitude,
        sample.frequency,
        sample.phase,
        cfg.frames,
        cfg.fps,
        cfg.ramp_s,
    )


def sample_noise(sample: SampleSpec, cfg: ProtocolConfig, shape: tuple[int, ...]) -> np.ndarray:
    """The sample's position noise (zeros unless the split is noisy), float64, mm."""
    if sample.noise_std == 0.0:
        return np.zeros(shape)
    return rng_for(cfg, sample.split, sample.index, 1).normal(0.0, sample.noise_std, shape)


def permute_sample(
    perm: np.ndarray,
    positions: np.ndarray,
    edges: np.ndarray,
    node_finger: np.ndarray,
    node_phalanx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reorder one sample's nodes: ``new[..., i, :] = old[..., p[i], :]`` for positions
    [T, N, 3], ``E'[i, j] = E[p[i], p[j]]`` for edges [N, N], and node labels [N]."""
    p = np.asarray(perm)
    return positions[:, p], edges[np.ix_(p, p)], node_finger[p], node_phalanx[p]
