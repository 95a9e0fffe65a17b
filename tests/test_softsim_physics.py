"""Physics checks: time-step convergence and Euler-Bernoulli beam theory."""

from dataclasses import replace

import numpy as np
import pytest

from softsim.cable import MAX_PULL
from softsim.mesh import bar_mesh, finger_mesh
from softsim.solver import FingerSimulator, SimConfig
from softsim.tools.convergence import keypoint_gap, reference_settings, tip_travel

# the reference: 4x the production steps and iterations, every step and iteration run
FINE = reference_settings(SimConfig())
assert (FINE.substeps, FINE.iterations, FINE.newton_tolerance, FINE.pull_per_step) == (16, 8, 0, 0)


def _travel(res) -> np.ndarray:
    """[B]: the distal keypoint's largest distance from its frame-0 position [m]."""
    return tip_travel(res.keypoints)


def _gap(a, b) -> np.ndarray:
    """[B]: the largest distance between the two runs' keypoints over the frames [m]."""
    return keypoint_gap(a.keypoints, b.keypoints).max(axis=1)


@pytest.mark.slow
def test_production_settings_are_converged():
    """Production (4 BDF2 steps x 2 Newton iterations per frame) vs 4x finer step and 4x
    iterations, on the fastest motion (a full 1 Hz pull) and the stiffest material corner."""
    mesh = finger_mesh(resolution=1)
    prod = SimConfig()
    fine = FINE
    assert (fine.substeps, fine.iterations) == (4 * prod.substeps, 4 * prod.iterations)
    t = np.arange(8) / 8.0
    cable = np.stack([MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t))] * 2)
    e, nu = [6e5, 1.2e6], [0.45, 0.49]
    a = FingerSimulator(mesh, prod).run(e, nu, cable)
    np.testing.assert_array_equal(a.substeps, prod.substeps)  # too fast to take fewer steps
    b = FingerSimulator(mesh, fine).run(e, nu, cable)
    travel = _travel(b)
    assert np.all(travel > 0.03)
    err = _gap(a, b)
    assert np.all(err < 0.02 * travel), err / travel
    # an under-iterated step is measurably off: the check can fail
    one = FingerSimulator(mesh, SimConfig(iterations=1)).run(e, nu, cable)
    err1 = _gap(one, b)
    assert np.all(err1 > err)


def _tip_deflection_ratio(cells: tuple[int, int, int]) -> float:
    """Static tip deflection of a clamped 100 x 10 x 10 mm bar / Euler-Bernoulli F L^3 / 3EI."""
    length, side, e, nu, force = 0.1, 0.01, 1e6, 0.3, 2.5e-4
    mesh = bar_mesh(length, side, side, cells=cells)
    sim = FingerSimulator(mesh, SimConfig(settle_iterations=20, settle_tolerance=1e-12))
    tip = np.isclose(mesh.vertices[:, 2], -length)
    load = np.zeros((1, mesh.num_vertices, 3))
    load[0, tip, 0] = force / tip.sum()
    x = sim.static_equilibrium([e], [nu], external_force=load, gravity=False)[0]
    deflection = (x - mesh.vertices)[tip, 0].mean()
    inertia = side**4 / 12
    return deflection / (force * length**3 / (3 * e * inertia))


@pytest.mark.slow
def test_cantilever_matches_euler_bernoulli_under_refinement():
    """Slender bar (L/t = 10, shear correction < 1 %), Poisson ratio 0.3, tip load giving a
    1e-3 L deflection, no gravity. At 10 x 10 x 100 cells (60 000 tets) the tip deflection is
    within 5 % of beam theory; linear tets lock in bending, so coarser meshes are stiffer and
    the error falls as O(h^2) under refinement (from n = 6 to 10 by (10/6)^2 = 2.8 ideally)."""
    ratios = [_tip_deflection_ratio((n, n, 10 * n)) for n in (3, 6, 10)]
    assert ratios[0] < ratios[1] < ratios[2] < 1.0  # monotone, from the stiff side
    assert abs(ratios[2] - 1.0) < 0.05, ratios
    assert (1.0 - ratios[1]) / (1.0 - ratios[2]) > 2.0, ratios  # close to second order


@pytest.mark.slow
def test_production_settings_are_converged_at_every_material_corner():
    """The 2 % bound at the two softer corners too (3e5/0.30, 1.2e6/0.30), and the time
    step, not the iterations, is what limits it: 3 steps per frame stay above 1.5 % at
    3e5/0.30 even with 8 iterations, so fewer steps cannot be made up by iterating."""
    mesh = finger_mesh(resolution=1)
    t = np.arange(8) / 8.0
    cable = np.stack([MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t))] * 4)
    e, nu = [3e5, 6e5, 1.2e6, 1.2e6], [0.30, 0.45, 0.30, 0.49]
    fine = FingerSimulator(mesh, FINE).run(e, nu, cable)
    travel = _travel(fine)

    def error(settings: SimConfig) -> np.ndarray:
        res = FingerSimulator(mesh, settings).run(e, nu, cable)
        return _gap(res, fine) / travel

    assert np.all(error(SimConfig()) < 0.02)
    assert error(SimConfig(substeps=3, iterations=8, pull_per_step=0.0))[0] > 0.015


@pytest.mark.slow
def test_newton_tolerance_keeps_babbling_trials_converged():
    """Motor babbling (the protocol's smooth signals) at the soft and the stiff corner, at
    4 steps per frame: the early stop skips most second iterations, and stays within 0.2 %
    of the tip's travel of all iterations and within the 2 % bound of the 16 x 8 run; on
    the fastest motion it skips few."""
    from softsim import protocol

    cfg = protocol.ProtocolConfig(frames=40)
    sample = protocol.split_plan("train", cfg)[0]
    cable = protocol.sample_actions(sample, cfg)[:2] * 1e-3  # two fingers, 5 s
    mesh = finger_mesh(resolution=1)
    e, nu = [3e5, 1.2e6], [0.30, 0.49]
    prod = SimConfig(pull_per_step=0.0)
    assert prod.newton_tolerance > 0
    early = FingerSimulator(mesh, prod).run(e, nu, cable)
    every = FingerSimulator(mesh, replace(prod, newton_tolerance=0.0)).run(e, nu, cable)
    fine = FingerSimulator(mesh, FINE).run(e, nu, cable)
    steps = 40 * prod.substeps
    np.testing.assert_array_equal(every.newton_iterations, 2 * steps)
    assert np.all(early.newton_iterations >= steps)
    assert np.all(early.newton_iterations < 1.5 * steps), early.newton_iterations / steps
    travel = _travel(fine)
    assert np.all(travel > 0.01)
    to_every = _gap(early, every)
    to_fine = _gap(early, fine)
    assert np.all(to_every > 0)  # the stop did change something
    assert np.all(to_every < 0.002 * travel), to_every / travel
    assert np.all(to_fine < 0.02 * travel), to_fine / travel
    # a full 1 Hz pull: the updates stay large, so most steps take both iterations
    t = np.arange(8) / 8.0
    fast = np.stack([MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * t))] * 2)
    n_fast = FingerSimulator(mesh, prod).run(e, nu, fast).newton_iterations
    assert np.all(n_fast > 1.5 * 8 * prod.substeps), n_fast


@pytest.mark.slow
def test_fewer_steps_for_babbling_stay_converged():
    """The protocol's babbling is slow enough for the fewest steps per frame (2, with up to
    4 Newton iterations each): within the 2 % bound of the 16 x 8 run at the soft and the
    stiff corner (measured 0.15 and 0.13 % here, at most 0.26 % on the datasets' splits,
    0.08 % at 4 steps), and the iterations beyond the second are what keeps it there."""
    from softsim import protocol

    cfg = protocol.ProtocolConfig(frames=40)
    sample = protocol.split_plan("train", cfg)[0]
    cable = protocol.sample_actions(sample, cfg)[2:] * 1e-3  # two fingers, 5 s
    mesh = finger_mesh(resolution=1)
    e, nu = [3e5, 1.2e6], [0.30, 0.49]
    prod = SimConfig()
    res = FingerSimulator(mesh, prod).run(e, nu, cable)
    np.testing.assert_array_equal(res.substeps, prod.min_substeps)
    fine = FingerSimulator(mesh, FINE).run(e, nu, cable)
    travel = _travel(fine)
    err = _gap(res, fine) / travel
    assert np.all(err < 0.02), err
    # 2 x 2 is several times further off (measured 0.42 and 0.73 %)
    two = FingerSimulator(mesh, replace(prod, iterations=1)).run(e, nu, cable)
    np.testing.assert_array_equal(two.substeps, prod.min_substeps)
    err2 = _gap(two, fine) / travel
    assert np.all(err2 > 2 * err), (err2, err)


@pytest.mark.slow
@pytest.mark.parametrize("steps", [2, 3])
def test_the_fastest_commands_at_fewer_steps_stay_converged(steps):
    """The harshest command ``pull_per_step`` leaves at 2 or 3 steps per frame: a ramp at
    the largest change per frame those steps allow, a sudden hold at 96 % of the pull and
    a release as fast, at every material corner: stable, and within the 2 % bound of the
    16 x 8 run (measured 0.57-0.91 % at 2 steps, 0.68-1.42 % at 3)."""
    prod = SimConfig()
    rate = steps * prod.pull_per_step  # MAX_PULL per frame
    k = np.arange(24)
    level = np.minimum(np.minimum(k * rate, 0.96), np.maximum(0.96 - (k - 12) * rate, 0.0))
    cable = np.repeat((MAX_PULL * level)[None], 4, axis=0)
    e, nu = [3e5, 6e5, 1.2e6, 1.2e6], [0.30, 0.45, 0.30, 0.49]
    mesh = finger_mesh(resolution=1)
    res = FingerSimulator(mesh, prod).run(e, nu, cable)  # raises on NaN or inversion
    np.testing.assert_array_equal(res.substeps, steps)
    fine = FingerSimulator(mesh, FINE).run(e, nu, cable)
    travel = _travel(fine)
    assert np.all(travel > 0.03)
    err = _gap(res, fine) / travel
    assert np.all(err < 0.02), err
