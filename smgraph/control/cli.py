"""``python -m smgraph.control RUN [RUN ...] --data data/ --task reach|track``: control
simulated hands with trained models, against baselines, on the same episodes.

The episodes' hands (finger slots and material) and their first ``--history`` frames
of commands come from a split the models never trained on (``--split``, default
``test_base``: unseen configurations and elasticities; ``test_config``: unseen
configurations). Each controller runs on a fresh plant through the same task:

- ``open loop``: the command that made the target (:mod:`smgraph.control.openloop`);
- ``pid``: per-finger PID on the fingertip distance, gains tuned on the same task on
  hands of the training split (``--pid-gains`` skips the tuning);
- ``mpc <model> <planner>``: MPC with each run's model, with the CEM and/or the
  gradient planner (``--planners``);
- ``mpc true simulator cem``: the same MPC planning on the true simulator (forks of the
  plant), the upper bound.

Outputs: a table on stdout, ``--json`` (every controller's metrics, the planning time
of one episode's control step on this machine's threads, the settings), ``--plots``
(error over time, commands, and a GIF of an episode of the first learned MPC).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smgraph.checkpoint import atomic_write_text
from smgraph.config import check_int_fields
from smgraph.control.dynamics import History, LearnedDynamics, load_dynamics
from smgraph.control.episode import EpisodeResult, episode_metrics, run_episodes
from smgraph.control.gradient import GradientConfig, GradientPlanner
from smgraph.control.limits import CommandLimits
from smgraph.control.mpc import CORRECTIONS, MPC, MPCConfig
from smgraph.control.objective import Objective
from smgraph.control.openloop import OpenLoop
from smgraph.control.pid import PID, PIDGains, tune_pid
from smgraph.control.plant import HandBatch, Plant, SoftsimPlant
from smgraph.control.sampling import CEMConfig, CEMPlanner
from smgraph.control.simulator import SimulatorDynamics
from smgraph.control.tasks import TASKS, Task, TaskConfig, make_task
from softsim.device import add_device_argument, check_device, warp_device
from softsim.machine import cpu_model

__all__ = ["ControlConfig", "load_hands", "main", "make_plant", "run_control"]

PLANNERS = ("cem", "gradient")
BASELINES = ("open-loop", "pid", "simulator")


@dataclass
class ControlConfig:
    """Everything a ``python -m smgraph.control`` run does.

    runs: training run directories (one MPC per run and planner). labels: their names
    in the tables (default: the model's name, and the run's folder where two share
    it). data: the folder of
    split stores. split: where the episodes' hands come from. task: ``reach`` or
    ``track``. episodes: E. nodes: ``"tips"`` or ``"all"`` (the whole hand's pose).
    planners: planners of the learned MPCs. baselines: among ``open-loop``, ``pid``,
    ``simulator``. pid_gains: None tunes them on the training split's hands
    (``pid_tune_episodes`` of them). timing_steps: control steps of one episode timed
    per MPC. threads: torch intra-op threads. device: the simulator's Warp device
    (``cpu``, ``cuda``, ``cuda:N`` or ``auto``, :mod:`softsim.device`; the models plan
    on the CPU). The remaining fields are the parts' configs.
    """

    runs: list[str]
    labels: list[str] | None = None
    data: str = "data"
    split: str = "test_base"
    task: str = "reach"
    episodes: int = 16
    nodes: str = "tips"
    planners: tuple[str, ...] = ("cem",)
    baselines: tuple[str, ...] = BASELINES
    pid_gains: PIDGains | None = None
    pid_tune_episodes: int = 4
    timing_steps: int = 10
    threads: int = 1
    device: str = "cpu"
    limits: CommandLimits = field(default_factory=CommandLimits)
    task_config: TaskConfig = field(default_factory=TaskConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    cem: CEMConfig = field(default_factory=CEMConfig)
    gradient: GradientConfig = field(default_factory=GradientConfig)
    simulator_cem: CEMConfig | None = None
    smoothness: float = 0.01
    curvature: float = 10.0
    effort: float = 0.0

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {self.task!r}")
        check_device(self.device)
        if self.nodes not in ("tips", "all"):
            raise ValueError(f"nodes must be 'tips' or 'all', got {self.nodes!r}")
        for p in self.planners:
            if p not in PLANNERS:
                raise ValueError(f"planners must be among {PLANNERS}, got {p!r}")
        for b in self.baselines:
            if b not in BASELINES:
                raise ValueError(f"baselines must be among {BASELINES}, got {b!r}")
        check_int_fields(self, {"episodes": 1, "threads": 1, "pid_tune_episodes": 1})
        if self.labels is not None and len(self.labels) != len(self.runs):
            raise ValueError(f"{len(self.labels)} labels for {len(self.runs)} runs")
        if self.timing_steps < 0:
            raise ValueError(f"timing_steps must be >= 0, got {self.timing_steps}")
        if self.mpc.history > self.task_config.history:
            raise ValueError(
                f"the controller reads {self.mpc.history} frames of history but episodes "
                f"record {self.task_config.history} before control starts"
            )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["planners"], d["baselines"] = list(self.planners), list(self.baselines)
        return d


def load_hands(
    data: str | Path, split: str, episodes: int, history: int
) -> tuple[HandBatch, np.ndarray, list[int]]:
    """E hands of ``data/<split>.zarr`` spread evenly over the store, with the first
    ``history`` frames of their recorded commands [E, history, F] mm and their sample
    indices. A store without materials or slots, with shuffled nodes, with fewer than
    E samples or ``history`` frames is a ValueError."""
    from smgraph.data import store_path
    from softsim.hand import HandGeometry
    from softsim.store import open_store

    ds = open_store(store_path(data, split))
    if ds.n_samples < episodes:
        raise ValueError(f"split {split!r} has {ds.n_samples} hands, {episodes} episodes asked")
    if ds.n_frames < history:
        raise ValueError(
            f"split {split!r} has {ds.n_frames} frames per trial, the history needs {history}"
        )
    idx = np.unique(np.linspace(0, ds.n_samples - 1, episodes).round().astype(int))
    perm = np.asarray(ds.node_permutation)[idx]
    if np.any(perm != np.arange(perm.shape[1])):
        raise ValueError(f"split {split!r} permutes the nodes; control needs the hand's order")
    slots = np.asarray(ds.slots)[idx]
    ym = np.asarray(ds.youngs_modulus, dtype=np.float64)[idx]
    nu = np.asarray(ds.poisson_ratio, dtype=np.float64)[idx]
    if np.any(slots < 0) or np.any(ym <= 0):
        raise ValueError(f"split {split!r} does not record every hand's slots and material")
    geom = ds.attrs.get("hand_geometry") or {}
    geometry = HandGeometry(**geom) if geom else HandGeometry()
    warmup = np.asarray(ds.actions, dtype=np.float64)[idx, :history]
    return HandBatch(slots, ym, nu, geometry), warmup, idx.tolist()


def make_plant(
    hands: HandBatch, rate: float, fps: float = 8.0, device: str = "cpu"
) -> SoftsimPlant:
    """The plant the episodes run on: the hands in :class:`softsim.closed_loop.ClosedLoop`,
    taking commands that change by up to ``rate`` mm a frame."""
    return SoftsimPlant(hands, fps, rate=rate, device=device)


def plant_rate(task: Task, limits: CommandLimits) -> float:
    """The fastest command change (mm per frame) a task's plant must take: the
    controllers' rate limit, or the recorded history's fastest change if faster."""
    w = task.warmup
    fastest = float(np.abs(np.diff(w, axis=1)).max()) if w.shape[1] > 1 else 0.0
    return max(limits.rate, fastest)


def _machine() -> dict[str, Any]:
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "torch": torch.__version__,
    }


def _objective(cfg: ControlConfig, n_fingers: int, nodes: np.ndarray) -> Objective:
    return Objective(
        nodes, n_fingers, effort=cfg.effort, smoothness=cfg.smoothness, curvature=cfg.curvature
    )


def _planner(kind: str, cfg: ControlConfig) -> GradientPlanner | CEMPlanner:
    return CEMPlanner(cfg.cem) if kind == "cem" else GradientPlanner(cfg.gradient)


def time_controller(
    controller: MPC, result: EpisodeResult, task: Task, steps: int
) -> dict[str, float]:
    """Planning time of one episode (the first) along its recorded run: ``steps`` control
    steps, warm-started as in a run, on the current torch threads (ms)."""
    controller.reset()
    h = result.history
    times = []
    for k in range(min(steps, task.frames)):
        hist = History(result.keypoints[:1, : h + k], result.commands[:1, : h + k])
        targets = task.ahead(k, controller.horizon)[:1]
        t0 = time.perf_counter()
        controller.act(hist, targets)
        times.append((time.perf_counter() - t0) * 1e3)
    t = np.asarray(times)
    return {
        "steps": int(t.size),
        "first_ms": float(t[0]),
        "median_ms": float(np.median(t[1:] if t.size > 1 else t)),
        "max_ms": float(t.max()),
    }


def run_control(
    cfg: ControlConfig,
    json_path: str | Path | None = None,
    plots_dir: str | Path | None = None,
    plant_factory: Callable[[HandBatch], Plant] | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every controller of ``cfg`` on the same episodes; returns the report (see the
    module docstring), also written to ``json_path``; figures go to ``plots_dir``."""
    log = log or (lambda s: None)
    torch.set_num_threads(cfg.threads)
    make_fn = plant_factory
    tcfg = cfg.task_config
    hands, warmup, samples = load_hands(cfg.data, cfg.split, cfg.episodes, tcfg.history)
    f = hands.n_fingers
    n = hands.n_nodes
    nodes = None if cfg.nodes == "tips" else np.arange(n)
    # the learned models first: a bad run fails before any simulation
    dynamics = [load_dynamics(r, n, f) for r in cfg.runs]
    names = [d.name for d in dynamics]
    for i, d in enumerate(dynamics):
        if cfg.labels is not None:
            d.name = cfg.labels[i]
        elif names.count(d.name) > 1:
            d.name = f"{d.name} {Path(cfg.runs[i]).name}"
    for r, dyn in zip(cfg.runs, dynamics, strict=True):
        if dyn.history_frames > cfg.mpc.history:
            raise ValueError(
                f"{r}: model {dyn.name!r} reads {dyn.history_frames} frames of history, the "
                f"controller is given {cfg.mpc.history} (--history)"
            )
    t0 = time.perf_counter()
    task = make_task(cfg.task, hands, warmup, cfg.limits, tcfg, nodes)
    log(f"{cfg.task}: {task.n_episodes} episodes on {cfg.split} made in "
        f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    obj = _objective(cfg, f, task.nodes)
    rate = plant_rate(task, cfg.limits)

    device = cfg.device if make_fn is not None else warp_device(cfg.device)

    def make(h: HandBatch) -> Plant:
        return make_fn(h) if make_fn is not None else make_plant(h, rate, task.fps, device)

    report: dict[str, Any] = {
        "task": cfg.task,
        "split": cfg.split,
        "samples": samples,
        "machine": _machine(),
        "config": cfg.to_dict(),
        "controllers": [],
        "timing": {},
    }
    pid_gains = cfg.pid_gains
    if "pid" in cfg.baselines and pid_gains is None:
        t0 = time.perf_counter()
        th, tw, _ = load_hands(cfg.data, "train", cfg.pid_tune_episodes, tcfg.history)
        tune_task = make_task(cfg.task, th, tw, cfg.limits, replace(tcfg, seed=tcfg.seed + 1))
        tune_rate = plant_rate(tune_task, cfg.limits)

        def make_tune(h: HandBatch) -> Plant:
            if make_fn is not None:
                return make_fn(h)
            return make_plant(h, tune_rate, task.fps, device)

        pid_gains, rows = tune_pid(make_tune, tune_task, limits=cfg.limits)
        report["pid_tuning"] = rows
        log(f"pid gains tuned on {th.n_episodes} training hands in "
            f"{time.perf_counter() - t0:.1f} s: {pid_gains}")  # fmt: skip
    if pid_gains is not None:
        report["pid_gains"] = asdict(pid_gains)

    # (name, builder of the controller for a plant, timed?)
    entries: list[tuple[str, Callable[[Plant], Any], bool]] = []
    if "open-loop" in cfg.baselines:
        entries.append(("open loop", lambda p: OpenLoop(task.reference, cfg.limits), False))
    if "pid" in cfg.baselines:
        entries.append(("pid", lambda p: PID(f, pid_gains, cfg.limits), False))
    for dyn in dynamics:
        for kind in cfg.planners:

            def build(p: Plant, dyn: LearnedDynamics = dyn, kind: str = kind) -> MPC:
                return MPC(dyn, _planner(kind, cfg), obj, cfg.limits, cfg.mpc,
                           name=f"mpc {dyn.name} {kind}")  # fmt: skip

            entries.append((f"mpc {dyn.name} {kind}", build, True))
    if "simulator" in cfg.baselines:
        sim_cem = cfg.simulator_cem or cfg.cem
        entries.append((
            "mpc true simulator cem",
            lambda p: MPC(SimulatorDynamics(p), CEMPlanner(sim_cem), obj, cfg.limits,
                          replace(cfg.mpc, correction="none"), name="mpc true simulator cem"),
            False,
        ))  # fmt: skip
    results: list[EpisodeResult] = []
    for name, build_fn, timed in entries:
        t0 = time.perf_counter()
        plant = make(hands)
        ctrl = build_fn(plant)
        res = run_episodes(plant, ctrl, task, cfg.limits)
        m = episode_metrics(res)
        m["wall_s"] = time.perf_counter() - t0
        report["controllers"].append(m)
        results.append(res)
        log(f"{name:32s} final {m['final_error_median']:6.2f} mm (median), "
            f"{m['final_error_mean']:6.2f} mean, {m['mean_error']:6.2f} over time; "
            f"{m['wall_s']:.0f} s")  # fmt: skip
        if timed and cfg.timing_steps:
            report["timing"][name] = time_controller(ctrl, res, task, cfg.timing_steps)
        if json_path is not None:  # after every controller: a long run keeps what it did
            atomic_write_text(json.dumps(report, indent=2) + "\n", json_path)
    if plots_dir is not None:
        report["plots"] = _plots(Path(plots_dir), report, results, task)
    if json_path is not None:
        atomic_write_text(json.dumps(report, indent=2) + "\n", json_path)
    return report


def _plots(out: Path, report: dict, results: list[EpisodeResult], task: Task) -> list[str]:
    from smgraph.control.plots import episode_gif, plot_commands, plot_error_over_time

    name = f"{task.name} on {report['split']}, {task.n_episodes} episodes"
    paths = [
        plot_error_over_time(report["controllers"], out / f"{task.name}_error.png", task.fps,
                             title=f"distance to target, {name} (mean; dashed: median)"),
        plot_commands(results, out / f"{task.name}_commands.png", 0, task.fps),
    ]  # fmt: skip
    learned = [r for r in results if r.controller.startswith("mpc") and "simulator" not in
               r.controller] or results  # fmt: skip
    gif = out / f"{task.name}_episode.gif"
    episode_gif(learned[0], task, gif)
    paths.append(gif)
    return [str(p) for p in paths]


def format_table(report: dict[str, Any]) -> str:
    """The controllers side by side (Markdown)."""
    lines = [
        "| controller | final error median (mm) | mean | p90 | mean error over time (mm) "
        "| command (mm) | travel (mm/frame) | tension (N) | step ms (1 episode) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m in report["controllers"]:
        t = report["timing"].get(m["controller"])
        ms = f"{t['median_ms']:.1f}" if t else "-"
        lines.append(
            f"| {m['controller']} | {m['final_error_median']:.2f} | {m['final_error_mean']:.2f} "
            f"| {m['final_error_p90']:.2f} | {m['mean_error']:.2f} | {m['effort_mm']:.2f} "
            f"| {m['travel_mm']:.3f} | {m['tension_n']:.2f} | {ms} |"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog="python -m smgraph.control",
        description="Control simulated hands with trained models (MPC) against baselines.",
    )
    p.add_argument("runs", nargs="*", help="training run directories (one MPC each)")
    p.add_argument("--labels", help="comma list: the runs' names in the table")
    p.add_argument("--data", default="data", help="directory of split stores")
    p.add_argument("--split", default="test_base", help="split the episodes' hands come from")
    p.add_argument("--task", default="reach", choices=TASKS)
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--nodes", default="tips", choices=("tips", "all"),
                   help="controlled nodes: fingertips or the whole hand's pose")  # fmt: skip
    p.add_argument("--planners", default="cem", help="comma list of cem, gradient")
    p.add_argument("--baselines", default=",".join(BASELINES),
                   help="comma list of open-loop, pid, simulator (or 'none')")  # fmt: skip
    p.add_argument("--pid-gains", help="KP,KI,KD (default: tuned on training hands)")
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--history", type=int, default=50, help="frames the controller reads")
    p.add_argument("--frames", type=int, default=40, help="control frames per episode")
    p.add_argument("--rate", type=float, default=1.0, help="rate limit, mm per frame")
    p.add_argument("--correction", default="drift", choices=CORRECTIONS)
    p.add_argument("--curvature", type=float, default=10.0,
                   help="weight of the plans' squared second differences")  # fmt: skip
    p.add_argument("--samples", type=int, default=32, help="CEM samples per iteration")
    p.add_argument("--elites", type=int, default=6)
    p.add_argument("--iterations", type=int, default=3, help="CEM iterations")
    p.add_argument("--grad-iterations", type=int, default=10)
    p.add_argument("--grad-candidates", type=int, default=4)
    p.add_argument("--sim-samples", type=int, help="CEM samples of the true-simulator MPC")
    p.add_argument("--sim-iterations", type=int, help="CEM iterations of the true-simulator MPC")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    add_device_argument(p, default="cpu", help="the simulator's Warp device")
    p.add_argument("--timing-steps", type=int, default=10)
    p.add_argument("--json", dest="json_path", help="write the report here")
    p.add_argument("--plots", action="store_true", help="write figures and a GIF")
    p.add_argument("--plots-dir", help="where the figures go (default: beside --json, or .)")
    return p


def _csv(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip() and s.strip() != "none")


def config_from_args(args: argparse.Namespace) -> ControlConfig:
    """The :class:`ControlConfig` of parsed arguments."""
    gains = None
    if args.pid_gains:
        try:
            kp, ki, kd = (float(x) for x in args.pid_gains.split(","))
        except ValueError:
            raise ValueError(f"--pid-gains must be KP,KI,KD, got {args.pid_gains!r}") from None
        gains = PIDGains(kp, ki, kd)
    cem = CEMConfig(samples=args.samples, elites=args.elites, iterations=args.iterations,
                    seed=args.seed)  # fmt: skip
    sim_cem = None
    if args.sim_samples or args.sim_iterations:
        sim_cem = replace(cem, samples=args.sim_samples or cem.samples,
                          elites=min(cem.elites, args.sim_samples or cem.samples),
                          iterations=args.sim_iterations or cem.iterations)  # fmt: skip
    return ControlConfig(
        runs=list(args.runs),
        labels=list(_csv(args.labels)) if args.labels else None,
        data=args.data,
        split=args.split,
        task=args.task,
        episodes=args.episodes,
        nodes=args.nodes,
        planners=_csv(args.planners),
        baselines=_csv(args.baselines),
        pid_gains=gains,
        timing_steps=args.timing_steps,
        threads=args.threads,
        device=args.device,
        limits=CommandLimits(rate=args.rate),
        task_config=TaskConfig(frames=args.frames, history=args.history, seed=args.seed),
        mpc=MPCConfig(horizon=args.horizon, history=args.history, correction=args.correction),
        cem=cem,
        gradient=GradientConfig(
            iterations=args.grad_iterations, candidates=args.grad_candidates, seed=args.seed
        ),
        simulator_cem=sim_cem,
        curvature=args.curvature,
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m smgraph.control``; prints the table."""
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        if not cfg.runs and not cfg.baselines:
            raise ValueError("nothing to run: give training runs and/or --baselines")
        plots_dir = None
        if args.plots:
            default = Path(args.json_path).parent if args.json_path else Path(".")
            plots_dir = Path(args.plots_dir) if args.plots_dir else default
        report = run_control(
            cfg, args.json_path, plots_dir, log=lambda s: print(s, file=sys.stderr, flush=True)
        )
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(report))
    return 0
