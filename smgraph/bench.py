"""Inference-time benchmark of every model for one hand, beside the paper's Table VII.

One file (about 850 lines): the plain table and the ``--inference`` section share the
window, the random weights, the interleaved timer, the machine record and the report's
layout, and ``scripts/ab_bench.py`` builds on the same pieces.

    python -m smgraph.bench --json out.json

One window (B = 1, N = 12 nodes, F = 4 fingers), ``steps`` = 10 predicted
frames, ``torch.set_num_threads(1)``, eval mode, ``torch.inference_mode()``;
the median wall time (and thread CPU time, which excludes time the process
waits for a core on a shared machine) of ``repeats`` forward passes after
``warmup`` passes.
Random weights: inference time does not depend on training. NRI variants are
timed end to end (encoder + decoder, edges inferred) and decoder-only (edges
given, as when a graph inferred once is reused for many rollouts).

``--inference`` adds the inference options of nri-rnn (``NRIModel.for_inference``:
fused fp32, bf16, int8, the native int8 rollout) beside the plain float32 model,
interleaved pass by pass, with the relative difference of their predictions, on
random weights and on a model trained for ``--trained-steps`` Adam steps on synthetic
finger-chain windows (:func:`synthetic_hand_windows`); ``--compile`` also times
``torch.compile`` (inductor) of the float32 model and of the option's GRU loop and encoder
(fp32, int8) against their eager selves.

Another revision's ``nri.py`` or ``nri_inference.py`` is timed beside this one by
``scripts/ab_bench.py``, which builds on :func:`run_bench`'s pieces and
:func:`run_inference`'s ``extra_variants``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from smgraph import _native
from smgraph.models import ModelConfig, ModelInput, build_model
from smgraph.models.nri_inference import PRECISIONS, bf16_supported
from softsim.machine import cpu_model

__all__ = [
    "PAPER_TABLE_VII_MS",
    "BenchConfig",
    "add_bench_arguments",
    "bench_config",
    "bench_input",
    "build_parser",
    "hand_edges",
    "interleaved",
    "machine",
    "main",
    "print_inference",
    "random_model",
    "run_bench",
    "run_command",
    "run_inference",
    "synthetic_hand_windows",
    "table_variants",
]

# Iteration time (ms) of the paper's Table VII, one core of an i7 2.6 GHz.
PAPER_TABLE_VII_MS: dict[str, float] = {
    "mlp": 0.164,
    "nri-mlp": 99.8,
    "nri-rnn": 643.0,
    "lstm": 666.0,
}


@dataclass
class BenchConfig:
    """n_nodes, n_actions, steps: the window; repeats, warmup: timing; seed: weights/inputs."""

    n_nodes: int = 12
    n_actions: int = 4
    steps: int = 10
    repeats: int = 50
    warmup: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        for field in ("n_nodes", "n_actions", "steps", "repeats", "warmup"):
            value = getattr(self, field)
            lo = 0 if field == "warmup" else (2 if field == "n_nodes" else 1)
            if not isinstance(value, int) or value < lo:
                raise ValueError(f"BenchConfig.{field} must be an int >= {lo}, got {value!r}")


def random_model(cfg: ModelConfig, seed: int) -> torch.nn.Module:
    """``build_model(cfg)`` with random weights everywhere: the layers that start at zero
    (the output of a position change) are drawn too, else every rollout would stand still
    and the low-precision comparisons would compare zeros."""
    torch.manual_seed(seed)
    model = build_model(cfg)
    with torch.no_grad():
        for p in model.parameters():
            if not p.any():
                p.normal_(0.0, 0.1)
    return model


def hand_edges(n_nodes: int, n_fingers: int) -> torch.Tensor:
    """Edge labels [1, N, N] of fingers as chains: node i -> i+1 (and back) within a finger.

    Nodes are split into ``n_fingers`` consecutive chains; type 1 = edge, 0 = no edge.
    """
    edges = torch.zeros(1, n_nodes, n_nodes, dtype=torch.long)
    per = max(1, n_nodes // n_fingers)
    for i in range(n_nodes - 1):
        if (i + 1) % per != 0:
            edges[0, i, i + 1] = edges[0, i + 1, i] = 1
    return edges


Variant = tuple[str, ModelConfig, str, tuple[str, str, str] | None]


def table_variants(bc: BenchConfig) -> list[Variant]:
    """The plain models of the table: (label, cfg, edge source, None)."""
    base = {"n_nodes": bc.n_nodes, "n_actions": bc.n_actions}
    out: list[Variant] = []
    for name in ("last", "linear", "mlp", "lstm"):
        out.append((name, ModelConfig(name=name, **base), "inferred", None))
    for name in ("nri-mlp", "nri-rnn"):
        out.append((name, ModelConfig(name=name, **base), "inferred", None))
        out.append((f"{name} decoder-only", ModelConfig(name=name, **base), "true", None))
        h256 = ModelConfig(name=name, decoder_hidden=256, **base)
        out.append((f"{name} H=256", h256, "inferred", None))
        sparse = ModelConfig(name=name, decoder_hidden=256, skip_first=True, **base)
        out.append((f"{name} H=256 skip_first hand-graph decoder-only", sparse, "true", None))
    return out


def _inference_variants(bc: BenchConfig) -> list[Variant]:
    """The default nri-rnn through ``for_inference``: (label, cfg, edge source,
    (precision, encoder_precision, backend))."""
    cfg = ModelConfig(name="nri-rnn", n_nodes=bc.n_nodes, n_actions=bc.n_actions)
    return [
        ("nri-rnn for_inference int8", cfg, "inferred", ("int8", "fp32", "torch")),
        ("nri-rnn for_inference int8 encoder int8", cfg, "inferred", ("int8", "int8", "torch")),
        ("nri-rnn decoder-only for_inference int8", cfg, "true", ("int8", "fp32", "torch")),
        ("nri-rnn for_inference native", cfg, "inferred", ("int8", "fp32", "native")),
        ("nri-rnn for_inference native encoder int8", cfg, "inferred", ("int8", "int8", "native")),
        ("nri-rnn decoder-only for_inference native", cfg, "true", ("int8", "fp32", "native")),
    ]


def _time_model(
    model, inp: ModelInput, steps: int, edge_source: str, bc: BenchConfig
) -> tuple[list[float], list[float]]:
    """Wall and thread-CPU times (ms) of ``repeats`` forward passes after ``warmup``."""
    wall, cpu = [], []
    with torch.inference_mode():
        for _ in range(bc.warmup):
            model(inp, steps, edge_source=edge_source)
        for _ in range(bc.repeats):
            c0, t0 = time.thread_time(), time.perf_counter()
            model(inp, steps, edge_source=edge_source)
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def run_bench(bc: BenchConfig) -> dict[str, Any]:
    """Time every variant; returns the JSON-ready result dict."""
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        results = []
        for label, cfg, edge_source, fast in table_variants(bc) + _inference_variants(bc):
            model = random_model(cfg, bc.seed).eval()
            inp = bench_input(model, cfg, edge_source, bc)
            call = (
                model
                if fast is None
                else model.for_inference(fast[0], encoder_precision=fast[1], backend=fast[2])
            )
            times, cpu = _time_model(call, inp, bc.steps, edge_source, bc)
            median = statistics.median(times)
            paper = PAPER_TABLE_VII_MS.get(label)
            results.append(
                {
                    "model": label,
                    "name": cfg.name,
                    "edge_source": edge_source,
                    "burn_in": model.burn_in,
                    "parameters": sum(p.numel() for p in model.parameters()),
                    "median_ms": round(median, 4),
                    "min_ms": round(min(times), 4),
                    "p90_ms": round(sorted(times)[int(0.9 * (len(times) - 1))], 4),
                    "cpu_median_ms": round(statistics.median(cpu), 4),
                    "paper_ms": paper,
                    "paper_over_ours": float(f"{paper / median:.3g}") if paper else None,
                    "config": dataclasses.asdict(cfg),
                }
            )
    finally:
        torch.set_num_threads(threads_before)
    return {
        "benchmark": "smgraph.bench inference time, one hand",
        "settings": dataclasses.asdict(bc) | {"batch": 1, "threads": 1},
        "machine": machine(),
        "paper_table_vii_ms": PAPER_TABLE_VII_MS,
        "paper_machine": "one core of an i7 2.6 GHz",
        "results": results,
    }


def bench_input(model, cfg: ModelConfig, edge_source: str, bc: BenchConfig) -> ModelInput:
    """One window (B = 1) of ``bc``'s size drawn from ``bc.seed``: positions, actions, the
    encoder's context where ``edge_source`` is "inferred" and the model has an encoder,
    the hand's chains (:func:`hand_edges`) where it is "true"."""
    g = torch.Generator().manual_seed(bc.seed)
    length = model.burn_in + bc.steps
    lc = cfg.encoder_frames
    with_context = edge_source == "inferred" and model.uses_encoder
    return ModelInput(
        positions=torch.randn(1, bc.n_nodes, length, cfg.n_dims, generator=g),
        actions=torch.randn(1, length, bc.n_actions, generator=g),
        context_positions=(
            torch.randn(1, bc.n_nodes, lc, cfg.n_dims, generator=g) if with_context else None
        ),
        context_actions=torch.randn(1, lc, bc.n_actions, generator=g) if with_context else None,
        edges=hand_edges(bc.n_nodes, bc.n_actions) if edge_source == "true" else None,
    )


def synthetic_hand_windows(
    b: int, n_nodes: int, n_fingers: int, length: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Finger-chain windows: positions [B, N, L, 3], actions [B, L, F], edges [B, N, N].

    Nodes are split into ``n_fingers`` chains (as :func:`hand_edges`); finger f bends by
    a low-pass filtered copy of its action (a smoothed random walk), node k of the chain
    sits at (k + 1) / per of the finger's length along the bent arc. Unit-scale values.
    """
    g = torch.Generator().manual_seed(seed)
    actions = (torch.randn(b, length, n_fingers, generator=g) * 0.3).cumsum(1).tanh()
    angle = torch.zeros(b, length, n_fingers)
    for t in range(1, length):
        angle[:, t] = 0.8 * angle[:, t - 1] + 0.2 * actions[:, t]
    per = max(1, n_nodes // n_fingers)
    finger = torch.clamp(torch.arange(n_nodes) // per, max=n_fingers - 1)
    frac = ((torch.arange(n_nodes) % per) + 1).float() / per
    base = torch.stack([finger.float() - (n_fingers - 1) / 2, torch.zeros(n_nodes)], dim=1)
    th = angle[:, :, finger] * frac * 1.5  # [B, L, N]
    pos = torch.stack(
        [
            base[:, 0].expand_as(th) + 0.1 * torch.sin(3 * th),
            frac * torch.sin(th),
            frac * torch.cos(th) + base[:, 1],
        ],
        dim=-1,
    )  # [B, L, N, 3]
    pos = pos + 0.01 * torch.randn(pos.shape, generator=g)
    edges = hand_edges(n_nodes, n_fingers).expand(b, n_nodes, n_nodes).clone()
    return pos.permute(0, 2, 1, 3).contiguous(), actions, edges


def _windows_input(model, pos, actions, edges, steps: int) -> ModelInput:
    """Split [B, N, Lc + burn_in + steps, 3] into the encoder context and the window."""
    lc = model.cfg.encoder_frames
    return ModelInput(
        positions=pos[:, :, lc:],
        actions=actions[:, lc:],
        context_positions=pos[:, :, :lc],
        context_actions=actions[:, :lc],
        edges=edges,
    )


def _trained_nri_rnn(cfg: ModelConfig, bc: BenchConfig, train_steps: int, batch: int = 8):
    """nri-rnn trained ``train_steps`` Adam steps (supervised edges + prediction MSE)."""
    from smgraph.graph import edges_to_labels, fully_connected
    from smgraph.losses import edge_cross_entropy

    model = random_model(cfg, bc.seed)
    length = cfg.encoder_frames + model.burn_in + bc.steps
    pos, actions, edges = synthetic_hand_windows(256, bc.n_nodes, bc.n_actions, length, bc.seed)
    s, r = fully_connected(bc.n_nodes)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(bc.seed + 1)
    losses = []
    model.train()
    for _ in range(train_steps):
        idx = torch.randint(0, pos.shape[0], (batch,), generator=g)
        inp = _windows_input(model, pos[idx], actions[idx], edges[idx], bc.steps)
        out = model(inp, bc.steps, edge_source="true")
        target = inp.positions[:, :, model.burn_in :]
        mse = ((out.predictions - target) ** 2).mean()
        ce = edge_cross_entropy(out.edge_logits, edges_to_labels(inp.edges, s, r))
        loss = mse * 100 + ce
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(mse.detach()))
    return model.eval(), losses


def _diffs(pred: torch.Tensor, ref: torch.Tensor) -> dict[str, float]:
    """Largest and mean |pred - ref| relative to max / mean |ref|."""
    d = (pred - ref).abs()
    return {
        "max_rel_diff": float(f"{(d.max() / ref.abs().max()).item():.3g}"),
        "mean_rel_diff": float(f"{(d.mean() / ref.abs().mean()).item():.3g}"),
    }


def interleaved(calls: dict[str, Any], bc: BenchConfig) -> dict[str, tuple[list, list]]:
    """Wall and CPU ms of each call, one pass of each per repeat, order rotated each repeat."""
    keys = list(calls)
    times: dict[str, tuple[list, list]] = {k: ([], []) for k in keys}
    with torch.inference_mode():
        for i in range(bc.warmup + bc.repeats):
            shift = i % len(keys)
            for key in keys[shift:] + keys[:shift]:
                c0, t0 = time.thread_time(), time.perf_counter()
                calls[key]()
                if i >= bc.warmup:
                    times[key][0].append((time.perf_counter() - t0) * 1e3)
                    times[key][1].append((time.thread_time() - c0) * 1e3)
    return times


def _batched_rows(
    model, fast: dict[str, Any], bc: BenchConfig, batch_sizes: tuple[int, ...]
) -> list[dict[str, Any]]:
    """Decoder-only rollouts of B windows in one call (candidate action sequences on one
    inferred graph, as in model-predictive control): CPU ms per call and per rollout."""
    rows = []
    for b in batch_sizes:
        g = torch.Generator().manual_seed(bc.seed + b)
        length = model.burn_in + bc.steps
        edges = torch.randint(0, model.cfg.edge_types, (1, bc.n_nodes, bc.n_nodes), generator=g)
        inp = ModelInput(
            positions=torch.randn(b, bc.n_nodes, length, model.cfg.n_dims, generator=g),
            actions=torch.randn(b, length, bc.n_actions, generator=g),
            edges=edges.expand(b, -1, -1).clone(),
        )
        calls: dict[str, Any] = {"model fp32": lambda inp=inp: model(inp, bc.steps, "true")}
        for p, f in fast.items():
            calls[f"for_inference {p}"] = lambda f=f, inp=inp: f(inp, bc.steps, "true")
        times = interleaved(calls, bc)
        ref_cpu = statistics.median(times["model fp32"][1])
        for key, (_, cpu) in times.items():
            cpu_ms = statistics.median(cpu)
            rows.append(
                {
                    "batch": b,
                    "variant": key,
                    "cpu_median_ms": round(cpu_ms, 4),
                    "cpu_ms_per_rollout": round(cpu_ms / b, 4),
                    "cpu_ratio_vs_fp32": round(ref_cpu / cpu_ms, 3),
                }
            )
    return rows


def run_inference(
    bc: BenchConfig,
    train_steps: int = 150,
    compile: bool = False,
    profile: bool = False,
    batch_sizes: tuple[int, ...] = (),
    extra_variants: Callable[[torch.nn.Module, list[str]], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """nri-rnn (default config) as the float32 model and through ``for_inference``.

    Per edge source (inferred end to end, given edges decoder-only) and variant (each
    precision; int8 with the int8 encoder too; the native rollout; and the calls that
    ``extra_variants(model, precisions)`` returns by label, each called as
    ``f(inp, steps, edge_source)``, e.g. another revision's snapshot): median wall / CPU ms,
    the CPU ratio against the float32 model timed in the same loop, the relative
    difference of the predictions and, end to end, the fraction of inferred edge types
    equal to the model's (random weights). Then the same for a briefly trained model on
    synthetic finger-chain windows (batch of 16), with each variant's RMSE to the true
    frames. ``profile``: :func:`profile_rollout` of the decoder-only float32 model and of
    every precision, and of the fastest end-to-end variant; ``compile``: ``torch.compile``;
    ``batch_sizes``: decoder-only batches of that many windows (:func:`_batched_rows`).
    """
    precisions = [p for p in PRECISIONS if p != "bf16" or bf16_supported()]
    cfg = ModelConfig(name="nri-rnn", n_nodes=bc.n_nodes, n_actions=bc.n_actions)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    try:
        model = random_model(cfg, bc.seed).eval()
        fast = _fast_variants(model, precisions)
        variants = {f"for_inference {p}": f for p, f in fast.items()}
        if extra_variants is not None:
            variants |= extra_variants(model, precisions)
        for label, source in (("nri-rnn", "inferred"), ("nri-rnn decoder-only", "true")):
            inp = bench_input(model, cfg, source, bc)
            calls: dict[str, Any] = {
                "model fp32": lambda inp=inp, source=source: model(inp, bc.steps, source)
            }
            for key, f in variants.items():
                calls[key] = lambda f=f, inp=inp, source=source: f(inp, bc.steps, source)
            with torch.inference_mode():
                ref_out = model(inp, bc.steps, edge_source=source)
                outs = {k: call() for k, call in calls.items()}
            ref = ref_out.predictions
            times = interleaved(calls, bc)
            ref_cpu = statistics.median(times["model fp32"][1])
            for key, (wall, cpu) in times.items():
                cpu_ms = statistics.median(cpu)
                rows.append(
                    {
                        "model": label,
                        "variant": key,
                        "edge_source": source,
                        "median_ms": round(statistics.median(wall), 4),
                        "cpu_median_ms": round(cpu_ms, 4),
                        "cpu_min_ms": round(min(cpu), 4),
                        "cpu_ratio_vs_fp32": round(ref_cpu / cpu_ms, 3),
                        **_diffs(outs[key].predictions, ref),
                        **_edge_agreement(outs[key], ref_out, source),
                    }
                )
        trained: dict[str, Any] = {"train_steps": train_steps}
        if train_steps > 0:
            tmodel, losses = _trained_nri_rnn(cfg, bc, train_steps)
            length = cfg.encoder_frames + tmodel.burn_in + bc.steps
            pos, actions, edges = synthetic_hand_windows(
                16, bc.n_nodes, bc.n_actions, length, bc.seed + 7
            )
            inp = _windows_input(tmodel, pos, actions, edges, bc.steps)
            target = inp.positions[:, :, tmodel.burn_in :]
            trained["train_mse_first_last"] = [losses[0], losses[-1]]
            tfast = _fast_variants(tmodel, precisions)
            for source in ("inferred", "true"):
                with torch.inference_mode():
                    out = tmodel(inp, bc.steps, edge_source=source)
                ref = out.predictions
                res: dict[str, Any] = {
                    "model fp32": {"rmse_to_target": _rmse(ref, target)},
                }
                for p, f in tfast.items():
                    fout = f(inp, bc.steps, source)
                    res[f"for_inference {p}"] = {
                        **_diffs(fout.predictions, ref),
                        **_edge_agreement(fout, out, source),
                        "rmse_to_target": _rmse(fout.predictions, target),
                    }
                trained[source] = res
        report: dict[str, Any] = {"results": rows, "trained": trained}
        if profile:
            inp = bench_input(model, cfg, "true", bc)
            reps = min(bc.repeats, 20)
            report["profile_decoder_only"] = {
                "model fp32": profile_rollout(lambda: model(inp, bc.steps, "true"), reps),
                **{
                    f"for_inference {p}": profile_rollout(
                        lambda f=f: f(inp, bc.steps, "true"), reps
                    )
                    for p, f in fast.items()
                    if p in precisions
                },
            }
            report["products_floor"] = [products_floor(model, p, bc) for p in precisions]
            inp = bench_input(model, cfg, "inferred", bc)
            report["profile_end_to_end"] = {
                f"for_inference {key}": profile_rollout(
                    lambda f=fast[key]: f(inp, bc.steps, "inferred"), reps, top=25
                )
                for key in (FASTEST, NATIVE)
            }
        if batch_sizes:
            chosen = {p: f for p, f in fast.items() if p in (*precisions, NATIVE)}
            report["batched_decoder_only"] = _batched_rows(model, chosen, bc, batch_sizes)
        if compile:
            report["compile"] = _compile_rows(model, cfg, bc, precisions)
    finally:
        torch.set_num_threads(threads_before)
    return report


class _ProductsOnly(torch.nn.Module):
    """The products of a :class:`RolloutDecoder` loop alone, in its order and shapes:
    ``forward(h [BN, H], a [M, H], starts, total, bi)`` -> every product's output."""

    def __init__(self, decoder: torch.nn.Module) -> None:
        super().__init__()
        self.fused, self.head, self.gates, self.fc2 = (
            decoder.fused,
            decoder.head,
            decoder.gates,
            decoder.fc2,
        )
        self.second = decoder.second

    def forward(
        self, h: torch.Tensor, a: torch.Tensor, starts: list[int], total: int, bi: int
    ) -> list[torch.Tensor]:
        out: list[torch.Tensor] = []
        for s in range(total):
            if s > 0:
                for k, layer in enumerate(self.second):
                    if starts[k + 1] > starts[k]:
                        out.append(layer(a[starts[k] : starts[k + 1]]))
            out.append(self.gates(h))
            out.append(self.fused(h) if s + 1 < total else self.head(h))
            if s >= bi - 1:
                out.append(self.fc2(h))
        return out


def products_floor(model, precision: str, bc: BenchConfig) -> dict[str, Any]:
    """CPU ms of a decoder-only ``for_inference(precision)`` rollout (hand graph) against
    its products alone (same layers, shapes and order, no other op), interleaved."""
    from smgraph.graph import edges_to_labels, fully_connected

    fast = model.for_inference(precision)
    products = _ProductsOnly(fast.decoder)
    inp = bench_input(model, model.cfg, "true", bc)
    n, h = bc.n_nodes, model.cfg.decoder_hidden
    labels = edges_to_labels(inp.edges, *fully_connected(n)).reshape(-1)
    counts = torch.bincount(labels, minlength=model.cfg.edge_types).tolist()
    counts = counts[model.decoder.messages.first_type :]
    starts = [0]
    for c in counts:
        starts.append(starts[-1] + c)
    g = torch.Generator().manual_seed(bc.seed)
    hid = torch.rand(n, h, generator=g) * 2 - 1
    a = torch.rand(starts[-1], h, generator=g) * 2 - 1
    total = model.burn_in - 1 + bc.steps
    calls = {
        "decoder_only": lambda: fast(inp, bc.steps, "true"),
        "products_only": lambda: products(hid, a, starts, total, model.burn_in),
    }
    with torch.inference_mode():
        n_products = len(calls["products_only"]())
    times = interleaved(calls, bc)
    return {
        "precision": precision,
        "products_per_rollout": n_products,
        **{f"{k}_cpu_median_ms": round(statistics.median(v[1]), 4) for k, v in times.items()},
    }


# the end-to-end variants of NRIModel.for_inference profiled with --profile
FASTEST = "int8 encoder int8"
NATIVE = "native"


def _fast_variants(model, precisions: list[str]) -> dict[str, Any]:
    """``for_inference`` of ``model`` per precision (float32 encoder), the all-int8 one, and
    the native rollout (int8, float32 encoder; with the int8 encoder too)."""
    fast: dict[str, Any] = {p: model.for_inference(p) for p in precisions}
    fast[FASTEST] = model.for_inference("int8", encoder_precision="int8")
    fast[NATIVE] = model.for_inference("int8", backend="native")
    fast[f"{NATIVE} encoder int8"] = model.for_inference(
        "int8", encoder_precision="int8", backend="native"
    )
    return fast


def _edge_agreement(out, ref, source: str) -> dict[str, float]:
    """Fraction of edges whose inferred type (logits argmax) equals the reference's;
    empty unless the edges were inferred."""
    if source != "inferred" or out.edge_logits is None or ref.edge_logits is None:
        return {}
    same = out.edge_logits.argmax(-1) == ref.edge_logits.argmax(-1)
    return {"edge_agreement": round(float(same.float().mean()), 4)}


def profile_rollout(call, repeats: int = 20, top: int = 15) -> dict[str, Any]:
    """torch.profiler of ``repeats`` calls: the ``top`` ops by self CPU time, per call.

    Returns {"self_cpu_ms_per_call": total, "ops": [{"op", "calls", "self_cpu_ms"}]} with
    calls and milliseconds per call of ``call`` (profiling adds its own per-op overhead).
    """
    from torch.profiler import ProfilerActivity, profile

    with torch.inference_mode():
        call()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(repeats):
                call()
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) / 1e3 / repeats
    ops = [
        {
            "op": e.key,
            "calls": round(e.count / repeats, 1),
            "self_cpu_ms": round(e.self_cpu_time_total / 1e3 / repeats, 4),
        }
        for e in events[:top]
    ]
    return {"self_cpu_ms_per_call": round(total, 4), "ops": ops}


def _rmse(pred: torch.Tensor, target: torch.Tensor) -> float:
    return float(f"{((pred - target) ** 2).mean().sqrt().item():.4g}")


def _compiled_option(model, precision: str):
    """``for_inference(precision)`` with its GRU loop and its encoder through ``torch.compile``
    (inductor, static shapes: a new graph for every count of edges per type)."""
    fast = model.for_inference(precision)
    fast.decoder.loop = torch.compile(fast.decoder.loop, dynamic=False)
    fast.encoder = torch.compile(fast.encoder, dynamic=False)
    return fast


def _compile_rows(
    model, cfg: ModelConfig, bc: BenchConfig, precisions: list[str]
) -> list[dict[str, Any]]:
    """``torch.compile`` (inductor, static shapes) against eager, interleaved per pair: the
    float32 model, and the GRU loop and encoder of ``for_inference`` in each precision
    but bf16 (inductor needs its prepacked oneDNN weights as graph constants).
    ``compile_s``: the first call of the compiled one (the compile) and one eager call."""
    pairs: list[tuple[str, Any, Any]] = [("torch.compile(model)", model, None)]
    for p in precisions:
        if p != "bf16":
            pairs.append((f"torch.compile(for_inference {p})", model.for_inference(p), p))
    rows = []
    for variant, eager, precision in pairs:
        for label, source in (("nri-rnn", "inferred"), ("nri-rnn decoder-only", "true")):
            inp = bench_input(model, cfg, source, bc)
            if precision is None:
                compiled = torch.compile(model, dynamic=False)
            else:
                compiled = _compiled_option(model, precision)
            t0 = time.perf_counter()
            with torch.inference_mode():
                pred = compiled(inp, bc.steps, edge_source=source).predictions
                ref = eager(inp, bc.steps, edge_source=source).predictions
            compile_s = time.perf_counter() - t0
            times = interleaved(
                {
                    "eager": lambda e=eager, inp=inp, source=source: e(inp, bc.steps, source),
                    "compiled": lambda c=compiled, inp=inp, source=source: c(inp, bc.steps, source),
                },
                bc,
            )
            eager_cpu = statistics.median(times["eager"][1])
            cpu = statistics.median(times["compiled"][1])
            rows.append(
                {
                    "model": label,
                    "variant": variant,
                    "compile_s": round(compile_s, 1),
                    "eager_cpu_median_ms": round(eager_cpu, 4),
                    "compiled_cpu_median_ms": round(cpu, 4),
                    "compiled_median_ms": round(statistics.median(times["compiled"][0]), 4),
                    "cpu_ratio_vs_eager": round(eager_cpu / cpu, 3),
                    **_diffs(pred, ref),
                }
            )
    return rows


def machine() -> dict[str, Any]:
    """The processor, platform, Python and torch versions, the CPU capability torch and the
    native int8 rollout use, logical CPUs and the load average: a report's ``machine``."""
    return {
        "processor": cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "native_int8_path": _native.int8_path(),
        "logical_cpus": os.cpu_count(),
        "load_average_1_5_15": _loadavg(),
    }


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _table(report: dict[str, Any]) -> str:
    head = f"{'model':48s} {'median ms':>10s} {'cpu ms':>8s} {'paper ms':>9s} {'paper/ours':>10s}"
    lines = [head]
    for r in report["results"]:
        paper = "" if r["paper_ms"] is None else f"{r['paper_ms']:g}"
        ratio = "" if r["paper_over_ours"] is None else f"{r['paper_over_ours']:g}x"
        lines.append(
            f"{r['model']:48s} {r['median_ms']:10.3f} {r['cpu_median_ms']:8.3f} "
            f"{paper:>9s} {ratio:>10s}"
        )
    return "\n".join(lines)


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """The window and timing options of :class:`BenchConfig` (``--repeats``, ``--warmup``,
    ``--steps``, ``--nodes``, ``--seed``) and ``--json``; :func:`bench_config` reads them."""
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    parser.add_argument("--repeats", type=int, default=BenchConfig.repeats)
    parser.add_argument("--warmup", type=int, default=BenchConfig.warmup)
    parser.add_argument("--steps", type=int, default=BenchConfig.steps)
    parser.add_argument("--nodes", type=int, default=BenchConfig.n_nodes)
    parser.add_argument("--seed", type=int, default=BenchConfig.seed)
    parser.add_argument(
        "--trained-steps",
        type=int,
        default=150,
        help="with --inference: Adam steps of the model whose accuracy is checked (0: none)",
    )


def bench_config(parser: argparse.ArgumentParser, args: argparse.Namespace) -> BenchConfig:
    """The :class:`BenchConfig` of parsed :func:`add_bench_arguments` options; a bad value
    is the parser's error."""
    if args.trained_steps < 0:
        parser.error(f"--trained-steps must be >= 0, got {args.trained_steps}")
    try:
        return BenchConfig(
            n_nodes=args.nodes,
            steps=args.steps,
            repeats=args.repeats,
            warmup=args.warmup,
            seed=args.seed,
        )
    except ValueError as exc:
        parser.error(str(exc))


def write_report(report: dict[str, Any], path: Path | None) -> None:
    """``report`` as indented JSON at ``path`` (its folder made); nothing when ``None``."""
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n")


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m smgraph.bench --help``)."""
    parser = argparse.ArgumentParser(
        prog="python -m smgraph.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(parser)
    parser.add_argument(
        "--inference",
        action="store_true",
        help="also time nri-rnn through NRIModel.for_inference (fp32, bf16, int8)",
    )
    parser.add_argument(
        "--compile", action="store_true", help="with --inference: also time torch.compile"
    )
    parser.add_argument(
        "--profile", action="store_true", help="with --inference: torch.profiler top ops"
    )
    parser.add_argument(
        "--batch-sizes",
        type=str,
        default="",
        help="with --inference: comma-separated window counts per decoder-only call, e.g. 1,4,16",
    )
    return parser


def run_command(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """``python -m smgraph.bench`` with ``argv``: times, writes ``--json``, prints the
    tables and returns the report."""
    parser = build_parser()
    args = parser.parse_args(argv)
    bc = bench_config(parser, args)
    try:
        batch_sizes = tuple(int(v) for v in args.batch_sizes.split(",") if v.strip())
    except ValueError:
        parser.error(f"--batch-sizes must be comma-separated ints, got {args.batch_sizes!r}")
    if any(v < 1 for v in batch_sizes):
        parser.error(f"--batch-sizes must be >= 1, got {args.batch_sizes!r}")
    report = run_bench(bc)
    if args.inference:
        write_report(report, args.json)  # the plain table first: the rest takes minutes
        report["inference"] = run_inference(
            bc,
            args.trained_steps,
            compile=args.compile,
            profile=args.profile,
            batch_sizes=batch_sizes,
        )
    write_report(report, args.json)
    print(_table(report))
    if "inference" in report:
        print_inference(report["inference"])
    return report


def print_inference(inference: dict[str, Any]) -> None:
    """The lines of a :func:`run_inference` report, one a row."""
    for r in inference["results"]:
        print(
            f"{r['model'] + ' ' + r['variant']:48s} {r['median_ms']:10.3f} "
            f"{r['cpu_median_ms']:8.3f}  x{r['cpu_ratio_vs_fp32']:.2f} vs fp32 "
            f"(max rel diff {r['max_rel_diff']:.1e}, mean {r['mean_rel_diff']:.1e}"
            + (f", edges {r['edge_agreement']:.3f})" if "edge_agreement" in r else ")")
        )
    for source in ("inferred", "true"):
        for key, r in inference["trained"].get(source, {}).items():
            diff = f", max rel diff {r['max_rel_diff']:.1e}" if "max_rel_diff" in r else ""
            if "edge_agreement" in r:
                diff += f", edges {r['edge_agreement']:.3f}"
            print(f"trained {source:8s} {key:24s} rmse {r['rmse_to_target']:.4g}{diff}")
    for r in inference.get("products_floor", []):
        print(
            f"decoder-only for_inference {r['precision']}: "
            f"{r['decoder_only_cpu_median_ms']:.3f} cpu ms, "
            f"its {r['products_per_rollout']} products alone "
            f"{r['products_only_cpu_median_ms']:.3f}"
        )
    for r in inference.get("batched_decoder_only", []):
        print(
            f"decoder-only B={r['batch']:<3d} {r['variant']:24s} "
            f"{r['cpu_median_ms']:9.3f} cpu ms = {r['cpu_ms_per_rollout']:7.3f} per rollout, "
            f"x{r['cpu_ratio_vs_fp32']:.2f}"
        )
    for r in inference.get("compile", []):
        print(
            f"{r['model'] + ' ' + r['variant']:48s} compiled "
            f"{r['compiled_cpu_median_ms']:8.3f} cpu ms, "
            f"eager {r['eager_cpu_median_ms']:8.3f} (compile {r['compile_s']} s)"
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point: exit code 0 (a bad option exits 2 through argparse)."""
    run_command(argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
