"""Device names for both packages' ``--device`` flags: ``cpu``, ``cuda``, ``cuda:N`` or ``auto``.

    p = argparse.ArgumentParser(); add_device_argument(p)    # --device, default auto
    resolve_device("auto", cuda_devices=0)                   # "cpu"
    resolve_device("cuda:1", cuda_devices=2)                 # "cuda:1"
    warp_device("auto")                                      # "cuda:0" where Warp sees a GPU

``auto`` is the first CUDA GPU where there is one, else the CPU. Each package counts the
GPUs its own runtime sees: softsim asks Warp (:func:`warp_device`), smgraph asks torch
(``smgraph.data.resolve_device``). A name outside the four forms, or a GPU the runtime
does not have, is a ``ValueError`` that says which names there are.
"""

from __future__ import annotations

import argparse
import re

__all__ = [
    "DEFAULT_DEVICE",
    "DEVICE_FORMS",
    "DEVICE_HELP",
    "add_device_argument",
    "check_device",
    "resolve_device",
    "warp_device",
]

DEFAULT_DEVICE = "auto"
DEVICE_HELP = "cpu, cuda, cuda:N (the N-th GPU) or auto (a GPU where there is one; default)"
#: The four forms, for a flag whose default is another one.
DEVICE_FORMS = "cpu, cuda, cuda:N (the N-th GPU) or auto (a GPU where there is one)"
_FORM = re.compile(r"cpu|cuda|cuda:\d+|auto")


def check_device(name: str) -> str:
    """``name`` when it is one of the four forms; else ``ValueError`` listing them."""
    if not isinstance(name, str) or _FORM.fullmatch(name) is None:
        raise ValueError(f"device must be cpu, cuda, cuda:N or auto, got {name!r}")
    return name


def resolve_device(name: str, cuda_devices: int) -> str:
    """``name`` resolved on a machine with ``cuda_devices`` GPUs: ``"cpu"`` or ``"cuda:N"``.

    ``auto`` is ``cuda:0`` when there is a GPU, else ``cpu``; ``cuda`` is ``cuda:0``. A
    CUDA name without that GPU is a ``ValueError`` naming how many there are.
    """
    check_device(name)
    if name == "auto":
        return "cuda:0" if cuda_devices > 0 else "cpu"
    if name == "cpu":
        return name
    index = 0 if name == "cuda" else int(name.split(":")[1])
    if index >= cuda_devices:
        seen = "no CUDA GPU" if cuda_devices == 0 else f"{cuda_devices} CUDA GPU(s)"
        raise ValueError(f"device {name!r} but there is {seen} here (use auto or cpu)")
    return f"cuda:{index}"


def warp_device(name: str) -> str:
    """:func:`resolve_device` with the GPUs Warp sees (none where Warp has no CUDA)."""
    check_device(name)
    if name == "cpu":
        return name
    import warp as wp

    wp.init()
    return resolve_device(name, wp.get_cuda_device_count() if wp.is_cuda_available() else 0)


def _argument(text: str) -> str:
    try:
        return check_device(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_device_argument(
    parser: argparse.ArgumentParser,
    default: str | None = DEFAULT_DEVICE,
    help: str | None = None,
) -> None:
    """``--device``, checked as it is parsed. ``default``: :data:`DEFAULT_DEVICE`
    (help :data:`DEVICE_HELP`) unless a command needs another; ``help``: what the flag
    places where (the four forms and the default are added)."""
    if help is None and default == DEFAULT_DEVICE:
        text = DEVICE_HELP
    else:
        text = (f"{help}: " if help else "") + DEVICE_FORMS
        text += f"; default {default}" if default is not None else ""
    parser.add_argument("--device", type=_argument, default=default, help=text)
