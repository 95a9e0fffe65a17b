"""ClosedLoop: stepping one command at a time gives run's trajectories, batched over
episodes, for hands and bare fingers; snapshots branch episodes; bad input is named."""

import numpy as np
import pytest

from softsim.closed_loop import MAX_PULL_MM, ClosedLoop, Observation, Snapshot
from softsim.hand import hand_nodes
from softsim.mesh import finger_mesh
from softsim.solver import FingerSimulator, SimConfig

MESH = finger_mesh()
FIXED = SimConfig(pull_per_step=0.0)  # every frame at substeps, as run with any command
E = np.array([[4e5, 8e5], [6e5, 4e5], [8e5, 8e5]])  # 3 episodes x 2 fingers
NU = np.array([[0.3, 0.45], [0.45, 0.45], [0.3, 0.3]])
FRAMES = 6


def _commands(
    seed: int, episodes: int, fingers: int, frames: int, top: float, start: bool = False
) -> np.ndarray:
    """Random smooth commands [E, F, T] mm in [0, top] (``start``: from 0 at the first frame,
    slowly)."""
    rng = np.random.default_rng(seed)
    t = np.arange(1 if start else 0, frames + (1 if start else 0)) / 8.0
    freq = rng.uniform(0.3, 0.8 if start else 1.0, (episodes, fingers, 1))
    phase = 0.0 if start else rng.uniform(0, 2 * np.pi, (episodes, fingers, 1))
    return top * 0.5 * (1 - np.cos(2 * np.pi * freq * t + phase))


def _stepped(sim: ClosedLoop, commands: np.ndarray) -> list[Observation]:
    """``sim`` reset, then stepped through ``commands`` [E, F, T] mm."""
    out = [sim.reset()]
    for k in range(commands.shape[2]):
        out.append(sim.step(commands[:, :, k]))
    return out


@pytest.fixture(scope="module")
def fingers():
    """Bare fingers: 3 episodes of 2, the loop and run on the same commands."""
    cmd = _commands(1, 3, 2, FRAMES, MAX_PULL_MM)
    sim = ClosedLoop(E, NU, settings=FIXED)
    obs = _stepped(sim, cmd)
    ref = FingerSimulator(MESH, FIXED).run(E.ravel(), NU.ravel(), cmd.reshape(6, FRAMES) * 1e-3)
    return sim, cmd, obs, ref


def test_stepping_equals_run_for_a_batch_of_episodes(fingers):
    sim, cmd, obs, ref = fingers
    assert (sim.episodes, sim.fingers, sim.nodes, sim.steps) == (3, 2, 6, 4)
    assert np.all(ref.substeps == sim.steps)
    for k in range(FRAMES):
        o = obs[k + 1]
        assert o.frame == k + 1 and o.keypoints.dtype == np.float32
        assert o.keypoints.shape == (3, 6, 3) and o.tension.shape == (3, 2)
        # finger f of episode e is trial 2 e + f of run; node 3 f + phalanx
        want = ref.keypoints[:, k].reshape(3, 2, 3, 3).astype(np.float64) * 1e3
        np.testing.assert_array_equal(o.keypoints, want.reshape(3, 6, 3).astype(np.float32))
        np.testing.assert_array_equal(o.tension, ref.tension[:, k].reshape(3, 2))
        np.testing.assert_array_equal(o.commands, cmd[:, :, k])
    assert np.abs(obs[-1].keypoints - obs[0].keypoints).max() > 5.0  # the tips moved (mm)


def test_reset_is_the_settled_state_and_starts_again(fingers):
    sim, cmd, obs, _ = fingers
    settled = np.stack(
        [
            MESH.keypoints(sim.simulator.settled(a, b))
            for a, b in zip(E.ravel(), NU.ravel(), strict=True)
        ]
    )
    np.testing.assert_allclose(obs[0].keypoints, settled.reshape(3, 6, 3) * 1e3, atol=1e-4)
    assert obs[0].frame == 0 and not obs[0].tension.any() and not obs[0].commands.any()
    again = _stepped(sim, cmd)
    for a, b in zip(again, obs, strict=True):
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        np.testing.assert_array_equal(a.tension, b.tension)


def test_hands_in_the_hand_frame_with_adaptive_steps():
    """Two 3-finger hands on different slots, slow commands (run takes 2 steps per frame
    for them) and max_change at their largest change: the same steps, and the hand's
    nodes are run's keypoints placed by hand_nodes."""
    slots = np.array([[0, 4, 8], [1, 2, 7]])
    e, nu = np.array([5e5, 9e5]), np.array([0.4, 0.3])
    cmd = _commands(2, 2, 3, FRAMES, 0.3 * MAX_PULL_MM, start=True)
    change = np.abs(np.diff(cmd, axis=2, prepend=0.0)).max()
    sim = ClosedLoop(e, nu, slots=slots, max_change=change)
    assert sim.steps == 2
    obs = _stepped(sim, cmd)
    trials = FingerSimulator(MESH).run(
        np.repeat(e, 3), np.repeat(nu, 3), cmd.reshape(6, FRAMES) * 1e-3
    )
    assert np.all(trials.substeps == 2)
    for i in range(2):
        kp = trials.keypoints.reshape(2, 3, FRAMES, 3, 3)[i].astype(np.float64)
        nodes = hand_nodes(kp, slots[i]) * 1e3  # [T, 9, 3] mm
        for k in range(FRAMES):
            np.testing.assert_allclose(obs[k + 1].keypoints[i], nodes[k], rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="max_change"):
        sim.step(np.full((2, 3), min(MAX_PULL_MM, cmd[:, :, -1].max() + 2 * change)))


def test_a_snapshot_branches_an_episode_into_copies(fingers):
    """Episodes 0 and 2 after 3 frames, each branched into two copies that go on with
    different commands in a loop of 4 episodes: each copy equals run over the joined
    commands; restoring into the source loop continues it as if never interrupted."""
    sim, cmd, obs, _ = fingers
    sim.reset()
    for k in range(3):
        sim.step(cmd[:, :, k])
    snap = sim.snapshot()
    assert isinstance(snap, Snapshot) and snap.episodes == 3 and snap.frame == 3
    tail = _commands(7, 4, 2, 3, MAX_PULL_MM)
    branches = ClosedLoop(np.full((4, 2), 6e5), np.full((4, 2), 0.4), settings=FIXED)
    source = np.array([0, 0, 2, 2])
    restored = branches.restore(snap, source)
    np.testing.assert_array_equal(restored.keypoints, obs[3].keypoints[source])
    assert restored.frame == 3
    out = [branches.step(tail[:, :, k]) for k in range(3)]
    joined = np.concatenate([cmd[source][:, :, :3], tail], axis=2)  # [4, 2, 6]
    e, nu = E[source].ravel(), NU[source].ravel()
    ref = FingerSimulator(MESH, FIXED).run(e, nu, joined.reshape(8, 6) * 1e-3)
    for k in range(3):
        want = (ref.keypoints[:, 3 + k].astype(np.float64) * 1e3).astype(np.float32)
        np.testing.assert_array_equal(out[k].keypoints, want.reshape(4, 6, 3))
        np.testing.assert_array_equal(out[k].tension, ref.tension[:, 3 + k].reshape(4, 2))
    assert np.abs(out[-1].keypoints[0] - out[-1].keypoints[1]).max() > 0.5  # branches differ
    # back into the source loop: it continues exactly
    for k in range(3, 5):
        sim.step(cmd[:, :, k])
    sim.restore(snap)
    for k in range(3, 5):
        o = sim.step(cmd[:, :, k])
        np.testing.assert_array_equal(o.keypoints, obs[k + 1].keypoints)


def test_threads_and_chunks_do_not_change_the_trajectory(fingers):
    """One part in one thread, or two parts (or more) in two threads: the same bits."""
    _, cmd, obs, _ = fingers
    for threads in (1, 2):
        with ClosedLoop(E, NU, settings=SimConfig(pull_per_step=0.0, cpu_threads=threads)) as sim:
            assert len(sim._parts) == threads
            last = _stepped(sim, cmd)[-1]
        np.testing.assert_array_equal(last.keypoints, obs[-1].keypoints)
        np.testing.assert_array_equal(last.tension, obs[-1].tension)


def test_bad_input_is_named(fingers):
    sim, *_ = fingers
    sim.reset()
    with pytest.raises(ValueError, match=r"commands must be \[E=3, F=2\]"):
        sim.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        sim.step(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match=r"in \[0, 13\] mm"):
        sim.step(np.full((3, 2), MAX_PULL_MM + 0.1))
    with pytest.raises(ValueError, match=r"in \[0, 13\] mm"):
        sim.step(np.full((3, 2), -0.1))
    with pytest.raises(ValueError, match=r"\[E, F\] \(no slots"):
        ClosedLoop([6e5], [0.4])
    with pytest.raises(ValueError, match="slots has 3"):
        ClosedLoop(np.full((2, 2), 6e5), np.full((2, 2), 0.4), slots=[0, 1, 2])
    with pytest.raises(ValueError, match="poisson_ratio"):
        ClosedLoop(np.full((2, 2), 6e5), np.full((3, 2), 0.4))
    with pytest.raises(ValueError, match="slots must be distinct"):
        ClosedLoop([6e5], [0.4], slots=[1, 1])
    with pytest.raises(ValueError, match="max_change"):
        ClosedLoop(E, NU, max_change=0.0)
    snap = sim.snapshot()
    with pytest.raises(ValueError, match="source must be in"):
        sim.restore(snap, [0, 1, 3])
    with pytest.raises(ValueError, match=r"source must be int \[3\]"):
        sim.restore(snap, [0, 1])
    other = ClosedLoop(E[:1], NU[:1], settings=SimConfig())
    with pytest.raises(ValueError, match="snapshot comes from a loop with other"):
        other.restore(snap, [0])
    with pytest.raises(ValueError, match="give source"):
        ClosedLoop(E[:1], NU[:1], settings=FIXED).restore(snap)


def test_an_unstable_finger_stops_the_loop_until_reset():
    sim = ClosedLoop([[6e5]], [[0.45]], settings=SimConfig(substeps=1, iterations=1))
    sim.reset()
    with pytest.raises(FloatingPointError, match=r"SimConfig\.substeps.*episode-major"):
        for _ in range(3):
            sim.step([[MAX_PULL_MM]])
    with pytest.raises(RuntimeError, match="reset"):
        sim.step([[0.0]])
    assert sim.reset().frame == 0
