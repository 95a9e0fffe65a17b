"""softsim.device: one device-name rule for both packages' --device flags."""

import argparse

import pytest
import torch

from smgraph.data import resolve_device as torch_device
from softsim.device import (
    DEFAULT_DEVICE,
    DEVICE_HELP,
    add_device_argument,
    check_device,
    resolve_device,
    warp_device,
)


@pytest.mark.parametrize(
    ("name", "gpus", "expected"),
    [
        ("auto", 0, "cpu"),
        ("auto", 2, "cuda:0"),
        ("cpu", 0, "cpu"),
        ("cpu", 3, "cpu"),
        ("cuda", 1, "cuda:0"),
        ("cuda:1", 2, "cuda:1"),
    ],
)
def test_names_resolve_by_the_gpus_there_are(name, gpus, expected):
    assert resolve_device(name, gpus) == expected


@pytest.mark.parametrize(("name", "gpus"), [("cuda", 0), ("cuda:0", 0), ("cuda:2", 2)])
def test_a_gpu_that_is_not_there_is_an_error_naming_the_count(name, gpus):
    seen = "no CUDA GPU" if gpus == 0 else f"{gpus} CUDA GPU"
    with pytest.raises(ValueError, match=seen):
        resolve_device(name, gpus)


@pytest.mark.parametrize("name", ["gpu", "CUDA", "cuda:", "cuda:x", "cuda:0:1", " cpu", "", 0])
def test_other_names_are_errors_listing_the_forms(name):
    with pytest.raises(ValueError, match="cpu, cuda, cuda:N or auto"):
        check_device(name)
    with pytest.raises(ValueError, match="cpu, cuda, cuda:N or auto"):
        resolve_device(name, 1)


def test_the_flag_has_one_default_and_help_and_checks_as_it_parses(capsys):
    p = argparse.ArgumentParser()
    add_device_argument(p)
    assert p.parse_args([]).device == DEFAULT_DEVICE == "auto"
    assert p.parse_args(["--device", "cuda:3"]).device == "cuda:3"  # resolved where it is used
    action = next(a for a in p._actions if "--device" in a.option_strings)
    assert action.help == DEVICE_HELP
    with pytest.raises(SystemExit):
        p.parse_args(["--device", "tpu"])
    assert "cpu, cuda, cuda:N or auto" in capsys.readouterr().err


def test_torch_and_warp_resolve_with_their_own_gpu_count():
    gpus = torch.cuda.device_count()
    assert torch_device("auto") == torch.device("cuda:0" if gpus else "cpu")
    assert torch_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="CUDA GPU"):
        torch_device(f"cuda:{gpus}")
    with pytest.raises(ValueError, match="cuda:N"):
        torch_device("gpu")
    assert warp_device("cpu") == "cpu"
    assert warp_device("auto") in ("cpu", "cuda:0")


@pytest.mark.parametrize(
    "command",
    [
        "softsim.generate",
        "softsim.tools.bench",
        "softsim.tools.convergence",
        "softsim.tools.realism",
        "softsim.tools.render",
        "smgraph.evaluate",
        "smgraph.experiments",
    ],
)
def test_every_device_flag_is_the_shared_one(command):
    import importlib

    module = importlib.import_module(command)
    action = _device_action(module.build_parser())
    assert action.default == DEFAULT_DEVICE and action.help == DEVICE_HELP


def _device_action(parser: argparse.ArgumentParser) -> argparse.Action:
    """The ``--device`` action of ``parser`` or of its first subcommand that has one."""
    for a in parser._actions:
        if "--device" in a.option_strings:
            return a
        if isinstance(a, argparse._SubParsersAction):
            return _device_action(next(iter(a.choices.values())))
    raise AssertionError("no --device flag")


@pytest.mark.parametrize(
    ("command", "default"),
    [("smgraph.train", None), ("smgraph.control.cli", "cpu"), ("smgraph.plan_cost", "cpu")],
)
def test_flags_with_another_default_check_the_same_four_forms(command, default, capsys):
    import importlib

    parser = importlib.import_module(command).build_parser()
    args = ["--data", "d"] if command == "smgraph.plan_cost" else []
    assert parser.parse_args(args).device == default
    assert parser.parse_args([*args, "--device", "cuda:2"]).device == "cuda:2"
    with pytest.raises(SystemExit):
        parser.parse_args([*args, "--device", "gpu"])
    assert "cuda:N" in capsys.readouterr().err


def test_smgraph_configs_take_every_device_form():
    from smgraph.config import TrainConfig
    from smgraph.control.cli import ControlConfig
    from smgraph.experiments import ExperimentConfig

    for make in (
        lambda d: TrainConfig(device=d),
        lambda d: ExperimentConfig(device=d),
        lambda d: ControlConfig(runs=[], device=d),
    ):
        for name in ("cpu", "cuda", "cuda:1", "auto"):
            assert make(name).device == name
        with pytest.raises(ValueError, match="cuda:N"):
            make("gpu")
