"""The runner: the whole plan, trained and evaluated into the cache, then reported.

:func:`run_paper` generates missing stores, trains every run and its evaluations
(one process, or ``jobs`` processes in two waves: the runs matched to another run's
budget after their sources), keeps to the time budget, and writes ``REPORT.md``,
the figures and ``results.json`` from what the cache holds.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from smgraph import paper_numbers as P
from smgraph.experiments.cache import (
    DONE_FILE,
    Pending,
    eval_path,
    evaluate_run,
    past,
    run_dir,
    train_config,
    train_run,
)
from smgraph.experiments.datasets import dataset_sizes, ensure_datasets
from smgraph.experiments.journal import log, machine, write_json
from smgraph.experiments.plan import TableSpec, Variant, plan_evaluations, plan_variants
from smgraph.experiments.settings import ExperimentConfig, settings_plan
from smgraph.experiments.speed import BENCH_FILE, run_bench, speed_table
from smgraph.experiments.tables import EvalKey, build_curves, build_tables
from smgraph.report import write_report

__all__ = ["RESULTS_FILE", "run_paper", "run_parallel", "training_summary"]

RESULTS_FILE = "results.json"


def _past_invocations(out: Path) -> list[dict[str, Any]]:
    """The invocations recorded in ``out``'s previous ``results.json`` (a results
    directory filled over several calls, on several machines, keeps their history)."""
    path = out / RESULTS_FILE
    try:
        meta = json.loads(path.read_text())["meta"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    if "invocations" in meta:
        return list(meta["invocations"])
    keys = ("started", "machine", "device", "wall_seconds")
    return [{**{k: meta.get(k) for k in keys}, "trained_now": meta.get("n_trained_now")}]


def _trained_on(runs: Mapping[str, Any]) -> str:
    """Where the runs trained, counted from their records (device and machine)."""
    from collections import Counter

    where = Counter(
        f"{r['device']} ({r['machine']})" if r.get("machine") else str(r.get("device", "?"))
        for r in runs.values()
    )
    return ", ".join(f"{n} runs on {w}" for w, n in where.most_common()) or "-"


def training_summary(settings: ExperimentConfig) -> str:
    """The training settings of the plan's runs (from the NRI-rnn's and the authors'
    baselines' configs)."""
    cfg = train_config(
        Variant("nri-rnn", "supervised", protocol=settings.protocol), 0, settings, settings.out
    )
    text = (
        f"{cfg.protocol} protocol"
        + (
            " (one window a hand an epoch at SMG's frames, SMG's early-stopping rule)"
            if cfg.protocol == "paper"
            else " (every window of every hand an epoch)"
        )
        + f": NRI at most {cfg.epochs} epochs"
        + ("" if cfg.max_train_batches is None else f" of at most {cfg.max_train_batches} batches")
        + f", batch {cfg.batch_size}, Adam lr {cfg.lr:g} x{cfg.lr_gamma:g} every "
        f"{cfg.lr_decay_every} epochs, early stopping "
        + ("off" if cfg.patience is None else f"patience {cfg.patience}")
        + f", NRI hidden {cfg.encoder_hidden}/{cfg.decoder_hidden}"
    )
    if cfg.protocol == "paper":
        for m in ("linear-paper", "lstm-paper"):
            c = train_config(Variant(m, protocol="paper"), 0, settings, settings.out)
            text += f"; {m}: at most {c.epochs} epochs, early stopping " + (
                "off" if c.patience is None else f"patience {c.patience}"
            )
    if settings.train_subset is not None:
        text += f"; the first {settings.train_subset} training hands only"
    if settings.threads is not None:
        text += f", {settings.threads} torch thread(s)"
    if settings.tf32:
        text += ", TF32 products on CUDA"
    return text


def run_paper(settings: ExperimentConfig) -> dict[str, Any]:
    """Run (or resume) the whole plan and write ``REPORT.md``, figures and ``results.json``.

    With ``settings.time_budget`` no run or evaluation starts after that many seconds
    and a running one stops at its next epoch; what finished is reported and cached,
    and the same call continues from there. Returns the results dict that was written.
    """
    started = datetime.now(UTC)
    tic = time.perf_counter()
    deadline = None if settings.time_budget is None else time.time() + settings.time_budget
    settings.out.mkdir(parents=True, exist_ok=True)
    tables = settings_plan(settings)
    generated = ensure_datasets(settings)
    generation_seconds = time.perf_counter() - tic
    threads_before = None
    if settings.threads is not None:
        import torch

        threads_before = torch.get_num_threads()
        torch.set_num_threads(settings.threads)
    if settings.tf32:
        import torch

        torch.set_float32_matmul_precision("high")
    try:
        return _run_plan(settings, tables, started, tic, generated, generation_seconds, deadline)
    finally:
        if threads_before is not None:
            import torch

            torch.set_num_threads(threads_before)


def _train_and_evaluate(
    variant: Variant,
    seed: int,
    evaluations: list[tuple[str, int]],
    settings: ExperimentConfig,
    deadline: float | None,
) -> bool:
    """Worker of :func:`run_parallel`: one run and its evaluations, into the cache.
    Returns whether it trained (False: it was cached, or is pending)."""
    import torch

    torch.set_num_threads(settings.threads or 1)
    if settings.tf32:
        torch.set_float32_matmul_precision("high")
    was_done = (run_dir(settings, variant, seed) / DONE_FILE).is_file()
    try:
        info = train_run(variant, seed, settings, deadline)
        if info.get("has_checkpoint") is not False:
            for split, steps in evaluations:
                evaluate_run(variant, seed, split, steps, settings, deadline)
    except Pending as exc:
        log(f"pending: {exc}")
        return False
    return not was_done


def _incomplete(
    settings: ExperimentConfig, v: Variant, seed: int, evaluations: list[tuple[str, int]]
) -> bool:
    if not (run_dir(settings, v, seed) / DONE_FILE).is_file():
        return True
    return any(not eval_path(settings, v, seed, sp, k).is_file() for sp, k in evaluations)


def run_parallel(
    settings: ExperimentConfig,
    variants: Sequence[Variant],
    evaluations: Mapping[Variant, list[tuple[str, int]]],
    seeds: Sequence[int],
    deadline: float | None = None,
) -> int:
    """Train and evaluate every missing run in ``settings.jobs`` processes; returns how
    many were trained. A run matched to another run's budget starts once its source is
    done (or, if the source is not done when nothing else is left, last). The results
    land in the cache, which the caller then reads. Runs of ``settings.skip_models``
    are left out.

    The longest runs start first (the authors' LSTM, then the NRI-rnn, ...), so the
    last runs are not one long run alone."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    order = {m: i for i, m in enumerate(("lstm-paper", "nri-rnn", "nri-mlp", "lstm"))}
    items = sorted(
        (
            (v, s)
            for s in seeds
            for v in variants
            if v.model not in settings.skip_models and _incomplete(settings, v, s, evaluations[v])
        ),
        key=lambda vs: order.get(vs[0].model, len(order)),
    )
    if not items or past(deadline):
        return 0

    def source_done(v: Variant, s: int) -> bool:
        return v.source is None or (run_dir(settings, v.source, s) / DONE_FILE).is_file()

    trained = 0
    log(f"{len(items)} runs on {settings.jobs} processes")
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=settings.jobs, mp_context=ctx) as pool:
        running: dict[Any, tuple[Variant, int]] = {}
        while items or running:
            ready = [vs for vs in items if source_done(*vs)] or ([] if running else items)
            if past(deadline):
                ready = []
            for v, s in ready:
                items.remove((v, s))
                job = pool.submit(_train_and_evaluate, v, s, evaluations[v], settings, deadline)
                running[job] = (v, s)
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for f in finished:
                v, s = running.pop(f)
                try:
                    trained += f.result()
                except Exception as exc:  # reported by the sequential pass, which retries it
                    log(f"{v.key} seed {s} failed in a worker: {type(exc).__name__}: {exc}")
    return trained


def _run_plan(
    settings: ExperimentConfig,
    tables: tuple[TableSpec, ...],
    started: datetime,
    tic: float,
    generated: list[str],
    generation_seconds: float,
    deadline: float | None = None,
) -> dict[str, Any]:
    variants = plan_variants(tables)
    evaluations = plan_evaluations(tables)
    seeds = settings.seed_list
    warnings: list[str] = []
    if settings.quick:
        warnings.append(
            "quick mode: tiny data, tiny models and a few epochs. The numbers exercise every "
            "table; they are not a reproduction of the paper, and the reading below says how "
            "these particular numbers compare, nothing more."
        )

    trained_now = 0
    if settings.jobs > 1:
        trained_now = run_parallel(settings, variants, evaluations, seeds, deadline)

    evals: dict[EvalKey, dict[str, Any]] = {}
    runs: dict[str, Any] = {}
    pending: list[str] = []
    skipped: list[str] = []  # runs of settings.skip_models, left for a later call
    total = len(variants) * len(seeds)
    i = 0
    # matched runs last: their sources train first
    ordered = [v for v in variants if v.source is None] + [v for v in variants if v.source]
    progressed = trained_now > 0

    def limit() -> float | None:
        """The deadline, once this call has made progress: a call whose budget ran out
        before anything finished (workers slow to start) still finishes one run."""
        return deadline if progressed else None

    for seed in seeds:
        for v in ordered:
            i += 1
            was_done = (run_dir(settings, v, seed) / DONE_FILE).is_file()
            if not was_done and v.model in settings.skip_models:
                skipped.append(f"{v.key} seed {seed} (skipped: skip_models)")
                continue
            if not was_done and not past(limit()):
                log(f"run {i}/{total}")
            try:
                info = train_run(v, seed, settings, limit())
            except Pending as exc:
                pending.append(str(exc))
                continue
            except RuntimeError as exc:  # e.g. CUDA out of memory: the other runs go on
                warnings.append(f"{v.key} seed {seed} failed: {type(exc).__name__}: {exc}")
                pending.append(f"{v.key} seed {seed} (failed)")
                continue
            trained_now += not was_done
            progressed = progressed or not was_done
            record = {
                "variant": v.to_dict(),
                "seed": seed,
                "train_seconds": info.get("train_seconds"),
                "epoch_seconds": info.get("epoch_seconds"),
                "train_steps": info.get("train_steps"),
                "epochs_run": info.get("epochs_run"),
                "stop": info.get("stop"),
                "diverged": info.get("diverged"),
                "device": info.get("config", {}).get("device", "?"),
                "machine": info.get("machine"),
                "evaluations": {},
            }
            if info.get("diverged"):
                warnings.append(
                    f"{v.key} seed {seed} diverged after {info.get('epochs_run')} epochs"
                    + ("; its best epoch is evaluated" if info.get("has_checkpoint") else "")
                )
            runs[f"{v.key}/seed{seed}"] = record
            if info.get("has_checkpoint") is False:
                continue
            for split, steps in evaluations[v]:
                cached = eval_path(settings, v, seed, split, steps).is_file()
                try:
                    res = evaluate_run(v, seed, split, steps, settings, limit())
                except Pending as exc:
                    pending.append(str(exc))
                    continue
                progressed = progressed or not cached
                if "missing" in res:
                    warnings.append(f"{v.key} seed {seed}: {res['missing']}")
                    continue
                evals[(v.key, seed, split, steps)] = res
                record["evaluations"][f"{split}@{steps}"] = res

    bench = None
    # timed once everything else this call may do is done (skipped runs do not wait for
    # it), so a chunked plan times it last
    if (settings.out / BENCH_FILE).is_file() or (not pending and not past(deadline)):
        try:
            bench = run_bench(settings)
        except (subprocess.CalledProcessError, RuntimeError, OSError) as exc:
            warnings.append(f"the inference benchmark failed ({exc}); Table 6 has no numbers")
    elif settings.bench:
        pending.append("the inference benchmark (Table 6)")
    n_runs = total
    if pending or skipped:
        why = " and ".join(
            w for w, items in (("time budget", pending), ("--skip-models", skipped)) if items
        )
        warnings.insert(
            0,
            f"incomplete: {n_runs - len(runs)} of {n_runs} runs and "
            f"{sum(1 for p in pending if 'evaluating' in p)} evaluations of finished runs are "
            f"still to do ({why}); run the same command again to continue.",
        )
    pending = pending + skipped

    report_tables = build_tables(tables, evals, seeds, runs)
    report_tables.insert(5, speed_table(bench))
    compute = sum(
        (r.get("train_seconds") or 0.0)
        + sum(e.get("eval_seconds", 0.0) for e in r["evaluations"].values())
        for r in runs.values()
    )
    wall = time.perf_counter() - tic
    epochs = sorted(
        {
            r["epochs_run"]
            for r in runs.values()
            if r["epochs_run"] is not None and r["variant"]["model"] != "last"
        }
    )
    invocation = {
        "started": started.isoformat(timespec="seconds"),
        "machine": machine(),
        "device": settings.device,
        "tf32": settings.tf32,
        "jobs": settings.jobs,
        "trained_now": trained_now,
        "wall_seconds": round(wall, 1),
    }
    meta = {
        "mode": settings.mode(),
        "protocol": settings.protocol,
        "seeds": len(seeds),
        "device": settings.device,
        "machine": machine(),
        "data": str(settings.data)
        + (
            f" (generated now in {generation_seconds:.0f} s: {', '.join(generated)})"
            if generated
            else ""
        ),
        "datasets": dataset_sizes(settings.data),
        "test_sets": dict(P.SPLIT_DESCRIPTIONS),
        "training": training_summary(settings),
        "epochs": (
            "-"
            if not epochs
            else f"epochs run per learning model: {epochs[0]}"
            + (f" to {epochs[-1]} (early stopping)" if epochs[-1] != epochs[0] else "")
        ),
        "started": started.isoformat(timespec="seconds"),
        "wall_time": f"{wall:.1f} s for this invocation; {compute:.1f} s of training and "
        "evaluation over all runs (cached ones included)",
        "wall_seconds": wall,
        "generation_seconds": generation_seconds if generated else 0.0,
        "compute_seconds": compute,
        "n_runs": f"{len(runs)} of {n_runs} trained runs ({len(variants)} configurations x "
        f"{len(seeds)} seeds), {sum(len(e) for e in evaluations.values()) * len(seeds)} "
        "evaluations",
        "n_trained_now": trained_now,
        "trained_on": _trained_on(runs),
        "invocations": [*_past_invocations(settings.out), invocation],
        "complete": not pending,
        "pending": pending,
        "settings": {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in dataclasses.asdict(settings).items()
        },
    }
    results = {
        "meta": meta,
        "tables": report_tables,
        "curves": build_curves(tables, evals, seeds),
        "runs": runs,
        "bench": bench,
        "warnings": warnings,
    }
    write_json(settings.out / RESULTS_FILE, results)
    report = write_report(results, settings.out)
    log(
        f"wrote {report} and {settings.out / RESULTS_FILE} in {wall:.1f} s"
        + (f"; {len(pending)} items pending" if pending else "")
    )
    return results
