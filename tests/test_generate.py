"""End-to-end generation on a tiny protocol: stores, shuffles, resume after SIGKILL, errors."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from softsim.generate import GenerateConfig, _Simulators, generate, main, simulate_chunk
from softsim.hand import hand_edges
from softsim.protocol import SPLITS, ProtocolConfig, split_plan
from softsim.store import ARRAY_SPECS, completed, open_store, validate_store

FRAMES = 6
CHUNK = 2
TINY = ProtocolConfig(n_configs=1, n_elasticities=1, draws=1, frames=FRAMES, fps=8.0, seed=5)
TINY_ARGS = ["--configs", "1", "--elasticities", "1", "--draws", "1", "--frames", str(FRAMES),
             "--seed", "5", "--device", "cpu", "--no-progress"]  # fmt: skip


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    cfg = GenerateConfig(out=out, protocol=TINY, chunk_samples=CHUNK, workers=1, progress=False)
    reports = generate(cfg)
    return cfg, reports


def test_every_split_opens_and_validates(tiny):
    _, reports = tiny
    assert [r.split for r in reports] == list(SPLITS)
    for r in reports:
        ds = open_store(r.path)
        info = validate_store(r.path)
        n_f = 3 if r.split == "test_fingers" else 4
        s = len(split_plan(r.split, TINY))
        assert (ds.n_samples, ds.n_frames, ds.n_nodes, ds.n_fingers) == (s, FRAMES, 3 * n_f, n_f)
        assert info["n_complete"] == s and r.computed == s and r.finger_trials == s * n_f
        assert ds.split == r.split and ds.fps == 8.0 and ds.attrs["seed"] == 5
        for name, value in ds.arrays().items():
            assert value.dtype == ARRAY_SPECS[name].dtype, (r.split, name)
        assert np.isfinite(ds.positions).all() and np.isfinite(ds.tension).all()
        assert ds.tension.min() >= 0.0
        # fingers hang below the palm, about 30 mm from its axis at the proximal keypoint
        assert (ds.positions[..., 2] < 0).all()
        prox = ds.positions[:, 0][:, ds.node_phalanx[0] == 0]
        radius = np.linalg.norm(prox[..., :2], axis=-1)
        assert ((radius > 20) & (radius < 45)).all(), radius
        # the actions are what the protocol prescribes
        plan = split_plan(r.split, TINY)
        np.testing.assert_array_equal(ds.slots, np.array([p.slots for p in plan]))
        np.testing.assert_allclose(ds.amplitude, np.stack([p.amplitude for p in plan]), rtol=1e-6)
        assert (ds.actions >= 0).all()
        assert (ds.actions <= ds.amplitude[:, None, :] * (1 + 1e-6)).all()


def test_positions_move_with_the_cable(tiny):
    cfg, _ = tiny
    ds = open_store(cfg.out / "train.zarr")
    distal = ds.node_phalanx[0] == 2
    travel = np.linalg.norm(ds.positions[:, -1, distal] - ds.positions[:, 0, distal], axis=-1)
    pull = ds.actions[:, -1]  # [S, F] final shortening, same finger order as the nodes
    assert (pull > 1.0).sum() >= 4
    assert travel[pull > 1.0].min() > 1.0  # a finger pulled by > 1 mm moved its tip > 1 mm
    assert travel[pull < 0.05].max(initial=0.0) < 1.0


def test_edges_and_node_labels(tiny):
    cfg, _ = tiny
    ds = open_store(cfg.out / "train.zarr")
    np.testing.assert_array_equal(ds.edges, np.broadcast_to(hand_edges(4), ds.edges.shape))
    ds3 = open_store(cfg.out / "test_fingers.zarr")
    assert ds3.n_nodes == 9
    np.testing.assert_array_equal(ds3.edges[0], hand_edges(3))


def test_noise_only_in_test_motion(tiny):
    cfg, _ = tiny
    noisy = open_store(cfg.out / "test_motion.zarr")
    assert (noisy.noise_std == TINY.noise_std_mm).all()
    assert noisy.attrs["noise_std_mm"] == TINY.noise_std_mm
    clean = dataclasses.replace(split_plan("test_motion", TINY)[0], noise_std=0.0)
    ref = simulate_chunk([clean], cfg, _Simulators(cfg).get())
    noise = noisy.positions[0] - ref["positions"][0]
    assert abs(noise.mean()) < 0.02 and 0.8 < noise.std() / TINY.noise_std_mm < 1.2
    np.testing.assert_array_equal(noisy.actions[0], ref["actions"][0])
    assert (open_store(cfg.out / "train.zarr").noise_std == 0).all()


def test_shuffle_unpermutes_to_the_unshuffled_sample(tiny):
    cfg, _ = tiny
    ds = open_store(cfg.out / "test_shuffle.zarr")
    plan = split_plan("test_shuffle", TINY)
    assert (ds.node_permutation != np.arange(12)).any(axis=1).all()
    ident = [dataclasses.replace(p, permutation=np.arange(12)) for p in plan[:2]]
    ref = simulate_chunk(ident, cfg, _Simulators(cfg).get())
    for i in range(2):
        p = ds.node_permutation[i]
        inv = np.argsort(p)
        np.testing.assert_array_equal(ds.positions[i][:, inv], ref["positions"][i])
        np.testing.assert_array_equal(ds.edges[i][np.ix_(inv, inv)], ref["edges"][i])
        np.testing.assert_array_equal(ds.node_finger[i][inv], ref["node_finger"][i])
        np.testing.assert_array_equal(ds.node_phalanx[i][inv], ref["node_phalanx"][i])
        # new[:, i] = old[:, p[i]]
        np.testing.assert_array_equal(ds.positions[i], ref["positions"][i][:, p])


def test_resume_after_sigkill_equals_an_uninterrupted_run(tiny, tmp_path):
    cfg, _ = tiny
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "softsim.generate", "--out", str(out), "--splits", "train",
            "--chunk", str(CHUNK), "--workers", "1", *TINY_ARGS]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    store = out / "train.zarr"
    deadline = time.monotonic() + 120
    killed = False
    while time.monotonic() < deadline and proc.poll() is None:
        if (store / "zarr.json").exists():
            try:
                done = completed(store)
            except Exception:  # metadata being written
                done = np.zeros(1, bool)
            if done.any():
                proc.send_signal(signal.SIGKILL)
                killed = True
                break
        time.sleep(0.02)
    proc.wait(timeout=30)
    assert killed, "the generator finished before it could be killed"
    partial = completed(store)
    assert 0 < partial.sum() < partial.size, partial
    rerun = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert "computed" in rerun.stdout
    resumed = open_store(store)
    whole = open_store(cfg.out / "train.zarr")  # the same chunks, one uninterrupted run
    for name, value in whole.arrays().items():
        np.testing.assert_array_equal(getattr(resumed, name), value, err_msg=name)


def test_command_line_errors(tiny, tmp_path, capsys):
    assert main(["--configs", "31", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "43 configurations up to rotation" in err and "13 of them" in err
    assert main(["--out", str(tmp_path), "--sim", "substeps=0", *TINY_ARGS]) == 2
    assert "SimSettings.substeps must be an integer >= 1" in capsys.readouterr().err
    cfg, _ = tiny
    # the existing tiny store was made with seed 5: seed 6 must be refused
    changed = [a if a != "5" else "6" for a in TINY_ARGS]
    assert main(["--out", str(cfg.out), "--splits", "valid", "--chunk", str(CHUNK), *changed]) == 2
    err = capsys.readouterr().err
    assert "seed: existing 5, requested 6" in err and "--overwrite" in err
    # the same arguments resume a complete store (other workers and simulator threads
    # are no change of content): nothing to compute
    same = ["--out", str(cfg.out), "--splits", "valid", "--chunk", str(CHUNK), *TINY_ARGS,
            "--workers", "2", "--sim", "cpu_threads=1"]  # fmt: skip
    assert main([*same, "--report", str(tmp_path / "run.json")]) == 0
    assert "0 finger trials simulated" in capsys.readouterr().out
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["splits"][0] | {"wall_s": 0} == {
        "split": "valid", "samples": 1, "computed": 0, "finger_trials": 0, "wall_s": 0,
    }  # fmt: skip
    assert summary["device"] == "cpu" and summary["machine"]["cpus"] >= 1
