"""smgraph: action-conditioned graph neural networks for soft-hand dynamics.

Reads the zarr stores written by :mod:`softsim`, batches them through the Rust
extension :mod:`smgraph._native`, and trains and evaluates NRI models and
their baselines with PyTorch.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("smgraph")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
