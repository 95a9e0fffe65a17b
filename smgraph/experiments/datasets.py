"""The stores the plan reads: their identity (what a cached result depends on), their
sizes, and generating the missing ones with ``python -m softsim.generate``."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from smgraph.experiments.journal import log
from smgraph.experiments.plan import SPLITS
from smgraph.experiments.settings import QUICK_DATA, ExperimentConfig

__all__ = [
    "check_identity",
    "dataset_sizes",
    "ensure_datasets",
    "generate_command",
    "store_identity",
]


def _present(data: Path, split: str) -> bool:
    """Whether ``data`` holds the store of ``split`` (:func:`smgraph.data.store_path`)."""
    from smgraph.data import store_path

    try:
        store_path(data, split)
    except FileNotFoundError:
        return False
    return True


def store_identity(data: Path, splits: Sequence[str]) -> dict[str, Any]:
    """What the content of each present store depends on: its sample count, seed and
    generation protocol (``{split: {...}}``; absent stores are left out), read from the
    stores' metadata (:func:`softsim.store.store_info`). A cached run or evaluation is
    reused only while these stay the same, wherever the stores live."""
    from smgraph.data import store_path
    from softsim.store import store_info

    out: dict[str, Any] = {}
    for split in splits:
        if _present(data, split):
            info = store_info(store_path(data, split))
            out[split] = {
                "samples": info["n_samples"],
                "seed": info.get("seed"),
                "protocol": info.get("protocol"),
            }
    return out


def check_identity(where: Path, cached: dict[str, Any], identity: dict[str, Any]) -> None:
    """Raise ``ValueError`` when ``cached`` (from a cache file) names stores that differ now."""
    changed = sorted(s for s in cached if s in identity and cached[s] != identity[s])
    if changed:
        raise ValueError(
            f"{where} was made from other {', '.join(changed)} data than --data holds now; "
            "use another --out or delete it"
        )


def dataset_sizes(data: Path) -> dict[str, int]:
    """Samples per split store present under ``data``."""
    return {split: ident["samples"] for split, ident in store_identity(data, SPLITS).items()}


def generate_command(settings: ExperimentConfig, splits: Sequence[str] = SPLITS) -> list[str]:
    """The ``python -m softsim.generate`` command line that writes ``splits``.

    Paper mode keeps the generator's defaults (the paper's protocol: 30 configurations,
    4 elasticities, 3 draws); quick mode asks for :data:`QUICK_DATA`; explicit
    ``configs`` / ``elasticities`` / ``draws`` settings override either.
    """
    cmd = [sys.executable, "-m", "softsim.generate", "--out", str(settings.data)]
    cmd += ["--splits", *splits]
    sizes = {
        "configs": settings.configs,
        "elasticities": settings.elasticities,
        "draws": settings.draws,
    }
    if settings.quick:
        sizes = {k: (v if v is not None else QUICK_DATA[k]) for k, v in sizes.items()}
    for name, value in sizes.items():
        if value is not None:
            cmd += [f"--{name}", str(value)]
    if settings.device != "auto":
        cmd += ["--device", settings.device]
    return cmd


def ensure_datasets(
    settings: ExperimentConfig, runner: Callable[[list[str]], None] | None = None
) -> list[str]:
    """Generate the stores that are missing under ``settings.data``; return their splits.

    ``runner`` runs a command line (default: :func:`subprocess.run`, checked). Raises
    ``FileNotFoundError`` when stores are missing and ``settings.generate`` is False,
    and ``RuntimeError`` when the generator leaves any missing.
    """
    missing = [s for s in SPLITS if not _present(settings.data, s)]
    if not missing:
        return []
    if not settings.generate:
        raise FileNotFoundError(
            f"stores missing under {settings.data}: {', '.join(s + '.zarr' for s in missing)} "
            "(generate them with python -m softsim.generate, or drop --no-generate)"
        )
    cmd = generate_command(settings, missing)
    log(f"generating {', '.join(missing)}: {' '.join(cmd[1:])}")
    try:
        if runner is None:
            subprocess.run(cmd, check=True)
        else:
            runner(cmd)
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(
            f"softsim.generate failed with exit status {exc.returncode} (its output is above); "
            f"command: {' '.join(cmd)}"
        ) from exc
    still = [s for s in SPLITS if not _present(settings.data, s)]
    if still:
        raise RuntimeError(f"softsim.generate did not write {still} under {settings.data}")
    return missing
