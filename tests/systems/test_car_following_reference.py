"""The car-following reference controller (a plan on the true plant): safety from dense starts of the start box with
an independent oracle (the gaps read off the true plant's states), its return on the standard start, the plan's
optimality against a local NLP solver, a scaled copy, the fallback and bad input."""

from __future__ import annotations

import itertools
import logging

import numpy as np
import pytest
from scipy.optimize import minimize

from sosrl.experiments.reference import rollout
from sosrl.systems import make_system
from sosrl.systems.car_following_reference import CarFollowingPlanner

#: the reference's return from the standard start (5 seeds x 50 episodes of a reproduction all start there), measured
#: by test_return_on_the_standard_start; the plan's convex-concave procedure stops at a relative change of 1e-5 and
#: the QPs are solved to Clarabel's tolerances, so another CPU may differ in the third decimal
STANDARD_RETURN = -378.88
RETURN_TOL = 0.05
#: the noise of the dense start box: 1.9 m of the 1.94 m the system's starts allow (gaps down to 2.2 m)
BOX_NOISE = 1.9


def _gaps(states):
    """The oracle: car 4's front and back gaps read off the state vectors by name (p3 - p4, p4 - p5)."""
    S = np.atleast_2d(states)
    return S[:, 4] - S[:, 6], S[:, 6] - S[:, 8]


def _episode(system, policy, start):
    """The true plant's states s_1..s_T under `policy`, stepped here (not by the planner), and the return."""
    s, states, total = np.asarray(start, float), [], 0.0
    for _ in range(system.params.episode_steps):
        a = policy(s)
        assert abs(a[0]) <= system.params.max_accel
        total += system.reward(s, a)
        s = system.true_step(s, a)
        states.append(s)
    return np.array(states), total


def _box_starts(system, n_random: int, seed: int = 0):
    lo, hi = system.start_box
    corners = [np.where(np.array(c, bool), hi, lo) for c in itertools.product((0, 1), repeat=len(lo))]
    corners = list({c.tobytes(): c for c in corners}.values())  # the box is flat in speeds and time
    rng = np.random.default_rng(seed)
    return [*corners, 0.5 * (lo + hi), *rng.uniform(lo, hi, (n_random, len(lo)))]


def test_reference_is_safe_from_the_corners_and_random_starts_of_the_start_box():
    system = make_system("car-following", {"start_position_noise": BOX_NOISE})
    policy = system.reference_controller()
    starts = _box_starts(system, 8)
    assert len(starts) == 2**5 + 1 + 8
    worst = np.inf
    for x0 in starts:
        states, _ = _episode(system, policy, x0)
        front, back = _gaps(states)
        worst = min(worst, front.min(), back.min())
        assert front.min() >= system.params.min_gap and back.min() >= system.params.min_gap, x0.tolist()
    # from the tightest starts (a 2.2 m gap) the reward's penalty threshold cannot be kept at once: the hard
    # constraint is what holds there
    assert worst < system.params.reward_gap
    assert policy.plans == len(starts)  # one plan per start: the true plant reaches every planned state exactly


@pytest.mark.slow
def test_reference_is_safe_from_dense_starts_of_the_start_box():
    system = make_system("car-following", {"start_position_noise": BOX_NOISE})
    policy = system.reference_controller()
    lo, hi = system.start_box
    grid = [np.linspace(a, b, 3) if b > a else [a] for a, b in zip(lo, hi)]
    starts = [np.array(x) for x in itertools.product(*grid)] + _box_starts(system, 100, seed=1)
    assert len(starts) == 3**5 + 2**5 + 1 + 100
    for x0 in starts:
        states, _ = _episode(system, policy, x0)
        assert min(g.min() for g in _gaps(states)) >= system.params.min_gap, x0.tolist()


def test_return_on_the_standard_start():
    system = make_system("car-following")
    policy = system.reference_controller()
    x0 = system.sample_start(np.random.default_rng(0))
    states, ret = _episode(system, policy, x0)
    assert ret == pytest.approx(STANDARD_RETURN, abs=RETURN_TOL)
    front, back = _gaps(states)
    # no gap below the reward's penalty threshold: the return is the thrust alone, sum of v4' u over u > 0
    assert min(front.min(), back.min()) >= system.params.reward_gap
    # the same episode as the reproduction's yardstick computes it (sosrl.experiments.reference), from the cache
    ret2, unsafe, states2 = rollout(system, policy, x0, system.params.episode_steps)
    assert (ret2, unsafe) == (ret, 0) and np.array_equal(states2, states)
    assert policy.plans == 1


@pytest.mark.slow
def test_no_local_nlp_solution_beats_the_plan():
    """SLSQP on the exact cost (the true plant's reward, gaps >= 2.99 m) from the plan and from random actions."""
    system = make_system("car-following")
    planner = CarFollowingPlanner(system)
    x0 = system.sample_start(np.random.default_rng(0))
    plan = planner.plan(x0)
    N = system.params.episode_steps

    def cost(u):
        s, c = x0, 0.0
        for a in u:
            c -= system.reward(s, [a])
            s = system.true_step(s, [a])
        return c

    def gaps(u):
        s, out = x0, []
        for a in u:
            s = system.true_step(s, [a])
            out += list(_gaps(s[None, :]))
        return np.concatenate(out) - system.params.reward_gap

    assert cost(plan.actions) == pytest.approx(plan.cost, rel=1e-12)
    rng = np.random.default_rng(1)
    for u0 in (plan.actions, rng.uniform(-20, 20, N)):
        res = minimize(cost, u0, method="SLSQP", constraints=[{"type": "ineq", "fun": gaps}], bounds=[(-100, 100)] * N)
        if res.success and gaps(res.x).min() >= -1e-9:
            assert res.fun >= plan.cost * (1 - 1e-3)


def test_a_scaled_copy_is_planned_in_its_own_units():
    """Twice the step, half the steps, a 3 m safe gap, 8 m spacing and a 4 m penalty threshold."""
    env = {
        "dt": 0.1,
        "episode_steps": 40,
        "min_gap": 3.0,
        "reward_gap": 4.0,
        "start_spacing": 8.0,
        "lead_start_position": 50.0,
        "start_position_noise": 1.0,
    }
    system = make_system("car-following", env)
    policy = system.reference_controller()
    assert policy.horizon(system.start_box[0]) == 40
    for x0 in _box_starts(system, 0)[::4]:
        states, _ = _episode(system, policy, x0)
        assert len(states) == 40
        assert min(g.min() for g in _gaps(states)) >= 3.0


def test_no_safe_plan_falls_back_to_the_max_margin_plan(caplog):
    system = make_system("car-following")
    planner = CarFollowingPlanner(system)
    s = system.sample_start(np.random.default_rng(0))
    s[8], s[9], s[7] = s[6] - 2.1, 60.0, 10.0  # car 5 2.1 m behind car 4 and 50 m/s faster: no action can help
    with caplog.at_level(logging.WARNING, logger="sosrl.systems.car_following_reference"):
        plan = planner.plan(s)
    assert plan.method == "max-margin" and not plan.safe and plan.min_gap < system.params.min_gap
    assert "no plan from t = 0 s keeps car 4's gaps >= 2 m" in caplog.text
    # the fallback brakes no harder than needed: full thrust first, which is what the largest margin asks
    assert plan.actions[0] == pytest.approx(system.params.max_accel, rel=1e-6)


def test_a_bad_state_is_refused():
    planner = CarFollowingPlanner(make_system("car-following"))
    with pytest.raises(ValueError, match="state must be 11 finite values"):
        planner.plan(np.zeros(5))
    with pytest.raises(ValueError, match="state must be 11 finite values"):
        planner(np.full(11, np.nan))


def test_a_reproduction_of_car_following_reports_the_yardstick(tmp_path):
    """reference.csv / reference.json / the report from a car-following result folder with its starts recorded."""
    import yaml

    from sosrl.experiments.config import make_config
    from sosrl.experiments.reference import evaluate_reference
    from sosrl.experiments.report import render_report
    from sosrl.experiments.summary import read_csv, run_dir_for, summarize_reproduction
    from sosrl.io import rows_to_csv
    from sosrl.pipeline.records import episode_columns

    system = make_system("car-following")
    x0 = system.sample_start(np.random.default_rng(0))
    root = tmp_path / "repro"
    for algo in ("ddpg", "ddpg-sosp"):
        d = run_dir_for(root, algo, 0)
        d.mkdir(parents=True)
        cfg = make_config(algo, seed=0, episodes=2, overrides={"env_id": "car-following"})
        (d / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict()))
        rows = [
            {"episode": k, "return": -1000.0 * k, **{f"start_{n}": float(v) for n, v in zip(system.state_names, x0)}}
            for k in (1, 2)
        ]
        (d / "episodes.csv").write_text(rows_to_csv(rows, episode_columns(system)))
    summary = evaluate_reference(root)
    assert summary.mean_return == pytest.approx(STANDARD_RETURN, abs=RETURN_TOL) and summary.unsafe_steps == 0
    assert summary.metrics["min_gap"] >= system.params.reward_gap and summary.metrics["collisions"] == 0
    assert summary.method.startswith("from each state, car 4's actions over the rest of the episode")
    ref_rows = read_csv(root / "reference.csv")
    assert [float(r["min_gap"]) for r in ref_rows] == [summary.metrics["min_gap"]] * 2
    srows = {r["algo"]: r for r in summarize_reproduction(root)}
    assert srows["ddpg-sosp"]["reference_return_last10"] == pytest.approx(summary.mean_return, abs=1e-9)
    assert srows["ddpg-sosp"]["return_gap_last10"] == pytest.approx(-1500.0 - summary.mean_return, abs=1e-9)
    text = render_report(summarize_reproduction(root), root=root)
    assert "The yardstick is the **true-plant plan over the rest of the episode (convex-concave QP)**" in text
    assert "Method: from each state, car 4's actions" in text and "Over every rollout: min_gap 2.99" in text


# -- the best plan inside a filter's set --------------------------------------------------------------------------
#: the plan inside the SOS filter's default set from the standard start (its one-step conditions on the true plant),
#: measured by the test below; a convex-concave procedure over Clarabel's QPs, as the yardstick's
IN_SET_COST = 1084.3
IN_SET_TOL = 1.0
#: the conditions hold with the planner's safety margin, less the QPs' tolerance
CONDITION_TOL = 1e-6
#: two plans of the same program up to constraints that do not bind: the convex-concave procedure stops at a relative
#: change of 1e-5 and Clarabel's interior point solves to its tolerances (m/s^2; relative cost)
SAME_PLAN_ATOL = 1e-3
SAME_PLAN_RTOL = 1e-4


def _conditions(barrier, start, states):
    """The oracle: `h_i(s+) - (1 - rate_i) h_i(s)` along the true plant's states, each polynomial evaluated here."""
    X = np.vstack([np.asarray(start, float)[None, :], states])
    H = np.column_stack([p.evaluate(X) for p in barrier.polynomials])
    return H[1:] - (1.0 - barrier.rates)[None, :] * H[:-1]


def test_the_plan_inside_the_sos_set_keeps_its_conditions_and_costs_more_than_the_yardstick():
    from sosrl.barriers.presets import load_preset

    system = make_system("car-following")
    barrier = load_preset("default", system).with_walls(system.constraints)
    start = system.sample_start(np.random.default_rng(0))
    alone = CarFollowingPlanner(system).plan(start)
    inside = CarFollowingPlanner(system, barrier=barrier).plan(start)
    assert _conditions(barrier, start, alone.states).min() < -0.1  # the yardstick leaves the set's conditions
    assert _conditions(barrier, start, inside.states).min() >= -CONDITION_TOL
    assert inside.safe and inside.method == "cost"
    assert inside.cost == pytest.approx(IN_SET_COST, abs=IN_SET_TOL)
    assert inside.cost > 2.5 * alone.cost


def test_a_set_the_yardstick_keeps_leaves_its_plan_as_it_is():
    from sosrl.barriers.presets import load_preset

    system = make_system("car-following", {"headway_s": 0.05})
    barrier = load_preset("default", system).with_walls(system.constraints)
    start = system.sample_start(np.random.default_rng(0))
    alone = CarFollowingPlanner(system).plan(start)
    inside = CarFollowingPlanner(system, barrier=barrier).plan(start)
    assert _conditions(barrier, start, alone.states).min() > 0.0
    np.testing.assert_allclose(inside.actions, alone.actions, atol=SAME_PLAN_ATOL)
    assert inside.cost == pytest.approx(alone.cost, rel=SAME_PLAN_RTOL)


def test_a_barrier_of_degree_two_is_refused_by_the_planner():
    from sosrl.barriers import PolynomialBarrier
    from sosrl.polynomial import Polynomial

    system = make_system("car-following")
    n = system.state_dim
    square = Polynomial.from_terms(
        {tuple([0] * n): 1.0, tuple(2 * (j == 0) for j in range(n)): -1.0}, tuple(system.state_names)
    )
    with pytest.raises(ValueError, match="planes only, got a barrier of degree 2"):
        CarFollowingPlanner(system, barrier=PolynomialBarrier((square,), 1.0))
