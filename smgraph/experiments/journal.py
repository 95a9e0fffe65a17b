"""What the runner leaves behind as it goes: timestamped progress lines on stderr and
JSON files written atomically (a reader never sees half a ``done.json``)."""

from __future__ import annotations

import json
import os
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from softsim.machine import cpu_model

__all__ = ["log", "machine", "write_json"]


def log(msg: str) -> None:
    """``[experiments HH:MM:SS] msg`` on stderr."""
    print(
        f"[experiments {datetime.now(UTC).strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True
    )


def machine() -> str:
    """The machine in words: the CPU model, its threads and the GPU if torch sees one."""
    text = f"{cpu_model()}, {os.cpu_count()} CPU threads"
    try:
        import torch

        text += (
            f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
        )
    except Exception:  # torch missing or CUDA broken: the CPU is still named
        pass
    return text


def write_json(path: Path, value: Any) -> None:
    """Write ``value`` as indented JSON to ``path`` atomically (arrays as lists, paths as
    strings)."""
    from smgraph.checkpoint import atomic_write_text

    atomic_write_text(json.dumps(value, indent=2, default=_json_default) + "\n", path)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
