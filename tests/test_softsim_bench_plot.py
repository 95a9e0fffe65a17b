"""softsim.tools.bench_plot: which JSON rows become which lines, the figure, bad input."""

import json

import matplotlib.image
import pytest

from softsim.tools import bench_plot


def _bench(path, device, name, rows, solver="native", steps=4.0, threads=2):
    d = {
        "device": device, "device_name": name, "band_solver": solver, "motion": "fast",
        "settings": {"cpu_threads": threads},
        "results": [
            {"batch": b, "finger_seconds_per_s": f, "element_iterations_per_s": e,
             "substeps_per_frame": steps}
            for b, f, e in rows
        ],
    }  # fmt: skip
    path.write_text(json.dumps(d))
    return path


def _report(path, device, wall_s, trials=11068, calls=1):
    d = {"splits": [], "finger_trials": trials, "calls": calls, "wall_s": wall_s,
         "device": device, "finger_seconds_per_second": trials * 12.5 / wall_s}  # fmt: skip
    path.write_text(json.dumps(d))
    return path


def test_files_of_one_setting_make_one_sorted_line(tmp_path):
    gpu = "NVIDIA H100 80GB HBM3"
    files = [
        _bench(tmp_path / "large.json", "cuda:0", gpu, [(48000, 5400.0, 1.7e8)]),
        _bench(tmp_path / "small.json", "cuda:0", gpu, [(12000, 5e3, 1.6e8), (1024, 2.9e3, 9e7)]),
        _bench(tmp_path / "warp.json", "cuda:0", gpu, [(1024, 240.0, 7e6)], solver="warp"),
        _bench(tmp_path / "cpu.json", "cpu", "CPU", [(8, 130.0, 1.5e6)], steps=2.0),
        _report(tmp_path / "protocol.json", "cpu", 569.0, calls=47),
    ]  # fmt: skip
    series, runs = bench_plot.load(files)
    by_label = {s.label: s for s in series}
    assert set(by_label) == {
        "H100: native solver, fast, 4 steps/frame",
        "H100: warp solver, fast, 4 steps/frame",
        "CPU, 2 threads: native solver, fast, 2 steps/frame",
    }
    native = by_label["H100: native solver, fast, 4 steps/frame"]
    assert native.batches == [1024, 12000, 48000]
    assert native.finger_seconds_per_s == [2.9e3, 5e3, 5400.0]
    assert native.element_iterations_per_s == [9e7, 1.6e8, 1.7e8]
    (run,) = runs
    assert run.batch == round(11068 / 47) and run.wall_s == 569.0
    assert run.label == "paper protocol, CPU: 569 s"
    assert run.finger_seconds_per_s == pytest.approx(11068 * 12.5 / 569.0)


def test_figure_is_written(tmp_path):
    files = [
        _bench(tmp_path / "a.json", "cpu", "CPU", [(1, 60.0, 5e5), (64, 270.0, 3e6)]),
        _report(tmp_path / "p.json", "cuda", 28.2),
    ]
    out = tmp_path / "fig" / "throughput.png"
    assert bench_plot.main([*map(str, files), "--out", str(out)]) == 0
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 300 and image.shape[1] > 600
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_protocol_finger_seconds_is_every_trial_of_the_paper_protocol():
    # 11 068 finger trials of 100 frames at 8 Hz
    assert bench_plot.protocol_finger_seconds() == 11068 * 12.5


def test_bad_files_are_named(tmp_path, capsys):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"hello": 1}))
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    out = tmp_path / "x.png"
    short_row = _bench(tmp_path / "short.json", "cpu", "CPU", [(8, 130.0, 1.5e6)])
    d = json.loads(short_row.read_text())
    del d["results"][0]["element_iterations_per_s"]
    short_row.write_text(json.dumps(d))
    for bad in (other, broken, tmp_path / "missing.json", short_row):
        assert bench_plot.main([str(bad), "--out", str(out)]) == 2
        assert str(bad) in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ValueError, match="nothing to plot"):
        bench_plot.plot_throughput([], [], out, 1.0)
