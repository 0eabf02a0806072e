"""The online model check: out-of-model disturbances, violations, the response rule, result columns."""

import gymnasium as gym
import numpy as np
import pytest
from support import SMALL_RUN

from sosrl.experiments.config import make_config
from sosrl.experiments.report import discussion
from sosrl.experiments.runner import episode_row, run
from sosrl.experiments.summary import aggregate, summarize_run
from sosrl.filters import make_filter
from sosrl.io import read_csv
from sosrl.layer import SafetyLayer, StepRecord
from sosrl.models.learned import LearnedModel, ModelCheck
from sosrl.systems import PendulumParams, PendulumSystem

BIAS = 0.5
#: the bias's effect on the rate row: bias * 3 / (m l^2) * dt with the true m = l = 1
BIAS_RATE = BIAS * 3.0 * 0.05
#: the detection target: violations within this many steps of the bias appearing
DETECTION_STEPS = 10
SMALL = SMALL_RUN


def _fitted_model(sysm, rng, n=800):
    S = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-3, 3, n)])
    A = rng.uniform(-15, 15, (n, 1))
    m = LearnedModel(sysm)
    m.add_episode(S, A, sysm.true_step_batch(S, A))
    m.refit()
    return m


def test_plant_step_adds_the_bias_from_its_episode_and_the_noise_from_the_generator(rng):
    sysm = PendulumSystem(PendulumParams(torque_bias=BIAS, disturbance_from_episode=3))
    s, a = np.array([0.2, 0.5]), np.array([4.0])
    np.testing.assert_array_equal(sysm.plant_step(s, a, episode=2), sysm.true_step(s, a))
    d = sysm.plant_step(s, a, episode=3)[1] - sysm.true_step(s, a)[1]
    assert d == pytest.approx(BIAS_RATE, abs=1e-12)
    noisy = PendulumSystem(PendulumParams(torque_noise=1.0))
    with pytest.raises(ValueError, match="torque_noise"):
        noisy.plant_step(s, a)
    draws = (
        np.array([noisy.plant_step(s, a, np.random.default_rng(k))[1] for k in range(400)]) - sysm.true_step(s, a)[1]
    )
    assert abs(draws.mean()) < 4 * 0.15 / np.sqrt(400) and draws.std() == pytest.approx(0.15, rel=0.15)


def test_env_counts_episodes_and_applies_the_disturbance_from_its_episode():
    env = gym.make("sosrl/SafePendulum-v0", torque_bias=BIAS, disturbance_from_episode=2).unwrapped
    for episode in (1, 2):
        env.reset(seed=0, options={"state": [0.1, 0.0]})
        assert env.episode == episode
        s = env.state.copy()
        env.step(np.array([1.0], np.float32))
        expected = env.system.true_step(s, [1.0])[1] + (BIAS_RATE if episode == 2 else 0.0)
        assert env.state[1] == pytest.approx(expected, abs=1e-9)


def test_check_finds_no_violation_on_the_true_plant_and_one_with_a_bias(rng):
    sysm = PendulumSystem()
    m = _fitted_model(sysm, rng)
    for _ in range(50):
        s, a = rng.uniform([-0.9, -2.5], [0.9, 2.5]), rng.uniform(-15, 15, 1)
        assert not m.check_transition(s, a, sysm.true_step(s, a)).violated
    biased = PendulumSystem(PendulumParams(torque_bias=BIAS))
    s, a = np.array([0.1, 0.3]), np.array([2.0])
    chk = m.check_transition(s, a, biased.plant_step(s, a))
    clean = m.check_transition(s, a, sysm.true_step(s, a))
    assert chk.violated and chk.residual - clean.residual == pytest.approx(BIAS_RATE, abs=1e-9)
    assert chk.excess == pytest.approx(chk.residual - chk.w_hi, abs=1e-12)


def test_widen_rule_and_refit_re_estimate(rng):
    sysm = PendulumSystem()
    m = _fitted_model(sysm, rng)
    chk = ModelCheck(d_observed=0.0, residual=0.05, w_lo=-0.01, w_hi=0.01)
    assert m.widen(chk) == pytest.approx(m.margin_factor * 0.04) and m.n_violations == 1
    st = m.step_model(np.array([0.1, 0.3]))
    assert st.w_hi >= 0.01 + m.margin_factor * 0.04 - 1e-12  # W is wider from now on
    assert m.widen(ModelCheck(0.0, 0.0, -0.01, 0.01)) == m.margin and m.n_violations == 1  # inside: no change
    # rule 2: after a refit, margin = factor x the largest excess of the last episode against the refitted W
    biased = PendulumSystem(PendulumParams(torque_bias=BIAS))
    S = np.column_stack([rng.uniform(-0.5, 0.5, 60), rng.uniform(-1, 1, 60)])
    A = rng.uniform(-15, 15, (60, 1))
    m.add_episode(S, A, np.array([biased.plant_step(s, a) for s, a in zip(S, A)]))
    m.refit()
    margin = m.margin
    m.margin = 0.0
    m._version += 1
    excess = max(m.check_transition(s, a, biased.plant_step(s, a)).excess for s, a in zip(S, A))
    assert margin == pytest.approx(m.margin_factor * excess if excess > 1e-9 else 0.0, abs=1e-12)


@pytest.mark.parametrize("forget", [True, False])
def test_a_plant_change_drops_the_older_transitions(rng, forget):
    """Rule 4: a bias that appears contradicts the old data; the refit keeps only the data since the violation."""
    sysm = PendulumSystem()
    m = _fitted_model(sysm, rng)
    m.forget_on_change = forget
    biased = PendulumSystem(PendulumParams(torque_bias=BIAS))
    S = np.column_stack([rng.uniform(-0.5, 0.5, 150), rng.uniform(-1.5, 1.5, 150)])
    A = rng.uniform(-15, 15, (150, 1))
    S1 = np.array([biased.plant_step(s, a) for s, a in zip(S, A)])
    for s, a, s1 in zip(S, A, S1):  # the layer's check during the episode
        m.widen(m.check_transition(s, a, s1))
    assert m.n_violations > 0
    m.add_episode(S, A, S1)
    m.refit()
    if forget:
        assert m.n_forgets == 1 and len(m.data) == 150 and m.margin == 0.0
        np.testing.assert_array_equal(m.data.s, S)
    else:
        assert m.n_forgets == 0 and len(m.data) == 950
    # an episode the refitted model explains changes nothing
    n = len(m.data)
    S2 = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-1.5, 1.5, 50)])
    A2 = rng.uniform(-15, 15, (50, 1))
    m.add_episode(S2, A2, np.array([biased.plant_step(s, a) for s, a in zip(S2, A2)]))
    m.refit()
    assert len(m.data) == n + 50


def test_margin_and_counters_survive_a_checkpoint(rng):
    sysm = PendulumSystem()
    m = _fitted_model(sysm, rng)
    m.widen(ModelCheck(0.0, 0.2, -0.01, 0.01))
    m2 = LearnedModel(sysm)
    m2.load_state_dict(m.state_dict())
    assert (m2.margin, m2.n_violations) == (m.margin, 1)
    s = np.array([0.1, 0.2])
    assert m2.step_model(s).w_hi == pytest.approx(m.step_model(s).w_hi, abs=1e-12)


@pytest.mark.parametrize("kind", ["qp", "sos"])
def test_layer_detects_a_bias_at_once_and_widens_before_the_next_step(rng, kind):
    env = gym.make("sosrl/SafePendulum-v0", torque_bias=BIAS, disturbance_from_episode=2).unwrapped
    model = _fitted_model(env.system, rng)
    flt = make_filter(kind, env.system, model)
    layer = SafetyLayer(env, flt, model_check=True)
    layer.reset(seed=0, options={"state": [0.2, 0.0]})
    for _ in range(30):
        layer.step(np.array([0.0], np.float32))
    assert not any(r.model_violation for r in layer.records)  # episode 1: the plant is the true one
    layer.reset(seed=0, options={"state": [0.2, 0.0]})
    halfwidths, first = [], None
    for k in range(30):
        _, _, _, _, info = layer.step(np.array([0.0], np.float32))
        halfwidths.append(info["model_halfwidth"])
        if info["model_violation"] and first is None:
            first = k
    assert first is not None and first < DETECTION_STEPS
    assert halfwidths[first + 1] > halfwidths[first]  # the next step was filtered with a wider W
    assert model.n_violations >= 1 and model.margin > BIAS_RATE - layer.records[first].model_halfwidth
    assert not any(r.unsafe for r in layer.records)


def test_episode_row_counts_violations_void_steps_and_a_start_outside():
    sysm = PendulumSystem()
    z = np.zeros(1)

    def rec(barrier, certified, violation):
        return StepRecord(
            np.zeros(2),
            np.zeros(2),
            z,
            z,
            z,
            z,
            0.0,
            barrier,
            0.0,
            False,
            certified,
            False,
            False,
            0.0,
            False,
            1e-4,
            "x",
            0.0,
            0.01,
            violation,
        )

    recs = [rec(-0.1, True, True), rec(0.2, False, True), rec(0.3, True, False)]
    row = episode_row(1, recs, sysm)
    assert (row["model_violations"], row["void_certified_steps"], row["start_outside_certified"]) == (2, 1, 1)
    assert "model_violations" not in episode_row(1, recs, sysm, filtered=False)


def test_run_records_the_check_in_its_files(tmp_path):
    cfg = make_config(
        "ddpg-qp", seed=0, episodes=2, overrides={**SMALL, "env.torque_bias": BIAS, "env.disturbance_from_episode": 2}
    )
    run(cfg, tmp_path / "qp", progress=False)
    rows = read_csv(tmp_path / "qp" / "episodes.csv")
    steps = read_csv(tmp_path / "qp" / "steps.csv")
    for ep, row in enumerate(rows, start=1):
        st = [s for s in steps if int(s["episode"]) == ep]
        assert int(row["model_violations"]) == sum(int(s["model_violation"]) for s in st)
        assert int(row["void_certified_steps"]) == sum(int(s["model_violation"]) * int(s["certified"]) for s in st)
        assert row["start_outside_certified"] in ("0", "1")
        # no violation in episode 1; in episode 2 the refit explains the biased plant, so the margin is re-estimated to 0
        assert float(row["model_margin"]) == 0.0
        assert row["barrier_covers_model"] == ""  # no barrier re-synthesis in a QP run
    assert int(rows[0]["model_violations"]) == 0  # the prior's interval contains the undisturbed plant
    first = [int(s["step"]) for s in steps if int(s["episode"]) == 2 and s["model_violation"] == "1"]
    assert first and first[0] < DETECTION_STEPS
    summary = summarize_run(tmp_path / "qp")
    assert summary["model_violations"] == sum(int(r["model_violations"]) for r in rows) > 0
    assert summary["void_certified_steps"] == sum(int(r["void_certified_steps"]) for r in rows)
    assert "Online model check" in " ".join(discussion(aggregate([{**summary, "algo": "ddpg-sosp"}]), 2))


@pytest.mark.slow
def test_sosp_run_notices_a_bias_within_ten_steps_and_stays_safe_after(tmp_path):
    cfg = make_config(
        "ddpg-sosp", seed=0, episodes=5, overrides={**SMALL, "env.torque_bias": BIAS, "env.disturbance_from_episode": 4}
    )
    run(cfg, tmp_path / "sosp", progress=False)
    steps = read_csv(tmp_path / "sosp" / "steps.csv")
    assert {r["barrier_covers_model"] for r in read_csv(tmp_path / "sosp" / "episodes.csv")} <= {"0", "1"}
    before = [s for s in steps if int(s["episode"]) < 4]
    after = [s for s in steps if int(s["episode"]) >= 4]
    assert sum(int(s["model_violation"]) for s in before) == 0
    first = next(k for k, s in enumerate(after) if s["model_violation"] == "1")
    assert first < DETECTION_STEPS
    assert sum(int(s["unsafe"]) for s in after[first + 1 :]) == 0


@pytest.mark.slow
@pytest.mark.parametrize("prior_bound", [None, 1.0])
def test_adversarial_policies_find_no_certified_unsafe_step(prior_bound):
    """A reduced benchmarks/adversarial.py: narrow first-episode data (a constant +15 proposal; under the former
    uniform prior its filter let the +15 through), the re-synthesized set, then constant, outward and pumping
    proposals from starts inside and on its boundary (and from the large preset set the model cannot certify)."""
    from sosrl.experiments.model_audit import adversarial_check

    over = None if prior_bound is None else {"model.prior_bound": prior_bound}
    for barrier in ("resynthesized", "pendulum-warm-switched"):
        res = adversarial_check(
            "constant+", 0, n_inside=2, n_boundary=4, steps=30, data_overrides=over, barrier=barrier
        )
        assert res["certified_steps"] > 0 and res["rollouts"] == 24
        assert res["certified_unsafe"] == 0 and res["certified_outside_W"] == 0, res


def test_several_directions_keep_their_own_margins(rng):
    """Rules 1 and 2 per direction: a residual only the pole's GP misses widens the pole's interval alone."""
    from sosrl.systems import CartPoleSystem

    sysm = CartPoleSystem()
    n = 300
    lim = np.array([2.0, 2.0, 0.2, 2.0])
    S = rng.uniform(-lim, lim, (n, 4))
    A = rng.uniform(-10, 10, (n, 1))
    m = LearnedModel(sysm, prior_bound=0.25)
    m.add_episode(S, A, sysm.true_step_batch(S, A))
    m.refit()
    s, a = S[0], A[0]
    before = m.step_model(s, a)
    bump = 0.3  # along direction 1 (the pole's velocity increment)
    s1 = sysm.true_step_batch(s[None], a[None])[0] + bump * m.E[:, 1]
    chk = m.check_transition(s, a, s1)
    others = [j for j in range(m.k) if j != 1]  # the cart's increment and the position corrections
    assert chk.direction == 1 and chk.excesses[1] == pytest.approx(chk.excess)
    assert all(chk.excesses[j] == 0.0 for j in others)
    m.widen(chk)
    expected = np.zeros(m.k)
    expected[1] = m.margin_factor * chk.excess
    np.testing.assert_array_equal(m.margins, expected)
    after = m.step_model(s, a)
    assert (after.w_lo[0], after.w_hi[0]) == (before.w_lo[0], before.w_hi[0])  # the cart's interval unchanged
    assert after.w_hi[1] - before.w_hi[1] == pytest.approx(m.margin_factor * chk.excess, abs=1e-12)
    m2 = LearnedModel(sysm, prior_bound=0.25)
    m2.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(m2.margins, m.margins)
    # rule 2 after a refit: each direction's margin from its own largest excess of the last episode
    S2, A2 = S[:40] * 0.5, A[:40]
    S21 = sysm.true_step_batch(S2, A2) + 0.3 * m.E[:, 1]
    m.add_episode(S2, A2, S21)
    m.refit()
    margins = m.margins.copy()
    assert all(margins[j] == 0.0 for j in others) and margins[1] > 0.0 and m.margin == margins[1]
    m.margin = 0.0
    ex = max(m.check_transition(x, u, x1).excesses[1] for x, u, x1 in zip(S2, A2, S21))
    assert margins[1] == pytest.approx(m.margin_factor * ex, abs=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ddpg-sosp", "ddpg-qp"])
def test_adversarial_proposals_find_no_certified_step_outside_w_on_car_following(algo):
    """The adversarial benchmark reduced (benchmarks/adversarial.py): after one data episode, full throttle, full
    brake and bang-bang proposals from starts and from states near the planes, the model held fixed: no
    certified step has the true term outside W, none from inside the constraint set ends unsafe."""
    from sosrl.experiments.model_audit import boundary_starts, collect_episodes, fixed_barrier_check

    cfg = make_config(algo, seed=0, episodes=1, overrides={"env_id": "sosrl/CarFollowing-v0"})
    run = collect_episodes(cfg, "uniform", 1, seed=0)
    system, rng = run.model.system, np.random.default_rng(0)
    visited = run.data[0].states
    moved = visited + rng.uniform(-1, 1, visited.shape) * system.perturbation_scale()
    starts = np.vstack([system.sample_start(rng)[None], boundary_starts(run.filter, system, moved, 3, rng)])
    res = fixed_barrier_check(
        run.model, run.filter, run.env, starts, ("constant+", "constant-", "bang-bang-4"), steps=40, seed=0
    )
    assert res["rollouts"] == 3 * len(starts) and res["certified_steps"] > res["steps"] // 2
    assert res["certified_outside_W"] == 0 and res["certified_unsafe_from_inside"] == 0, res
