"""End-to-end generation on a tiny protocol: stores, shuffles, packing of chunks into
simulator calls, resume after SIGKILL, errors."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softsim.chunks import Chunk, calls_per_chunk, locate_finger, pack_chunks
from softsim.cli import settings_with
from softsim.generate import (
    CUDA_FINGERS_PER_CALL,
    GenerateConfig,
    _open_split,
    _Simulators,
    generate,
    main,
    simulate_chunk,
    split_attrs,
)
from softsim.hand import hand_edges
from softsim.machine import cpu_model
from softsim.mesh import FingerGeometry, finger_mesh
from softsim.protocol import SPLITS, ProtocolConfig, split_plan
from softsim.settings import EXECUTION_FIELDS, SimConfig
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
    run = generate(cfg)
    return cfg, run


def test_every_split_opens_and_validates(tiny):
    _, run = tiny
    assert [r.split for r in run.splits] == list(SPLITS)
    # CPU default: one chunk per simulator call
    assert run.fingers_per_call == 0
    assert run.calls == sum(-(-r.samples // CHUNK) for r in run.splits)
    # babbling takes the fewest steps per frame, and the early stop skips some of their
    # Newton iterations
    settings = SimConfig()
    assert run.substeps_per_frame == settings.min_substeps
    assert 1.0 <= run.newton_iterations_per_step < settings.iterations_at(settings.min_substeps)
    for r in run.splits:
        assert r.calls == -(-r.samples // CHUNK)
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


def test_a_store_made_on_another_device_resumes_here(tiny, tmp_path):
    """The device is execution detail (CUDA and CPU agree to ~1e-14 m): a split whose store
    records CUDA is finished on the CPU, and its other attributes are still compared."""
    import zarr

    cfg, _ = tiny
    out = tmp_path / "moved"
    first = dataclasses.replace(cfg, out=out, splits=("valid",))
    generate(first)
    group = zarr.open_group(out / "valid.zarr", mode="r+")
    execution = dict(group.attrs["execution"])
    assert execution["device"] == "cpu" and "device" not in group.attrs
    group.attrs["execution"] = {**execution, "device": "cuda"}
    assert completed(out / "valid.zarr").all()
    again = generate(first)
    assert [s.computed for s in again.splits] == [0]
    other = dataclasses.replace(first, protocol=dataclasses.replace(TINY, seed=6))
    with pytest.raises(ValueError, match="seed"):
        generate(other)


def test_the_band_solver_changes_speed_not_results(tiny, tmp_path):
    """band_solver="warp" (the Warp factor kernels on the CPU) writes the stores of the
    default (the C++ ones) to float32 rounding, and records itself as execution detail."""
    cfg, run = tiny
    out = tmp_path / "warp"
    generate(dataclasses.replace(cfg, out=out, splits=("valid",), band_solver="warp"))
    ref = open_store(next(r.path for r in run.splits if r.split == "valid"))
    got = open_store(out / "valid.zarr")
    np.testing.assert_allclose(got.positions, ref.positions, rtol=0, atol=1e-6)
    assert got.attrs["execution"]["band_solver"] == "warp"
    assert ref.attrs["execution"]["band_solver"] == "auto"
    with pytest.raises(ValueError, match="band_solver must be 'auto', 'native' or 'warp'"):
        generate(dataclasses.replace(cfg, out=tmp_path / "bad", band_solver="cholmod"))


@pytest.mark.parametrize(
    ("splits", "batch"),
    [(["train"], "0"), (["train", "valid"], "8")],
    ids=["chunk-per-call", "packed"],
)
def test_resume_after_sigkill_equals_an_uninterrupted_run(tiny, tmp_path, splits, batch):
    # packed: calls [train 0..1] and [train 2, valid 0] (4 fingers a hand, 8 per call);
    # the kill lands after the first call's chunk is written
    cfg, _ = tiny
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "softsim.generate", "--out", str(out), "--splits", *splits,
            "--chunk", str(CHUNK), "--workers", "1", "--batch", batch, *TINY_ARGS]  # fmt: skip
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
    # the pending chunks (train 2 and, when packed, valid 0) were simulated in one call
    assert " 1 simulator call " in rerun.stdout, rerun.stdout
    for split in splits:  # the uninterrupted run made the same chunks, one per call
        resumed, whole = open_store(out / f"{split}.zarr"), open_store(cfg.out / f"{split}.zarr")
        for name, value in whole.arrays().items():
            np.testing.assert_array_equal(getattr(resumed, name), value, err_msg=name)


def test_command_line_errors(tiny, tmp_path, capsys):
    assert main(["--configs", "31", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "43 configurations up to rotation" in err and "13 of them" in err
    assert main(["--out", str(tmp_path), "--sim", "substeps=0", *TINY_ARGS]) == 2
    assert "SimConfig.substeps must be an integer >= 1" in capsys.readouterr().err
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
    assert summary["splits"][0] | {"wall_s": 0, "finished_s": 0} == {
        "split": "valid", "samples": 1, "computed": 0, "finger_trials": 0, "calls": 0,
        "wall_s": 0, "finished_s": 0,
    }  # fmt: skip
    assert summary["calls"] == 0 and "share" in summary["wall_s_attribution"]
    assert summary["newton_iterations_per_step"] is None  # nothing simulated
    assert summary["substeps_per_frame"] is None
    assert summary["cpu_s"] >= 0
    assert summary["device"] == "cpu" and summary["machine"]["cpus"] >= 1
    assert summary["machine"]["cpu"] == cpu_model()  # the model's name, not "" on Linux


@given(
    fingers=st.lists(st.integers(1, 40), min_size=0, max_size=30),
    limit=st.integers(0, 64),
)
@settings(max_examples=300, deadline=None)
def test_pack_chunks_covers_every_chunk_once_within_the_limit(fingers, limit):
    packs = pack_chunks(fingers, limit)
    assert packs == pack_chunks(list(fingers), limit)  # deterministic
    order = [i for p in packs for i in p.chunks]
    assert order == list(range(len(fingers)))  # every chunk exactly once, in order
    for k, p in enumerate(packs):
        total = sum(fingers[i] for i in p.chunks)
        # the calls tile the pack's concatenated trials [0, total)
        assert p.calls[0][0] == 0 and p.calls[-1][1] == total
        assert all(a < b for a, b in p.calls)
        assert all(b == a2 for (_, b), (a2, _) in zip(p.calls, p.calls[1:], strict=False))
        if limit == 0:
            assert len(p.chunks) == 1 and len(p.calls) == 1  # a chunk per call
            continue
        assert all(b - a <= limit for a, b in p.calls)  # no call above the limit
        assert len(p.chunks) == 1 or len(p.calls) == 1  # only a lone chunk is cut
        if k + 1 < len(packs):  # next fit: the next chunk did not fit
            assert total + fingers[packs[k + 1].chunks[0]] > limit


def test_pack_chunks_examples_and_errors():
    # the paper's seven splits at 64 hands a chunk, 4 (test_fingers 3) fingers a hand
    paper = {"train": 1080, "valid": 120, "test_base": 208, "test_motion": 360,
             "test_config": 468, "test_fingers": 228, "test_shuffle": 360}  # fmt: skip
    chunks = [
        Chunk(s, a, min(a + 64, n), 3 if s == "test_fingers" else 4)
        for s, n in paper.items()
        for a in range(0, n, 64)
    ]
    assert sum(c.fingers for c in chunks) == 11068
    (one,) = pack_chunks([c.fingers for c in chunks], CUDA_FINGERS_PER_CALL)
    assert one.calls == ((0, 11068),) and len(one.chunks) == len(chunks)
    assert len(pack_chunks([c.fingers for c in chunks], 0)) == len(chunks)
    packs = pack_chunks([256, 256, 100, 300, 200], 512)
    assert [(p.chunks, p.calls) for p in packs] == [
        ((0, 1), ((0, 512),)), ((2, 3), ((0, 400),)), ((4,), ((0, 200),)),
    ]  # fmt: skip
    assert pack_chunks([10, 25], 8)[1].calls == ((0, 8), (8, 16), (16, 24), (24, 25))
    cs = [Chunk("train", 0, 1, 4), Chunk("valid", 0, 1, 4), Chunk("test_base", 0, 3, 4)]
    assert calls_per_chunk(pack_chunks([c.fingers for c in cs], 8), cs) == [{0}, {0}, {1, 2}]
    with pytest.raises(ValueError, match="limit must be an integer >= 0"):
        pack_chunks([1], -1)
    with pytest.raises(ValueError, match=r"fingers\[1\] must be an integer >= 1"):
        pack_chunks([1, 0], 4)


def test_fingers_per_call_defaults_by_device():
    assert GenerateConfig(device="cuda:0").fingers_per_call == CUDA_FINGERS_PER_CALL == 16384
    assert GenerateConfig(device="cpu").fingers_per_call == 0  # a chunk per call
    assert GenerateConfig(device="cuda", batch_fingers=0).fingers_per_call == 0
    assert GenerateConfig(device="cpu", batch_fingers=512).fingers_per_call == 512
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="batch_fingers must be None or an integer >= 0"):
            GenerateConfig(batch_fingers=bad)


def test_locate_finger_names_split_sample_and_finger():
    members = [Chunk("train", 2, 4, 4), Chunk("test_fingers", 0, 2, 3)]
    assert locate_finger(members, 0) == ("train", 2, 0)
    assert locate_finger(members, 7) == ("train", 3, 3)
    assert locate_finger(members, 8) == ("test_fingers", 0, 0)
    assert locate_finger(members, 13) == ("test_fingers", 1, 2)
    with pytest.raises(ValueError, match=r"index must be in 0\.\.13"):
        locate_finger(members, 14)


@pytest.mark.parametrize(
    ("batch", "splits", "workers"),
    [(10, SPLITS, 2), (7, ("test_fingers", "valid", "train"), 1)],
    ids=["chunks-packed-2-workers", "chunks-cut"],
)
def test_packed_generation_writes_the_split_by_split_stores(
    tiny, tmp_path, monkeypatch, batch, splits, workers
):
    # chunks of 8, 4, 6 or 3 trials; 10: packed across splits; 7: calls [test_fingers 0..1],
    # [test_fingers 2, valid 0], [train 0..1] cut in 7 + 1, [train 2]
    from softsim.solver import FingerSimulator

    sizes: list[int] = []

    def counted(self, youngs_modulus, *args, **kwargs):
        sizes.append(len(youngs_modulus))
        return real(self, youngs_modulus, *args, **kwargs)

    real = FingerSimulator.run
    monkeypatch.setattr(FingerSimulator, "run", counted)
    ref, _ = tiny
    cfg = dataclasses.replace(
        ref, out=tmp_path, splits=splits, batch_fingers=batch, workers=workers
    )
    run = generate(cfg)
    assert run.calls == len(sizes) and max(sizes) <= batch
    assert sum(sizes) == sum(r.finger_trials for r in run.splits)
    assert run.calls < sum(r.calls for r in run.splits)  # some calls held several splits
    assert len(sizes) < sum(-(-r.samples // CHUNK) for r in run.splits) or batch < 8
    if workers == 1:  # shares of sequential packs add up to at most the wall time
        assert sum(r.wall_s for r in run.splits) <= run.wall_s
    assert run.cpu_s is not None and run.cpu_s > 0  # the simulation's threads' CPU time
    for split in splits:
        packed = open_store(tmp_path / f"{split}.zarr")
        whole = open_store(ref.out / f"{split}.zarr")
        assert packed.attrs["execution"]["batch_fingers"] == batch
        for name, value in whole.arrays().items():
            np.testing.assert_array_equal(getattr(packed, name), value, err_msg=(split, name))


def test_an_unstable_finger_is_named_by_split_and_sample(tiny, tmp_path, monkeypatch, capsys):
    from softsim.solver import FingerSimulator

    calls: list[int] = []

    message = "finger 5 (youngs_modulus=5e+05 Pa) became unstable"

    def unstable(self, youngs_modulus, poisson_ratio, cable, fps=8.0, record_vertices=False):
        calls.append(len(youngs_modulus))
        if len(calls) == 2:  # the second call: [train 2, valid 0]
            raise FloatingPointError(message)
        return real(self, youngs_modulus, poisson_ratio, cable, fps, record_vertices)

    real = FingerSimulator.run
    monkeypatch.setattr(FingerSimulator, "run", unstable)
    args = ["--out", str(tmp_path), "--splits", "train", "valid", "--chunk", "2",
            "--batch", "8", *TINY_ARGS]  # fmt: skip
    assert main(args) == 3
    err = capsys.readouterr().err
    assert "unstable in valid, sample 0, finger 1 (trial 5 of the pack): finger 5" in err, err
    assert calls == [8, 8]
    assert completed(tmp_path / "train.zarr").tolist() == [True, True, False]
    assert completed(tmp_path / "valid.zarr").tolist() == [False]
    # a message that names no trial (the static solve's finger is a material's): the pack
    message, calls[:] = "finger 0 (...) became unstable in the static solve: ...", [1]
    assert main(args) == 3  # resumes: the one pending pack fails again
    err = capsys.readouterr().err
    assert "pack of train samples 2..2, valid samples 0..0: finger 0 (...)" in err, err


def test_the_device_does_not_change_the_data(tiny, tmp_path):
    """The settings alone decide the physics: a run on CUDA takes the same SimConfig as one
    on the CPU (none of them depends on the device), so its store records the same
    ``simulator`` attributes, the device only under ``execution`` (which a resume does not
    compare): a CPU-made store is resumed by a CUDA run without complaint."""
    ref, _ = tiny
    attrs = {}
    for device in ("cpu", "cuda"):
        cfg = dataclasses.replace(ref, device=device)
        sims = types.SimpleNamespace(
            settings=settings_with(cfg.sim_overrides),
            geometry=FingerGeometry(),
            mesh=finger_mesh(FingerGeometry(), resolution=cfg.resolution),
        )
        attrs[device] = split_attrs("train", cfg, sims)
    assert attrs["cpu"]["simulator"] == attrs["cuda"]["simulator"]
    assert attrs["cpu"]["simulator"]["pull_per_step"] == SimConfig().pull_per_step
    assert attrs["cpu"]["execution"]["device"] == "cpu"
    assert attrs["cuda"]["execution"]["device"] == "cuda"
    explicit = dataclasses.replace(ref, device="cuda", sim_overrides={"pull_per_step": 0.0})
    sims.settings = settings_with(explicit.sim_overrides)
    assert split_attrs("train", explicit, sims)["simulator"]["pull_per_step"] == 0.0
    assert not [k for k in EXECUTION_FIELDS if k in attrs["cpu"]["simulator"]]
    shutil.copytree(ref.out / "train.zarr", tmp_path / "train.zarr")
    sims.settings = settings_with({})
    resumed = _open_split("train", dataclasses.replace(ref, out=tmp_path, device="cuda"), sims)
    assert resumed.report.computed == 0 and not resumed.chunks  # accepted, and complete
