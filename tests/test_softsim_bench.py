"""softsim.tools.bench: the JSON it writes and the arguments it refuses."""

import json

import numpy as np
import pytest

from softsim.machine import cpu_model
from softsim.solver import SimConfig
from softsim.tools import bench


def test_benchmark_rows_and_profile(tmp_path):
    out = tmp_path / "b.json"
    args = ["--batches", "2", "--frames", "2", "--threads", "1", "--repeats", "2", "--profile"]
    bench.main(["--json", str(out), *args])
    d = json.loads(out.read_text())
    assert d["band_solver"] == "native" and d["settings"]["cpu_threads"] == 1
    assert d["cpu"] == cpu_model()
    (row,) = d["results"]
    assert row["batch"] == 2 and len(row["wall_s_all"]) == 2
    assert row["wall_s"] == min(row["wall_s_all"]) > 0
    np.testing.assert_allclose(row["finger_seconds_per_s"], 2 * 2 / 8.0 / row["wall_s"])
    share = row["kernel_share"]
    np.testing.assert_allclose(sum(share.values()), 1.0)
    assert {"corotated_element_system_cpu", "band_cholesky_cpu", "band_solve_cpu"} <= set(share)
    assert 0 < row["launch_fraction_of_wall"] <= 1


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["--frames", "0"], "--frames"),
        (["--batches", "0"], "--batches"),
        (["--threads", "0"], "--threads"),
        (["--repeats", "0"], "--repeats"),
        (["--baseline", "/nonexistent/softsim-copy"], "--baseline"),
    ],
)
def test_bad_arguments_name_the_option(tmp_path, args, name):
    with pytest.raises(ValueError, match=name):
        bench.main(["--json", str(tmp_path / "x.json"), *args])


def test_babbling_takes_fewer_steps_and_newton_iterations_than_fast_pulls(tmp_path):
    rows = {}
    for motion in bench.MOTIONS:
        out = tmp_path / f"{motion}.json"
        args = ["--batches", "3", "--frames", "24", "--threads", "1", "--motion", motion]
        bench.main(["--json", str(out), *args])
        d = json.loads(out.read_text())
        assert d["motion"] == motion
        rows[motion] = row = d["results"][0]
        steps = 3 * 24 * row["substeps_per_frame"]
        iterations = row["newton_iterations_per_step"] * steps
        np.testing.assert_allclose(
            row["element_iterations_per_s"], d["mesh"]["tets"] * iterations / row["wall_s"]
        )
    # babbling is slow enough for the fewest steps per frame, the full pulls (0.2-1 Hz)
    # take more, the fastest all of them
    settings = SimConfig()
    assert rows["babbling"]["substeps_per_frame"] == settings.min_substeps
    assert settings.min_substeps < rows["fast"]["substeps_per_frame"] <= settings.substeps
    per_frame = {
        m: r["newton_iterations_per_step"] * r["substeps_per_frame"] for m, r in rows.items()
    }
    budget = settings.iterations * settings.substeps  # Newton iterations per frame
    assert 2.0 <= per_frame["babbling"] < per_frame["fast"] <= budget, per_frame


def test_a_baseline_without_motion_runs_only_the_fast_signals(tmp_path):
    (tmp_path / "softsim").mkdir()
    (tmp_path / "softsim" / "bench.py").write_text('p.add_argument("--frames")\n')
    with pytest.raises(ValueError, match="--motion fast"):
        bench.compare(str(tmp_path), 1, ["--frames", "2", "--motion", "babbling"])


def test_sim_overrides_reach_the_simulator(tmp_path):
    out = tmp_path / "fixed.json"
    args = ["--batches", "2", "--frames", "4", "--threads", "1", "--sim", "pull_per_step=0"]
    bench.main(["--json", str(out), *args])
    d = json.loads(out.read_text())
    assert d["settings"]["pull_per_step"] == 0
    assert d["results"][0]["substeps_per_frame"] == SimConfig().substeps  # babbling, fixed
    with pytest.raises(ValueError, match="unknown simulator settings"):
        bench.main(["--json", str(out), "--batches", "1", "--frames", "2", "--sim", "steps=2"])
