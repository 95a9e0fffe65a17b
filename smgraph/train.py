"""The one training loop for every model: ``python -m smgraph.train``.

Objectives (per batch, all in normalised units; :func:`smgraph.losses.loss_terms`):

- supervised NRI: ``nll + edge_ce``. The encoder is trained with the cross-entropy of
  its edge logits against the true edges, and the decoder decodes along the *true*
  edges (``edge_source="true"``), as in the authors' supervised variant.
- unsupervised NRI: the negative ELBO ``nll + kl``; the decoder decodes along
  Gumbel-softmax samples of the inferred edges, KL to a uniform or sparsity prior.
- baselines: ``nll`` (the Gaussian NLL with fixed variance: a scaled MSE).

Validation (early stopping, best checkpoint) scores every model the way evaluation
does: deterministic windows whose first predicted frame is ``eval_t0``, edges
inferred by the encoder (hard), the MSE of ``prediction_steps`` predicted frames.

Under ``protocol="paper"`` (the authors' ``models/train.py``) an epoch visits each
training hand once, in store order, through one window at fixed frames (burn-in
frames ``eval_t0 - burn_in .. eval_t0 - 1``, then ``prediction_steps - 1`` targets;
to the last frame for the authors' linear and MLP baselines); validation rolls out
one window per hand from ``eval_t0`` to the last frame, supervised NRI decoding
along the true edges as SMG does, and its criterion is SMG's: the Gaussian NLL,
averaged over batches of ``batch_size``; training stops by
:func:`paper_should_stop`.

A run directory holds ``config.json`` (the :class:`TrainConfig`), ``normaliser.json``,
``checkpoint.pt`` (the best epoch on ``valid``), ``last.pt`` (the last completed
epoch, written atomically each epoch; ``--resume`` continues from it) and
``metrics.jsonl`` (one line per epoch).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from smgraph.checkpoint import (
    atomic_write_text,
    load_checkpoint,
    save_checkpoint,
    set_rng_state,
)
from smgraph.config import (
    FIXED_NODE_MODELS,
    PROTOCOLS,
    TrainConfig,
    differing_fields,
    paper_defaults,
)
from smgraph.data import Normaliser, TrainingData, batch_to_input, resolve_device
from smgraph.losses import edge_targets, loss_terms, nll_gaussian
from smgraph.models.base import DynamicsModel, ModelConfig
from softsim.device import add_device_argument

#: Fields that may change when a run is resumed (everything else must match).
RESUMABLE_FIELDS = (
    "epochs",
    "patience",
    "device",
    "max_train_batches",
    "max_valid_batches",
    "threads",
    "tf32",
)

CONFIG_FILE = "config.json"
BEST_FILE = "checkpoint.pt"
LAST_FILE = "last.pt"
METRICS_FILE = "metrics.jsonl"
NORMALISER_FILE = "normaliser.json"
#: The training data's statistics in every scoring normalisation (ours and SMG's).
SCORING_FILE = "scoring.json"


class TrainingDiverged(RuntimeError):
    """A non-finite loss; the run stopped and its last good checkpoint was kept."""


class TrainingPaused(RuntimeError):
    """The caller's deadline passed before an epoch; ``last.pt`` holds the run so far
    (``resume=True`` continues it)."""


# -- model construction ----------------------------------------------------------------


def build(model_cfg: ModelConfig) -> DynamicsModel:
    """:func:`smgraph.models.build_model` with the burn-in checked against the config."""
    from smgraph.models import build_model

    return build_model(model_cfg)


def check_nodes(model_cfg: ModelConfig, n_nodes: int, what: str) -> None:
    """Fixed-size baselines (:data:`FIXED_NODE_MODELS`) take only their training N."""
    if model_cfg.name in FIXED_NODE_MODELS and model_cfg.n_nodes != n_nodes:
        raise ValueError(
            f"{what} has {n_nodes} nodes but model {model_cfg.name!r} was built for "
            f"n_nodes={model_cfg.n_nodes} (its input is the flattened node vector); "
            "graph models (nri-*) and 'last' take any number of nodes"
        )


def _prior_tensor(cfg: TrainConfig, device: torch.device) -> torch.Tensor | None:
    if cfg.prior is None:
        return None
    return torch.tensor(cfg.prior, dtype=torch.float32, device=device)


# -- the loop --------------------------------------------------------------------------


def valid_edge_source(cfg: TrainConfig) -> str:
    """The edges the decoder uses in validation: the true ones for supervised NRI under
    the paper protocol (SMG overwrites the logits with the truth there too)."""
    if cfg.protocol == "paper" and cfg.is_nri and cfg.edges == "supervised":
        return "true"
    return "inferred"


#: The early-stopping criterion of each protocol (a key of :func:`validate`'s result).
CRITERION = {"dense": "valid_mse", "paper": "valid_nll"}


def paper_should_stop(epoch: int, best_epoch: int, rises: int, patience: int | None) -> str | None:
    """SMG's early-stopping rule after ``epoch`` (``models/train.py`` lines 818-833).

    ``rises``: epochs in a row whose validation loss exceeded the previous epoch's (the
    loss before epoch 0 counts as 0, so epoch 0 is a rise). Stop when ``epoch >
    best_epoch + patience`` or ``rises >= patience / 2``; never with ``patience=None``.
    Returns the reason, or None to go on.
    """
    if patience is None:
        return None
    if epoch > best_epoch + patience:
        return f"no improvement since epoch {best_epoch} (patience {patience})"
    if rises >= patience / 2:
        return f"validation loss rose {rises} epochs in a row (patience {patience} / 2)"
    return None


@torch.no_grad()
def validate(
    cfg: TrainConfig,
    model: DynamicsModel,
    loader: Any,
    device: torch.device,
    steps: int | None = None,
) -> dict[str, float]:
    """Validation MSE and Gaussian NLL over ``steps`` predicted frames (default
    ``prediction_steps``) and, for NRI, edge accuracy over all validation windows (one
    relabelling for the whole split when unsupervised). ``valid_nll`` is SMG's: the
    NLL of each batch (summed over nodes' steps and coordinates, / (B N)), averaged over
    batches."""
    from smgraph.metrics import edge_accuracy

    model.eval()
    steps = cfg.prediction_steps if steps is None else steps
    source = valid_edge_source(cfg)
    burn = model.burn_in
    sq = torch.zeros((), dtype=torch.float64, device=device)  # read once, after the loop
    nll = torch.zeros((), dtype=torch.float64, device=device)
    count = batches = 0
    pred_edges: list[torch.Tensor] = []
    true_edges: list[torch.Tensor] = []
    for i, batch in enumerate(loader.epoch(0)):
        if cfg.max_valid_batches is not None and i >= cfg.max_valid_batches:
            break
        inp = batch_to_input(batch, cfg.edge_types, device)
        out = model(inp, steps, edge_source=source)
        target = inp.positions[:, :, burn : burn + steps]
        sq += torch.sum((out.predictions - target) ** 2).double()
        nll += nll_gaussian(out.predictions, target, cfg.variance).double()
        count += target.numel()
        batches += 1
        if cfg.is_nri and inp.edges is not None and out.edge_prob is not None:
            pred_edges.append(out.edge_prob.argmax(-1).cpu())
            true_edges.append(edge_targets(inp).cpu())
    if count == 0:
        raise ValueError("the validation split yields no windows")
    result = {"valid_mse": sq.item() / count, "valid_nll": nll.item() / batches}
    if pred_edges:
        result["valid_edge_accuracy"] = float(
            edge_accuracy(
                torch.cat(pred_edges),
                torch.cat(true_edges),
                cfg.edge_types,
                relabel=cfg.edges == "unsupervised",
            )
        )
    return result


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    torch.manual_seed(seed)


def _check_resumable(old: dict[str, Any], new: TrainConfig, where: Path) -> None:
    new_d = new.to_dict()
    diff = differing_fields(old, new_d, RESUMABLE_FIELDS)
    if diff:
        detail = ", ".join(f"{k}: {old.get(k)!r} -> {new_d.get(k)!r}" for k in diff)
        raise ValueError(
            f"cannot resume {where}: the config differs from the run's in {detail} "
            f"(only {list(RESUMABLE_FIELDS)} may change)"
        )


def _trim_metrics(path: Path, last_epoch: int) -> None:
    """Drop metric lines of epochs after ``last_epoch`` (written before a kill)."""
    if not path.exists():
        return
    keep = [
        line
        for line in path.read_text().splitlines()
        if line.strip() and json.loads(line)["epoch"] <= last_epoch
    ]
    atomic_write_text("".join(f"{line}\n" for line in keep), path)


@dataclass
class _Progress:
    """Where a run stands after its last completed epoch (the start: nothing done yet).

    next_epoch: the epoch to run next. best_valid, best_epoch: the lowest validation
    criterion so far and its epoch; bad_epochs: epochs since. rises, previous: SMG's
    rule, epochs of rising loss in a row and the previous epoch's loss (0 before epoch
    0). steps, seconds: gradient steps and training seconds so far. stopped: why the
    run stopped (``None``: it goes on).
    """

    next_epoch: int = 0
    best_valid: float = math.inf
    best_epoch: int = -1
    bad_epochs: int = 0
    rises: int = 0
    previous: float = 0.0
    steps: int = 0
    seconds: float = 0.0
    stopped: str | None = None

    @classmethod
    def of_checkpoint(cls, state: dict[str, Any], criterion: str) -> _Progress:
        """The progress a ``last.pt`` checkpoint recorded (``criterion``: the
        protocol's early-stopping key of the epoch's metrics)."""
        last = state.get("metrics") or {}
        return cls(
            next_epoch=state["epoch"] + 1,
            best_valid=state["best_valid"],
            best_epoch=state["best_epoch"],
            bad_epochs=state["bad_epochs"],
            rises=int(last.get("valid_rises", 0)),
            previous=float(last.get(criterion, 0.0)),
            steps=int(last.get("steps", 0)),
            seconds=float(last.get("train_seconds_total", 0.0)),
            stopped=last.get("stop"),
        )


def _optimiser(cfg: TrainConfig, model: DynamicsModel) -> tuple[Any, Any]:
    """Adam at ``cfg.lr`` with the step decay, or ``(None, None)`` for a model with
    nothing to learn."""
    params = [p for p in model.parameters() if p.requires_grad]
    if not params:
        return None, None
    optimizer = torch.optim.Adam(params, lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(
        optimizer, step_size=cfg.lr_decay_every, gamma=cfg.lr_gamma
    )
    return optimizer, scheduler


def train(
    cfg: TrainConfig,
    resume: bool = False,
    progress: bool = True,
    deadline: float | None = None,
) -> Path:
    """Train ``cfg.model`` on ``cfg.data``; returns the run directory ``cfg.out``.

    With ``resume=True`` the run continues after the last completed epoch of
    ``last.pt`` (the result equals an uninterrupted run with the same seed).
    Raises :class:`TrainingDiverged` on a non-finite loss (no checkpoint is written
    for that epoch), ``FileExistsError`` when ``cfg.out`` already holds a run and
    ``resume`` is False, and :class:`TrainingPaused` when ``deadline`` (a
    ``time.time()`` value) has passed at the start of an epoch that would run.
    """
    if not isinstance(cfg, TrainConfig):
        raise TypeError(f"cfg must be a TrainConfig, got {type(cfg).__name__}")
    cfg.validate()
    run_dir = Path(cfg.out)
    last_path, best_path = run_dir / LAST_FILE, run_dir / BEST_FILE
    metrics_path = run_dir / METRICS_FILE
    device = resolve_device(cfg.device)

    state: dict[str, Any] | None = None
    if resume:
        if not last_path.is_file():
            raise FileNotFoundError(f"cannot resume: no {LAST_FILE} in {run_dir}")
        state = load_checkpoint(last_path, map_location="cpu")
        _check_resumable(state["train_config"], cfg, run_dir)
    elif last_path.exists() or best_path.exists():
        raise FileExistsError(
            f"{run_dir} already holds a run; pass resume=True (--resume) or another out"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    if cfg.tf32 and device.type == "cuda":
        torch.set_float32_matmul_precision("high")
    _seed_everything(cfg.seed)

    data = TrainingData.load(
        cfg, None if state is None else Normaliser.from_dict(state["normaliser"])
    )
    normaliser = data.normaliser
    if state is None:
        model_cfg = data.model_config(cfg)
    else:
        model_cfg = ModelConfig.from_dict(state["model_config"])
    check_nodes(model_cfg, data.valid.n_nodes, "the valid store")
    model = build(model_cfg).to(device)
    if model.burn_in != cfg.resolved_burn_in:
        raise ValueError(
            f"model {cfg.model!r} has burn_in={model.burn_in}, the config asks for "
            f"{cfg.resolved_burn_in}"
        )
    optimizer, scheduler = _optimiser(cfg, model)
    train_loader, valid_loader = data.loaders(cfg, model.burn_in)
    steps_train, steps_valid = data.steps(cfg)
    criterion = CRITERION[cfg.protocol]
    prior = _prior_tensor(cfg, device)

    at = _Progress()
    if state is not None:
        model.load_state_dict(state["model"])
        if optimizer is not None and state["optimizer"] is not None:
            optimizer.load_state_dict(state["optimizer"])
        if scheduler is not None and state["scheduler"] is not None:
            scheduler.load_state_dict(state["scheduler"])
        at = _Progress.of_checkpoint(state, criterion)
        set_rng_state(state["rng"])
        _trim_metrics(metrics_path, state["epoch"])
    else:
        if metrics_path.exists():
            metrics_path.unlink()
    cfg.to_json(run_dir / CONFIG_FILE)
    normaliser.save_json(run_dir / NORMALISER_FILE)
    atomic_write_text(
        json.dumps({k: v.to_dict() for k, v in data.scoring.items()}, indent=2) + "\n",
        run_dir / SCORING_FILE,
    )

    def save(path: Path, epoch: int, metrics: dict[str, Any]) -> None:
        save_checkpoint(
            path,
            model=model,
            model_config=model_cfg.to_dict(),
            train_config=cfg.to_dict(),
            normaliser=normaliser.to_dict(),
            epoch=epoch,
            optimizer=optimizer,
            scheduler=scheduler,
            best_valid=at.best_valid,
            best_epoch=at.best_epoch,
            bad_epochs=at.bad_epochs,
            metrics=metrics,
        )

    # a model with nothing to learn ("last") is scored once and saved
    epochs = cfg.epochs if optimizer is not None else min(cfg.epochs, 1)
    if state is None and epochs == 0:
        save(last_path, -1, {})
        save(best_path, -1, {})
    n_batches = len(train_loader)
    if cfg.max_train_batches is not None:
        n_batches = min(n_batches, cfg.max_train_batches)

    def budget_left(running: float = 0.0) -> bool:
        """Whether max_steps / max_seconds allow another batch (``running``: seconds of
        the epoch in progress)."""
        if cfg.max_steps is not None and at.steps >= cfg.max_steps:
            return False
        return cfg.max_seconds is None or at.seconds + running < cfg.max_seconds

    for epoch in range(at.next_epoch, epochs):
        if at.stopped or not budget_left():
            break
        if cfg.protocol == "dense" and cfg.patience is not None and at.bad_epochs >= cfg.patience:
            break
        if deadline is not None and time.time() >= deadline:
            raise TrainingPaused(f"deadline reached before epoch {epoch} of {run_dir}")
        tic = time.perf_counter()
        model.train()
        sums: dict[str, torch.Tensor] = {}
        seen = batches_done = 0
        bar = tqdm(
            total=n_batches,
            desc=f"epoch {epoch + 1}/{epochs}",
            disable=not progress,
            leave=False,
            file=sys.stderr,
        )
        for i, batch in enumerate(train_loader.epoch(epoch)):
            if i >= n_batches or (i > 0 and not budget_left(time.perf_counter() - tic)):
                break
            inp = batch_to_input(batch, cfg.edge_types, device)
            loss, parts, _ = loss_terms(cfg, model, inp, prior, steps_train)
            value = loss.item()
            if not math.isfinite(value):
                bar.close()
                kept = f"{last_path} (epoch {_checkpoint_epoch(last_path)})"
                values = {k: v.item() for k, v in parts.items()}
                raise TrainingDiverged(
                    f"non-finite training loss {value} at epoch {epoch} batch {i} "
                    f"(parts {values}); stopped without saving, the last good checkpoint "
                    f"{kept} is kept; try a lower lr (now {cfg.lr})"
                )
            if optimizer is not None:
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                at.steps += 1
            b = inp.positions.shape[0]
            seen += b
            batches_done += 1
            parts["loss"] = loss.detach()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v.double() * b
            bar.update(1)
            bar.set_postfix(loss=f"{value:.4g}")
        bar.close()
        if scheduler is not None:
            scheduler.step()
        record: dict[str, Any] = {"epoch": epoch}
        record.update({f"train_{k}": float(v) / max(seen, 1) for k, v in sums.items()})
        record["train_batches"] = batches_done
        vtic = time.perf_counter()
        record.update(validate(cfg, model, valid_loader, device, steps_valid))
        record["valid_seconds"] = time.perf_counter() - vtic
        value = record[criterion]
        improved = value < at.best_valid
        at.rises = at.rises + 1 if value > at.previous else 0
        at.previous = value
        if improved:
            at.best_valid, at.best_epoch, at.bad_epochs = value, epoch, 0
        else:
            at.bad_epochs += 1
        seconds = time.perf_counter() - tic
        at.seconds += seconds
        if cfg.protocol == "paper":
            at.stopped = paper_should_stop(epoch, at.best_epoch, at.rises, cfg.patience)
        if at.stopped is None and not budget_left():
            at.stopped = "training budget spent (max_steps / max_seconds)"
        record.update(
            {
                "lr": optimizer.param_groups[0]["lr"] if optimizer is not None else 0.0,
                "best_epoch": at.best_epoch,
                f"best_{criterion}": at.best_valid,
                "valid_rises": at.rises,
                "steps": at.steps,
                "seconds": seconds,
                "train_seconds_total": at.seconds,
                "stop": at.stopped,
            }
        )
        if improved:
            save(best_path, epoch, record)
        save(last_path, epoch, record)
        with open(metrics_path, "a") as f:
            f.write(json.dumps(record) + "\n")
        if progress:
            print(
                f"epoch {epoch + 1}/{epochs}: train loss {record.get('train_loss', 0.0):.4g} "
                f"{criterion} {value:.4g} (best {at.best_valid:.4g} @ {at.best_epoch + 1})"
                + (f"; stopping: {at.stopped}" if at.stopped else ""),
                file=sys.stderr,
            )
    return run_dir


def _checkpoint_epoch(path: Path) -> str:
    """The last completed epoch stored in a checkpoint, for messages."""
    if not path.is_file():
        return "none yet"
    try:
        return str(load_checkpoint(path)["epoch"])
    except (ValueError, FileNotFoundError):
        return "unreadable"


# -- CLI -------------------------------------------------------------------------------


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.replace(",", " ").split()]


#: Help of the flags whose field name does not say it all (every TrainConfig field is a
#: flag: ``--prediction-steps`` sets ``prediction_steps``; the fields are documented on
#: :class:`~smgraph.config.TrainConfig`).
FLAG_HELP = {
    "data": "directory of split stores",
    "out": "run directory",
    "model": "model name",
    "edges": "supervised | unsupervised (NRI)",
    "prior": "edge-type prior, e.g. '0.9,0.1'",
    "train_stride": "spacing of training window starts",
    "eval_t0": "first predicted frame of validation windows",
    "patience": "epochs without improvement; 0: no early stop",
    "normalisation": "minmax | standard | scalar",
    "device": "where the run trains",
    "threads": "torch CPU threads (default: one per core)",
    "protocol": "dense (every window, the default) | paper (the authors' budget: one window "
    "a hand at fixed frames, their epochs, lr decay and early-stopping rule; the flags "
    "given still override)",
    "train_subset": "train on the first K hands only",
    "smg_burn_in": "feed the truth while step <= burn-in, as SMG's recurrent decoders "
    "(nri-rnn, lstm-paper)",
    "max_steps": "stop after this many gradient steps",
    "max_seconds": "stop after this much training time",
    "tf32": "TF32 matrix products on CUDA",
    "extra": "model options as JSON, e.g. '{\"baseline_hidden\": 64}'",
}
#: How a flag's text becomes a field's value, by the field's annotation.
_FLAG_TYPES = {"str": str, "int": int, "int | None": int, "float": float, "float | None": float}


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface: ``--config``, one flag per :class:`TrainConfig` field
    (every one defaults to ``None``: the config's value), ``--resume``, ``--no-progress``."""
    p = argparse.ArgumentParser(
        prog="python -m smgraph.train", description="Train a dynamics model on the stores."
    )
    p.add_argument("--config", help="a config.json to start from (flags override it)")
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        text = FLAG_HELP.get(f.name)
        default = getattr(defaults, f.name)
        if f.name == "device":
            add_device_argument(p, default=None, help=f"{text} (default {default})")
        elif f.type == "bool":
            p.add_argument(flag, action="store_true", default=None, help=text)
        elif f.name == "prior":
            p.add_argument(flag, type=_floats, help=text)
        elif f.name == "extra":
            p.add_argument(flag, type=json.loads, help=text)
        elif f.name == "protocol":
            p.add_argument(flag, choices=PROTOCOLS, help=text)
        elif f.type in _FLAG_TYPES:
            if text is not None and isinstance(default, str):
                text += f" (default {default})"
            p.add_argument(flag, type=_FLAG_TYPES[f.type], help=text)
        else:
            raise TypeError(f"TrainConfig.{f.name}: no flag for a field of type {f.type}")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Build the config: ``--config`` (or, with ``--resume``, the run's own config.json,
    or the defaults), then the flags given."""
    if args.config:
        base = TrainConfig.from_json(args.config).to_dict()
    elif args.resume and args.out and (Path(args.out) / CONFIG_FILE).is_file():
        base = TrainConfig.from_json(Path(args.out) / CONFIG_FILE).to_dict()
    else:
        base = TrainConfig().to_dict()
        if args.protocol == "paper":
            model = args.model or base["model"]
            frames = args.encoder_frames or base["encoder_frames"]
            base.update(paper_defaults(model, frames))
    skip = {"config", "resume", "no_progress"}
    for key, value in vars(args).items():
        if key not in skip and value is not None:
            base[key] = {**base.get("extra", {}), **value} if key == "extra" else value
    if args.patience == 0:
        base["patience"] = None
    return TrainConfig.from_dict(base)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m smgraph.train``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        run_dir = train(cfg, resume=args.resume, progress=not args.no_progress)
    except TrainingDiverged as exc:
        print(f"error: training diverged: {exc}", file=sys.stderr)
        return 3
    except (ValueError, TypeError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(run_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
