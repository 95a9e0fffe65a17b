"""Fixtures shared by the test modules: random models and inputs, toy hands and their stores.

model = random_model(ModelConfig(name="nri-rnn", n_nodes=5), seed=0)
inp = random_input(model, batch=2, nodes=5, steps=4)
write_tiny_stores(tmp / "data")   # train, valid, test_base, test_fingers
write_split_stores(tmp / "data")  # the seven splits of softsim.protocol.SPLITS
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from smgraph.bench import random_model
from smgraph.models import ModelInput
from softsim.protocol import SPLITS
from softsim.store import write_store

__all__ = [
    "hand_edges",
    "random_input",
    "random_model",
    "toy_hand",
    "write_split_stores",
    "write_tiny_stores",
]


def random_input(
    model: torch.nn.Module,
    batch: int = 2,
    nodes: int = 5,
    steps: int = 4,
    seed: int = 1,
    dtype: torch.dtype = torch.float32,
) -> ModelInput:
    """A random ``ModelInput`` for ``model`` (its config's sizes): positions [B, N,
    burn_in + steps, D], actions [B, burn_in + steps, F], a context window [B, N, Lc, D],
    [B, Lc, F] and edge types [B, N, N] without self-edges, all from ``seed``."""
    g = torch.Generator().manual_seed(seed)
    cfg = model.cfg
    length = model.burn_in + steps
    lc = cfg.encoder_frames
    edges = torch.randint(0, cfg.edge_types, (batch, nodes, nodes), generator=g)
    return ModelInput(
        positions=torch.randn(batch, nodes, length, cfg.n_dims, generator=g, dtype=dtype),
        actions=torch.randn(batch, length, cfg.n_actions, generator=g, dtype=dtype),
        context_positions=torch.randn(batch, nodes, lc, cfg.n_dims, generator=g, dtype=dtype),
        context_actions=torch.randn(batch, lc, cfg.n_actions, generator=g, dtype=dtype),
        edges=edges * (1 - torch.eye(nodes, dtype=torch.long)),
    )


def hand_edges(n_fingers: int) -> np.ndarray:
    """Edge labels [N, N] uint8 of ``n_fingers`` chains of 3 keypoints (N = 3 F): 1 from a
    keypoint to the next one out, 2 back."""
    n = 3 * n_fingers
    edges = np.zeros((n, n), dtype=np.uint8)
    for f in range(n_fingers):
        for k in range(2):
            i, j = 3 * f + k, 3 * f + k + 1
            edges[i, j], edges[j, i] = 1, 2  # proximal to distal, and back
    return edges


def toy_hand(n_samples: int, n_fingers: int, frames: int, seed: int) -> dict[str, np.ndarray]:
    """Arrays of a toy hand: finger f sits on a circle of 31 mm and bends towards the palm
    axis by an angle proportional to its cable pull; 3 keypoints per finger."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 8.0
    amp = rng.uniform(5, 15, (n_samples, 1, n_fingers))
    freq = rng.uniform(0.05, 0.2, (n_samples, 1, n_fingers))
    phase = rng.uniform(0, 2 * np.pi, (n_samples, 1, n_fingers))
    actions = amp * 0.5 * (1 - np.cos(2 * np.pi * freq * t[None, :, None] + phase))
    slot = np.arange(n_fingers) * (2 * np.pi / n_fingers) + rng.uniform(0, 0.3, (n_samples, 1))
    radial = np.stack([np.cos(slot), np.sin(slot)], -1)  # [S, F, 2]
    positions = np.zeros((n_samples, frames, 3 * n_fingers, 3))
    bend = actions / 15.0  # radians at full pull
    for k in range(3):
        angle = bend * (k + 1) / 3  # [S, T, F]
        length = 28.0 * (k + 1)
        r = 31.0 - length * np.sin(angle)
        z = -length * np.cos(angle)
        positions[:, :, k::3, 0] = r * radial[:, None, :, 0]
        positions[:, :, k::3, 1] = r * radial[:, None, :, 1]
        positions[:, :, k::3, 2] = z
    n = 3 * n_fingers
    edges = np.broadcast_to(hand_edges(n_fingers), (n_samples, n, n)).copy()
    return {
        "positions": positions.astype(np.float32),
        "actions": actions.astype(np.float32),
        "edges": edges,
    }


def write_tiny_stores(
    root: Path,
    sizes: dict[str, int] | None = None,
    frames: int = 100,
    fingers: dict[str, int] | None = None,
) -> Path:
    """Write ``root/<split>.zarr`` toy stores (default: train 12, valid 6, test_base 6,
    test_fingers 6 with 3 fingers) and return ``root``."""
    sizes = sizes or {"train": 12, "valid": 6, "test_base": 6, "test_fingers": 6}
    fingers = fingers or {"test_fingers": 3}
    for i, (split, s) in enumerate(sorted(sizes.items())):
        arrays = toy_hand(s, fingers.get(split, 4), frames, seed=100 + i)
        write_store(root / f"{split}.zarr", arrays, {"split": split, "fps": 8.0})
    return root


def write_split_stores(data: Path, samples: int = 6, frames: int = 100, seed: int = 0) -> None:
    """``data/<split>.zarr`` for each of the seven splits: ``samples`` toy hands of cable-like
    finger motion (3 fingers in test_fingers, relabelled nodes in test_shuffle), no simulator."""

    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 8.0
    for split in SPLITS:
        n_f = 3 if split == "test_fingers" else 4
        n = 3 * n_f
        amp = rng.uniform(2.0, 6.0, (samples, 1, n_f))
        freq = rng.uniform(0.05, 0.2, (samples, 1, n_f))
        phase = rng.uniform(0, 2 * np.pi, (samples, 1, n_f))
        actions = amp * (1 + np.sin(2 * np.pi * freq * t[None, :, None] + phase)) / 2
        angle = np.deg2rad(30.0 * rng.choice(12, (samples, n_f), replace=True))
        pos = np.zeros((samples, frames, n, 3))
        for f in range(n_f):
            for p in range(3):
                bend = actions[:, :, f] * (p + 1) * 1.5
                r = 31.0 - bend
                pos[:, :, 3 * f + p, 0] = r * np.cos(angle[:, None, f])
                pos[:, :, 3 * f + p, 1] = r * np.sin(angle[:, None, f])
                pos[:, :, 3 * f + p, 2] = -28.0 * (p + 1) + 0.3 * bend
        edges = np.broadcast_to(hand_edges(n_f), (samples, n, n)).copy()
        arrays = {
            "positions": pos.astype(np.float32),
            "actions": actions.astype(np.float32),
            "edges": edges,
        }
        if split == "test_shuffle":
            perm = np.stack([rng.permutation(n) for _ in range(samples)])
            arrays["positions"] = np.take_along_axis(
                arrays["positions"], perm[:, None, :, None], axis=2
            )
            arrays["edges"] = np.stack([e[p][:, p] for e, p in zip(edges, perm, strict=True)])
            finger = np.arange(n) // 3
            arrays["node_finger"] = finger[perm].astype(np.int16)
            arrays["node_phalanx"] = (np.arange(n) % 3)[perm].astype(np.int8)
            arrays["node_permutation"] = perm.astype(np.int16)
        write_store(data / f"{split}.zarr", arrays, {"split": split, "fps": 8.0})
