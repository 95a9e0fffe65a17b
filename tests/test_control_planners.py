"""Planners and controllers on a toy linear hand with known optimal commands; limits;
clear errors for bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from control_toy import ToyDynamics, ToyPlant, optimal_plan
from hypothesis import given, settings
from hypothesis import strategies as st

from smgraph.control.dynamics import History
from smgraph.control.episode import episode_metrics, run_episodes
from smgraph.control.gradient import GradientConfig, GradientPlanner
from smgraph.control.limits import MAX_PULL_MM, CommandLimits
from smgraph.control.mpc import MPC, MPCConfig
from smgraph.control.objective import Objective, check_targets, fingertips
from smgraph.control.openloop import OpenLoop
from smgraph.control.pid import PID, PIDGains
from smgraph.control.plant import HandBatch
from smgraph.control.sampling import CEMConfig, CEMPlanner
from smgraph.control.simulator import SimulatorDynamics
from smgraph.control.tasks import Task

pytestmark = pytest.mark.usefixtures("one_thread")

A, B = 0.6, 3.0
WIDE = CommandLimits(rate=MAX_PULL_MM)  # the rate limit inactive


def _problem(e: int, f: int, h: int, seed: int = 0):
    """A toy planning problem whose optimum lies inside the limits."""
    rng = np.random.default_rng(seed)
    s0 = rng.uniform(2.0, 8.0, (e, f))
    s_star = rng.uniform(6.0, 12.0, (e, f))
    dyn = ToyDynamics(f, A, B)
    plant = ToyPlant(e, f, A, B)
    kp0 = plant.keypoints(s0)
    kp_star = plant.keypoints(s_star)
    hist = History(np.repeat(kp0[:, None], 2, axis=1), np.zeros((e, 2, f)))
    obj = Objective(fingertips(f), f, effort=0.0, smoothness=0.0, curvature=0.0)
    targets = np.repeat(kp_star[:, None, fingertips(f)], h, axis=1)  # [E, H, F, 3]
    ctx = dyn.prepare(hist)
    tgt = torch.as_tensor(targets)
    prev = torch.zeros(e, f, dtype=torch.float64)

    def cost_fn(plans):
        return obj.per_finger(dyn.rollout(ctx, plans), tgt, plans, prev)

    best = optimal_plan(s0, s_star, h, A, B)
    assert best.min() > 0 and best.max() < MAX_PULL_MM  # the optimum is feasible
    return cost_fn, prev, best


@pytest.mark.parametrize(
    "planner",
    [
        GradientPlanner(GradientConfig(iterations=120, lr=0.3, candidates=2)),
        CEMPlanner(CEMConfig(samples=256, elites=16, iterations=12, init_std=3.0)),
    ],
    ids=["gradient", "cem"],
)
def test_planner_finds_the_known_optimal_plan(planner) -> None:
    e, f, h = 3, 2, 3
    cost_fn, prev, best = _problem(e, f, h)
    init = prev[:, None].expand(e, h, f).clone()
    plan, cost = planner.plan(cost_fn, init, prev, WIDE)
    assert plan.shape == (e, h, f) and cost.shape == (e,)
    np.testing.assert_allclose(plan.numpy(), best, atol=0.05)
    # and its cost is the optimum's (zero: the target is reached from the first frame)
    assert float(cost.max()) < 1e-2


def test_cem_whole_plan_ranking_also_finds_it() -> None:
    e, f, h = 2, 2, 2
    cost_fn, prev, best = _problem(e, f, h, seed=1)
    planner = CEMPlanner(
        CEMConfig(samples=512, elites=32, iterations=15, init_std=3.0, per_finger=False)
    )
    plan, _ = planner.plan(cost_fn, prev[:, None].expand(e, h, f).clone(), prev, WIDE)
    np.testing.assert_allclose(plan.numpy(), best, atol=0.1)


@settings(max_examples=60, deadline=None)
@given(
    plan=st.lists(st.floats(-30, 30, allow_nan=False), min_size=8, max_size=8),
    prev=st.lists(st.floats(0, MAX_PULL_MM), min_size=2, max_size=2),
    rate=st.floats(0.05, 5.0),
)
def test_projection_is_feasible_and_keeps_feasible_plans(plan, prev, rate) -> None:
    lim = CommandLimits(rate=rate)
    p = torch.tensor(plan, dtype=torch.float64).view(4, 2)
    q = torch.tensor(prev, dtype=torch.float64)
    out = lim.project(p, q)
    assert lim.violation(out.numpy(), q.numpy()) <= 1e-12
    np.testing.assert_array_equal(lim.project(out, q).numpy(), out.numpy())


def _toy_task(e: int, f: int, frames: int, s_star: np.ndarray, history: int = 3) -> Task:
    plant = ToyPlant(e, f, A, B)
    tips = plant.keypoints(s_star)[:, fingertips(f)]
    hands = HandBatch(np.tile(np.arange(f), (e, 1)), np.full(e, 6e5), np.full(e, 0.45))
    return Task(
        "reach",
        hands,
        np.zeros((e, history, f)),
        fingertips(f),
        np.repeat(tips[:, None], frames + 1, axis=1),
        np.repeat((s_star / B)[:, None], frames, axis=1),
    )


@pytest.mark.parametrize("kind", ["cem", "gradient"])
def test_mpc_reaches_with_the_true_model_and_never_breaks_the_limits(kind) -> None:
    e, f, frames = 3, 2, 40
    s_star = np.random.default_rng(2).uniform(5.0, 18.0, (e, f))
    task = _toy_task(e, f, frames, s_star)
    limits = CommandLimits(rate=0.4)  # tight: the rate limit is active most of the way
    planner = (
        CEMPlanner(CEMConfig(samples=32, elites=6, iterations=3))
        if kind == "cem"
        else GradientPlanner(GradientConfig(iterations=15, lr=0.5))
    )
    # a light curvature weight: the toy's lag is shorter than the hand's
    mpc = MPC(ToyDynamics(f, A, B), planner, Objective(fingertips(f), f, curvature=1.0),
              limits, MPCConfig(horizon=5, history=2))  # fmt: skip
    res = run_episodes(ToyPlant(e, f, A, B), mpc, task, limits)
    steps = res.commands[:, task.history :]
    assert limits.violation(steps, res.commands[:, task.history - 1]) < 1e-12
    assert res.commands.min() >= 0 and res.commands.max() <= MAX_PULL_MM
    m = episode_metrics(res)
    assert m["final_error_median"] < 0.1, m
    assert m["initial_error_mean"] > 5


def test_drift_correction_removes_the_offset_of_a_wrong_model() -> None:
    e, f, frames = 2, 2, 60
    s_star = np.array([[8.0, 14.0], [11.0, 6.0]])
    task = _toy_task(e, f, frames, s_star)
    finals = {}
    for corr in ("none", "drift"):
        mpc = MPC(ToyDynamics(f, A, 0.75 * B), CEMPlanner(CEMConfig(samples=32, iterations=3)),
                  Objective(fingertips(f), f, curvature=0.0), CommandLimits(),
                  MPCConfig(horizon=5, history=2, correction=corr))  # fmt: skip
        res = run_episodes(ToyPlant(e, f, A, B), mpc, task)
        finals[corr] = episode_metrics(res)["final_error_mean"]
    assert finals["none"] > 1.0  # the model's gain is 25 % low: the hand overshoots
    assert finals["drift"] < 0.1 * finals["none"], finals


def test_pid_and_open_loop_on_the_toy_hand() -> None:
    e, f, frames = 2, 3, 60
    s_star = np.random.default_rng(3).uniform(5.0, 15.0, (e, f))
    task = _toy_task(e, f, frames, s_star)
    pid = run_episodes(ToyPlant(e, f, A, B), PID(f, PIDGains(0.2, 0.2, 0.0)), task)
    assert episode_metrics(pid)["final_error_median"] < 0.2
    ol = run_episodes(ToyPlant(e, f, A, B), OpenLoop(task.reference), task)
    assert episode_metrics(ol)["final_error_median"] < 1e-3


def test_simulator_dynamics_plans_on_forks_of_the_plant() -> None:
    e, f, frames = 2, 2, 30
    s_star = np.array([[8.0, 14.0], [11.0, 6.0]])
    task = _toy_task(e, f, frames, s_star)
    plant = ToyPlant(e, f, A, B)
    mpc = MPC(SimulatorDynamics(plant), CEMPlanner(CEMConfig(samples=48, iterations=3)),
              Objective(fingertips(f), f), config=MPCConfig(horizon=4, history=2))  # fmt: skip
    m = episode_metrics(run_episodes(plant, mpc, task))
    assert m["final_error_median"] < 0.2
    with pytest.raises(ValueError, match="differentiable"):
        MPC(SimulatorDynamics(plant), GradientPlanner(), Objective(fingertips(f), f))


def test_targets_out_of_reach_or_of_the_wrong_shape_are_clear_errors() -> None:
    f = 2
    plant = ToyPlant(1, f)
    kp = plant.keypoints(np.zeros((1, f)))
    obj = Objective(fingertips(f), f)
    good = np.repeat(kp[:, None, fingertips(f)], 3, axis=1)
    check_targets(good, kp, obj, 3)
    far = good.copy()
    far[0, 1, 1, 2] -= 200.0
    with pytest.raises(ValueError, match=r"finger 1.*out of reach"):
        check_targets(far, kp, obj, 3)
    with pytest.raises(ValueError, match=r"targets must be \[E=1, H=3, M=2, 3\]"):
        check_targets(good[:, :, :1], kp, obj, 3)
    mpc = MPC(ToyDynamics(f), CEMPlanner(), obj, config=MPCConfig(horizon=3, history=2))
    hist = History(np.repeat(kp[:, None], 2, axis=1), np.zeros((1, 2, f)))
    with pytest.raises(ValueError, match="out of reach"):
        mpc.act(hist, good * 1e3)
    with pytest.raises(ValueError, match="nodes must be in"):
        Objective(np.array([0, 6]), f)


def test_the_cost_terms_by_hand() -> None:
    f = 2
    obj = Objective(fingertips(f), f, effort=0.5, smoothness=2.0, curvature=3.0)
    pred = torch.zeros(1, 1, 2, 6, 3)
    pred[0, 0, :, 2, 0] = torch.tensor([1.0, 3.0])  # finger 0's tip at x = 1, then 3
    targets = torch.zeros(1, 2, 2, 3)
    plans = torch.tensor([[[[1.0, 0.0], [3.0, 0.0]]]])  # [E, K, H, F]
    prev, prev2 = torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 0.0]])
    cost = obj.per_finger(pred, targets, plans, prev, prev2)
    # finger 0: tracking (1 + 9) / 2, effort 0.5 (1 + 9) / 2, changes 1, 2: 2 (1 + 4) / 2,
    # second differences (1 - 0 + 1) = 2, (3 - 2 + 0) = 1: 3 (4 + 1) / 2
    assert cost[0, 0, 0].item() == pytest.approx(5.0 + 2.5 + 5.0 + 7.5)
    # finger 1 rests where it was: free of cost
    assert cost[0, 0, 1].item() == 0.0
