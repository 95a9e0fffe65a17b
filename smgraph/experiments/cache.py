"""The run cache: one directory per run, ``OUT/runs/<variant key>/seed<k>/``.

A run with a ``done.json`` is not retrained and an evaluation with its
``eval_<split>_<steps>.json`` is not recomputed, while the configuration (but for
where and how fast it ran, :data:`FREE_FIELDS`) and the stores it read stay the same;
an interrupted run resumes from its ``last.pt``. A deadline (the time budget) stops
a run at its next epoch and starts nothing new: :class:`Pending`.

``done.json``: ``{variant, seed, train_seconds, epoch_seconds, train_steps,
epochs_run, stop, config, finished, diverged, has_checkpoint, data}`` (``config``:
the run's :meth:`smgraph.config.TrainConfig.to_dict`; ``data``:
:func:`~smgraph.experiments.datasets.store_identity` of the stores it read). An
evaluation file is the :func:`smgraph.evaluate.evaluate` result plus
``eval_seconds`` and ``data``.
"""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from smgraph.experiments.datasets import check_identity, store_identity
from smgraph.experiments.journal import log, machine, write_json
from smgraph.experiments.plan import PAPER_NODE_SLOTS, Variant
from smgraph.experiments.settings import QUICK, ExperimentConfig

__all__ = [
    "DONE_FILE",
    "FREE_FIELDS",
    "TRAINING_SPLITS",
    "Pending",
    "eval_path",
    "evaluate_run",
    "past",
    "run_dir",
    "train_config",
    "train_run",
]


def run_dir(settings: ExperimentConfig, variant: Variant, seed: int) -> Path:
    """Where the run of ``variant`` with ``seed`` lives."""
    return settings.out / "runs" / variant.key / f"seed{seed}"


DONE_FILE = "done.json"
#: TrainConfig fields allowed to differ between a cached run and a rerun (where and how
#: fast it ran, not what it computed).
FREE_FIELDS = ("device", "threads", "data", "out", "tf32")
#: The stores a training run reads (their identity is checked on a cache hit).
TRAINING_SPLITS = ("train", "valid")


class Pending(RuntimeError):
    """A run or evaluation that cannot happen in this invocation: the time budget is
    spent, or it needs a run that is not done yet."""


def past(deadline: float | None) -> bool:
    """Whether ``deadline`` (a ``time.time()`` value, ``None``: none) has passed."""
    return deadline is not None and time.time() >= deadline


def train_run(
    variant: Variant, seed: int, settings: ExperimentConfig, deadline: float | None = None
) -> dict[str, Any]:
    """Train one run unless it is already done (resuming an interrupted one).

    Returns the run's ``done.json``: ``{variant, seed, train_seconds, epoch_seconds,
    train_steps, epochs_run, config, diverged, has_checkpoint, data}``. A run whose loss
    became non-finite is recorded as diverged (its best epoch so far, if any, is still
    evaluated). Raises ``ValueError`` when the cached run was made with other settings,
    :class:`Pending` when ``deadline`` (a ``time.time()`` value) passes first (the run
    stays resumable) or a matched run's source is not done.
    """
    from smgraph.config import differing_fields
    from smgraph.train import BEST_FILE, LAST_FILE, TrainingDiverged, TrainingPaused, train

    rdir = run_dir(settings, variant, seed)
    done = rdir / DONE_FILE
    if (
        variant.source is not None
        and not (run_dir(settings, variant.source, seed) / DONE_FILE).is_file()
    ):
        if done.is_file():
            return json.loads(done.read_text())
        raise Pending(f"{variant.key} seed {seed} waits for {variant.source.key}")
    cfg = train_config(variant, seed, settings, rdir)
    identity = store_identity(settings.data, TRAINING_SPLITS)
    if done.is_file():
        info = json.loads(done.read_text())
        old, new = info["config"], cfg.to_dict()
        diff = differing_fields(old, new, FREE_FIELDS)
        if diff:
            raise ValueError(
                f"{rdir} holds a finished run with other settings ({', '.join(diff)}); "
                "use another --out or delete that run"
            )
        check_identity(rdir, info.get("data", {}), identity)
        return info
    if past(deadline):
        raise Pending(f"time budget spent before {variant.key} seed {seed}")
    resume = (rdir / LAST_FILE).is_file()
    metrics = rdir / "metrics.jsonl"
    before = _previous_seconds(metrics) if resume else 0.0
    log(f"{'resuming' if resume else 'training'} {variant.key} seed {seed}")
    tic = time.perf_counter()
    diverged = None
    try:
        train(cfg, resume=resume, progress=False, deadline=deadline)
    except TrainingDiverged as exc:  # keep the last good epoch, say so in the report
        diverged = str(exc)
        log(f"{variant.key} seed {seed} diverged: {diverged}")
    except TrainingPaused as exc:
        raise Pending(str(exc)) from None
    seconds = time.perf_counter() - tic
    rows = _metric_rows(metrics)
    info = {
        "variant": variant.to_dict(),
        "seed": seed,
        "train_seconds": before + seconds,
        "epoch_seconds": float(rows[-1].get("train_seconds_total", 0.0)) if rows else 0.0,
        "train_steps": int(rows[-1].get("steps", 0)) if rows else 0,
        "epochs_run": len(rows),
        "stop": rows[-1].get("stop") if rows else None,
        "config": cfg.to_dict(),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "diverged": diverged,
        "has_checkpoint": (rdir / BEST_FILE).is_file(),
        "data": identity,
    }
    write_json(done, info)
    return info


def _metric_rows(metrics: Path) -> list[dict[str, Any]]:
    if not metrics.is_file():
        return []
    return [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]


def _previous_seconds(metrics: Path) -> float:
    """Training seconds recorded in metrics.jsonl (for a resumed run: the whole run)."""
    return sum(float(r.get("seconds", 0.0)) for r in _metric_rows(metrics))


def eval_path(
    settings: ExperimentConfig, variant: Variant, seed: int, split: str, steps: int
) -> Path:
    """The cached evaluation file of one (run, split, steps)."""
    return run_dir(settings, variant, seed) / f"eval_{split}_{steps}.json"


def evaluate_run(
    variant: Variant,
    seed: int,
    split: str,
    steps: int,
    settings: ExperimentConfig,
    deadline: float | None = None,
) -> dict[str, Any]:
    """Evaluate one trained run on ``split`` for ``steps`` predicted frames (cached),
    ours and paper-scored (:func:`smgraph.evaluate.evaluate`, splits padded to
    :data:`PAPER_NODE_SLOTS` node slots).

    A model that still cannot take the split is recorded as ``{"unsupported": reason}``
    (the paper's "-"); a run whose checkpoint is gone (committed results carry none) as
    ``{"missing": reason}``. Raises :class:`Pending` when ``deadline`` has passed.
    """
    from smgraph.evaluate import evaluate
    from smgraph.train import BEST_FILE

    rdir = run_dir(settings, variant, seed)
    path = eval_path(settings, variant, seed, split, steps)
    identity = store_identity(settings.data, (split,))
    if path.is_file():
        cached = json.loads(path.read_text())
        check_identity(path, cached.get("data", {}), identity)
        return cached
    if not (rdir / BEST_FILE).is_file():
        return {"missing": f"no {BEST_FILE} in {rdir} to evaluate", "split": split, "steps": steps}
    if past(deadline):
        raise Pending(f"time budget spent before evaluating {variant.key} seed {seed} on {split}")
    tic = time.perf_counter()
    try:
        result = evaluate(
            rdir,
            data=str(settings.data),
            split=split,
            steps=steps,
            plots=False,
            json_path=None,
            device=settings.device_for(variant.model),
            pad_nodes=PAPER_NODE_SLOTS,
        )
    except ValueError as exc:
        if "nodes" not in str(exc):
            raise
        result = {"unsupported": str(exc), "split": split, "steps": steps}
    result = dict(result)
    result["eval_seconds"] = time.perf_counter() - tic
    result["data"] = identity
    write_json(path, result)
    return result


def train_config(variant: Variant, seed: int, settings: ExperimentConfig, out: Path) -> Any:
    """The :class:`smgraph.config.TrainConfig` of one run.

    A paper-protocol run starts from the model's paper budget
    (:func:`smgraph.config.paper_defaults`); the settings given (and quick mode's)
    override it. A matched dense run (``variant.match``) takes ``max_steps`` or
    ``max_seconds`` from its source run's ``done.json`` once that exists.
    """
    from smgraph.config import TrainConfig, paper_defaults

    kw: dict[str, Any] = {}
    if variant.protocol == "paper":
        kw.update(paper_defaults(variant.model))
    kw.update(
        {
            "data": str(settings.data),
            "out": str(out),
            "model": variant.model,
            "edge_types": variant.edge_types,
            "prediction_steps": variant.prediction_steps,
            "seed": int(seed),
            "device": settings.device_for(variant.model),
            "protocol": variant.protocol,
            "normalisation": variant.normalisation,
            "smg_burn_in": variant.smg_burn_in,
            "tf32": settings.tf32,
            "train_subset": settings.train_subset,
        }
    )
    if variant.edges is not None:
        kw["edges"] = variant.edges
        kw["skip_first"] = variant.skip_first
        kw["prior"] = None if variant.prior is None else list(variant.prior)
    quick = QUICK if settings.quick else {}
    for name in ("epochs", "max_train_batches", "batch_size", "patience"):
        value = getattr(settings, name)
        value = quick.get(name) if value is None else value
        if value is not None:
            kw[name] = value
    hidden = settings.hidden if settings.hidden is not None else quick.get("hidden")
    if hidden is not None:
        kw["encoder_hidden"] = hidden
        kw["decoder_hidden"] = hidden
        kw["extra"] = {**kw.get("extra", {}), "baseline_hidden": hidden}
    if variant.source is not None:
        # scored on the paper run's frames (its first predicted frame), so the two compare
        kw["eval_t0"] = paper_defaults(variant.model)["eval_t0"]
        source = run_dir(settings, variant.source, seed) / DONE_FILE
        if source.is_file():
            info = json.loads(source.read_text())
            if variant.match == "steps":
                kw["max_steps"] = max(1, int(info.get("train_steps") or 1))
            else:
                kw["max_seconds"] = max(1e-3, float(info.get("epoch_seconds") or 1e-3))
    return TrainConfig(**kw)
