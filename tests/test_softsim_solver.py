"""FingerSimulator: API contract, input validation, cable behaviour, robustness, batching."""

import hypothesis
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import softsim.settings
from softsim.cable import MAX_PULL
from softsim.mesh import finger_mesh
from softsim.solver import PREDICTORS, FingerSimulator, SimConfig, SimResult, available_cpus


@pytest.fixture(scope="module")
def sim():
    return FingerSimulator(finger_mesh(resolution=1), SimConfig(), device="cpu")


@pytest.fixture(scope="module")
def held_pulls(sim):
    """Four fingers, each pulled to a fraction of MAX_PULL over a frame and held 1.5 s."""
    levels = np.array([0.25, 0.5, 0.75, 1.0]) * MAX_PULL
    cable = np.repeat(levels[:, None], 12, axis=1)
    return sim.run(np.full(4, 6e5), np.full(4, 0.45), cable)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"substeps": 0}, "substeps"),
        ({"iterations": 0}, "iterations"),
        ({"substeps": 2.5}, "substeps"),
        ({"gravity": -1.0}, "gravity"),
        ({"density": -5.0}, "density"),
        ({"rayleigh_stiffness": -0.1}, "rayleigh_stiffness"),
        ({"settle_tolerance": 0.0}, "settle_tolerance"),
        ({"newton_tolerance": -1e-5}, "newton_tolerance"),
        ({"newton_tolerance": float("nan")}, "newton_tolerance"),
        ({"pull_per_step": -0.01}, "pull_per_step"),
        ({"pull_per_step": float("inf")}, "pull_per_step"),
        ({"min_substeps": 0}, "min_substeps"),
    ],
)
def test_settings_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        SimConfig(**kwargs)


def test_cpu_threads_default_to_the_cpus_the_process_may_use(monkeypatch):
    monkeypatch.setattr(
        softsim.settings.os, "sched_getaffinity", lambda pid: {0, 3, 5}, raising=False
    )
    assert available_cpus() == 3 and SimConfig().cpu_threads == 3
    assert SimConfig(cpu_threads=1).cpu_threads == 1
    monkeypatch.delattr(softsim.settings.os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(softsim.settings.os, "cpu_count", lambda: None)
    assert available_cpus() == 1


@pytest.mark.parametrize(
    ("e", "nu", "cable", "fps", "name"),
    [
        ([-6e5], [0.45], np.zeros((1, 2)), 8.0, "youngs_modulus"),
        ([6e5], [0.5], np.zeros((1, 2)), 8.0, "poisson_ratio"),
        ([6e5], [-1.2], np.zeros((1, 2)), 8.0, "poisson_ratio"),
        ([6e5, 6e5], [0.45], np.zeros((2, 2)), 8.0, "poisson_ratio"),
        ([6e5], [0.45], np.zeros((2, 2)), 8.0, "cable"),
        ([6e5], [0.45], -np.ones((1, 2)) * 1e-3, 8.0, "cable"),
        ([6e5], [0.45], np.full((1, 2), np.nan), 8.0, "cable"),
        ([6e5], [0.45], np.zeros((1, 2)), 0.0, "fps"),
    ],
)
def test_run_validation(sim, e, nu, cable, fps, name):
    with pytest.raises(ValueError, match=name):
        sim.run(e, nu, cable, fps=fps)


def test_zero_command_is_the_settled_rest_shape(sim):
    res = sim.run([6e5], [0.45], np.zeros((1, 4)), record_vertices=True)
    assert isinstance(res, SimResult)
    assert res.keypoints.shape == (1, 4, 3, 3) and res.keypoints.dtype == np.float32
    assert res.tension.shape == (1, 4) and res.vertices.shape == (1, 4, sim.mesh.num_vertices, 3)
    settled = sim.settled(6e5, 0.45)
    np.testing.assert_allclose(
        res.vertices[0], np.broadcast_to(settled, (4, *settled.shape)), atol=1e-7
    )
    np.testing.assert_array_equal(res.tension, 0.0)
    # gravity (-z) stretches the hanging finger a little (the notches make it lean
    # a fraction of a millimetre); nothing moves sideways
    sag = sim.mesh.keypoints() - sim.mesh.keypoints(settled)
    assert np.all(sag[:, 2] > 0) and sag[2, 2] < 1e-3
    assert np.abs(sag[:, 0]).max() < 1e-3
    np.testing.assert_allclose(sag[:, 1], 0.0, atol=1e-9)
    # the keypoints are the vertices interpolated
    np.testing.assert_allclose(res.keypoints[0], sim.mesh.keypoints(res.vertices[0]), atol=1e-7)


def test_pull_bends_toward_the_palm_monotonically(held_pulls):
    res = held_pulls
    tip_x = res.keypoints[:, -1, 2, 0]
    assert np.all(np.diff(tip_x) > 1e-3) and tip_x[0] > 0  # toward +x, more with more pull
    assert np.all(res.tension >= 0)
    assert np.all(np.diff(res.tension[:, -1]) > 0)
    # symmetric finger, cable in its mid-plane: no sideways motion
    np.testing.assert_allclose(res.keypoints[..., 1], 0.0, atol=1e-6)


def test_full_pull_sweeps_like_the_sofa_data(sim, held_pulls):
    """MAX_PULL moves the keypoints as far as in the authors' SOFA data (DESIGN.md section 2)."""
    res = held_pulls
    rest = sim.mesh.keypoints(sim.settled(6e5, 0.45))
    sweep = np.linalg.norm(res.keypoints[-1, -1] - rest, axis=-1) * 1e3  # mm
    assert 4.0 < sweep[0] < 6.0  # proximal, about 5 mm
    assert 17.0 < sweep[1] < 21.0  # middle, about 18-20 mm
    assert 40.0 < sweep[2] < 45.0  # distal, about 40-45 mm
    spacing = np.linalg.norm(np.diff(rest, axis=0), axis=-1) * 1e3
    assert np.all((spacing > 27) & (spacing < 30))


def test_batch_invariance_and_determinism(sim):
    rng = np.random.default_rng(7)
    b, frames = 64, 1
    e = rng.uniform(3e5, 1.2e6, b)
    nu = rng.uniform(0.3, 0.49, b)
    cable = rng.uniform(0, MAX_PULL / 2, (b, frames))
    batch = sim.run(e, nu, cable)
    for k in (0, 37, 63):
        alone = sim.run(e[k : k + 1], nu[k : k + 1], cable[k : k + 1])
        np.testing.assert_allclose(alone.keypoints[0], batch.keypoints[k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(alone.tension[0], batch.tension[k], rtol=1e-5, atol=1e-6)
    again = sim.run(e[:2], nu[:2], cable[:2])
    np.testing.assert_array_equal(again.keypoints, sim.run(e[:2], nu[:2], cable[:2]).keypoints)


def test_parameter_range_full_pull_at_1hz_is_stable(sim):
    """Every elasticity corner, a full 1 Hz pull and a sudden release: finite, no inversion."""
    e = np.array([3e5, 3e5, 1.2e6, 1.2e6])
    nu = np.array([0.3, 0.49, 0.3, 0.49])
    t = np.arange(14) / 8.0
    pull = MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t))
    pull[9:] = 0.0  # released within one frame
    res = sim.run(e, nu, np.repeat(pull[None], 4, axis=0))  # raises on NaN or inversion
    assert np.all(np.isfinite(res.keypoints)) and np.all(res.tension >= 0)
    assert np.all(res.keypoints[:, 4, 2, 0] > 0.02)  # bent at full pull
    assert np.all(res.tension[:, 10:] == 0)  # a released cable goes slack


def test_square_wave_command_is_stable_at_every_corner(sim):
    """Full pull within one frame, held, released within one frame, pulled again: the
    harshest command (6 steps x 1 iteration from an extrapolating predictor inverts an
    element here at 3e5/0.49; docs/simulator.md, Convergence)."""
    e = np.array([3e5, 3e5, 1.2e6, 1.2e6])
    nu = np.array([0.3, 0.49, 0.3, 0.49])
    wave = np.array([0, 1, 1, 1, 1, 0, 0, 0, 0, 1, 0, 1, 0, 0], float) * MAX_PULL
    res = sim.run(e, nu, np.repeat(wave[None], 4, axis=0))  # raises on NaN or inversion
    assert np.all(np.isfinite(res.keypoints)) and np.all(res.tension >= 0)
    assert np.all(res.keypoints[:, 4, 2, 0] > 0.02)  # bent while held


def test_unstable_setting_names_the_parameter():
    coarse = FingerSimulator(finger_mesh(), SimConfig(substeps=1, iterations=1))
    with pytest.raises(FloatingPointError, match=r"SimConfig\.substeps"):
        coarse.run([6e5], [0.45], np.full((1, 3), 3 * MAX_PULL))


@pytest.fixture(scope="module")
def smooth_trial(sim):
    """A full pull and release over 1.5 s (12 frames) at the soft and the stiff corner,
    and its 16 x 8 reference (4x the production steps and iterations)."""
    t = np.arange(12) / 8.0
    cable = np.repeat((MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t / 1.5)))[None], 2, axis=0)
    e, nu = np.array([3e5, 1.2e6]), np.array([0.3, 0.49])
    fine = FingerSimulator(
        sim.mesh, SimConfig(substeps=16, iterations=8, newton_tolerance=0.0), device="cpu"
    )
    return e, nu, cable, fine.run(e, nu, cable)


@pytest.mark.parametrize(
    "settings",
    [SimConfig(predictor=p) for p in PREDICTORS] + [SimConfig(predict_tension=True)],
    ids=lambda s: f"{s.predictor}{'+T' if s.predict_tension else ''}",
)
def test_every_predictor_converges_on_a_smooth_pull(sim, smooth_trial, settings):
    """The predictor is only a step's first Newton iterate: on a smooth command every one
    stays within the convergence bound (2 % of the tip's travel) of the 16 x 8 run
    (measured: 0.67-0.70 %, linear 1.43 %)."""
    e, nu, cable, fine = smooth_trial
    out = FingerSimulator(sim.mesh, settings, device="cpu").run(e, nu, cable)
    assert np.isfinite(out.keypoints).all() and (out.tension >= 0).all()
    travel = np.abs(fine.keypoints[:, :, -1] - fine.keypoints[:, :1, -1]).max()
    assert travel > 0.03  # the tip moves several centimetres
    assert np.abs(out.keypoints - fine.keypoints).max() < 0.02 * travel


@hypothesis.settings(max_examples=200, deadline=None)
@given(
    cable=hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=6),
        elements=st.floats(0.0, MAX_PULL),
    ),
    pull_per_step=st.floats(0.01, 0.5),
    low=st.integers(1, 6),
    high=st.integers(1, 6),
)
def test_steps_per_frame_are_the_fewest_that_keep_each_step_within_pull_per_step(
    cable, pull_per_step, low, high
):
    """The defining property on arbitrary commands: the count lies in [min_substeps,
    substeps]; below substeps every step's share of the largest frame change is within
    pull_per_step (to rounding), and one step fewer would not be (unless at the floor)."""
    s = SimConfig(substeps=high, min_substeps=low, pull_per_step=pull_per_step)
    steps = s.steps_per_frame(cable)
    change = np.abs(np.diff(cable, axis=1, prepend=0.0)).max(axis=1) / MAX_PULL
    assert steps.shape == (len(cable),)
    assert np.all(steps >= min(low, high)) and np.all(steps <= high)
    ok = change <= pull_per_step * steps * (1 + 1e-6) + 1e-12
    assert np.all(ok | (steps == high))
    floor = steps == min(low, high)
    assert np.all(floor | (change > pull_per_step * (steps - 1) * (1 - 1e-6)))


def test_steps_per_frame_follow_the_largest_change_of_the_command():
    s = SimConfig()  # 2 to 4 steps per frame, 0.06 MAX_PULL per step
    assert (s.min_substeps, s.substeps, s.pull_per_step) == (2, 4, 0.06)
    d = s.pull_per_step * MAX_PULL
    cable = np.array(
        [
            [0.5 * d, 0.5 * d, 0.5 * d, 0.5 * d],  # 0.5 d from 0 before frame 0: the fewest
            [2 * d, 2 * d, 2 * d, 2 * d],  # exactly 2 d in the first frame
            [0, 0, 2.5 * d, 2.5 * d],
            [3 * d, 3 * d, 3 * d, 3 * d],
            [2 * d, 2 * d, 5.5 * d, 2 * d],  # a release counts as much as a pull
            [0, 0, 0, MAX_PULL],  # faster than 4 steps allow: capped at substeps
        ]
    )
    np.testing.assert_array_equal(s.steps_per_frame(cable), [2, 2, 3, 3, 4, 4])
    np.testing.assert_array_equal(SimConfig(pull_per_step=0.0).steps_per_frame(cable), 4)
    low = SimConfig(min_substeps=3).steps_per_frame(cable)
    np.testing.assert_array_equal(low, [3, 3, 3, 3, 4, 4])
    np.testing.assert_array_equal(SimConfig(substeps=1).steps_per_frame(cable), 1)
    # the same Newton iterations per frame at every step count
    assert [s.iterations_at(k) for k in (1, 2, 3, 4)] == [8, 4, 2, 2]
    with pytest.raises(ValueError, match="cable must be finite"):
        s.steps_per_frame(np.full((1, 2), np.nan))


def test_each_finger_runs_at_its_own_steps_per_frame():
    """A batch of slow, medium and fast commands: each finger equals the same finger run
    at its step count alone (bit for bit), in the batch's order, over chunks and threads."""
    mesh = finger_mesh()
    t = np.arange(10) / 8.0
    slow = MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * 0.1 * t))  # 0.04 MAX_PULL a frame
    medium = MAX_PULL * np.minimum(0.15 * np.arange(10), 0.9)  # 0.15 a frame
    fast = MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t))  # 0.35 a frame
    cable = np.stack([fast, slow, medium, slow, fast, medium] * 3)
    e = np.linspace(3e5, 1.2e6, len(cable))
    nu = np.linspace(0.3, 0.49, len(cable))
    sim = FingerSimulator(mesh)
    sim.cpu_chunk = 2  # several chunks per step count
    res = sim.run(e, nu, cable)
    np.testing.assert_array_equal(res.substeps, [4, 2, 3, 2, 4, 3] * 3)
    settings = SimConfig()
    for steps in (2, 3, 4):
        k = res.substeps == steps
        fixed = SimConfig(
            substeps=steps, iterations=settings.iterations_at(steps), pull_per_step=0.0
        )
        alone = FingerSimulator(mesh, fixed).run(e[k], nu[k], cable[k])
        np.testing.assert_array_equal(res.keypoints[k], alone.keypoints)
        np.testing.assert_array_equal(res.tension[k], alone.tension)
        np.testing.assert_array_equal(res.newton_iterations[k], alone.newton_iterations)
        assert np.all(res.newton_iterations[k] >= 10 * steps)
        assert np.all(res.newton_iterations[k] <= 10 * steps * settings.iterations_at(steps))


def test_unstable_at_fewer_steps_names_pull_per_step():
    """A 6x overpull taken in one step per frame inverts an element (4 steps would not
    take it in one): the error names the step count and pull_per_step."""
    settings = SimConfig(substeps=4, min_substeps=1, iterations=1, pull_per_step=100.0)
    coarse = FingerSimulator(finger_mesh(), settings)
    with pytest.raises(FloatingPointError, match=r"at 1 step per frame.*pull_per_step \(now 100\)"):
        coarse.run([6e5], [0.45], np.full((1, 3), 6 * MAX_PULL))


def test_replay_skips_the_iterations_no_finger_runs(sim, monkeypatch):
    """A recorded CPU frame skips a step's remaining Newton iterations once every finger has
    stopped (softsim.integrator.SkipIfIdle): the same trajectories, bit for bit, as the
    replay of every launch, and on babbling most later iterations are skipped."""
    import softsim.rollout
    from softsim.integrator import SkipIfIdle

    rng = np.random.default_rng(3)
    t = np.arange(16) / 8.0
    cable = MAX_PULL * (0.4 + 0.3 * np.sin(2 * np.pi * rng.uniform(0.05, 0.2, (6, 1)) * t))
    e, nu = rng.uniform(3e5, 1.2e6, 6), rng.uniform(0.3, 0.49, 6)
    marks = {"seen": 0, "idle": 0}
    idle = SkipIfIdle.idle

    def counted(self):
        marks["seen"] += 1
        out = idle(self)
        marks["idle"] += out
        return out

    monkeypatch.setattr(SkipIfIdle, "idle", counted)
    skipped = sim.run(e, nu, cable)
    assert marks["seen"] > 0 and marks["idle"] > marks["seen"] / 2

    def every_launch(ops):
        for op in ops:
            if type(op) is not SkipIfIdle:
                op()

    monkeypatch.setattr(softsim.rollout, "replay", every_launch)
    full = sim.run(e, nu, cable)
    np.testing.assert_array_equal(skipped.keypoints, full.keypoints)
    np.testing.assert_array_equal(skipped.tension, full.tension)
    np.testing.assert_array_equal(skipped.newton_iterations, full.newton_iterations)
