"""Throughput figure from ``softsim.tools.bench`` and ``softsim.generate --report`` JSON files.

Two panels against the fingers per simulator call (log-log): finger-seconds
simulated per wall-second, with the paper protocol's targets (all its finger
trials in 10 minutes on the CPU, in 30 seconds on one GPU) and the measured
protocol runs as stars; and element-iterations per second with the 1e9 GPU
target. Benchmark files of the same device, band solver, motion, step count
and thread count are one line::

    python -m softsim.tools.bench_plot docs/bench/simulator_cpu_babbling_steps.json \\
        docs/bench/simulator_cuda_h100_native*.json \\
        docs/bench/simulator_cuda_h100_paper_protocol.json --out docs/img/throughput.png
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.figure import Figure

__all__ = [
    "CPU_TARGET_S",
    "ELEMENT_ITERATIONS_TARGET",
    "GPU_TARGET_S",
    "ProtocolRun",
    "Series",
    "load",
    "plot_throughput",
    "protocol_finger_seconds",
]

#: The targets: the paper protocol within these wall times, and element-iterations/s
#: on one GPU at large batch.
CPU_TARGET_S = 600.0
GPU_TARGET_S = 30.0
ELEMENT_ITERATIONS_TARGET = 1e9


@dataclass
class Series:
    """One benchmark line: ``batches`` [K] fingers per call, with the matching rates."""

    label: str
    device: str
    batches: list[int] = field(default_factory=list)
    finger_seconds_per_s: list[float] = field(default_factory=list)
    element_iterations_per_s: list[float] = field(default_factory=list)


@dataclass
class ProtocolRun:
    """One measured ``softsim.generate`` run of the whole protocol; ``batch`` is its mean
    fingers per simulator call."""

    label: str
    device: str
    batch: int
    finger_seconds_per_s: float
    wall_s: float


def _device_label(d: dict) -> str:
    name = str(d.get("device_name") or d.get("device") or "?")
    if str(d.get("device", "")).startswith("cpu"):
        threads = (d.get("settings") or {}).get("cpu_threads")
        return f"CPU, {threads} threads" if threads else "CPU"
    return name.replace(" 80GB HBM3", "").replace("NVIDIA ", "")


def _bench_key(d: dict, row: dict) -> tuple[str, str]:
    steps = row.get("substeps_per_frame")
    steps_s = f"{steps:.0f}" if isinstance(steps, int | float) else "?"
    label = (
        f"{_device_label(d)}: {d.get('band_solver', '?')} solver, {d.get('motion', '?')}, "
        f"{steps_s} steps/frame"
    )
    return label, str(d.get("device", "?"))


def _add_row(series: dict[str, Series], d: dict, row: dict) -> None:
    label, device = _bench_key(d, row)
    s = series.setdefault(label, Series(label, device))
    s.batches.append(int(row["batch"]))
    s.finger_seconds_per_s.append(float(row["finger_seconds_per_s"]))
    s.element_iterations_per_s.append(float(row["element_iterations_per_s"]))


def _protocol_run(d: dict) -> ProtocolRun:
    device = str(d.get("device", "?"))
    where = "CPU" if device.startswith("cpu") else "GPU"
    wall_s = float(d["wall_s"])
    return ProtocolRun(
        label=f"paper protocol, {where}: {wall_s:.0f} s",
        device=device,
        batch=max(1, round(int(d["finger_trials"]) / max(1, int(d.get("calls") or 1)))),
        finger_seconds_per_s=float(d["finger_seconds_per_second"]),
        wall_s=wall_s,
    )


def load(paths: list[Path]) -> tuple[list[Series], list[ProtocolRun]]:
    """Benchmark lines and protocol runs from JSON files (either kind, told apart by
    their keys). Raises ``ValueError`` naming a file that is neither."""
    series: dict[str, Series] = {}
    runs: list[ProtocolRun] = []
    for path in paths:
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a readable JSON file ({exc})") from exc
        try:
            if isinstance(d, dict) and isinstance(d.get("results"), list):
                for row in d["results"]:
                    _add_row(series, d, row)
            elif isinstance(d, dict) and "finger_seconds_per_second" in d and "splits" in d:
                runs.append(_protocol_run(d))
            else:
                raise ValueError(
                    "neither a softsim.tools.bench result (no 'results' list) nor a "
                    "softsim.generate report (no 'finger_seconds_per_second' and 'splits')"
                )
        except (KeyError, TypeError, ValueError) as exc:
            what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{path}: {what}") from exc
    for s in series.values():  # files may come in any order
        order = sorted(range(len(s.batches)), key=s.batches.__getitem__)
        s.batches = [s.batches[i] for i in order]
        s.finger_seconds_per_s = [s.finger_seconds_per_s[i] for i in order]
        s.element_iterations_per_s = [s.element_iterations_per_s[i] for i in order]
    return list(series.values()), runs


def protocol_finger_seconds() -> float:
    """Finger-seconds of the paper protocol at its defaults (every split's finger trials
    times the trial's duration): 138 350."""
    from softsim.protocol import SPLITS, ProtocolConfig, split_plan

    cfg = ProtocolConfig()
    trials = sum(s.n_fingers for split in SPLITS for s in split_plan(split, cfg))
    return trials * cfg.frames / cfg.fps


def _target(ax, value: float, name: str) -> None:
    """A dashed horizontal line at ``value``, named at its left end."""
    ax.axhline(value, ls="--", lw=1, color="0.4")
    ax.annotate(
        name,
        (0.02, value),
        xycoords=("axes fraction", "data"),
        xytext=(0, 3),
        textcoords="offset points",
        fontsize=8,
        color="0.3",
    )


def plot_throughput(
    series: list[Series], runs: list[ProtocolRun], out: Path, finger_seconds: float
) -> Path:
    """Write the two-panel figure to ``out`` (PNG); ``finger_seconds`` is the protocol's,
    for the target lines."""
    if not series and not runs:
        raise ValueError("nothing to plot: no benchmark rows and no protocol runs")
    fig = Figure(figsize=(11, 4.4), dpi=110)
    ax_f, ax_e = fig.subplots(1, 2)
    for s in series:
        style = "o-" if s.device.startswith("cpu") else "s-"
        ax_f.plot(s.batches, s.finger_seconds_per_s, style, label=s.label)
        ax_e.plot(s.batches, s.element_iterations_per_s, style, label=s.label)
    for r in runs:
        ax_f.plot([r.batch], [r.finger_seconds_per_s], "*", markersize=13, label=r.label)
    _target(ax_f, finger_seconds / CPU_TARGET_S, "CPU target: protocol in 10 min")
    _target(ax_f, finger_seconds / GPU_TARGET_S, "GPU target: protocol in 30 s")
    _target(ax_e, ELEMENT_ITERATIONS_TARGET, "GPU target: 1e9")
    for ax, what in (
        (ax_f, "finger-seconds per wall-second"),
        (ax_e, "element-iterations per second"),
    ):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("fingers per simulator call")
        ax.set_ylabel(what)
        ax.grid(True, which="both", alpha=0.25)
    ax_f.set_title("simulated time per wall time", fontsize=10)
    ax_e.set_title("element x Newton iterations per second", fontsize=10)
    ax_f.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.tools.bench_plot --help``)."""
    p = argparse.ArgumentParser(
        prog="python -m softsim.tools.bench_plot",
        description="Plot softsim.tools.bench results (and softsim.generate reports) against "
        "the throughput targets.",
    )
    p.add_argument("files", nargs="+", type=Path, help="softsim.tools.bench / generate JSON files")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    p = build_parser()
    args = p.parse_args(argv)
    try:
        series, runs = load(args.files)
        out = plot_throughput(series, runs, args.out, protocol_finger_seconds())
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
