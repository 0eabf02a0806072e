"""The pendulum against an independent implementation of Gymnasium's equations (docs/systems/pendulum.md)."""

import gymnasium as gym
import numpy as np
import pytest

from sosrl.systems import PendulumParams, PendulumSystem

EXACT = 1e-12


def reference_step(th, thdot, u, g=10.0, m=1.0, l=1.0, dt=0.05, max_torque=15.0, max_speed=60.0):
    """Gymnasium Pendulum-v1 step, written out independently (theta = 0 upright)."""
    u = min(max(u, -max_torque), max_torque)
    newthdot = thdot + (3 * g / (2 * l) * np.sin(th) + 3.0 / (m * l**2) * u) * dt
    newthdot = min(max(newthdot, -max_speed), max_speed)
    return th + newthdot * dt, newthdot


def reference_reward(th, thdot, u):
    thn = ((th + np.pi) % (2 * np.pi)) - np.pi
    return -(thn**2 + 0.1 * thdot**2 + 0.001 * min(max(u, -15), 15) ** 2)


def test_step_matches_reference_equations(rng):
    env = gym.make("sosrl/SafePendulum-v0").unwrapped
    env.reset(seed=3)
    for _ in range(300):
        s = env.state.copy()
        u = float(rng.uniform(-20, 20))  # beyond the torque box on purpose: must be clipped
        obs, r, term, _trunc, info = env.step(np.array([u], dtype=np.float32))
        th, thd = reference_step(s[0], s[1], float(np.float32(u)))
        assert env.state[0] == pytest.approx(th, abs=EXACT)
        assert env.state[1] == pytest.approx(thd, abs=EXACT)
        assert r == pytest.approx(reference_reward(s[0], s[1], float(np.float32(u))), abs=1e-9)
        np.testing.assert_allclose(obs, [np.cos(th), np.sin(th), thd], rtol=1e-6)
        assert info["unsafe"] == (abs(((th + np.pi) % (2 * np.pi)) - np.pi) > 1.0)
        assert not term
        if _trunc:  # the episode is over: go on from the same state in a new one
            env.reset(options={"state": env.state.copy()})


def test_speed_clip_and_truncation():
    env = gym.make("sosrl/SafePendulum-v0").unwrapped
    env.reset(seed=0, options={"state": [0.0, 59.9]})
    env.step(np.array([15.0], dtype=np.float32))
    assert env.state[1] == 60.0
    env.reset(seed=0)
    for k in range(200):
        *_, _term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
        assert trunc == (k == 199)


def test_starts_are_in_the_box_and_reproducible():
    env = gym.make("sosrl/SafePendulum-v0").unwrapped
    a = [env.reset(seed=7)[1]["state"]] + [env.reset()[1]["state"] for _ in range(200)]
    b = [env.reset(seed=7)[1]["state"]] + [env.reset()[1]["state"] for _ in range(200)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    a = np.array(a)
    assert np.all(np.abs(a[:, 0]) <= 0.8) and np.all(np.abs(a[:, 1]) <= 1.0)
    assert a[:, 0].min() < -0.6 and a[:, 0].max() > 0.6  # covers the box, not a constant


def test_same_seed_same_rollout():
    def rollout():
        env = gym.make("sosrl/SafePendulum-v0")
        env.reset(seed=11)
        return [env.step(np.array([np.sin(k)], dtype=np.float32))[0] for k in range(50)]

    np.testing.assert_array_equal(np.array(rollout()), np.array(rollout()))


def test_nominal_model_and_disturbance_target():
    sysm = PendulumSystem()
    s, a = np.array([0.4, -1.2]), np.array([3.0])
    c, B = sysm.nominal_affine(s)
    # nominal: 3g/(2*1.4) = 10.714, 3/(1.4^3) = 1.0933
    w1 = -1.2 + (10.0 * 3 / (2 * 1.4) * np.sin(0.4) + 3 / 1.4**3 * 3.0) * 0.05
    np.testing.assert_allclose(c + B @ a, [0.4 + 0.05 * w1, w1], atol=EXACT)
    s1 = sysm.true_step(s, a)
    d = sysm.disturbance_target(s, a, s1)
    # the unknown term along e = [dt, 1] explains the whole transition
    np.testing.assert_allclose(c + B @ a + sysm.disturbance_direction * d, s1, atol=1e-12)
    assert d == pytest.approx((15 - 10.0 * 3 / 2.8) * np.sin(0.4) * 0.05 + (3 - 3 / 1.4**3) * 3.0 * 0.05, abs=1e-12)


def test_polynomial_nominal_matches_exact_nominal(rng):
    sysm = PendulumSystem()
    nominal = sysm.polynomial_nominal(degree=9)
    F, G, xi = nominal.F, nominal.G, float(nominal.remainder[0])
    for _ in range(50):
        s = np.array([rng.uniform(-1, 1), rng.uniform(-5, 5)])
        c, B = sysm.nominal_affine(s)
        Fs = np.array([f(s) for f in F])
        Gs = np.array([[g(s) for g in row] for row in G])
        assert np.max(np.abs(Fs - c)) <= xi  # the reported remainder bounds the error
        np.testing.assert_allclose(Gs, B, atol=EXACT)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"max_torque": 0}, "env.max_torque must be a positive finite number, got 0"),
        ({"dt": -0.1}, "env.dt must be a positive finite number, got -0.1"),
        ({"theta0_bound": 1.2}, r"env.theta0_bound \(1.2\) must be below env.theta_limit \(1.0\)"),
        ({"episode_steps": 0}, "env.episode_steps must be a positive integer, got 0"),
        ({"mass": float("nan")}, "env.mass must be a positive finite number, got nan"),
    ],
)
def test_bad_params_are_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        PendulumParams(**bad)


def test_params_are_configuration():
    env = gym.make("sosrl/SafePendulum-v0", params={"mass": 1.2, "max_torque": 10.0}).unwrapped
    assert env.action_space.high[0] == 10.0
    assert env.system.params.true_gain_u == pytest.approx(3 / 1.2)
