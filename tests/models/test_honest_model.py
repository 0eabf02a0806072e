"""Honest intervals: the GP's basis uncertainty, W over the whole action box, the parameter-box prior,
the bound over the certified set, calibration on a dense grid of the constraint set."""

import numpy as np
import pytest

from sosrl.experiments.config import make_config
from sosrl.experiments.model_audit import (
    action_grid,
    first_episode,
    grid_states,
    residual_coverage,
    true_residual,
)
from sosrl.models.bounds import residual_bound
from sosrl.models.conversion import polynomial_model
from sosrl.models.gp import GpResidualModel
from sosrl.models.learned import LearnedModel, prior_scale
from sosrl.systems import PendulumParams, PendulumSystem

#: the weight prior std of the known-answer GP tests
WEIGHT_STD = 1.0
#: relative tolerance of the posterior std of an undetermined weight direction (the GP terms add a little)
UNDETERMINED_RTOL = 0.05
#: coverage target at k_delta = 2
COVERAGE_TARGET = 0.95


def test_constant_action_leaves_the_action_gain_undetermined(rng):
    """Data at one action determine w_0 + w_a only: the std at the opposite action is sqrt(2) weight_std."""
    n = 120
    s = np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-1, 1, n)])
    a = np.full((n, 1), 15.0)
    d = 0.1 + 0.02 * a[:, 0]
    gp = GpResidualModel(
        2,
        1,
        mean_degree=0,
        action_mean_degree=0,
        input_scale=[1, 5, 15],
        weight_std=WEIGHT_STD,
        min_signal_std=1e-3,
        max_signal_std=1.0,
    ).fit(s, a, d)
    at_data = gp.predict(np.zeros((1, 2)), np.array([[15.0]]))
    opposite = gp.predict(np.zeros((1, 2)), np.array([[-15.0]]))
    assert at_data.mean[0] == pytest.approx(0.4, abs=1e-3) and at_data.std[0] < 0.01
    # the undetermined direction (1, -1) / sqrt(2) keeps its prior variance: std(w_0 - w_a) = sqrt(2) weight_std
    assert opposite.std[0] == pytest.approx(np.sqrt(2) * WEIGHT_STD, rel=UNDETERMINED_RTOL)


def test_posterior_is_affine_in_the_action_and_box_std_is_the_maximum(rng):
    s = rng.uniform([-1, -3], [1, 3], size=(200, 2))
    a = rng.uniform(-15, 15, size=(200, 1))
    d = 0.2 * np.sin(s[:, 0]) + 0.09 * a[:, 0] + 0.01 * s[:, 1] ** 2
    gp = GpResidualModel(2, 1, input_scale=[1, 5, 15]).fit(s, a, d)
    q = rng.uniform([-1, -12], [1, 12], size=(25, 2))
    ap = gp.affine_predict(q)
    grid = np.linspace(-15, 15, 61)
    stds = np.stack([gp.predict(q, np.full((25, 1), u)).std for u in grid], axis=1)
    means = np.stack([gp.predict(q, np.full((25, 1), u)).mean for u in grid], axis=1)
    np.testing.assert_allclose(means, ap.m0[:, None] + ap.m1 * grid[None, :], atol=1e-10)  # affine in a
    box = ap.box_std(np.array([-15.0]), np.array([15.0]))
    assert np.all(box >= stds.max(axis=1) - 1e-12)  # the vertex maximum bounds every action of the box
    np.testing.assert_allclose(box, stds.max(axis=1), rtol=1e-9)  # and is attained (at a vertex)


def test_signal_std_stays_at_its_floor_when_the_basis_explains_the_data(rng):
    s = rng.uniform([-1, -3], [1, 3], size=(150, 2))
    a = rng.uniform(-15, 15, size=(150, 1))
    d = 0.3 * s[:, 0] - 0.05 * s[:, 0] ** 3 + 0.1 * a[:, 0]  # inside the span of the cubic basis: residual 0
    floor = 0.03
    gp = GpResidualModel(2, 1, input_scale=[1, 5, 15], min_signal_std=floor).fit(s, a, d)
    assert min(gp.hyperparameters["signal_std"]) >= floor * (1 - 1e-9)
    far = gp.predict(np.array([[0.0, 60.0]]), np.array([[0.0]]))  # far outside the data's thetadot range
    near = gp.predict(np.array([[0.0, 0.0]]), np.array([[0.0]]))
    assert far.std[0] > floor and far.std[0] > 20 * near.std[0]  # grows away from the data


def test_parameter_box_prior_contains_the_true_residual_and_its_peak():
    sysm = PendulumSystem()
    S = grid_states(*sysm.model_box, (41, 41))
    A = action_grid(sysm, 31)
    SS, AA = np.repeat(S, len(A), axis=0), np.tile(A, (len(S), 1))
    d = true_residual(sysm, SS, AA)
    pr = sysm.residual_prior(SS)
    centre = pr.mean0 + np.sum(pr.mean1 * AA, axis=1)
    half = pr.radius0 + np.sum(pr.radius1 * np.abs(AA), axis=1)
    assert np.all(np.abs(d - centre) <= half + 1e-12)
    assert np.max(np.abs(d)) == pytest.approx(
        0.05 * (15 - 75 / 7) * np.sin(1) + 0.05 * (3 - 3 / 1.4**3) * 15, abs=1e-9
    )  # the true mismatch at full torque: about 1.61
    assert np.max(np.abs(d)) > 1.6
    # the model's W before data (one half-width for every action) contains it too
    m = LearnedModel(sysm)
    for s in S[::37]:
        st = m.step_model(s)
        for a in A:
            w = sysm.true_step(s, a)[1] - (st.c[1] + st.B[1, 0] * a[0])
            assert st.w_lo - 1e-12 <= w <= st.w_hi + 1e-12


def test_a_box_that_excludes_the_truth_is_refused_and_would_miss_it():
    """The prior is only as good as its box: a box without the true mass is refused by name, and for good reason:
    its prior (built here by moving the truth outside a valid box) misses the residual somewhere."""
    with pytest.raises(ValueError, match=r"env.mass \(1.0\) lies outside the stated parameter box"):
        PendulumParams(mass_min=1.1, mass_max=1.5, length_min=1.1, length_max=1.5)
    params = PendulumParams(mass=1.2, length=1.2, mass_min=1.1, mass_max=1.5, length_min=1.1, length_max=1.5)
    object.__setattr__(params, "mass", 1.0)  # the plant the box claims to contain is not in it
    object.__setattr__(params, "length", 1.0)
    sysm = PendulumSystem(params)
    S = grid_states(*sysm.model_box, (21, 21))
    A = action_grid(sysm, 5)
    SS, AA = np.repeat(S, len(A), axis=0), np.tile(A, (len(S), 1))
    d = true_residual(sysm, SS, AA)
    pr = sysm.residual_prior(SS)
    outside = np.abs(d - pr.mean0 - np.sum(pr.mean1 * AA, axis=1)) > pr.radius0 + np.sum(pr.radius1 * np.abs(AA), 1)
    assert outside.any()


@pytest.mark.parametrize(
    "bad,match",
    [
        ({"mass_min": 2.0}, "env.mass_min"),
        ({"length_max": -1.0}, "env.length_max"),
        ({"torque_noise": -0.1}, "env.torque_noise"),
        ({"torque_bias": float("nan")}, "env.torque_bias"),
        ({"disturbance_from_episode": 0}, "env.disturbance_from_episode"),
    ],
)
def test_bad_parameter_box_and_disturbance_values_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        make_config("ddpg-sosp", overrides={f"env.{k}": v for k, v in bad.items()})


@pytest.mark.parametrize(
    "bad,match",
    [
        ({"model.prior_scale": -1.0}, "model.prior_scale"),
        ({"model.margin_factor": 0.5}, "model.margin_factor"),
        ({"model.min_signal_fraction": 0.0}, "model.min_signal_fraction"),
        ({"model.min_noise_fraction": 1.5}, "model.min_noise_fraction"),
        ({"model.prior_bound": -0.1}, "model.prior_bound"),
    ],
)
def test_bad_model_keys_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        make_config("ddpg-sosp", overrides=bad)


def test_default_prior_is_the_parameter_box_and_a_number_is_a_uniform_bound():
    cfg = make_config("ddpg-sosp")
    assert cfg.model.prior_bound is None
    sysm = PendulumSystem()
    assert LearnedModel(sysm).source == "prior"
    m = LearnedModel(sysm, prior_bound=0.7)
    st = m.step_model(np.array([0.3, 0.5]))
    assert (m.source, st.w_lo, st.w_hi) == ("bound", -0.7, 0.7)
    # half the largest |d| the default box allows (mid-box centre plus radius at theta = 1, |a| = 15)
    assert prior_scale(sysm) == pytest.approx(1.2584, abs=1e-3)


def _fitted(rng, thetadot_range, n=1500):
    sysm = PendulumSystem()
    S = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-thetadot_range, thetadot_range, n)])
    A = rng.uniform(-15, 15, (n, 1))
    m = LearnedModel(sysm)
    m.add_episode(S, A, sysm.true_step_batch(S, A))
    m.refit()
    return sysm, m


def test_interval_is_small_near_the_data_and_grows_away(rng):
    sysm, m = _fitted(rng, 3.0)

    def std(thetadot):
        return m.gp.affine_predict(np.array([[0.2, thetadot]])).box_std(sysm.action_low, sysm.action_high)[0]

    assert std(15.0) > 20 * std(1.0) and std(40.0) > 10 * std(15.0)  # the GP's std grows away from the data
    near, far = m.step_model(np.array([0.2, 1.0])), m.step_model(np.array([0.2, 40.0]))
    assert near.w_hi == pytest.approx(m.min_halfwidth) and far.w_hi > 5 * near.w_hi  # W: floor near the data
    # the bound for synthesis over a set near the data is below the bound over the whole model box
    lo_near, hi_near = residual_bound(m, grid_states([-1, -3], [1, 3], (11, 11)))
    lo_box, hi_box = residual_bound(m, grid_states(*sysm.model_box, (11, 11)))
    assert hi_near - lo_near < 0.5 * (hi_box - lo_box)
    pm = polynomial_model(m, *sysm.model_box, states=grid_states([-1, -3], [1, 3], (11, 11)))
    assert pm.info["bound_over"] == "121 given states" and pm.w_hi >= hi_near


def test_polynomial_model_bounds_the_true_plant_on_its_states(rng):
    sysm, m = _fitted(rng, 4.0)
    states = grid_states([-1, -4], [1, 4], (21, 21))
    pm = polynomial_model(m, *sysm.model_box, states=states)
    A = action_grid(sysm, 7)
    for s in states[::5]:
        for a in A:
            w = sysm.true_step(s, a)[1] - pm.next_state(s, a)[0][1]
            assert pm.w_lo - 1e-12 <= w <= pm.w_hi + 1e-12


def test_coverage_of_the_narrow_regime_on_the_whole_constraint_set():
    """Narrow data (a first episode at +15 under the former uniform prior: theta in about [0.06,
    0.22]); W covers the true residual on a dense grid of the constraint set, not only near the data."""
    data, _, _, _ = first_episode(
        "constant+", 0, make_config("ddpg-sosp", episodes=1, overrides={"model.prior_bound": 1.0}), fit=False
    )
    assert data.states[:, 0].max() - data.states[:, 0].min() < 0.3  # the data are narrow
    sysm = PendulumSystem()
    m = LearnedModel(sysm)
    m.add_episode(data.states, data.actions, data.next_states)
    m.refit()
    S = grid_states(*sysm.model_box, (21, 41))
    cov = residual_coverage(m, S, action_grid(sysm, 7), (2.0,))
    assert cov["k=2"]["coverage_W"] >= COVERAGE_TARGET
    assert cov["k=2"]["halfwidth_max"] > 1.0  # honest: wide far from the data, not the collapsed +-0.0102


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["constant+", "uniform"])
def test_coverage_after_one_first_episode_of_each_regime(policy):
    for seed in range(2):
        _, m, _, _ = first_episode(policy, seed)
        sysm = m.system
        cov = residual_coverage(m, grid_states(*sysm.model_box, (41, 81)), action_grid(sysm, 13), (1.0, 2.0, 3.0))
        assert cov["k=2"]["coverage_W"] >= COVERAGE_TARGET, (seed, cov)


def test_the_interval_cache_changes_no_result(rng):
    """interval() caches the last state; clearing it (as `sosrl bench filter` does before each timed call)
    recomputes the same interval, and a refit invalidates it."""
    sysm, m = _fitted(rng, 3.0, n=300)
    s = np.array([0.2, 1.0])
    first = m.interval(s)
    assert m.interval(s) is first  # the cached object
    m.clear_cache()
    again = m.interval(s)
    assert again is not first and again.halfwidth == first.halfwidth and again.mean0 == first.mean0
    m.add_episode(s[None], np.array([[15.0]]), sysm.true_step_batch(s[None], np.array([[15.0]])))
    m.refit()
    assert m.interval(s) is not again


#: coverage targets at k_delta 2 of the states a run visits and of states off its data
VISITED_TARGET = 0.99


@pytest.mark.parametrize(
    "env_id,episodes",
    [("sosrl/CarFollowing-v0", 2), pytest.param("sosrl/SafeCartPole-v0", 2, marks=pytest.mark.slow)],
)
def test_coverage_of_every_direction_on_and_off_the_data(env_id, episodes):
    """Several uncertainty directions: after data episodes of a ddpg-sosp run (uniform proposals), W covers every
    direction's true term jointly on the visited states, on the same states moved by the system's perturbation
    scale (car-following: car 4 moved too), and on random valid states; the prior covers it everywhere."""
    from sosrl.experiments.model_audit import box_coverage, collect_episodes, prior_coverage, state_sets

    cfg = make_config("ddpg-sosp", seed=0, episodes=episodes, overrides={"env_id": env_id})
    run = collect_episodes(cfg, "uniform", episodes, keep=(episodes,), seed=0)
    model = run.models[episodes]
    assert model.has_data and model.k > 1
    sets = state_sets(model.system, np.vstack([d.states for d in run.data]), 300, np.random.default_rng(1))
    A = action_grid(model.system, 3)
    for name, S in sets.items():
        cov = box_coverage(model, S, A, (2.0,))["k=2"]
        target = VISITED_TARGET if name == "visited" else COVERAGE_TARGET
        assert cov["coverage_W"] >= target, (name, cov)
    pc = prior_coverage(model.system, np.vstack(list(sets.values())), A)
    assert pc["coverage_direction"] == [1.0] * model.k, pc


def test_the_relative_noise_floor_is_each_directions_own():
    """`model.min_noise_fraction`: each GP's noise std floor is that fraction of its direction's prior scale (the
    cart-pole sets it); without it (the default) the absolute `model.min_noise_level` alone."""
    from sosrl.experiments.runner import build_model
    from sosrl.systems import make_system

    sysm = make_system("cartpole")
    cfg = make_config("ddpg-sosp", overrides={"env_id": "sosrl/SafeCartPole-v0"})
    assert cfg.model.min_noise_fraction == 0.005
    model = build_model(sysm, cfg.model)
    for j, gp in enumerate(model.gps):
        floor = (0.005 * prior_scale(sysm, None, direction=j)) ** 2
        assert gp.min_noise_level == pytest.approx(max(1e-8, floor), rel=1e-12)
    # the pole's increment (prior scale about 0.18) gets a std floor of about 9e-4; the cart's keeps the absolute one
    assert model.gps[1].min_noise_level > 50 * model.gps[0].min_noise_level == 50 * 1e-8
    plain = build_model(PendulumSystem(), make_config("ddpg-sosp").model)
    assert plain.gp.min_noise_level == 1e-8 and plain.gp.noise_level == 1e-3
