"""softsim.bench: the JSON it writes and the arguments it refuses."""

import json

import numpy as np
import pytest

from softsim import bench


def test_benchmark_rows_and_profile(tmp_path):
    out = tmp_path / "b.json"
    args = ["--batches", "2", "--frames", "2", "--threads", "1", "--repeats", "2", "--profile"]
    bench.main(["--json", str(out), *args])
    d = json.loads(out.read_text())
    assert d["band_solver"] == "native" and d["settings"]["cpu_threads"] == 1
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
