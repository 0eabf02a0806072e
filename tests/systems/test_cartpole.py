"""The cart-pole against an independent implementation of Barto's equations, its polynomial nominal model and task."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sosrl.barriers import load_preset
from sosrl.systems import CartPoleParams, CartPoleSystem, make_system
from sosrl.systems.cartpole_sets import ADMISSIBLE_GAMMA

EXACT = 1e-12
#: unit ball in 4-D over the cube [-1, 1]^4: (pi^2 / 2) / 16
ELLIPSOID_BOX_FRACTION = np.pi**2 / 32
MC_TOL = 0.01  # Monte Carlo with 200k samples: standard error 0.001


def barto_step(s, force, m=0.1, length=0.5, M=1.0, g=9.8, dt=0.04, fmax=10.0):
    """Gymnasium's CartPole-v1 equations (kinematics_integrator = 'semi-implicit euler'), written out."""
    x, x_dot, theta, theta_dot = s
    force = min(max(force, -fmax), fmax)
    costheta, sintheta = np.cos(theta), np.sin(theta)
    total_mass = M + m
    polemass_length = m * length
    temp = (force + polemass_length * theta_dot**2 * sintheta) / total_mass
    thetaacc = (g * sintheta - costheta * temp) / (length * (4.0 / 3.0 - m * costheta**2 / total_mass))
    xacc = temp - polemass_length * thetaacc * costheta / total_mass
    x_dot = x_dot + dt * xacc
    x = x + dt * x_dot
    theta_dot = theta_dot + dt * thetaacc
    theta = theta + dt * theta_dot
    return np.array([x, x_dot, theta, theta_dot])


def scg_x_dot(s, force, m=0.1, length=0.5, M=1.0, g=9.8):
    """safe-control-gym's cart-pole dynamics (CartPole._setup_symbolic, the `X_dot` it integrates), transcribed."""
    _, x_dot, theta, theta_dot = s
    Mm, ml = m + M, m * length
    temp_factor = (force + ml * theta_dot**2 * np.sin(theta)) / Mm
    theta_dot_dot = (g * np.sin(theta) - np.cos(theta) * temp_factor) / (
        length * (4.0 / 3.0 - m * np.cos(theta) ** 2 / Mm)
    )
    return np.array([x_dot, temp_factor - ml * theta_dot_dot * np.cos(theta) / Mm, theta_dot, theta_dot_dot])


def scg_step(s, force, ctrl_freq=25, pyb_freq=1000, fmax=10.0):
    """One control step as safe-control-gym simulates it: the force held for pyb_freq / ctrl_freq simulation steps
    of 1 / pyb_freq s, each a semi-implicit Euler step (PyBullet's integrator: velocities, then positions)."""
    force = min(max(force, -fmax), fmax)
    h = 1.0 / pyb_freq
    s = np.array(s, float)
    for _ in range(pyb_freq // ctrl_freq):
        acc = scg_x_dot(s, force)
        s[1] += h * acc[1]
        s[3] += h * acc[3]
        s[0] += h * s[1]
        s[2] += h * s[3]
    return s


#: the 1 ms semi-implicit step against an accurate solution of the same equations over 40 ms (first order in h)
SUBSTEP_TOL = 2e-3
#: 40 RK4 sub-steps against the accurate solution (fourth order)
RK4_TOL = 1e-8


def test_the_plant_integrates_safe_control_gyms_equations_at_1_khz(rng):
    from scipy.integrate import solve_ivp

    sysm = CartPoleSystem()
    rk4 = make_system("cartpole", {"integrator": "rk4"})
    assert sysm.params.substeps == 40 and sysm.params.dt / sysm.params.substeps == pytest.approx(1e-3)
    for _ in range(40):
        s = rng.uniform([-2, -2, -0.2, -2], [2, 2, 0.2, 2])
        u = float(rng.uniform(-12, 12))
        np.testing.assert_allclose(sysm.true_step(s, [u]), scg_step(s, u), rtol=0, atol=1e-12)
        f = min(max(u, -10.0), 10.0)
        exact = solve_ivp(lambda _t, y, f=f: scg_x_dot(y, f), (0.0, 0.04), s, rtol=1e-12, atol=1e-12).y[:, -1]
        np.testing.assert_allclose(rk4.true_step(s, [u]), exact, rtol=0, atol=RK4_TOL)
        np.testing.assert_allclose(sysm.true_step(s, [u]), exact, rtol=0, atol=SUBSTEP_TOL)
    # one step per control step is the nominal model's integration (and the former plant), off by more than that
    one = make_system("cartpole", {"substeps": 1})
    s = np.array([0.0, 0.0, 0.15, 1.5])
    np.testing.assert_allclose(one.true_step(s, [10.0]), barto_step(s, 10.0), atol=EXACT)
    assert np.abs(one.true_step(s, [10.0]) - sysm.true_step(s, [10.0])).max() > 5 * SUBSTEP_TOL * 0.1
    with pytest.raises(ValueError, match=r"env\.substeps"):
        make_system("cartpole", {"substeps": 0})
    with pytest.raises(ValueError, match=r"env\.integrator"):
        make_system("cartpole", {"integrator": "euler"})


def test_the_batched_plant_is_the_single_step(rng):
    for params in ({}, {"integrator": "rk4"}, {"substeps": 1}):
        sysm = make_system("cartpole", params)
        S = rng.uniform([-2, -2, -0.3, -3], [2, 2, 0.3, 3], size=(30, 4))
        F = rng.uniform(-12, 12, size=(30, 1))
        np.testing.assert_allclose(
            sysm.true_step_batch(S, F), np.stack([sysm.true_step(s, f) for s, f in zip(S, F)]), rtol=0, atol=EXACT
        )


def test_registered_and_passes_the_env_checker():
    env = gym.make("sosrl/SafeCartPole-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.system.name == "cartpole"
    assert env.action_space.high[0] == 10.0


def test_env_steps_the_plant(rng):
    env = gym.make("sosrl/SafeCartPole-v0").unwrapped
    env.reset(seed=3)
    for k in range(300):
        if k % 60 == 0:
            env.reset(options={"state": rng.uniform([-2, -2, -0.3, -3], [2, 2, 0.3, 3])})
        s = env.state.copy()
        u = float(np.float32(rng.uniform(-15, 15)))  # beyond the force box on purpose: must be clipped
        obs, r, term, _, info = env.step(np.array([u], dtype=np.float32))
        np.testing.assert_allclose(env.state, scg_step(s, u), rtol=0, atol=EXACT)
        f = min(max(u, -10.0), 10.0)
        assert r == pytest.approx(-0.5 * (s @ s + 1e-4 * f * f), abs=1e-12)
        np.testing.assert_allclose(obs, env.state.astype(np.float32))
        limits = np.array([2.0, 2.0, 0.2, 2.0])
        assert info["unsafe"] == bool(np.any(np.abs(env.state) > limits))
        assert not term
    batch = np.array([rng.uniform([-2, -2, -0.2, -2], [2, 2, 0.2, 2]) for _ in range(20)])
    forces = rng.uniform(-12, 12, 20)
    np.testing.assert_allclose(
        env.system.true_step_batch(batch, forces[:, None]),
        np.array([scg_step(s, f) for s, f in zip(batch, forces)]),
        atol=EXACT,
    )


def test_nominal_model_is_barto_with_the_nominal_pole_and_explains_transitions(rng):
    sysm = CartPoleSystem()
    for _ in range(50):
        s = rng.uniform([-2, -2, -0.2, -2], [2, 2, 0.2, 2])
        a = np.array([rng.uniform(-10, 10)])
        c, B = sysm.nominal_affine(s)
        np.testing.assert_allclose(c + B @ a, barto_step(s, a[0], m=0.14, length=0.7), atol=EXACT)
        s1 = sysm.true_step(s, a)
        d = sysm.disturbance_target(s, a, s1)
        assert d.shape == (4,)  # the velocity increments and the sub-steps' position corrections
        np.testing.assert_allclose(c + B @ a + sysm.uncertainty_directions @ d, s1, atol=EXACT)
    # without sub-steps the position rows follow the velocity rows exactly: two directions
    one = make_system("cartpole", {"substeps": 1})
    s, a = np.array([0.3, -0.5, 0.1, 1.0]), np.array([4.0])
    c, B = one.nominal_affine(s)
    d = one.disturbance_target(s, a, one.true_step(s, a))
    assert d.shape == (2,) and one.uncertainty_dim == 2
    np.testing.assert_allclose(c + B @ a + one.uncertainty_directions @ d, one.true_step(s, a), atol=EXACT)
    true = sysm.with_true_nominal()
    c, B = true.nominal_affine(s)
    # the true pole's equations in one Euler step (the plant integrates the same equations in 40 sub-steps)
    np.testing.assert_allclose(c + B @ a, barto_step(s, a[0]), atol=EXACT)


@pytest.mark.parametrize("degree", [1, 2, 3, 5])
def test_polynomial_nominal_within_its_remainder(degree, rng):
    sysm = CartPoleSystem()
    nominal = sysm.polynomial_nominal(degree)
    xi = nominal.remainder
    assert xi.shape == (4,) and np.all(xi[:2] > 0) and np.all(xi[2:] == 0)  # the position rows are exact
    E = sysm.uncertainty_directions
    worst = np.zeros(4)
    for _ in range(400):
        s = rng.uniform(nominal.box_lo, nominal.box_hi)
        a = rng.uniform(-10, 10)
        c, B = sysm.nominal_affine(s)
        poly = np.array([f(s) for f in nominal.F]) + np.array([row[0](s) for row in nominal.G]) * a
        err = poly - (c + B[:, 0] * a)
        d = np.linalg.lstsq(E, err, rcond=None)[0]
        np.testing.assert_allclose(E @ d, err, atol=1e-12)  # the error lies along the directions
        worst = np.maximum(worst, np.abs(d))
    assert np.all(worst[:2] <= xi[:2]) and np.all(worst[2:] <= 1e-12)
    # the bound is not vacuous: within a factor 20 of the sampled error (sampling misses the box's corners)
    assert np.all(worst[:2] >= xi[:2] / 20)
    assert max(p.degree for p in nominal.F) <= max(degree, 1)
    assert max(row[0].degree for row in nominal.G) <= degree


def test_higher_degree_is_more_accurate():
    sysm = CartPoleSystem()
    r = [sysm.polynomial_nominal(d).remainder[:2] for d in (1, 3, 5)]
    assert np.all(r[1] < r[0] / 10) and np.all(r[2] < r[1] / 10)


def test_constraints_starts_and_metrics(rng):
    sysm = CartPoleSystem()
    S = rng.uniform(-2.5, 2.5, (2000, 4)) * np.array([1, 1, 0.1, 1])
    inside = sysm.in_constraints(S)
    poly = np.all(np.stack([c(S) for c in sysm.constraints], 1) >= 0, axis=1)
    np.testing.assert_array_equal(inside, poly)
    np.testing.assert_array_equal(inside, [not sysm.is_unsafe(s) for s in S])
    starts = np.array([sysm.sample_start(rng) for _ in range(500)])
    lo, hi = sysm.start_box
    assert np.all(starts >= lo) and np.all(starts <= hi) and np.all(sysm.in_constraints(starts))
    assert starts[:, 2].max() > 0.09 and starts[:, 2].min() < -0.09  # theta uniform on +-0.105
    vals = sysm.episode_metric_values(np.array([[0.1, -1.5, 0.05, 0.3], [-0.4, 0.2, -0.19, 1.0]]))
    assert vals == {"max_abs_x": 0.4, "max_abs_x_dot": 1.5, "max_abs_theta": 0.19, "max_abs_theta_dot": 1.0}
    assert [m.limit for m in sysm.episode_metrics] == [2.0, 2.0, 0.2, 2.0]
    H = sysm.default_qp_halfplanes()
    X = rng.uniform(-2.2, 2.2, (500, 4)) * np.array([1, 1, 0.1, 1])
    np.testing.assert_array_equal(np.all(X @ H.T <= 1, axis=1), sysm.in_constraints(X))


def test_scg_ellipsoid_preset_covers_0308_of_the_box(rng):
    sysm = CartPoleSystem()
    b = load_preset("scg-ellipsoid", sysm)
    assert load_preset("default", sysm).name == "admissible-planes"
    lim = sysm.params.limits
    X = rng.uniform(-lim, lim, (200_000, 4))
    assert abs(b.contains(X).mean() - ELLIPSOID_BOX_FRACTION) <= MC_TOL
    assert pytest.approx(0.308, abs=5e-4) == ELLIPSOID_BOX_FRACTION
    lo, hi = sysm.start_box
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(4, -1).T
    assert np.all(b.contains(corners))  # the start box lies inside it


#: the admissible-planes preset's share of the box (Monte Carlo, 200,000 states: 0.316)
ADMISSIBLE_BOX_FRACTION = 0.316


def test_admissible_planes_are_robustly_invariant_for_the_linear_nominal_model(rng):
    """The default preset: the start box inside it; under the nominal linearization's LQR law every sampled state
    of it stays inside for constant and random disturbances of +-invariant_w_bar, with |F| <= 10 (simulation is
    the oracle); its volume."""
    from sosrl.control import dlqr

    sysm = CartPoleSystem()
    p = sysm.params
    b = load_preset("admissible-planes", sysm)
    assert b.degree == 1 and b.gamma == ADMISSIBLE_GAMMA and len(b.polynomials) > 8
    lo, hi = sysm.start_box
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(4, -1).T
    assert np.all(b.contains(corners))
    lim = p.limits
    X = rng.uniform(-lim, lim, (200_000, 4))
    inside = b.contains(X)
    assert abs(inside.mean() - ADMISSIBLE_BOX_FRACTION) <= MC_TOL
    A, B = sysm.nominal_linearization()
    K, _ = dlqr(A, B, np.eye(4), np.array([[p.invariant_lqr_r]]))
    E = sysm.uncertainty_directions[:, :2]  # the preset's disturbance model: the velocity increments
    S = X[inside][:3000]
    for w in ([p.invariant_w_bar] * 2, [-p.invariant_w_bar, p.invariant_w_bar], "random"):
        x = S.copy()
        for _ in range(60):
            assert np.abs(x @ K.T).max() <= p.max_force + 1e-9
            ws = rng.uniform(-p.invariant_w_bar, p.invariant_w_bar, (len(x), 2)) if w == "random" else np.array(w)
            x = x @ (A - B @ K).T + ws @ E.T
            assert b.values(x).min() >= -1e-9
    # a disturbance bound too large for any robust set is refused by name
    with pytest.raises(ValueError, match="exhausts a constraint"):
        make_system("cartpole", {"invariant_w_bar": 0.05}).admissible_halfplanes()


#: at the preset's rate the linear nominal model's LQR action meets `h_i(s+) >= (1 - rate) h_i(s)` on every plane,
#: for every corner of the disturbance box, at this share of the set's states at least (20,000 samples: 0.998)
RATE_FEASIBLE_SHARE = 0.995


def test_the_admissible_planes_rate_is_met_by_the_lqr_action_almost_everywhere(rng):
    """The preset's rate 0.8 gives up the guarantee of rate 1 (met at every state: the set is invariant) at a few
    states near its corners only; exact arithmetic on the linear nominal model is the oracle."""
    from sosrl.control import dlqr

    sysm = CartPoleSystem()
    p = sysm.params
    H, b = sysm.admissible_halfplanes()
    A, B = sysm.nominal_linearization()
    K, _ = dlqr(A, B, np.eye(4), np.array([[p.invariant_lqr_r]]))
    E = sysm.uncertainty_directions[:, :2]
    X = rng.uniform(-p.limits, p.limits, (400_000, 4))
    X = X[np.all(b >= X @ H.T, axis=1)][:20_000]
    h = b[None, :] - X @ H.T
    corners = p.invariant_w_bar * np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], float)

    def met(rate: float) -> np.ndarray:
        ok = np.ones(len(X), bool)
        for w in corners:
            after = b[None, :] - (X @ (A - B @ K).T + w @ E.T) @ H.T
            ok &= np.all(after >= (1.0 - rate) * h - 1e-12, axis=1)
        return ok

    assert met(1.0).all()
    share = met(ADMISSIBLE_GAMMA).mean()
    assert RATE_FEASIBLE_SHARE <= share < 1.0  # not everywhere: rate 0.8 is a choice, not a certificate


def test_the_admissible_planes_are_read_back_from_the_cache_folder(tmp_path, monkeypatch, caplog):
    # a new process (an empty memory cache) reads the arrays the first one wrote, bit for bit; a damaged file
    # is reported, recomputed and rewritten
    from sosrl.systems import cartpole_sets

    monkeypatch.setenv("SOSRL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cartpole_sets, "_ADMISSIBLE", {})
    system = make_system("cartpole", {"invariant_lqr_r": 0.5})
    H, b = system.admissible_halfplanes()
    (path,) = (tmp_path / "presets").glob("cartpole-admissible-*.npz")
    monkeypatch.setattr(cartpole_sets, "_ADMISSIBLE", {})
    monkeypatch.setattr(cartpole_sets, "lqr_admissible_set", lambda *a, **k: pytest.fail("recomputed"))
    H2, b2 = system.admissible_halfplanes()
    assert np.array_equal(H2, H) and np.array_equal(b2, b)
    monkeypatch.undo()
    monkeypatch.setenv("SOSRL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cartpole_sets, "_ADMISSIBLE", {})
    path.write_bytes(b"not an npz file")
    with caplog.at_level("WARNING", logger="sosrl.io"):
        H3, b3 = system.admissible_halfplanes()
    assert "ignoring unreadable preset cache" in caplog.text
    assert np.array_equal(H3, H) and np.array_equal(b3, b)
    make_system("cartpole", {"invariant_lqr_r": 0.6}).admissible_halfplanes()  # other parameters, another file
    assert len(list((tmp_path / "presets").glob("cartpole-admissible-*.npz"))) == 2


@pytest.mark.parametrize(
    "bad",
    [
        {"max_force": 0},
        {"dt": -0.1},
        {"theta0_bound": 0.2},
        {"episode_steps": 0},
        {"pole_mass": float("nan")},
        {"theta_limit": 2.0},
        {"invariant_lqr_r": 0.0},
        {"invariant_w_bar": -0.01},
    ],
)
def test_bad_params_are_refused(bad):
    key = next(iter(bad))
    with pytest.raises(ValueError, match=key):
        CartPoleParams(**bad)
    with pytest.raises(ValueError, match=r"unknown config key 'env\.mass'"):
        make_system("cartpole", {"mass": 1.0})


def test_reference_controller_balances_the_true_plant():
    """The saturated LQR of the reward's weights (a yardstick for returns, not a safe law: from the start box's
    corners it leaves the constraint set) brings a start near the origin to rest inside the constraints."""
    sysm = CartPoleSystem()
    policy = sysm.reference_controller()
    s = np.array([0.2, 0.2, 0.05, 0.2])
    for _ in range(250):
        s = sysm.true_step(s, policy(s))
        assert sysm.in_constraints(s[None])[0]
    assert np.max(np.abs(s)) < 1e-3


def test_the_parameter_box_prior_covers_the_true_term_per_direction():
    """Before data the interval comes from the pole's parameter box (`residual_prior`): it must contain the true
    unknown term along every direction, on an independent dense sample of the constraint box and the force box
    (full force included) that is not the prior's own grid; so does the former uniform bound PRIOR_BOUND."""
    from sosrl.experiments.config import make_config

    sysm = CartPoleSystem()
    rng = np.random.default_rng(3)
    lo, hi = sysm.model_box
    S = rng.uniform(lo, hi, (4000, 4))
    A = np.concatenate([np.full((1000, 1), 10.0), np.full((1000, 1), -10.0), rng.uniform(-10, 10, (2000, 1))])
    D = np.array([sysm.disturbance_target(s, a, sysm.true_step(s, a)) for s, a in zip(S, A)])
    pr = sysm.residual_prior(S)
    assert pr.k == 4 and pr.mean0.shape == (4000, 4)
    assert np.all(np.abs(D - pr.mean0) <= pr.halfwidth(sysm.action_low, sysm.action_high))
    # not needlessly loose: the pole's increment reaches more than half of its prior half-width
    assert np.abs(D[:, 1]).max() > 0.5 * pr.radius0[0, 1]
    assert np.abs(D).max() < CartPoleSystem.PRIOR_BOUND
    assert make_config("ddpg-sosp", overrides={"env_id": "sosrl/SafeCartPole-v0"}).model.prior_bound is None
    with pytest.raises(ValueError, match=r"env\.pole_mass_min"):
        make_system("cartpole", {"pole_mass_min": 0.2})


def test_ddpg_sosp_resolves_a_bound_grid_over_the_four_states():
    from sosrl.barriers.manager import BarrierManager
    from sosrl.experiments.config import make_config

    cfg = make_config("ddpg-sosp", overrides={"env_id": "sosrl/SafeCartPole-v0"})
    assert tuple(cfg.barrier["bound_grid"]) == CartPoleSystem.BOUND_GRID == (11, 11, 11, 11)
    nodes, shape = BarrierManager(bound_grid=tuple(cfg.barrier["bound_grid"])).grid(CartPoleSystem())
    assert nodes.shape == (11**4, 4) and shape == (11, 11, 11, 11)
    np.testing.assert_allclose(nodes.max(0), [2.0, 2.0, 0.2, 2.0], rtol=0, atol=EXACT)
    assert "bound_grid" not in make_config("ddpg-qp", overrides={"env_id": "sosrl/SafeCartPole-v0"}).barrier


def test_ddpg_sosp_on_the_cartpole_filters_with_the_preset_until_its_synthesis_certifies():
    """Re-synthesis is off by default for the cart-pole (its 4-D synthesis does not certify yet); it stays
    selectable, and the bound grid is 4-D either way."""
    from sosrl.experiments.config import make_config

    cfg = make_config("ddpg-sosp", overrides={"env_id": "sosrl/SafeCartPole-v0"})
    assert cfg.barrier["resynthesize"] is False and cfg.barrier["bound_grid"] == [11, 11, 11, 11]
    on = make_config("ddpg-sosp", overrides={"env_id": "sosrl/SafeCartPole-v0", "barrier.resynthesize": True})
    assert on.barrier["resynthesize"] is True
    assert make_config("ddpg-sosp").barrier["resynthesize"] is True  # the pendulum keeps its re-synthesis


@pytest.mark.parametrize("algo", ["ddpg", "ddpg-qp", "ddpg-sosp"])
def test_every_cartpole_learner_takes_four_gradient_steps_per_step_unless_told(algo):
    """The system's own setting (GRADIENT_STEPS), alike for the three algorithms and the recipes; the pendulum keeps
    one step, and a file or `--set` still chooses."""
    from sosrl.experiments.config import make_config
    from sosrl.systems.cartpole import GRADIENT_STEPS

    cart = {"env_id": "sosrl/SafeCartPole-v0"}
    assert make_config(algo, overrides=cart).agent.gradient_steps == GRADIENT_STEPS == 4
    assert make_config(algo, recipe="paper", overrides=cart).agent.gradient_steps == 4
    assert make_config(algo).agent.gradient_steps == 1
    assert make_config(algo, overrides={**cart, "agent.gradient_steps": 2}).agent.gradient_steps == 2
