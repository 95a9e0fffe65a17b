"""The machine a measurement ran on: :func:`cpu_model`, the CPU's model name.

Benchmarks and generation reports record it, since their speeds are only comparable on
the same CPU. Importing this module loads no Warp.
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

__all__ = ["cpu_model"]

#: Keys of ``/proc/cpuinfo`` that name the CPU, in order of preference (x86 Linux writes
#: ``model name``; some ARM and POWER kernels write ``Model``, ``Hardware`` or ``cpu``).
CPUINFO_KEYS = ("model name", "Model", "Hardware", "cpu")


def cpu_model(cpuinfo: Path | str = "/proc/cpuinfo") -> str:
    """The CPU's model name, e.g. ``"AMD EPYC"`` or ``"Intel(R) Xeon(R) CPU @ 2.00GHz"``.

    Read from ``cpuinfo`` (Linux: the first of :data:`CPUINFO_KEYS` present), else from
    ``sysctl machdep.cpu.brand_string`` (macOS), else :func:`platform.processor` (Windows
    names the model there) or, where that is empty too, :func:`platform.machine`
    (``"x86_64"``). Never empty.
    """
    try:
        lines = Path(cpuinfo).read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    fields: dict[str, str] = {}
    for line in lines:
        key, sep, value = line.partition(":")
        if sep and value.strip():
            fields.setdefault(key.strip(), value.strip())
    for key in CPUINFO_KEYS:
        if key in fields:
            return fields[key]
    if platform.system() == "Darwin":
        try:
            out = subprocess.run(
                ["sysctl", "-n", "machdep.cpu.brand_string"],
                capture_output=True, text=True, timeout=5, check=True,
            ).stdout.strip()  # fmt: skip
        except (OSError, subprocess.SubprocessError):
            out = ""
        if out:
            return out
    return platform.processor() or platform.machine() or "unknown"
