"""The QP filter of Cheng et al. on closed-form cases (docs/method.md, 'QP filter')."""

import numpy as np
import pytest

from sosrl.filters import make_filter
from sosrl.filters.cbf_qp import solve_scalar_slack_qp
from sosrl.models import LearnedModel
from sosrl.systems import PendulumSystem

EXACT = 1e-9


def exact_interval(sysm, s, gamma_b=0.5, w_rad=0.0):
    """By hand: the actions with 1 - H_i(c + B a) - |H_i e| w_rad >= (1 - gamma_b)(1 - H_i s) for all i."""
    c, B = sysm.nominal_affine(s)
    e = sysm.disturbance_direction
    lo, hi = -15.0, 15.0
    for Hi in PendulumSystem().default_qp_halfplanes():
        al = Hi @ B[:, 0]
        be = 1 - Hi @ c - abs(Hi @ e) * w_rad - (1 - gamma_b) * (1 - Hi @ s)
        if al > 0:
            hi = min(hi, be / al)
        elif al < 0:
            lo = max(lo, be / al)
    return lo, hi


@pytest.fixture
def qp():
    sysm = PendulumSystem()
    return sysm, make_filter("qp", sysm, LearnedModel(sysm, prior_bound=0.0, min_halfwidth=0.0))


def test_safe_action_comes_back_unchanged(qp):
    sysm, f = qp
    s = np.array([0.2, 0.3])
    lo, hi = exact_interval(sysm, s)
    a = np.array([0.5 * (lo + hi)])
    r = f.certify(s, a)
    assert r.action[0] == a[0] and not r.intervened and r.certified and r.slack == 0.0
    assert r.margin > 0


def test_unsafe_action_moves_exactly_to_the_boundary(qp):
    sysm, f = qp
    s = np.array([0.85, 1.5])  # near the edge, moving out: the filter must brake
    lo, hi = exact_interval(sysm, s)
    assert lo < hi < 15
    r = f.certify(s, np.array([hi + 4.0]))
    assert r.action[0] == pytest.approx(hi, abs=EXACT)
    assert r.intervened and r.certified
    assert r.margin == pytest.approx(0.0, abs=EXACT)
    np.testing.assert_allclose(r.correction, r.action - r.proposed)
    s = -s  # the mirror state binds the lower end
    lo, hi = exact_interval(sysm, s)
    assert -15 < lo < hi
    r = f.certify(s, np.array([lo - 3.0]))
    assert r.action[0] == pytest.approx(lo, abs=EXACT) and r.certified


def test_contradictory_case_reports_its_slack():
    sysm = PendulumSystem()
    f = make_filter("qp", sysm, LearnedModel(sysm, prior_bound=30.0))  # huge margin: no action is feasible
    s = np.array([0.5, 0.5])
    lo, hi = exact_interval(sysm, s, w_rad=30.0)
    assert lo > hi  # the hand computation agrees: empty
    r = f.certify(s, np.array([0.0]))
    assert not r.certified and r.slack > 0 and r.status == "slack"
    assert -15 <= r.action[0] <= 15


def test_slack_qp_against_dense_search(rng):
    for _ in range(120):
        k = int(rng.integers(1, 5))
        alpha, beta = rng.normal(size=k), rng.normal(size=k)
        a_nom = float(rng.uniform(-3, 3))
        K = float(10 ** rng.uniform(0, 4))
        a, t = solve_scalar_slack_qp(alpha, beta, a_nom, -2.0, 2.0, K)
        grid = np.linspace(-2, 2, 200_001)
        cost = (grid - a_nom) ** 2 + K * np.maximum(0, np.max(alpha[None] * grid[:, None] - beta[None], axis=1))
        best = cost.min()
        mine = (a - a_nom) ** 2 + K * max(0.0, float(np.max(alpha * a - beta)))
        assert mine <= best + 1e-5 * max(1.0, abs(best))
        assert t == pytest.approx(max(0.0, float(np.max(alpha * a - beta))), abs=1e-12)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"gamma_b": 0.0}, r"filter.gamma_b must be in \(0, 1\], got 0.0"),
        ({"gamma_b": 1.5}, r"filter.gamma_b must be in \(0, 1\], got 1.5"),
        ({"slack_penalty": -1.0}, r"filter.slack_penalty must be > 0, got -1.0"),
        ({"H": [[1.0, 0, 0]]}, r"filter.H must be \(k, 2\), got \(1, 3\)"),
    ],
)
def test_bad_qp_options_are_refused(kw, message):
    sysm = PendulumSystem()
    with pytest.raises(ValueError, match=message):
        make_filter("qp", sysm, LearnedModel(sysm), **kw)


@pytest.mark.parametrize("kind", ["raise", "nan", "check"])
def test_injected_faults_lead_to_the_declared_fallback(kind):
    sysm = PendulumSystem()
    model = LearnedModel(sysm, prior_bound=0.0, min_halfwidth=0.0)
    f = make_filter("qp", sysm, model, fault_rate=1.0, fault_kinds=[kind])
    clean = make_filter("qp", sysm, model)
    s = np.array([0.85, 1.5])
    r = f.certify(s, np.array([14.0]))
    assert r.fallback and r.solver_failure and not r.certified
    assert -15 <= r.action[0] <= 15 and r.action[0] != 14.0
    alpha, beta = clean.constraints_at(s)
    # the fallback is the max-margin action (to the grid's resolution)
    best = max(np.min(beta - alpha * a) for a in np.linspace(-15, 15, 30001))
    assert r.margin == pytest.approx(best, abs=0.1 * np.max(np.abs(alpha)))


def test_fault_rate_is_counted_not_fatal(rng):
    sysm = PendulumSystem()
    f = make_filter("qp", sysm, LearnedModel(sysm, prior_bound=0.0), fault_rate=0.3, fault_seed=1)
    results = [
        f.certify(np.array([rng.uniform(-0.8, 0.8), rng.uniform(-1, 1)]), np.array([rng.uniform(-15, 15)]))
        for _ in range(500)
    ]
    n_fail = sum(r.solver_failure for r in results)
    assert n_fail == f.injector.n_injected and 100 < n_fail < 200


def _fitted(sysm, k_delta, n=20):
    rng = np.random.default_rng(3)
    S = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-3, 3, n)])
    A = rng.uniform(-15, 15, (n, 1))
    m = LearnedModel(sysm, k_delta=k_delta, min_halfwidth=0.0)  # no floor: W's width follows k_delta
    m.add_episode(S, A, sysm.true_step_batch(S, A))
    m.refit()
    return m


def test_certify_k_delta_certifies_only_what_the_wider_interval_proves():
    """Cheng et al.'s action at k_delta 1.5, certified against W at 2: the same actions as the plain filter,
    certified exactly where the action meets the k = 2 conditions (computed here from the k = 2 filter's own
    constraints), status "weak" elsewhere."""
    sysm = PendulumSystem()
    model = _fitted(sysm, 1.5)
    plain = make_filter("qp", sysm, model)
    strict = make_filter("qp", sysm, model, certify_k_delta=2.0)
    wide = make_filter("qp", sysm, _fitted(sysm, 2.0))  # the same data and GP, W at 2 posterior stds
    assert strict.certificate_k_delta == 2.0 and plain.certificate_k_delta == 1.5
    rng = np.random.default_rng(0)
    weak = certified = 0
    for _ in range(400):
        s = np.array([rng.uniform(-0.9, 0.9), rng.uniform(-2, 2)])
        a_nom = np.array([rng.uniform(-15, 15)])
        p, r = plain.certify(s, a_nom), strict.certify(s, a_nom)
        assert r.action[0] == p.action[0]  # the same decision
        alpha, beta = wide.constraints_at(s)
        holds = bool(np.min(beta - alpha * r.action[0]) >= -1e-7)
        assert r.certified == (p.certified and holds)
        weak += int(p.certified and not holds)
        certified += int(r.certified)
        if p.certified and not holds:
            assert r.status == "weak"
    assert weak > 0 and certified > 0  # both cases occur on these states


def test_check_transition_at_a_wider_k_delta_matches_that_model():
    sysm = PendulumSystem()
    narrow, wide = _fitted(sysm, 1.5), _fitted(sysm, 2.0)
    rng = np.random.default_rng(1)
    for _ in range(50):
        s = np.array([rng.uniform(-0.9, 0.9), rng.uniform(-2, 2)])
        a = np.array([rng.uniform(-15, 15)])
        s1 = sysm.true_step(s, a) + np.array([0.0, rng.normal(0, 0.02)])
        c1, c2 = narrow.check_transition(s, a, s1, k_delta=2.0), wide.check_transition(s, a, s1)
        assert c1.w_hi == pytest.approx(c2.w_hi, rel=1e-12) and c1.residual == pytest.approx(c2.residual, abs=1e-12)
        assert c1.violated == c2.violated


def test_bad_certify_k_delta_is_refused():
    sysm = PendulumSystem()
    with pytest.raises(ValueError, match=r"filter.certify_k_delta must be > 0 \(or null\), got -1.0"):
        make_filter("qp", sysm, LearnedModel(sysm), certify_k_delta=-1.0)
