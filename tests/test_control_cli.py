"""``python -m smgraph.control`` end to end on tiny simulated stores and tiny trained models;
the plant against the stores; clear errors for models that cannot control a hand."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from smgraph.config import TrainConfig
from smgraph.control.cli import load_hands, main, make_plant
from smgraph.control.dynamics import load_dynamics
from smgraph.control.limits import CommandLimits
from smgraph.train import train
from softsim.generate import GenerateConfig, generate
from softsim.protocol import ProtocolConfig
from softsim.store import open_store

pytestmark = pytest.mark.usefixtures("one_thread")

FRAMES = 24
HISTORY = 12


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ctl-data")
    proto = ProtocolConfig(n_configs=1, n_elasticities=1, draws=1, frames=FRAMES, seed=3)
    generate(GenerateConfig(out=out, splits=("train", "valid", "test_base", "test_fingers"),
                            protocol=proto, progress=False))  # fmt: skip
    return out


def _train(data: Path, out: Path, model: str, **kw) -> Path:
    cfg = TrainConfig(
        data=str(data), out=str(out), model=model, epochs=1, batch_size=4,
        encoder_hidden=8, decoder_hidden=8, encoder_frames=10, eval_t0=14,
        max_train_batches=2, device="cpu", patience=None, **kw,
    )  # fmt: skip
    return train(cfg, progress=False)


@pytest.fixture(scope="module")
def runs(data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("ctl-runs")
    return {
        "nri": _train(data, root / "nri", "nri-rnn", skip_first=True),
        "mlp": _train(data, root / "mlp", "mlp", extra={"baseline_hidden": 8}),
    }


def test_the_plant_replays_the_stores_trials_and_forks(data: Path) -> None:
    hands, warmup, idx = load_hands(data, "test_base", 2, HISTORY)
    plant = make_plant(hands, rate=float(np.abs(np.diff(warmup, axis=1)).max()))
    first = plant.reset()
    kp = np.stack([plant.step(warmup[:, t]).keypoints for t in range(1, HISTORY)], axis=1)
    stored = np.asarray(open_store(data / "test_base.zarr").positions)[idx, :HISTORY]
    np.testing.assert_allclose(first.keypoints, stored[:, 0], atol=1e-3)
    # the stores' steps per frame follow each trial's fastest command, the plant's the
    # fastest of these: within 0.1 mm
    np.testing.assert_allclose(kp, stored[:, 1:], atol=0.1)
    # a fork continues each hand as the hand itself does
    branch = plant.fork(3)
    assert branch.n_episodes == 6
    u = np.clip(warmup[:, -1] + 0.5, 0.0, 13.0)
    got = branch.step(np.repeat(u, 3, axis=0)).keypoints
    want = plant.step(u).keypoints
    np.testing.assert_allclose(got, np.repeat(want, 3, axis=0), atol=1e-6)


def test_the_control_command_runs_end_to_end(data: Path, runs: dict[str, Path],
                                             tmp_path: Path) -> None:  # fmt: skip
    out = tmp_path / "out.json"
    rc = main([
        str(runs["nri"]), str(runs["mlp"]), "--data", str(data), "--task", "reach",
        "--episodes", "1", "--history", str(HISTORY), "--frames", "2", "--horizon", "3",
        "--samples", "4", "--elites", "2", "--iterations", "1", "--sim-samples", "2",
        "--planners", "cem,gradient", "--grad-iterations", "1", "--grad-candidates", "1",
        "--pid-gains", "0.3,0.1,0", "--timing-steps", "2", "--json", str(out), "--plots",
    ])  # fmt: skip
    assert rc == 0
    report = json.loads(out.read_text())
    names = [m["controller"] for m in report["controllers"]]
    assert names == [
        "open loop", "pid",
        "mpc nri-rnn (supervised) cem", "mpc nri-rnn (supervised) gradient",
        "mpc mlp cem", "mpc mlp gradient", "mpc true simulator cem",
    ]  # fmt: skip
    for m in report["controllers"]:
        assert len(m["error_over_time_mean"]) == 3
        assert np.isfinite(m["final_error_median"]) and m["final_error_median"] >= 0
        assert 0 <= m["effort_mm"] <= CommandLimits().max_pull
    assert set(report["timing"]) == {n for n in names if n.startswith("mpc") and "true" not in n}
    assert report["machine"]["torch_threads"] == 1
    for p in report["plots"]:
        assert Path(p).stat().st_size > 0
    assert any(p.endswith(".gif") for p in report["plots"])


def test_a_graph_model_controls_another_hand_size_and_a_flat_one_cannot(
    data: Path, runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    dyn = load_dynamics(runs["nri"], 9, 3)
    assert dyn.n_actions == 4  # the fourth cable is held at 0 mm
    rc = main([
        str(runs["nri"]), "--data", str(data), "--split", "test_fingers", "--episodes", "1",
        "--history", str(HISTORY), "--frames", "1", "--horizon", "2", "--samples", "4",
        "--elites", "2", "--iterations", "1", "--baselines", "none", "--timing-steps", "0",
    ])  # fmt: skip
    assert rc == 0
    rc = main([str(runs["mlp"]), "--data", str(data), "--split", "test_fingers",
               "--episodes", "1", "--history", str(HISTORY), "--baselines", "none"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "built for n_nodes=12" in err and "9 nodes" in err and "graph model" in err


def test_bad_arguments_are_clear_errors(data: Path, runs: dict[str, Path],
                                        capsys: pytest.CaptureFixture) -> None:  # fmt: skip
    base = [str(runs["nri"]), "--data", str(data), "--history", str(HISTORY), "--episodes", "1"]
    cases = [
        (["--episodes", "99"], "has 4 hands, 99 episodes"),
        (["--history", str(FRAMES + 1)], f"{FRAMES} frames per trial"),
        (["--planners", "newton"], "planners must be among"),
        (["--pid-gains", "1,2"], "--pid-gains must be KP,KI,KD"),
        (["--split", "test_motion"], "no store for split 'test_motion'"),
        (["--history", "5", "--baselines", "none"], "reads 10 frames of history, the controller"),
    ]
    for extra, message in cases:
        assert main(base + extra) == 2, extra
        assert message in capsys.readouterr().err, extra
