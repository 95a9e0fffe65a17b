"""softsim.tools.convergence: the accuracy check against a finer reference, as a tool."""

import json

import numpy as np
import pytest

from softsim.cable import MAX_PULL
from softsim.solver import SimConfig
from softsim.tools import convergence
from softsim.tools.convergence import (
    BOUND,
    check_convergence,
    keypoint_gap,
    plot_convergence,
    reference_settings,
    tip_travel,
)


def test_reference_settings_refine_steps_and_iterations_and_run_them_all():
    s = SimConfig(substeps=3, iterations=2, cpu_threads=1)
    r = reference_settings(s, 4)
    assert (r.substeps, r.iterations, r.newton_tolerance, r.pull_per_step) == (12, 8, 0.0, 0.0)
    assert r.cpu_threads == 1 and r.density == s.density  # the rest is kept
    for bad in (0, 2.0, None):
        with pytest.raises(ValueError, match="refine"):
            reference_settings(s, bad)


def test_travel_and_gap_on_known_keypoints():
    k = np.zeros((2, 3, 3, 3))
    k[0, 1, 2] = [0.0, 3.0, 4.0]  # the distal keypoint moves 5, then comes back
    k[1, 2, 0] = [1.0, 0.0, 0.0]  # only the proximal one moves
    np.testing.assert_allclose(tip_travel(k), [5.0, 0.0])
    other = k.copy()
    other[0, 2, 1, 0] += 0.5  # one keypoint 0.5 off in the last frame
    np.testing.assert_allclose(keypoint_gap(k, other), [[0, 0, 0.5], [0, 0, 0]])
    with pytest.raises(ValueError, match="shape"):
        keypoint_gap(k, k[:, :2])


def test_check_passes_production_and_catches_an_under_iterated_step():
    t = np.arange(6) / 8.0
    cable = np.stack([MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t))] * 2)
    e, nu = [6e5, 1.2e6], [0.45, 0.49]
    good = check_convergence(e, nu, cable, SimConfig(cpu_threads=1), refine=2)
    assert good.keypoints.shape == good.reference.shape == (2, 6, 3, 3)
    np.testing.assert_array_equal(good.substeps, 4)  # the 1 Hz pull needs every step
    assert np.all(good.travel > 0.02) and np.all(good.error < BOUND), good.error
    assert good.error_over_time.shape == (2, 6) and good.error_over_time[:, 0].max() < 1e-3
    rough = check_convergence(e, nu, cable, SimConfig(substeps=1, iterations=1), refine=8)
    assert np.all(rough.error > 2 * good.error), (rough.error, good.error)
    summary = json.loads(json.dumps(good.summary()))  # JSON-ready
    assert summary["reference_settings"]["substeps"] == 8
    assert [f["substeps"] for f in summary["fingers"]] == [4, 4]
    fig = plot_convergence(good, ["a", "b"])
    assert len(fig.axes) == 2 * 2 + 2  # keypoints and error per finger, + the cable axes
    with pytest.raises(ValueError, match="titles"):
        plot_convergence(good, ["a"])


def test_command_line_writes_the_figure_and_the_numbers(tmp_path, capsys):
    out, js = tmp_path / "c.png", tmp_path / "c.json"
    code = convergence.main(["--out", str(out), "--json", str(js), "--frames", "4",
                             "--refine", "2", "--sim", "cpu_threads=1"])  # fmt: skip
    assert code == 0 and out.stat().st_size > 10_000
    data = json.loads(js.read_text())
    assert len(data["fingers"]) == 3 and data["frames"] == 4
    assert data["fingers"][0]["case"] == "full pull at 1 Hz"
    assert "within the 2 % bound" in capsys.readouterr().out
    # --corners: the pull at each of the four material corners, then the babbling finger
    code = convergence.main(["--out", str(out), "--json", str(js), "--frames", "3",
                             "--refine", "2", "--corners", "--sim", "cpu_threads=1"])  # fmt: skip
    fingers = json.loads(js.read_text())["fingers"]
    assert code == 0 and len(fingers) == 5
    corners = [(f["youngs_modulus"], f["poisson_ratio"]) for f in fingers[:4]]
    assert corners == list(convergence.MATERIAL_CORNERS)
    assert fingers[4]["case"].startswith("babbling")
    for bad in (["--frames", "1"], ["--sim", "substep=2"]):
        with pytest.raises(SystemExit):
            convergence.main(["--out", str(out), *bad])
    assert "unknown simulator settings" in capsys.readouterr().err
