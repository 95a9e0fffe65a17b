"""Run a one-warp CUDA snippet of ``softsim.banded`` on the host, for machines without a GPU.

The snippet's source (the text Warp compiles for CUDA) is compiled with g++ as the body
of a function that 32 host threads run, one per lane; ``__shfl_sync``,
``__shfl_xor_sync`` and ``__syncwarp`` meet at a barrier, so the lanes exchange values
as a warp does. This checks the kernels' logic (indexing, envelopes, the order of the
broadcasts, the stores) on any machine; it says nothing about their speed or about
the GPU's memory model beyond what the barriers order.

    run = warp_snippet(banded._SOLVE_CUDA, [("n", "int"), ..., ("b", "int")], tmp_dir)
    run(n, bw, band, ..., b)   # one warp: finger b; numpy arrays are passed by pointer
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess

import numpy as np

#: The host compiler the emulation needs (None: the tests that use it are skipped).
COMPILER = shutil.which("g++")

_PRELUDE = r"""
#include <algorithm>
#include <barrier>
#include <cmath>
#include <cstddef>
#include <thread>
#include <vector>
#define __CUDA_ARCH__ 900
using std::max;
using std::min;
namespace wp { inline double sqrt(double x) { return std::sqrt(x); } }
template <class T> struct arr { T* data; };  // a Warp array as the snippets see it
struct Warp { std::barrier<> bar{32}; double x[32]; };
thread_local Warp* tl_warp;
thread_local int tl_lane;
static double exchange(double v, int src) {
    Warp& w = *tl_warp;
    w.x[tl_lane] = v;
    w.bar.arrive_and_wait();  // every lane has written
    const double r = w.x[src & 31];
    w.bar.arrive_and_wait();  // every lane has read
    return r;
}
static double __shfl_sync(unsigned, double v, int src) { return exchange(v, src); }
static double __shfl_xor_sync(unsigned, double v, int mask) { return exchange(v, tl_lane ^ mask); }
static void __syncwarp() { tl_warp->bar.arrive_and_wait(); }
"""


def warp_snippet(snippet: str, params: list[tuple[str, str]], workdir: str):
    """Compile ``snippet`` (a ``wp.func_native`` CUDA body whose last parameter is ``lane``)
    for the host. ``params``: the other parameters in order, each ``(name, kind)`` with
    kind ``"int"``, ``"f64*"`` (a float64 array) or ``"i32*"`` (an int32 array).
    Returns ``run(*args)``, which runs one warp of 32 lanes on C-contiguous numpy arrays
    (modified in place) and ints."""
    if COMPILER is None:
        raise RuntimeError("the host emulation of a warp needs g++ on PATH")
    decl, ext, call = [], [], []
    for name, kind in params:
        if kind == "int":
            decl.append(f"int {name}")
            ext.append(f"int {name}")
            call.append(name)
        elif kind in ("f64*", "i32*"):
            t = "double" if kind == "f64*" else "int"
            decl.append(f"arr<{t}> {name}")
            ext.append(f"{t}* {name}")
            call.append(f"arr<{t}>{{{name}}}")
        else:
            raise ValueError(f"kind must be 'int', 'f64*' or 'i32*', got {kind!r} for {name!r}")
    source = (
        _PRELUDE
        + f"""
static void body({", ".join(decl)}, int lane) {{
{snippet}
}}
extern "C" void run({", ".join(ext)}) {{
    Warp warp;
    std::vector<std::thread> lanes;
    for (int lane = 0; lane < 32; ++lane)
        lanes.emplace_back([&, lane] {{
            tl_warp = &warp;
            tl_lane = lane;
            body({", ".join(call)}, lane);
        }});
    for (auto& t : lanes) t.join();
}}
"""
    )
    os.makedirs(workdir, exist_ok=True)
    cpp, lib_path = os.path.join(workdir, "snippet.cpp"), os.path.join(workdir, "snippet.so")
    with open(cpp, "w") as f:
        f.write(source)
    flags = ["-std=c++20", "-O2", "-shared", "-fPIC", "-pthread", "-Wno-unknown-pragmas"]
    subprocess.run([COMPILER, *flags, cpp, "-o", lib_path], check=True)
    lib = ctypes.CDLL(lib_path)

    def run(*args) -> None:
        if len(args) != len(params):
            raise TypeError(f"expected {len(params)} arguments, got {len(args)}")
        converted = []
        for (name, kind), a in zip(params, args, strict=True):
            if kind == "int":
                converted.append(ctypes.c_int(int(a)))
                continue
            dtype = np.float64 if kind == "f64*" else np.int32
            if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.flags.c_contiguous):
                raise TypeError(f"{name} must be a C-contiguous {np.dtype(dtype)} array")
            converted.append(a.ctypes.data_as(ctypes.c_void_p))
        lib.run(*converted)

    return run
