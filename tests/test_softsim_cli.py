"""softsim.cli: the --sim KEY=VALUE argument shared by softsim.generate and softsim.tools.bench."""

import argparse

import pytest

from softsim.cli import add_sim_argument, parse_override, settings_with
from softsim.solver import SimConfig


def test_parse_override_casts_the_value():
    assert parse_override("substeps=3") == ("substeps", 3)
    assert isinstance(parse_override("substeps=3")[1], int)
    assert parse_override("pull_per_step=0.05") == ("pull_per_step", 0.05)
    assert parse_override("cuda_graph=False") == ("cuda_graph", False)
    assert parse_override("predictor=linear") == ("predictor", "linear")
    for bad in ("substeps", "a=b=c"):
        with pytest.raises(argparse.ArgumentTypeError, match="KEY=VALUE"):
            parse_override(bad)


def test_sim_argument_repeats_and_makes_settings():
    p = argparse.ArgumentParser()
    add_sim_argument(p)
    assert p.parse_args([]).sim == []
    a = p.parse_args(["--sim", "pull_per_step=0", "--sim", "iterations=3"])
    assert settings_with(dict(a.sim)) == SimConfig(pull_per_step=0.0, iterations=3)
    with pytest.raises(SystemExit):
        p.parse_args(["--sim", "iterations"])


def test_settings_with_names_bad_keys_and_values():
    assert settings_with({}) == SimConfig()
    with pytest.raises(ValueError, match=r"unknown simulator settings \['substep'\]"):
        settings_with({"substep": 3})
    with pytest.raises(ValueError, match="substeps"):
        settings_with({"substeps": 0})
