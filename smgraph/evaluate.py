"""Evaluate a trained run on one split: ``python -m smgraph.evaluate RUN --split test_base``.

Deterministic: one window per sample whose first predicted frame is the run's
``eval_t0`` (55) for every model, so every model is scored on the same target frames
(the burn-in frames before t0 differ: 5 for most models, 50 for the LSTM). Edges are
inferred by the encoder (hard, eval mode); supervised models do not see the true edges
(``edge_source="true"`` is an oracle option).

Metrics (ours: per-coordinate min-max units of the training data, see
:mod:`smgraph.data`): ``mse[k-1]`` = MSE_k, the mean squared error over the first k
predicted steps, nodes and coordinates; ``msen[k-1]`` = MSEn_k, MSE_k divided by the
motion of the points over those steps; ``mse_per_step``; ``mse_mm2_per_step`` (the
same in millimetres squared); edge accuracy and F1 over the directed pairs,
maximised over relabellings of the edge types for unsupervised models, ``None`` for
models without edges.

``result["paper"]`` scores the same model as the authors' test loop does
(:mod:`smgraph.paper_scoring`): supervised NRI decoding along the true edges (SMG
overwrites the logits with the truth), MSE in SMG's one-scalar min-max units, the
paper's MSEn (the length-normalised list, summed), SMG's distance- and
displacement-normalised lists, and edge accuracy / F1 per hand without relabelling.

Node slots (``pad_nodes``, the authors' 12): a split with fewer nodes is padded
(:func:`smgraph.data.pad_node_slots`) for the paper-scored pass, and for a
fixed-size model's own pass too; our metrics cover the real nodes only, the paper's
every slot, as SMG's loop did.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smgraph.checkpoint import load_checkpoint
from smgraph.config import FIXED_NODE_MODELS, TrainConfig, differing_fields
from smgraph.data import (
    Normaliser,
    batch_to_input,
    context_window,
    eval_start,
    make_loader,
    pad_node_slots,
    prepare_split,
    read_raw,
    resolve_device,
    scoring_normalisers,
    store_path,
    subset_raw,
)
from smgraph.models.base import ModelConfig
from smgraph.train import (
    BEST_FILE,
    CONFIG_FILE,
    RESUMABLE_FIELDS,
    SCORING_FILE,
    build,
    check_nodes,
)
from softsim.device import add_device_argument


def load_run(
    run_dir: str | Path, checkpoint: str = BEST_FILE, device: str = "cpu"
) -> tuple[TrainConfig, ModelConfig, Normaliser, torch.nn.Module, dict[str, Any]]:
    """The config, model config, normaliser and model (eval mode) of a run directory.

    Errors: a missing run directory, config or checkpoint (``FileNotFoundError``); a
    config.json that does not match the checkpoint (``ValueError`` naming the fields).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"no run directory {run_dir}")
    cfg_path = run_dir / CONFIG_FILE
    if not cfg_path.is_file():
        raise FileNotFoundError(f"no {CONFIG_FILE} in {run_dir} (not a training run?)")
    cfg = TrainConfig.from_json(cfg_path)
    dev = resolve_device(device)
    state = load_checkpoint(run_dir / checkpoint, map_location=dev)
    saved = state["train_config"]
    now = cfg.to_dict()
    diff = differing_fields(saved, now, RESUMABLE_FIELDS)
    if diff:
        detail = ", ".join(
            f"{k}: checkpoint {saved.get(k)!r} vs config {now.get(k)!r}" for k in diff
        )
        raise ValueError(f"{cfg_path} does not match {run_dir / checkpoint}: {detail}")
    model_cfg = ModelConfig.from_dict(state["model_config"])
    if model_cfg.name != cfg.model:
        raise ValueError(
            f"{run_dir / checkpoint} holds model {model_cfg.name!r}, config says {cfg.model!r}"
        )
    model = build(model_cfg).to(dev)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        raise ValueError(
            f"the weights in {run_dir / checkpoint} do not fit model {model_cfg.name!r}: {exc}"
        ) from exc
    model.eval()
    return cfg, model_cfg, Normaliser.from_dict(state["normaliser"]), model, state


@torch.no_grad()
def predict(
    cfg: TrainConfig,
    model: torch.nn.Module,
    loader: Any,
    steps: int,
    device: torch.device,
    edge_source: str = "inferred",
) -> dict[str, np.ndarray | None]:
    """Run the model over every window of ``loader``; arrays gathered in sample order.

    Returns history [S, N, burn_in, D], truth / prediction [S, N, steps, D],
    edge_pred / edge_true [S, E] (or None), sample [S].
    """
    from smgraph.losses import edge_targets

    burn = model.burn_in
    out_lists: dict[str, list[np.ndarray]] = {
        k: [] for k in ("history", "truth", "prediction", "edge_pred", "edge_true", "sample")
    }
    for batch in loader.epoch(0):
        inp = batch_to_input(batch, cfg.edge_types, device)
        out = model(inp, steps, edge_source=edge_source)
        out_lists["history"].append(inp.positions[:, :, :burn].cpu().numpy())
        out_lists["truth"].append(inp.positions[:, :, burn : burn + steps].cpu().numpy())
        out_lists["prediction"].append(out.predictions.cpu().numpy())
        out_lists["sample"].append(np.asarray(batch.sample))
        if out.edge_prob is not None:
            out_lists["edge_pred"].append(out.edge_prob.argmax(-1).cpu().numpy())
            if inp.edges is not None:
                out_lists["edge_true"].append(edge_targets(inp).cpu().numpy())
    result: dict[str, np.ndarray | None] = {
        k: (np.concatenate(v) if v else None) for k, v in out_lists.items()
    }
    order = np.argsort(result["sample"], kind="stable")
    return {k: (None if v is None else v[order]) for k, v in result.items()}


def paper_edge_source(cfg: TrainConfig, edge_source: str = "inferred") -> str:
    """The edges of the paper-scored pass: the true ones for supervised NRI (SMG's
    ``args.supervised`` overwrites the logits with 0/10 in training, validation and
    test), else ``edge_source``."""
    if cfg.is_nri and cfg.edges == "supervised":
        return "true"
    return edge_source


def scoring_for(run_dir: Path, cfg: TrainConfig) -> dict[str, Normaliser]:
    """The run's :data:`smgraph.data.SCORING_MODES` normalisers: ``RUN/scoring.json``,
    else fitted on ``cfg.data``'s training store (its ``train_subset``)."""
    path = Path(run_dir) / SCORING_FILE
    if path.is_file():
        return {k: Normaliser.from_dict(v) for k, v in json.loads(path.read_text()).items()}
    raw = subset_raw(read_raw(cfg.data, "train"), cfg.train_subset)
    return scoring_normalisers(raw["positions"], raw["actions"])


def _units(model_norm: Normaliser, target: Normaliser, x: Any) -> np.ndarray:
    """Positions [..., D] from the model's normalised units into ``target``'s."""
    x = x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if model_norm.mode == target.mode and np.array_equal(model_norm.pos_scale, target.pos_scale):
        return np.asarray(x, dtype=np.float32)
    return target.positions(model_norm.unnormalise_positions(x))


def _real_pairs(slots: int, n_real: int) -> np.ndarray:
    """Indices of the pairs of ``graph.fully_connected(slots)`` between real nodes."""
    from smgraph.graph import fully_connected

    s, r = fully_connected(slots)
    return ((s < n_real) & (r < n_real)).numpy()


def _predict_split(
    cfg: TrainConfig,
    model: torch.nn.Module,
    split_data: Any,
    steps: int,
    device: torch.device,
    edge_source: str,
    batch_size: int,
) -> dict[str, np.ndarray | None]:
    """:func:`predict` over the one evaluation window of every hand of ``split_data``."""
    frames = split_data.n_frames
    start = eval_start(frames, model.burn_in, steps, cfg.eval_t0)
    loader = make_loader(
        split_data,
        window=model.burn_in + steps,
        batch_size=batch_size,
        start_min=start,
        start_max=start,
        context=context_window(cfg, frames),
        shuffle=False,
        with_edges=split_data.edges is not None,
    )
    return predict(cfg, model, loader, steps, device, edge_source)


def paper_scores(
    cfg: TrainConfig,
    normaliser: Normaliser,
    scalar: Normaliser,
    arrays: dict[str, np.ndarray | None],
    edge_source: str,
    slots: int,
) -> dict[str, Any]:
    """The paper-scored metrics of one pass (see the module docstring); arrays from
    :func:`predict`, in the model's units."""
    from smgraph import paper_scoring as S

    pred = _units(normaliser, scalar, arrays["prediction"])
    truth = _units(normaliser, scalar, arrays["truth"])
    history = _units(normaliser, scalar, arrays["history"])
    offset = min(5, history.shape[2])
    acc = f1 = None
    if arrays["edge_pred"] is not None and arrays["edge_true"] is not None:
        acc, f1 = S.edge_scores(arrays["edge_pred"], arrays["edge_true"])
    per_step = S.mse_per_step(pred, truth)
    return {
        "units": "scalar min-max of the training positions to [-1, 1] (SMG)",
        "edge_source": edge_source,
        "node_slots": slots,
        "mse": np.cumsum(per_step) / np.arange(1, per_step.size + 1),
        "mse_per_step": per_step,
        "msen": S.msen_length(pred, truth),
        "msen_distance": S.msen_distance(pred, truth, history, offset),
        "msen_displacement": S.msen_displacement(pred, truth, history, offset),
        "edge_accuracy": acc,
        "edge_f1": f1,
        "edge_relabel": False if acc is not None else None,
    }


def evaluate(
    run_dir: str | Path,
    data: str | Path = "data",
    split: str = "test_base",
    steps: int = 10,
    plots: bool = False,
    json_path: str | Path | None = None,
    *,
    checkpoint: str = BEST_FILE,
    device: str = "auto",
    edge_source: str = "inferred",
    batch_size: int = 64,
    plots_dir: str | Path | None = None,
    pad_nodes: int | None = None,
    paper: bool = True,
) -> dict[str, Any]:
    """Score a run's model on ``data/<split>.zarr``; see the module docstring.

    Returns ``{"model", "split", "steps", "t0", "mse", "msen", "mse_per_step",
    "mse_mm2_per_step", "edge_accuracy", "edge_f1", "n_samples", "n_nodes",
    "node_slots", "padded_actions", "edge_source", "checkpoint_epoch", "plots",
    "paper"}`` (``"paper"``: :func:`paper_scores`, left out with ``paper=False``);
    written to ``json_path`` when given; ``plots=True`` writes PNGs to ``plots_dir``
    (default ``RUN/plots/<split>``). ``pad_nodes``: see the module docstring.
    """
    from smgraph.metrics import edge_accuracy, edge_f1, mse_k, msen_k

    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if edge_source not in ("inferred", "true"):
        raise ValueError(f"edge_source must be 'inferred' or 'true', got {edge_source!r}")
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    run_dir = Path(run_dir)
    dev = resolve_device(device)
    cfg, model_cfg, normaliser, model, state = load_run(run_dir, checkpoint, str(dev))

    raw = read_raw(data, split)
    n_real = int(raw["positions"].shape[2])
    padded_raw = raw
    if pad_nodes is not None and n_real < pad_nodes:
        padded_raw, _ = pad_node_slots(raw, pad_nodes)
    fixed = model_cfg.name in FIXED_NODE_MODELS
    own_raw = padded_raw if fixed else raw  # a graph model's own pass takes the real nodes
    split_data = prepare_split(split, own_raw, normaliser, n_actions=model_cfg.n_actions)
    check_nodes(model_cfg, split_data.n_nodes, f"split {split!r}")
    frames = split_data.n_frames
    t0 = cfg.eval_t0
    burn = model.burn_in
    eval_start(frames, burn, steps, t0)  # checks steps <= frames - t0
    with_edges = split_data.edges is not None
    if edge_source == "true" and not with_edges:
        raise ValueError(f"edge_source='true' but split {split!r} has no edges")
    arrays = _predict_split(cfg, model, split_data, steps, dev, edge_source, batch_size)
    real = slice(0, n_real)
    pred = torch.from_numpy(arrays["prediction"][:, real])
    truth = torch.from_numpy(arrays["truth"][:, real])
    history = arrays["history"][:, real]
    scales = scoring_for(run_dir, cfg)
    if normaliser.mode != "minmax":  # ours: per-coordinate min-max units of the training data
        pred, truth = (
            torch.from_numpy(_units(normaliser, scales["minmax"], x)) for x in (pred, truth)
        )
        history = _units(normaliser, scales["minmax"], history)
    last_observed = torch.from_numpy(np.ascontiguousarray(history[:, :, -1]))
    per_step = torch.mean((pred - truth) ** 2, dim=(0, 1, 3))
    pred_mm = normaliser.unnormalise_positions(arrays["prediction"][:, real])
    truth_mm = normaliser.unnormalise_positions(arrays["truth"][:, real])
    per_step_mm = np.mean((pred_mm - truth_mm) ** 2, axis=(0, 1, 3))
    acc = f1 = None
    relabel = cfg.edges == "unsupervised"
    if arrays["edge_pred"] is not None and arrays["edge_true"] is not None:
        keep = _real_pairs(split_data.n_nodes, n_real)
        ep = torch.from_numpy(arrays["edge_pred"][:, keep])
        et = torch.from_numpy(arrays["edge_true"][:, keep])
        acc = float(edge_accuracy(ep, et, cfg.edge_types, relabel=relabel))
        f1 = float(edge_f1(ep, et, cfg.edge_types, relabel=relabel))
    result: dict[str, Any] = {
        "model": cfg.model,
        "edges": cfg.edges if cfg.is_nri else None,
        "split": split,
        "steps": steps,
        "t0": t0,
        "burn_in": burn,
        "mse": [float(mse_k(pred, truth, k)) for k in range(1, steps + 1)],
        "msen": [float(msen_k(pred, truth, last_observed, k)) for k in range(1, steps + 1)],
        "mse_per_step": per_step.tolist(),
        "mse_mm2_per_step": per_step_mm.tolist(),
        "edge_accuracy": acc,
        "edge_f1": f1,
        "edge_relabel": relabel if acc is not None else None,
        "n_samples": int(pred.shape[0]),
        "n_nodes": n_real,
        "node_slots": split_data.n_nodes,
        "padded_actions": split_data.padded_actions,
        "edge_source": edge_source,
        "checkpoint": str(run_dir / checkpoint),
        "checkpoint_epoch": int(state["epoch"]),
        "plots": [],
    }
    if paper:
        source = paper_edge_source(cfg, edge_source)
        if (padded_raw is own_raw) and source == edge_source:
            paper_arrays, paper_split = arrays, split_data
        else:
            paper_split = prepare_split(split, padded_raw, normaliser, model_cfg.n_actions)
            if source == "true" and paper_split.edges is None:
                raise ValueError(f"the paper scoring decodes split {split!r} along true edges")
            paper_arrays = _predict_split(cfg, model, paper_split, steps, dev, source, batch_size)
        result["paper"] = _plain(
            paper_scores(
                cfg, normaliser, scales["scalar"], paper_arrays, source, paper_split.n_nodes
            )
        )
    if plots:
        result["plots"] = [
            str(p)
            for p in _plots(
                arrays,
                result,
                cfg,
                normaliser,
                data,
                Path(plots_dir or run_dir / "plots" / split),
            )
        ]
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(_plain(result), indent=2) + "\n")
    return result


def _plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as lists and floats (JSON-ready)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [None if not np.isfinite(x) else float(x) for x in value.reshape(-1)]
    if isinstance(value, np.floating):
        return float(value)
    return value


def _plots(
    arrays: dict[str, np.ndarray | None],
    result: dict[str, Any],
    cfg: TrainConfig,
    normaliser: Normaliser,
    data: str | Path,
    out: Path,
) -> list[Path]:
    """The figures of sample 0 (trajectories, adjacency) and of the whole split (error
    per step), positions in mm and nodes named after the store's finger and phalanx."""
    from smgraph.graph import fully_connected, labels_to_edges
    from smgraph.plots import node_names, plot_adjacency, plot_error_per_step, plot_trajectories
    from softsim.store import open_store

    ds = open_store(store_path(data, result["split"]))
    finger, phalanx = np.asarray(ds.node_finger[0]), np.asarray(ds.node_phalanx[0])
    names = node_names(finger, phalanx)
    order = np.lexsort((phalanx, finger))  # by finger, then phalanx
    shuffled = not np.array_equal(order, np.arange(order.size))
    tips = [int(i) for i in order if phalanx[i] == phalanx.max()][:4]
    name = f"{result['model']}" + (f" ({result['edges']})" if result["edges"] else "")
    where = f"{result['split']}, sample 0"
    slots = [int(x) for x in np.asarray(ds.slots[0])]
    if all(x >= 0 for x in slots):  # -1: unknown (imported data)
        where += f" (fingers on slots {', '.join(map(str, slots))} of 12)"
    real = slice(0, result["n_nodes"])  # a fixed-size model's padded node slots follow
    history_mm, truth_mm, pred_mm = (
        np.asarray(normaliser.unnormalise_positions(arrays[k][:, real]))
        for k in ("history", "truth", "prediction")
    )
    paths = [
        plot_trajectories(
            history_mm[0],
            truth_mm[0],
            pred_mm[0],
            out / "trajectories.png",
            t0=result["t0"],
            nodes=tips,
            names=names,
            title=f"{name} on {where}:\nfingertip positions (mm, hand frame)",
            fps=ds.fps,
        )
    ]

    def distance(pred: np.ndarray) -> np.ndarray:  # [S]: mean over samples and nodes
        return np.linalg.norm(pred - truth_mm, axis=-1).mean(axis=(0, 1))

    curves = {name: distance(pred_mm)}
    if result["model"] != "last":  # the last observed frame repeated: standing still
        still = np.repeat(history_mm[:, :, -1:], truth_mm.shape[2], axis=2)
        curves["last position (standing still)"] = distance(still)
    paths.append(
        plot_error_per_step(
            curves,
            out / "error_per_step.png",
            relative={name: result["msen"]},
            title=f"{name} on {result['split']} ({result['n_samples']} hands)",
        )
    )
    if arrays["edge_pred"] is not None:
        n = result["node_slots"]
        s, r = fully_connected(n)

        def adj(labels: np.ndarray) -> np.ndarray:
            return labels_to_edges(torch.from_numpy(labels[:1]), s, r, n)[0].numpy()[real, real]

        true = adj(arrays["edge_true"]) if arrays["edge_true"] is not None else None
        note, labels = "", names
        if shuffled:  # drawn by finger; the stored index of each node in brackets
            note = "\nnodes sorted by finger, [i] = the node's index in the shuffled store"
            labels = [f"{label} [{i}]" for i, label in enumerate(names)]
        paths.append(
            plot_adjacency(
                adj(arrays["edge_pred"]),
                true,
                out / "adjacency.png",
                cfg.edge_types,
                names=labels,
                order=order,
                title=f"{name} on {where}:\ninferred vs true graph{note}",
            )
        )
    return paths


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog="python -m smgraph.evaluate", description="Evaluate a training run on a split."
    )
    p.add_argument("run", help="run directory (holds config.json and checkpoint.pt)")
    p.add_argument("--data", default="data", help="directory of split stores")
    p.add_argument("--split", default="test_base")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--json", dest="json_path", help="write the result here")
    p.add_argument("--plots", action="store_true", help="write PNG figures")
    p.add_argument("--plots-dir", help="where the figures go (default RUN/plots/SPLIT)")
    p.add_argument("--checkpoint", default=BEST_FILE, help="checkpoint file in the run")
    add_device_argument(p)
    p.add_argument("--edge-source", default="inferred", help="inferred | true (oracle)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument(
        "--pad-nodes",
        type=int,
        help="pad a split with fewer nodes to this many slots (the authors' 12): the paper "
        "scoring runs on the slots, a fixed-size model too",
    )
    p.add_argument("--no-paper", action="store_true", help="leave out the paper-scored pass")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m smgraph.evaluate``; prints the result as JSON."""
    args = build_parser().parse_args(argv)
    try:
        result = evaluate(
            args.run,
            data=args.data,
            split=args.split,
            steps=args.steps,
            plots=args.plots,
            json_path=args.json_path,
            checkpoint=args.checkpoint,
            device=args.device,
            edge_source=args.edge_source,
            batch_size=args.batch_size,
            plots_dir=args.plots_dir,
            pad_nodes=args.pad_nodes,
            paper=not args.no_paper,
        )
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
