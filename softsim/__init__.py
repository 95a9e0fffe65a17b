"""softsim: a batched tetrahedral-FEM soft-finger simulator written with NVIDIA Warp.

Simulates cable-driven soft fingers on the CPU or a CUDA GPU and writes
motor-babbling datasets as zarr stores (see :mod:`softsim.store`).
"""

__all__: list[str] = []
