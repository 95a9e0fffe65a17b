"""C++ and CUDA sources of the simulator's fast kernels, compiled by Warp.

Each file is the body of one ``wp.func_native`` (its parameters are in scope; the
file's header names them): ``element_system_cpu.h`` (:mod:`softsim.elements`), the
CPU band factor and solve (``band_cpu_group.h`` + ``band_cholesky_cpu.h`` /
``band_solve_cpu.h``) and the CUDA ones (``band_cholesky_cuda.cu``,
``band_solve_cuda.cu``; :mod:`softsim.banded`). :func:`source` reads them and wraps
them in the guard that compiles them for one kind of device only (Warp builds every
native function for both).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["source"]

_HERE = Path(__file__).resolve().parent

_GUARDS = {"cpu": "#if !defined(__CUDA_ARCH__)\n", "cuda": "#if defined(__CUDA_ARCH__)\n"}


def source(*names: str, device: str) -> str:
    """The files ``names`` of this folder, concatenated, compiled only for ``device``
    ("cpu": away on CUDA; "cuda": away on the CPU)."""
    if device not in _GUARDS:
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    body = "".join((_HERE / name).read_text() for name in names)
    return _GUARDS[device] + body + "#endif\n"
