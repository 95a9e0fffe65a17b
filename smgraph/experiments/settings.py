"""How to run the plan: :class:`ExperimentConfig`, the quick mode's defaults, the plan
of a set of settings."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from smgraph.config import MODEL_NAMES, PROTOCOLS
from smgraph.experiments.plan import TableSpec, paper_plan
from softsim.device import check_device

__all__ = ["OVERRIDES", "QUICK", "QUICK_DATA", "ExperimentConfig", "settings_plan"]


#: Settings that override the mode's defaults (``None`` keeps them): run budgets and
#: sizes, dataset sizes for generation.
OVERRIDES = (
    "epochs",
    "max_train_batches",
    "hidden",
    "batch_size",
    "patience",
    "configs",
    "elasticities",
    "draws",
)


@dataclass
class ExperimentConfig:
    """How to run the plan.

    data: directory of the zarr stores (generated there when missing). out: results
    directory. quick: tiny data, tiny models, few epochs (a few-minute look).
    seeds: seeds 0..seeds-1 (mean and std over them). device: ``cpu``, ``cuda``,
    ``cuda:N`` or ``auto`` (:mod:`softsim.device`).
    protocol: the training protocol of the paper's tables (``"paper"``: the authors'
    budget, :func:`smgraph.config.paper_defaults`; ``"dense"``: ours).
    The remaining fields override the mode's defaults (``None`` keeps them): epochs,
    max_train_batches, hidden (every hidden width), batch_size, patience, configs /
    elasticities / draws (dataset sizes for generation), prediction_steps (Table 5),
    long_steps (the long test length), bench (time the models with ``smgraph.bench``),
    bench_repeats (timed passes per model), threads (torch intra-op threads for
    training and evaluation; quick mode: 1, tiny models run fastest on one), generate
    (write missing stores), jobs (runs trained at once in separate processes; each
    gets ``threads`` or one torch thread), tf32 (TF32 products on CUDA), train_subset
    (train every run on the first K hands), time_budget (seconds: after them no run or
    evaluation starts and a running one stops at its next epoch, resumable; the report
    is written from what finished, and the same command continues), cpu_models (models
    trained and evaluated on the CPU whatever ``device`` says: on a GPU machine the
    small baselines run faster on its cores than through kernel launches, beside the
    GPU's runs), skip_models (models whose runs this call neither trains nor
    evaluates, e.g. a long baseline left for a machine with the time for it: their
    cells stay pending, finished runs of them are still read from the cache).
    """

    data: Path = Path("data")
    out: Path = Path("results")
    quick: bool = False
    seeds: int | None = None
    device: str = "auto"
    protocol: str = "paper"
    epochs: int | None = None
    max_train_batches: int | None = None
    hidden: int | None = None
    batch_size: int | None = None
    patience: int | None = None
    configs: int | None = None
    elasticities: int | None = None
    draws: int | None = None
    prediction_steps: tuple[int, ...] = (5, 10, 15, 20, 25)
    long_steps: int = 25
    bench: bool = True
    bench_repeats: int | None = None
    threads: int | None = None
    jobs: int = 1
    generate: bool = True
    tf32: bool = False
    train_subset: int | None = None
    time_budget: float | None = None
    cpu_models: tuple[str, ...] = ()
    skip_models: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.data = Path(self.data)
        self.out = Path(self.out)
        if self.seeds is None:
            self.seeds = 1 if self.quick else 3
        if self.threads is None and self.quick:
            self.threads = 1
        check_device(self.device)
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        for name in ("seeds", *OVERRIDES, "bench_repeats", "threads", "jobs", "train_subset"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
                raise ValueError(f"{name} must be an int >= 1 (or None), got {v!r}")
        if self.time_budget is not None and not (
            isinstance(self.time_budget, int | float) and self.time_budget > 0
        ):
            raise ValueError(
                f"time_budget must be a number of seconds > 0, got {self.time_budget!r}"
            )
        for name in ("cpu_models", "skip_models"):
            models = tuple(getattr(self, name))
            setattr(self, name, models)
            bad = sorted(set(models) - set(MODEL_NAMES))
            if bad:
                raise ValueError(f"{name} {bad} are not models; choose from {MODEL_NAMES}")
        self.prediction_steps = tuple(int(p) for p in self.prediction_steps)
        if not self.prediction_steps or min(self.prediction_steps) < 2:
            raise ValueError(
                f"prediction_steps must be non-empty ints >= 2, got {self.prediction_steps}"
            )

    @property
    def seed_list(self) -> list[int]:
        return list(range(int(self.seeds or 1)))

    def device_for(self, model: str) -> str:
        """Where ``model`` trains and is evaluated (``cpu_models`` run on the CPU)."""
        return "cpu" if model in self.cpu_models else self.device

    def mode(self) -> str:
        return "quick" if self.quick else "paper"


#: Defaults of the quick mode (a few minutes on a laptop CPU).
QUICK = {"epochs": 3, "max_train_batches": 20, "hidden": 32, "batch_size": 16}
#: Dataset sizes of the quick mode (passed to softsim.generate).
QUICK_DATA = {"configs": 2, "elasticities": 1, "draws": 1}


def settings_plan(settings: ExperimentConfig) -> tuple[TableSpec, ...]:
    """The plan for these settings (Table 5's training lengths, the long test length,
    the protocol)."""
    return paper_plan(settings.prediction_steps, settings.long_steps, settings.protocol)
