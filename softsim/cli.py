"""Command-line pieces shared by the softsim commands: the repeatable ``--sim KEY=VALUE``
argument and the :class:`softsim.settings.SimConfig` it makes.

    p = argparse.ArgumentParser(); add_sim_argument(p)
    a = p.parse_args(["--sim", "pull_per_step=0", "--sim", "iterations=3"])
    settings_with(dict(a.sim))   # SimConfig(iterations=3, pull_per_step=0.0, ...)
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from softsim.settings import SimConfig

__all__ = ["add_sim_argument", "parse_override", "settings_with"]


def parse_override(text: str) -> tuple[str, Any]:
    """``"KEY=VALUE"`` -> (key, value as int, float, bool or str): a ``--sim`` argument."""
    if text.count("=") != 1:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=")
    for cast in (int, float):
        try:
            return key, cast(raw)
        except ValueError:
            pass
    if raw.lower() in ("true", "false"):
        return key, raw.lower() == "true"
    return key, raw


def add_sim_argument(parser: argparse.ArgumentParser) -> None:
    """``--sim KEY=VALUE`` (repeatable): ``SimConfig`` overrides, as (key, value) pairs."""
    parser.add_argument(
        "--sim",
        type=parse_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a SimConfig field (repeatable), e.g. pull_per_step=0",
    )


def settings_with(overrides: dict[str, Any]) -> SimConfig:
    """:class:`softsim.settings.SimConfig` with ``overrides`` replacing its defaults.
    Raises ``ValueError`` naming any key that is not a field (and the fields), and the
    settings' own ``ValueError`` for a bad value."""
    names = {f.name for f in dataclasses.fields(SimConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown simulator settings {unknown}; SimConfig has {sorted(names)}")
    return SimConfig(**overrides)
