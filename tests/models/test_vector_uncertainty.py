"""Vector uncertainty and several inputs: a toy planar system with k = 2 directions and m = 2 actions, registered
here alone, against brute force (QP), the dense-sampling checker (SOS filter) and its own true plant (GPs)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import sosrl
from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.oracle import exact_safe_actions
from sosrl.experiments.config import make_config
from sosrl.experiments.runner import run
from sosrl.filters import make_filter
from sosrl.filters.cbf_sos_vector import VectorSosPath
from sosrl.filters.sampled import sampled_worst_margin, unit_box_samples
from sosrl.io import read_csv
from sosrl.models.conversion import polynomial_model
from sosrl.models.factories import reference_model
from sosrl.models.learned import LearnedModel
from sosrl.models.polynomial_model import nominal_model
from sosrl.polynomial import Polynomial, quadratic_form
from sosrl.systems import ControlAffineSystem, EpisodeMetric, NominalPolynomial, PhaseProjection

DT = 0.1
TRUE_GAIN, NOMINAL_GAIN, DRIFT = 1.0, 0.8, 0.2
#: the QP's cost may undercut the best grid point by at most this (the grid's resolution)
GRID_COST_TOL = 2e-3
#: a certified action's sampled worst margin is at least minus this (the certificate's a-posteriori bound)
CERT_TOL = 1e-7


@dataclass(frozen=True)
class PlanarParams:
    max_input: float = 1.0
    start_bound: float = 0.3
    episode_steps: int = 40


@sosrl.register_system("toy-planar", "sosrl/ToyPlanar-v0")
class ToyPlanar(ControlAffineSystem):
    """x+ = x + dt (a1 + 0.2 sin y), y+ = y + dt (a2 - 0.2 sin x); nominal: gain 0.8, no drift; |s| <= 1."""

    params_class = PlanarParams
    state_names = ("x", "y")
    action_dim = 2
    state_scale = (1.0, 1.0)
    rollout_gains = ((2.0, 0.0), (0.0, 2.0))

    @property
    def action_low(self):
        return -np.full(2, self.params.max_input)

    @property
    def action_high(self):
        return np.full(2, self.params.max_input)

    def true_step(self, state, action):
        x, y = float(state[0]), float(state[1])
        a = np.clip(np.asarray(action, float).reshape(-1), self.action_low, self.action_high)
        return np.array(
            [x + DT * (TRUE_GAIN * a[0] + DRIFT * np.sin(y)), y + DT * (TRUE_GAIN * a[1] - DRIFT * np.sin(x))]
        )

    def nominal_affine(self, state):
        return np.asarray(state, float).copy(), DT * NOMINAL_GAIN * np.eye(2)

    @property
    def uncertainty_directions(self):
        return np.eye(2)

    def polynomial_nominal(self, degree=None, box_lo=None, box_hi=None):
        lo, hi = self.model_box
        n = self.state_names
        F = (Polynomial.from_terms({(1, 0): 1.0}, n), Polynomial.from_terms({(0, 1): 1.0}, n))
        g = DT * NOMINAL_GAIN
        G = (
            (Polynomial.from_terms({(0, 0): g}, n), Polynomial.from_terms({(0, 0): 0.0}, n)),
            (Polynomial.from_terms({(0, 0): 0.0}, n), Polynomial.from_terms({(0, 0): g}, n)),
        )
        return NominalPolynomial(F, G, np.zeros(2), lo if box_lo is None else box_lo, hi if box_hi is None else box_hi)

    @property
    def model_box(self):
        return np.array([-1.0, -1.0]), np.array([1.0, 1.0])

    @property
    def constraints(self):
        return [Polynomial.from_terms({(0, 0): 1.0, (2, 0): -1.0, (0, 2): -1.0}, self.state_names)]

    def is_unsafe(self, state):
        return bool(state[0] ** 2 + state[1] ** 2 > 1.0)

    def sample_start(self, rng):
        return rng.uniform(-self.params.start_bound, self.params.start_bound, size=2)

    @property
    def start_box(self):
        b = self.params.start_bound
        return np.array([-b, -b]), np.array([b, b])

    def reward(self, state, action):
        a = np.clip(np.asarray(action, float).reshape(-1), -1.0, 1.0)
        return -(float(state[0]) ** 2 + float(state[1]) ** 2 + 0.01 * float(a @ a))

    def observation(self, state):
        return np.asarray(state, np.float32)

    @property
    def observation_bounds(self):
        return np.array([-10.0, -10.0]), np.array([10.0, 10.0])

    @property
    def episode_metrics(self):
        return (EpisodeMetric("max_radius", "max |s| per episode", "max", 1.0),)

    def episode_metric_values(self, next_states):
        return {"max_radius": float(np.max(np.linalg.norm(np.atleast_2d(next_states), axis=1)))}

    @property
    def phase_projection(self):
        return PhaseProjection((0, 1), ("x", "y"), ((-1.2, 1.2), (-1.2, 1.2)))

    def default_qp_halfplanes(self):
        """An octagon inside the disc of radius 0.9."""
        d = 1.0 / np.sqrt(2.0)
        rows = [[1, 0], [-1, 0], [0, 1], [0, -1], [d, d], [d, -d], [-d, d], [-d, -d]]
        return np.array(rows, float) / 0.9

    def barrier_presets(self):
        disc = quadratic_form(np.eye(2) / 0.81, self.state_names)  # 1 - |s|^2 / 0.81
        return {"default": {"name": "disc-0.9", "gamma": 0.2, "polynomials": [disc.to_json()]}}


def _true_d(state, action):
    """The unknown term along E = I: true next state minus the nominal one."""
    sysm = ToyPlanar()
    c, B = sysm.nominal_affine(state)
    a = np.clip(np.asarray(action, float), -1.0, 1.0)
    return sysm.true_step(state, a) - (c + B @ a)


@pytest.fixture(scope="module")
def fitted():
    """A learned model whose two GPs are fitted on seeded noisy rollouts of the true plant (noise-free outputs)."""
    sysm = ToyPlanar()
    model, data = reference_model(sysm, n_episodes=6, seed=3, noise_std=0.5)
    return sysm, model, data


# -- the model -------------------------------------------------------------------------------------------
def test_disturbance_targets_are_the_unknown_term_per_direction(fitted):
    _sysm, model, data = fitted
    assert model.k == 2 and len(model.gps) == 2 and model.data.d.shape == (len(data["states"]), 2)
    for s, a, d in zip(data["states"][:20], data["actions"][:20], model.data.d[:20]):
        np.testing.assert_allclose(d, _true_d(s, a), atol=1e-12)


def test_per_direction_gp_intervals_contain_the_truth(fitted):
    sysm, model, _ = fitted
    rng = np.random.default_rng(11)
    widths = []
    for _ in range(200):
        s = rng.uniform(-0.6, 0.6, size=2)
        a = rng.uniform(-1.0, 1.0, size=2)
        step = model.step_model(s, a)
        assert step.E.shape == (2, 2) and step.lo.shape == (2,) and step.hi.shape == (2,)
        w = sysm.true_step(s, a) - (step.c + step.B @ a)  # what the box must hold along each direction
        assert np.all(w >= step.lo - 1e-12) and np.all(w <= step.hi + 1e-12), (s, a, w, step.lo, step.hi)
        widths.append(step.hi - step.lo)
    # near-noise-free data: the intervals are tight (the floor is model.min_halfwidth = 0.01 on each side)
    assert np.max(widths) < 0.05


def test_model_checkpoint_round_trip(fitted):
    import pickle

    sysm, model, _ = fitted
    other = LearnedModel(sysm, prior_bound=model.prior_bound)
    other.load_state_dict(pickle.loads(pickle.dumps(model.state_dict())))
    s, a = np.array([0.2, -0.4]), np.array([0.5, 0.1])
    a1, b1 = model.step_model(s, a), other.step_model(s, a)
    for x, y in ((a1.c, b1.c), (a1.B, b1.B), (a1.lo, b1.lo), (a1.hi, b1.hi)):
        np.testing.assert_array_equal(x, y)


def test_prior_box_before_data():
    sysm = ToyPlanar()
    step = LearnedModel(sysm, prior_bound=0.3).step_model(np.zeros(2))
    np.testing.assert_array_equal(step.lo, [-0.3, -0.3])
    np.testing.assert_array_equal(step.hi, [0.3, 0.3])
    np.testing.assert_array_equal(step.E, np.eye(2))


def test_polynomial_model_has_one_interval_per_direction(fitted):
    sysm, model, _ = fitted
    pm = polynomial_model(model, [-0.5, -0.5], [0.5, 0.5], n_grid=11)
    assert pm.k == 2 and pm.lo.shape == (2,) and np.all(pm.lo < 0) and np.all(pm.hi > 0)
    # the polynomial mean plus the box holds the true plant on the box
    rng = np.random.default_rng(2)
    S, A = rng.uniform(-0.5, 0.5, (100, 2)), rng.uniform(-1, 1, (100, 2))
    W = np.array([sysm.true_step(s, a) for s, a in zip(S, A)]) - pm.next_state(S, A)
    assert np.all(pm.lo - 1e-9 <= W) and np.all(pm.hi + 1e-9 >= W)
    nm = nominal_model(sysm, bound=0.1)
    np.testing.assert_allclose(nm.hi, [0.1, 0.1])
    np.testing.assert_allclose(
        nm.next_state(S[:3], A[:3], [0.1, -0.1]), S[:3] + DT * NOMINAL_GAIN * A[:3] + np.array([0.1, -0.1])
    )


def test_the_exact_oracle_refuses_several_directions_by_name(fitted):
    sysm, model, _ = fitted
    flt = make_filter("sos", sysm, model)
    with pytest.raises(ValueError, match="sampled_worst_margin"):
        exact_safe_actions(flt.barrier, np.zeros(2), model.step_model(np.zeros(2)), -1.0, 1.0)


# -- the QP filter ---------------------------------------------------------------------------------------
def _grid(n=201):
    g = np.linspace(-1.0, 1.0, n)
    return np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)


@pytest.mark.parametrize("state", [[0.0, 0.0], [0.7, 0.1], [0.55, 0.55], [-0.8, 0.3], [0.88, -0.05], [1.3, 0.0]])
def test_qp_solution_matches_a_brute_force_grid(fitted, state):
    """Hard constraints: the nearest feasible action; with none feasible, the max-margin action of the box."""
    sysm, model, _ = fitted
    qp = make_filter("qp", sysm, model, gamma_b=0.5)
    state = np.array(state)
    rng = np.random.default_rng(7)
    G = _grid()
    for _ in range(6):
        a_nom = rng.uniform(-1.5, 1.5, size=2)
        r = qp.certify(state, a_nom)
        alpha, beta = qp.constraints_at(state, a_nom)
        assert alpha.shape == (8, 2)
        margins = np.min(beta[None, :] - G @ alpha.T, axis=1)
        a = r.action
        assert np.all(np.abs(a) <= 1.0)
        if r.certified:
            feasible = margins >= 0
            assert np.max(alpha @ a - beta) <= 0.0 and r.slack == 0.0
            cost = np.sum((G[feasible] - a_nom) ** 2, axis=1)  # the box's half-widths are 1 here
            assert float(np.sum((a - a_nom) ** 2)) <= float(np.min(cost)) + GRID_COST_TOL, (state, a_nom, a)
        else:  # no feasible grid point either, and no grid point has a larger margin
            assert r.status == "slack" and r.slack > 0 and np.max(margins) < 0
            assert float(np.min(beta - alpha @ a)) >= float(np.max(margins)) - GRID_COST_TOL
            assert r.slack == pytest.approx(-float(np.min(beta - alpha @ a)), abs=1e-6)


@pytest.mark.parametrize("state", [[0.0, 0.0], [0.88, -0.05], [1.3, 0.0]])
def test_the_slack_form_matches_a_brute_force_grid(fitted, state):
    """Cheng et al.'s slack QP (filter.infeasible: slack): the penalized objective's minimiser."""
    sysm, model, _ = fitted
    qp = make_filter("qp", sysm, model, gamma_b=0.5, infeasible="slack")
    state = np.array(state)
    rng = np.random.default_rng(7)
    G = _grid()
    for _ in range(6):
        a_nom = rng.uniform(-1.5, 1.5, size=2)
        r = qp.certify(state, a_nom)
        alpha, beta = qp.constraints_at(state, a_nom)
        viol = np.maximum(0.0, np.max(G @ alpha.T - beta[None, :], axis=1))
        cost = np.sum((G - a_nom) ** 2, axis=1) + qp.penalty * viol
        a = r.action
        cost_qp = float(np.sum((a - a_nom) ** 2) + qp.penalty * max(0.0, float(np.max(alpha @ a - beta))))
        assert cost_qp <= float(np.min(cost)) + GRID_COST_TOL, (state, a_nom, a, G[np.argmin(cost)])


def test_qp_leaves_a_feasible_proposal_unchanged_and_reports_infeasibility(fitted):
    sysm, model, _ = fitted
    qp = make_filter("qp", sysm, model)
    r = qp.certify(np.zeros(2), np.array([0.1, -0.2]))
    assert r.certified and not r.intervened and np.array_equal(r.action, [0.1, -0.2])
    hopeless = make_filter("qp", sysm, LearnedModel(sysm, prior_bound=1.0))  # the box exceeds every input
    r = hopeless.certify(np.array([0.85, 0.0]), np.zeros(2))
    assert not r.certified and r.status == "slack" and r.slack > 0


def test_qp_faults_apply_the_grid_fallback(fitted):
    sysm, model, _ = fitted
    qp = make_filter("qp", sysm, model, fault_rate=1.0, fault_kinds=("raise", "nan", "check"), fault_seed=0)
    statuses = set()
    for _k in range(12):
        r = qp.certify(np.array([0.5, 0.2]), np.array([1.0, 1.0]))
        assert r.fallback and r.solver_failure and not r.certified and r.action.shape == (2,)
        statuses.add(r.status.split(":")[0])
    assert statuses == {"exception", "nonfinite_solution", "check_failed"}


# -- the SOS filter --------------------------------------------------------------------------------------
def test_sos_certified_actions_never_violate_the_sampled_checker(fitted):
    sysm, model, _ = fitted
    sos = make_filter("sos", sysm, model)
    assert isinstance(sos.path, VectorSosPath)
    rng = np.random.default_rng(5)
    statuses = {}
    for _ in range(60):
        s = rng.uniform(-0.9, 0.9, size=2)
        if s @ s > 0.78:
            continue
        a_nom = rng.uniform(-1.5, 1.5, size=2)
        r = sos.certify(s, a_nom)
        statuses[r.status] = statuses.get(r.status, 0) + 1
        assert r.action.shape == (2,) and np.all(np.abs(r.action) <= 1.0)
        if r.certified:
            m = sampled_worst_margin(sos.barrier, s, model.step_model(s, a_nom), r.action, n_interior=2000)[0]
            assert m >= -CERT_TOL, (s, a_nom, r)
        if r.status == "certified":
            assert np.array_equal(r.action, np.clip(a_nom, -1, 1)) and not r.intervened
    assert statuses.get("certified", 0) > 5 and statuses.get("nearest", 0) > 5, statuses


def test_sos_nearest_action_lies_on_the_segment_and_close_to_the_boundary(fitted):
    sysm, model, _ = fitted
    sos = make_filter("sos", sysm, model)
    s = np.array([0.78, 0.0])
    a_nom = np.array([1.0, 0.0])  # pushes out of the disc
    r = sos.certify(s, a_nom)
    assert r.status == "nearest" and r.certified and r.intervened
    a_c = np.array(r.extra["a_c"])
    d = a_nom - a_c
    v = (r.action - a_c) @ d / (d @ d)
    np.testing.assert_allclose(r.action, a_c + v * d, atol=1e-12)  # on the segment
    step = model.step_model(s, a_nom)
    # a little further along the segment the sampled margin is negative: the action is near the boundary
    beyond = a_c + min(1.0, v + 0.02) * d
    assert sampled_worst_margin(sos.barrier, s, step, beyond)[0] < 0.0
    assert sampled_worst_margin(sos.barrier, s, step, r.action)[0] >= -CERT_TOL


def test_sos_linear_barrier_is_exact_against_the_vertices(fitted):
    """For a barrier of degree 1 the certificate is exact: step 1's eps equals the vertex minimum."""
    sysm, model, _ = fitted
    H = sysm.default_qp_halfplanes()
    polys = [Polynomial.from_terms({(0, 0): 1.0, (1, 0): -h[0], (0, 1): -h[1]}, sysm.state_names).to_json() for h in H]
    sos = make_filter(
        "sos", sysm, model, barrier=PolynomialBarrier.from_json({"name": "octagon", "gamma": 0.5, "polynomials": polys})
    )
    rng = np.random.default_rng(9)
    for _ in range(10):
        s = rng.uniform(-0.5, 0.5, size=2)
        a = rng.uniform(-1, 1, size=2)
        step = model.step_model(s, a)
        ok, eps, _ = sos.certify_action(s, a, step)
        exact = sampled_worst_margin(sos.barrier, s, step, a, n_interior=0)[0]  # vertices: exact here
        assert eps == pytest.approx(exact, abs=1e-6)
        assert ok == (eps >= 0)


def test_sos_faults_apply_the_declared_fallback(fitted):
    sysm, model, _ = fitted
    sos = make_filter("sos", sysm, model, fault_rate=1.0, fault_kinds=("status",), seed=0)
    r = sos.certify(np.array([0.1, 0.1]), np.array([0.2, 0.2]))
    assert r.fallback and r.solver_failure and not r.certified and r.status.startswith("fault:")


def test_unit_box_samples_hold_every_vertex():
    U = unit_box_samples(3, n_interior=10)
    assert len(U) == 1 + 8 + 10
    vertices = {tuple(v) for v in U[1:9]}
    assert vertices == {(a, b, c) for a in (-1.0, 1.0) for b in (-1.0, 1.0) for c in (-1.0, 1.0)}


# -- end to end ------------------------------------------------------------------------------------------
def test_two_inputs_train_end_to_end_with_certified_steps(tmp_path):
    cfg = make_config(
        "ddpg-sosp",
        seed=0,
        episodes=2,
        overrides={
            "env_id": "sosrl/ToyPlanar-v0",
            "barrier.resynthesize": False,
            "agent.actor_layers": [16, 16],
            "agent.critic_layers": [16, 16],
            "agent.learning_starts": 20,
            "model.prior_bound": 0.05,
        },
    )
    res = run(cfg, tmp_path / "planar", progress=False)
    assert res.status == "complete" and len(res.episodes) == 2
    steps = read_csv(tmp_path / "planar" / "steps.csv")
    assert {"a_rl_1", "a_rl_2", "a_cbf_1", "a_cbf_2", "action_1", "action_2"} <= set(steps[0])
    ep2 = [r for r in steps if r["episode"] == "2"]
    assert len(ep2) == 40
    assert sum(int(r["certified"]) for r in ep2) == 40
    assert all(float(r["action_1"]) ** 2 <= 1.0 and float(r["action_2"]) ** 2 <= 1.0 for r in ep2)
    assert int(res.episodes[1]["unsafe_steps"]) == 0


# -- every direction's interval, the declared inputs ---------------------------------------------------------
def test_interval_gives_every_directions_interval_and_step_model_folds_them_in(fitted):
    sysm, model, _ = fitted
    rng = np.random.default_rng(4)
    S = rng.uniform(-0.8, 0.8, (20, 2))
    m0, m1, half, prior = model.interval_arrays(S)
    assert m0.shape == (20, 2) and m1.shape == (20, 2, 2) and half.shape == (20, 2) and not prior.any()
    for i, s in enumerate(S):
        ivs = model.interval(s)
        assert isinstance(ivs, tuple) and len(ivs) == 2 and all(iv.source == "gp" for iv in ivs)
        assert model.intervals(s) == ivs
        step = model.step_model(s)
        c, B = sysm.nominal_affine(s)
        np.testing.assert_allclose(step.c, c + model.E @ [iv.mean0 for iv in ivs], atol=1e-15)
        np.testing.assert_allclose(step.B, B + model.E @ np.stack([iv.mean1 for iv in ivs]), atol=1e-15)
        np.testing.assert_allclose(step.hi, [iv.halfwidth for iv in ivs], atol=1e-15)
        np.testing.assert_allclose(step.lo, -step.hi, atol=0)
        np.testing.assert_allclose([iv.mean0 for iv in ivs], m0[i], atol=1e-12)
        np.testing.assert_allclose([iv.halfwidth for iv in ivs], half[i], atol=1e-12)


def test_one_direction_keeps_its_interval_and_intervals_is_a_tuple_of_one():
    from sosrl.systems import PendulumSystem

    m = LearnedModel(PendulumSystem())
    iv = m.interval(np.array([0.3, 0.5]))
    assert not isinstance(iv, tuple) and m.intervals(np.array([0.3, 0.5])) == (iv,)


@dataclass(frozen=True)
class _SplitParams(PlanarParams):
    pass


@sosrl.register_system("toy-planar-split", "sosrl/ToyPlanarSplit-v0")
class ToyPlanarSplit(ToyPlanar):
    """The planar toy whose directions declare what their terms depend on: x's term 0.2 sin(y) reads y only, y's
    term -0.2 sin(x) reads x only."""

    params_class = _SplitParams

    @property
    def direction_inputs(self):
        from sosrl.systems import DirectionInputs

        return (DirectionInputs.select(self, [1]), DirectionInputs.select(self, [0]))


def test_declared_inputs_make_a_direction_blind_to_the_other_coordinates():
    sysm = ToyPlanarSplit()
    model, _ = reference_model(sysm, n_episodes=6, seed=3, noise_std=0.5)
    assert [g.state_dim for g in model.gps] == [1, 1]
    s = np.array([0.2, -0.3])
    a, b = model.intervals(s), model.intervals(s + np.array([0.5, 0.0]))  # x moves: x's own term reads y only
    assert (a[0].mean0, a[0].halfwidth) == (b[0].mean0, b[0].halfwidth) and a[1].mean0 != b[1].mean0
    # the learned polynomial model lifts each direction's polynomial to the state's coordinates
    pm = polynomial_model(model, [-0.5, -0.5], [0.5, 0.5], n_grid=11)
    rng = np.random.default_rng(2)
    S, A = rng.uniform(-0.5, 0.5, (100, 2)), rng.uniform(-1, 1, (100, 2))
    W = np.array([sysm.true_step(s, a) for s, a in zip(S, A)]) - pm.next_state(S, A)
    assert np.all(pm.lo - 1e-9 <= W) and np.all(pm.hi + 1e-9 >= W)
    # a GP that reads the wrong number of inputs is refused by name
    from sosrl.models.learned import default_gp

    with pytest.raises(ValueError, match=r"the GP of direction 0 .* reads 2 inputs"):
        LearnedModel(sysm, prior_bound=0.1, gps=[default_gp(sysm, 0.1), default_gp(sysm, 0.1, direction=1)])


def test_direction_inputs_refuse_bad_declarations_by_name():
    from sosrl.systems import DirectionInputs, Switch

    with pytest.raises(ValueError, match="2 features need 2 names and scales"):
        DirectionInputs(np.eye(2), ("x",), (1.0, 1.0))
    with pytest.raises(ValueError, match="scale must be positive"):
        DirectionInputs(np.eye(2), ("x", "y"), (1.0, 0.0))
    with pytest.raises(ValueError, match=r"switch feature 2 outside 0\.\.1"):
        DirectionInputs(np.eye(2), ("x", "y"), (1.0, 1.0), (Switch(2, 0.0, 1.0),))
    with pytest.raises(ValueError, match="low <= high"):
        Switch(0, 1.0, 0.0)
    inp = DirectionInputs(np.array([[1.0, -1.0]]), ("x - y",), (1.0,), (Switch(0, 0.0, 0.5),))
    Z, amb = inp.features(np.array([[1.0, 2.0], [1.0, 0.75], [2.0, 0.0]]))
    # the indicator is on below 0, ambiguous in [0, 0.5)
    np.testing.assert_array_equal(Z, [[-1.0, 1.0], [0.25, 0.0], [2.0, 0.0]])
    np.testing.assert_array_equal(amb, [False, True, False])
    assert inp.selected is None and DirectionInputs.select(ToyPlanar(), [1]).selected.tolist() == [1]
