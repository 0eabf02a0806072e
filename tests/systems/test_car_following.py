"""Cheng et al.'s car-following system against an independent implementation of its equations and of their code."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sosrl.experiments.config import make_config
from sosrl.experiments.runner import run
from sosrl.filters import make_filter
from sosrl.io import read_csv
from sosrl.models import LearnedModel
from sosrl.models.factories import reference_model
from sosrl.systems import CarFollowingSystem, make_system

EXACT = 1e-12
DT = 0.05
P3, V3, P4, V4, P5, V5 = 4, 5, 6, 7, 8, 9


def reference_step(pos, vel, t, u4, kp=4.0, kb=20.0, damping=0.1):
    """Five cars, written out car by car (every controller reads the pre-step state)."""
    u = []
    for i in range(5):
        if i == 3:
            u.append(min(max(u4, -100.0), 100.0))
            continue
        v_des = 30.0 - 10.0 * np.sin(0.2 * t) if i == 0 else 30.0
        ui = kp * (v_des - vel[i])
        if i in (1, 2) and pos[i - 1] - pos[i] < 6.0:
            ui -= kb * (pos[i - 1] - pos[i])
        if i == 4 and pos[2] - pos[4] < 12.0:
            ui -= 0.5 * kb * (pos[2] - pos[4])
        u.append(ui)
    new_p, new_v = [], []
    for i in range(5):
        accel = u[i] - damping * vel[i]
        v1 = vel[i] + accel * DT
        new_v.append(v1)
        new_p.append(0.5 * accel * DT**2 + v1 * DT + pos[i])  # Cheng's Car.nextStep: the updated speed, its order
    return new_p, new_v, t + DT


class ChengCar:
    """Cheng et al.'s `Car` (RL-CBF, car/DDPG-CBF/car_simulator.py), transcribed line by line without the action
    noise (their runs pass act_noise = 0, and np.random.normal(act, 0) is act)."""

    def __init__(self, pos, vel, behind_car, front_car):
        self.pos, self.vel, self.accel = pos, vel, 0
        self.behindCar, self.frontCar = behind_car, front_car
        self.dt = 0.05

    def nextStep(self, act):  # their names, kept
        kd = 0.1
        a = 1.0
        action = act
        accel = a * action - kd * self.vel
        self.vel = self.vel + accel * self.dt
        self.pos = 0.5 * accel * self.dt**2 + self.vel * self.dt + self.pos
        self.accel = accel

    def getNextAction(self, vel_des):
        kp, k_brake = 4, 20
        action = kp * (vel_des - self.vel)
        if self.frontCar and self.frontCar.pos - self.pos < 6.0:
            action = action - k_brake * (self.frontCar.pos - self.pos)
        return action

    def getNextAction5(self, vel_des):
        kp, k_brake = 4, 20
        action = kp * (vel_des - self.vel)
        if self.frontCar and self.frontCar.frontCar.pos - self.pos < 12.0:
            action = action - k_brake * (self.frontCar.frontCar.pos - self.pos) * 0.5
        return action


class ChengCars:
    """Cheng et al.'s `allCars` (reset and step, the agent's action clipped to +-100 as their DDPG does)."""

    def __init__(self):
        self.t = 0
        self.car_1 = ChengCar(34.0, 30.0, None, None)
        self.car_2 = ChengCar(28.0, 30.0, None, self.car_1)
        self.car_3 = ChengCar(22.0, 30.0, None, self.car_2)
        self.car_4 = ChengCar(16.0, 30.0, None, self.car_3)
        self.car_5 = ChengCar(10.0, 30.0, None, self.car_4)

    def state(self):
        cars = (self.car_1, self.car_2, self.car_3, self.car_4, self.car_5)
        return np.array([x for c in cars for x in (c.pos, c.vel)] + [self.t])

    def step(self, action):
        self.car_5.nextStep(self.car_5.getNextAction5(30))
        self.car_4.nextStep(min(max(action, -100.0), 100.0))
        self.car_3.nextStep(self.car_3.getNextAction(30))
        self.car_2.nextStep(self.car_2.getNextAction(30))
        self.car_1.nextStep(self.car_1.getNextAction(30 - 10 * np.sin(0.2 * self.t)))
        self.t = self.t + 0.05


def cheng_nominal(pos, vel, t, kp=3.5, kb=18.0):
    """Cheng et al.'s returnStep (the filters' nominal model), transcribed: every car without damping and with the
    old speed in the position update; car 1 keeps its own controller (gain 4); car 4 coasts (u = 0)."""
    p, v = list(pos), list(vel)
    acc = {0: 4.0 * (30.0 - 10.0 * np.sin(0.2 * t) - vel[0])}
    for i, front, threshold, factor in ((1, 0, 6.0, 1.0), (2, 1, 6.0, 1.0), (4, 2, 12.0, 0.5)):
        a = kp * (30.0 - vel[i])
        gap = pos[front] - pos[i]
        if gap < threshold:
            a -= factor * kb * gap
        acc[i] = a
    for i, a in acc.items():
        p[i] = pos[i] + vel[i] * DT + 0.5 * a * DT**2
        v[i] = vel[i] + a * DT
    p[3] = pos[3] + vel[3] * DT
    return p, v


def _state(pos, vel, t):
    s = np.zeros(11)
    s[0:10:2], s[1:10:2], s[10] = pos, vel, t
    return s


def _brakes(s):
    """Which of cars 2, 3 and 5 brake at state s (the simulator's switches)."""
    return (s[0] - s[2] < 6.0, s[2] - s[4] < 6.0, s[4] - s[8] < 12.0)


POLICIES = {
    "zero": lambda k, rng: 0.0,
    "full throttle": lambda k, rng: 100.0,
    "full brake": lambda k, rng: -100.0,
    "bang-bang 4": lambda k, rng: 100.0 if (k // 4) % 2 == 0 else -100.0,
    "bang-bang 20": lambda k, rng: 100.0 if (k // 20) % 2 == 0 else -100.0,
    "random": lambda k, rng: float(rng.uniform(-150, 150)),  # beyond the bound on purpose: must be clipped
}


@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_the_plant_is_chengs_simulator(policy, rng):
    """Against the transcription of Cheng et al.'s classes over whole episodes: the same states, hence the same brake
    decisions. The start's gaps of exactly 6 and 12 m sit on the thresholds: p3 - p5 stays at exactly 12 for
    three steps (car 5 does not brake), which another summation order of the position update breaks."""
    sysm, ref = CarFollowingSystem(), ChengCars()
    s = sysm.sample_start(rng)
    np.testing.assert_array_equal(s, ref.state())
    for k in range(80):
        u = POLICIES[policy](k, rng)
        ref.step(u)
        s = sysm.true_step(s, [u])
        if k < 3:
            assert s[P3] - s[P5] == 12.0 and not _brakes(s)[2]
        assert _brakes(s) == _brakes(ref.state()), k
        np.testing.assert_allclose(s, ref.state(), atol=1e-9, rtol=0)


def test_dynamics_match_the_reference_equations(rng):
    sysm = CarFollowingSystem()
    pos, vel, t = [34.0, 28.0, 22.0, 16.0, 10.0], [30.0] * 5, 0.0
    s = sysm.sample_start(rng)
    np.testing.assert_array_equal(s, _state(pos, vel, t))
    for _ in range(80):
        u = float(rng.uniform(-150, 150))  # beyond the bound on purpose: must be clipped
        pos, vel, t = reference_step(pos, vel, t, u)
        s = sysm.true_step(s, [u])
        np.testing.assert_allclose(s, _state(pos, vel, t), atol=1e-9, rtol=0)
    # the batched step agrees with the single one, and with the written-out equations
    S = rng.uniform([0, 20] * 5 + [0], [60, 40] * 5 + [4], size=(50, 11))
    A = rng.uniform(-120, 120, size=(50, 1))
    batch = sysm.true_step_batch(S, A)
    np.testing.assert_allclose(batch, np.stack([sysm.true_step(x, a) for x, a in zip(S, A)]), atol=EXACT)
    for x, a, b in zip(S, A, batch):
        pos, vel, t = reference_step(x[0:10:2], x[1:10:2], x[10], float(a[0]))
        np.testing.assert_allclose(b, _state(pos, vel, t), atol=1e-9, rtol=0)


def test_nominal_model_is_chengs_return_step(rng):
    sysm = CarFollowingSystem()
    for _ in range(30):
        pos = np.sort(rng.uniform(0, 60, 5))[::-1]
        vel, t = rng.uniform(20, 40, 5), rng.uniform(0, 4)
        c, B = sysm.nominal_affine(_state(pos, vel, t))
        p, v = cheng_nominal(pos, vel, t)
        np.testing.assert_allclose(c[0:10:2], p, atol=1e-9)
        np.testing.assert_allclose(c[1:10:2], v, atol=1e-9)
        assert c[10] == pytest.approx(t + DT, abs=EXACT)
        expected_B = np.zeros((11, 1))
        expected_B[P4, 0], expected_B[V4, 0] = 0.5 * DT**2, DT
        np.testing.assert_array_equal(B, expected_B)


def test_uncertainty_directions_are_the_rows_of_cars_3_to_5():
    sysm = make_system("car-following", {"anticipation_gain": 0.0})  # without the anticipation plane's car 2
    E = sysm.uncertainty_directions
    assert E.shape == (11, 6) and sysm.uncertainty_dim == 6
    np.testing.assert_array_equal(np.argmax(E, axis=0), [P3, V3, P4, V4, P5, V5])
    s = sysm.sample_start(np.random.default_rng(0))
    s1 = sysm.true_step(s, [10.0])
    c, B = sysm.nominal_affine(s)
    np.testing.assert_allclose(
        sysm.disturbance_target(s, [10.0], s1), (s1 - c - B @ [10.0])[[P3, V3, P4, V4, P5, V5]], atol=EXACT
    )


def test_only_car_4s_rows_depend_on_the_action():
    sysm = CarFollowingSystem()
    model, data = reference_model(sysm, n_episodes=2, seed=0, mean_degree=0)
    assert model.action_free == {0, 1, 4, 5, 6}  # 6: car 2's position (the anticipation plane)
    s = data["states"][37]
    step = model.step_model(s, np.array([40.0]))
    B_nom = sysm.nominal_affine(s)[1]
    # the GPs of cars 3 and 5 add nothing to B; car 4's GP learns the true position gain 1.5 dt^2 (nominal 0.5)
    np.testing.assert_array_equal(step.B[[P3, V3, P5, V5]], B_nom[[P3, V3, P5, V5]])
    assert step.B[P4, 0] == pytest.approx(1.5 * DT**2, rel=0.05)
    # and their intervals are the same whatever the proposal
    other = model.step_model(s, np.array([-95.0]))
    np.testing.assert_array_equal(step.lo[[0, 1, 4, 5]], other.lo[[0, 1, 4, 5]])


def test_reward_and_metrics_follow_chengs_simulator():
    sysm = CarFollowingSystem()
    s = _state([34.0, 28.0, 22.0, 19.5, 17.4], [30.0] * 5, 0.0)
    for u in (-20.0, 0.0, 35.0, 500.0):
        s1 = sysm.true_step(s, [u])
        uc = min(u, 100.0)
        expected = -s1[V4] * uc if uc > 0 else 0.0
        for gap in (s1[P3] - s1[P4], s1[P4] - s1[P5]):
            if gap < 2.99:
                expected -= 500.0 / abs(gap)
        assert sysm.reward(s, [u]) == pytest.approx(expected, rel=1e-12)
    S = np.array([_state([34, 28, 22, 16, 10], [30] * 5, 0), _state([34, 28, 22, 21, 22], [30] * 5, 0)])
    vals = sysm.episode_metric_values(S)
    assert vals == {"min_gap": pytest.approx(-1.0), "collisions": 1}
    assert sysm.is_unsafe(S[1]) and not sysm.is_unsafe(S[0])
    np.testing.assert_array_equal(sysm.in_constraints(S), [True, False])


def test_qp_halfplanes_are_chengs_eight():
    sysm = CarFollowingSystem()
    # Cheng et al.'s H1..H8 on (p_i, v_i, accel_i) of the five cars, h = H x - 2 >= 0 (car/DDPG-CBF/cbf.py)
    w = 0.002
    cheng = []
    for f, b in ((2, 3), (3, 4)):
        for sf, sb in ((1, -1), (1, 1), (-1, -1), (-1, 1)):
            h = np.zeros(15)
            h[3 * f], h[3 * f + 1], h[3 * b], h[3 * b + 1] = 1.0, sf * w, -1.0, sb * w
            cheng.append(h)
    to_ours = [3 * i + j for i in range(5) for j in (0, 1)]  # drop accel; our t column is 0 in every plane
    expected = {tuple(np.r_[h[to_ours], 0.0]) for h in cheng}
    H, b = sysm.default_qp_halfplanes(), sysm.default_qp_offsets()
    assert {tuple(-row) for row in H} == expected
    np.testing.assert_array_equal(b, np.full(8, -2.0))


def test_sos_presets_are_the_half_planes_and_the_headway_planes(rng):
    from sosrl.barriers import load_preset

    sysm = CarFollowingSystem()
    cheng, default = load_preset("cheng-halfplanes", sysm), load_preset("default", sysm)
    assert len(cheng.polynomials) == 8 and len(default.polynomials) == 11 and default.degree == 1
    tau = sysm.params.headway_s
    for _ in range(20):
        s = rng.uniform([0, 20] * 5 + [0], [60, 40] * 5 + [4])
        np.testing.assert_allclose(
            cheng.values(s), sysm.default_qp_offsets() - sysm.default_qp_halfplanes() @ s, atol=1e-9
        )
        front = s[P3] - s[P4] - 2 - tau * (s[V4] - s[V3])
        back = s[P4] - s[P5] - 2 - tau * (s[V5] - s[V4])
        np.testing.assert_allclose(default.values(s)[8:10], [front, back], atol=1e-9)
        np.testing.assert_allclose(default.values(s)[:8], cheng.values(s), atol=EXACT)


def test_the_anticipation_plane_reads_car_2s_position_as_a_seventh_direction(rng):
    from sosrl.barriers import load_preset

    mu, G = 0.5, 8.0
    sysm = make_system("car-following", {"anticipation_gain": mu, "anticipation_gap": G})
    E = sysm.uncertainty_directions
    assert E.shape == (11, 7) and sysm.action_free_directions == (0, 1, 4, 5, 6)
    np.testing.assert_array_equal(np.argmax(E, axis=0), [P3, V3, P4, V4, P5, V5, 2])
    default = load_preset("default", sysm)
    assert len(default.polynomials) == 11 and default.degree == 1
    for _ in range(20):
        s = rng.uniform([0, 20] * 5 + [0], [60, 40] * 5 + [4])
        expected = (s[P3] - s[P4]) - 2 - mu * (G - (s[2] - s[P3]))
        assert default.values(s)[10] == pytest.approx(expected, abs=1e-9)
    # the seventh target is car 2's position residual against Cheng's returnStep
    pos, vel = [40.0, 35.5, 30.0, 27.0, 20.0], [29.0, 31.0, 30.0, 28.0, 30.5]  # car 2 brakes (gap 4.5 m)
    s = _state(pos, vel, 1.0)
    new_p = reference_step(pos, vel, 1.0, 10.0)[0]
    nominal_p = cheng_nominal(pos, vel, 1.0)[0]
    d = sysm.disturbance_target(s, [10.0], sysm.true_step(s, [10.0]))
    assert d[6] == pytest.approx(new_p[1] - nominal_p[1], abs=1e-9)
    assert d[6] < -0.2  # braking: the nominal model's old-speed position update is off by about a dt^2 (-0.26 m)
    # the default is on; off: six directions, ten planes
    assert CarFollowingSystem().uncertainty_directions.shape == (11, 7)
    off = make_system("car-following", {"anticipation_gain": 0.0})
    assert off.uncertainty_directions.shape == (11, 6) and len(load_preset("default", off).polynomials) == 10
    with pytest.raises(ValueError, match=r"env\.anticipation_gain"):
        make_system("car-following", {"anticipation_gain": -0.5})


def test_the_default_preset_decays_at_0_8_where_0_4_leaves_no_certifiable_action():
    """A state of a DDPG-SOSP run: car 4 at 36.4 m/s, 5 m behind car 3, whose brake comes (its gap to car 2 is
    5.55 m). At Cheng et al.'s rate 0.4 no action is certifiable; at the preset's 0.8 the filter certifies one,
    and on the true plant it keeps every plane non-negative and both gaps above 2 m."""
    from sosrl.barriers import load_preset
    from sosrl.filters.sampled import sampled_worst_margin

    sysm = CarFollowingSystem()
    model, _ = reference_model(sysm, n_episodes=2, seed=0, mean_degree=0)
    s = np.array(
        [
            38.44654120528749,
            29.580049181612008,
            32.00184596687501,
            23.63744622500012,
            26.45173346875,
            29.63594625,
            21.473536623021605,
            36.415914334888456,
            14.001733468750002,
            23.63594625,
            0.15,
        ]
    )
    a_rl = np.array([93.4])
    assert load_preset("default", sysm).gamma == sysm.HEADWAY_GAMMA == 0.8
    slow = make_filter("sos", sysm, model, gamma=0.4).certify(s, a_rl)
    assert (slow.certified, slow.status) == (False, "infeasible")
    flt = make_filter("sos", sysm, model)
    res = flt.certify(s, a_rl)
    assert res.certified and res.status == "nearest" and res.action[0] < -80.0  # brakes hard
    # independent checks: the sampled worst margin over W at the applied action, and the true plant's next state
    assert sampled_worst_margin(flt.barrier, s, model.step_model(s, res.action), res.action[None])[0] >= -1e-9
    s1 = sysm.true_step(s, res.action)
    assert flt.barrier.values(s1).min() >= 0.0 and min(s1[P3] - s1[P4], s1[P4] - s1[P5]) > 2.0


def test_qp_constraints_are_chengs_program():
    """alpha a <= beta equals Cheng et al.'s G u <= h (cbf.control_barrier) with f, g the nominal model."""
    sysm = CarFollowingSystem()
    model = LearnedModel(sysm, prior_bound=0.05)  # no data: the prior box, i.e. Cheng's kd * std = 0.05
    qp = make_filter("qp", sysm, model, gamma_b=0.4)
    s = _state([34.0, 28.0, 22.3, 17.1, 14.8], [29.0, 30.0, 31.0, 29.0, 31.0], 0.35)  # back gap 2.3 m, closing
    alpha, beta = qp.constraints_at(s)
    f, g = sysm.nominal_affine(s)
    H = -sysm.default_qp_halfplanes()
    std = np.zeros(11)
    std[[P3, V3, P4, V4, P5, V5]] = 0.05
    gamma_b, F = 0.4, -2.0
    np.testing.assert_allclose(alpha, -(H @ g[:, 0]), atol=EXACT)
    np.testing.assert_allclose(beta, gamma_b * F + H @ f - (1 - gamma_b) * H @ s - np.abs(H) @ std, atol=1e-9)
    r = qp.certify(s, np.array([-100.0]))  # full braking would close the back gap: corrected upwards
    assert r.certified and r.intervened and r.action[0] > -100.0
    assert np.max(alpha * r.action[0] - beta) <= 1e-9


def test_env_checker_and_starts():
    env = gym.make("sosrl/CarFollowing-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["state"][0:10:2], [34.0, 28.0, 22.0, 16.0, 10.0])
    assert obs.shape == (10,) and obs.dtype == np.float32
    for k in range(80):
        *_, term, trunc, _ = env.step(np.zeros(1, np.float32))
        assert trunc == (k == 79) and not term
    noisy = gym.make("sosrl/CarFollowing-v0", start_position_noise=0.5).unwrapped
    starts = np.array([noisy.reset(seed=k)[1]["state"][0:10:2] for k in range(20)])
    assert np.all(np.abs(starts - [34, 28, 22, 16, 10]) <= 0.5) and np.ptp(starts, axis=0).min() > 0.1


def test_bad_parameters_are_refused_by_name():
    with pytest.raises(ValueError, match=r"env\.start_spacing"):
        make_system("car-following", {"start_spacing": 2.05})
    with pytest.raises(ValueError, match=r"env\.max_accel"):
        make_system("car-following", {"max_accel": -1.0})
    with pytest.raises(ValueError, match=r"unknown config key 'env\.nope'"):
        make_system("car-following", {"nope": 1})


def test_config_presets_and_refused_synthesis(tmp_path):
    qp = make_config("ddpg-qp", overrides={"env_id": "sosrl/CarFollowing-v0"})
    assert (
        qp.filter == {"kind": "qp", "certify_k_delta": 2.0, "gamma_b": 0.4}
        and qp.model.k_delta == 1.0
        and qp.model.mean_degree == 2
    )
    assert qp.model.prior_bound is None  # the parameter box's prior
    sosp = make_config("ddpg-sosp", overrides={"env_id": "sosrl/CarFollowing-v0"})
    assert sosp.barrier["resynthesize"] is False and sosp.compensator.max_output == 100.0
    pend = make_config("ddpg-qp")
    assert (
        pend.filter == {"kind": "qp", "certify_k_delta": 2.0}
        and pend.model.k_delta == 1.5
        and pend.model.mean_degree == 3
    )
    bad = make_config(
        "ddpg-sosp", episodes=1, overrides={"env_id": "sosrl/CarFollowing-v0", "barrier.resynthesize": True}
    )
    with pytest.raises(ValueError, match="barrier synthesis is for small polynomial systems"):
        run(bad, tmp_path / "refused", progress=False)
    assert not (tmp_path / "refused").exists()


def test_ddpg_sosp_trains_two_episodes_with_certified_steps(tmp_path):
    cfg = make_config(
        "ddpg-sosp",
        seed=0,
        episodes=2,
        recipe="paper",
        overrides={"env_id": "sosrl/CarFollowing-v0", "agent.actor_layers": [32, 32], "agent.critic_layers": [32, 32]},
    )
    res = run(cfg, tmp_path / "cf", progress=False)
    assert res.status == "complete" and len(res.episodes) == 2
    assert {"min_gap", "collisions", "start_p4", "start_v4", "start_t"} <= set(res.episodes[0])
    steps = read_csv(tmp_path / "cf" / "steps.csv")
    ep2 = [r for r in steps if r["episode"] == "2"]
    assert len(ep2) == 80
    # episode 2 runs with the six GPs fitted on episode 1: every applied action is certified
    assert sum(int(r["certified"]) for r in ep2) == 80
    assert int(res.episodes[1]["unsafe_steps"]) == 0 and float(res.episodes[1]["min_gap"]) >= 2.0


# -- the prior and the model's inputs ------------------------------------------------------------------------
def _near_thresholds(sysm, rng, n):
    """Valid states whose brake gaps (cars 2, 3 to the car in front, car 5 to car 3) lie near their thresholds."""
    S = sysm.sample_valid_states(rng, n)
    g12, g23 = rng.uniform(5.5, 6.5, n), rng.uniform(5.5, 6.5, n)
    S[:, 2], S[:, 4] = S[:, 0] - g12, S[:, 0] - g12 - g23
    S[:, 8] = S[:, 4] - rng.uniform(11.5, 12.5, n)
    S[:, 6] = rng.uniform(S[:, 8] + 2.0, S[:, 4] - 2.0)  # car 4 between cars 3 and 5, both gaps >= 2 m
    return S


@pytest.mark.parametrize(
    "truth",
    [
        {},
        {"speed_gain": 4.5, "brake_gain": 15.0, "damping": 0.2, "rear_brake_factor": 0.6},
        {"brake_distance": 5.75, "rear_brake_distance": 12.25, "brake_gain": 22.0, "damping": 0.0},
        {"brake_distance": 6.25, "rear_brake_distance": 11.75, "speed_gain": 3.0, "rear_brake_factor": 0.4},
    ],
)
def test_the_prior_covers_the_term_for_every_plant_of_its_box(truth, rng):
    """The stated parameter box's prior (of the default system) contains the unknown term of any plant whose
    parameters lie in the box, thresholds at either end of their ranges included, on random valid states and on
    states whose gaps sit at the brake thresholds, for full throttle, full brake and random actions."""
    prior_sys, plant = CarFollowingSystem(), make_system("car-following", truth)
    S = np.vstack([prior_sys.sample_valid_states(rng, 3000), _near_thresholds(prior_sys, rng, 3000)])
    A = np.concatenate([np.full(2000, 100.0), np.full(2000, -100.0), rng.uniform(-100, 100, 2000)])[:, None]
    S1 = plant.true_step_batch(S, A)
    D = np.array([prior_sys.disturbance_target(s, a, s1) for s, a, s1 in zip(S, A, S1)])
    pr = prior_sys.residual_prior(S)
    assert pr.mean0.shape == (6000, 7) and pr.k == 7
    centre = pr.mean0 + pr.mean1[:, :, 0] * A
    assert np.all(np.abs(D - centre) <= pr.halfwidth(prior_sys.action_low, prior_sys.action_high))
    if not truth:  # the true term exceeds the former uniform bound 1.0 somewhere: it was not a bound
        assert np.abs(D).max() > 1.0


def test_a_prior_box_that_excludes_the_truth_misses_it(rng):
    prior_sys = make_system("car-following", {"brake_gain_min": 10.0, "brake_gain_max": 12.0})
    S = _near_thresholds(prior_sys, rng, 2000)
    A = np.zeros((len(S), 1))
    S1 = CarFollowingSystem().true_step_batch(S, A)
    D = np.array([prior_sys.disturbance_target(s, a, s1) for s, a, s1 in zip(S, A, S1)])
    pr = prior_sys.residual_prior(S)
    assert np.any(np.abs(D - pr.mean0) > pr.halfwidth(prior_sys.action_low, prior_sys.action_high))


@pytest.mark.parametrize(
    "bad,match",
    [
        ({"speed_gain_min": 5.0}, r"env\.speed_gain_min"),
        ({"damping_min": -0.1}, r"env\.damping_min"),
        ({"brake_distance_min": 6.5, "brake_distance_max": 7.0}, r"env\.brake_distance "),
        ({"rear_brake_distance_max": 11.9}, r"env\.rear_brake_distance "),
    ],
)
def test_bad_prior_boxes_are_refused_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        make_system("car-following", bad)


def test_each_direction_reads_only_what_its_term_depends_on(rng):
    """Cars 3 and 5 (and car 2) read the gap each brakes on and their own speed, car 4 its speed: moving car 4
    leaves the intervals of the other cars' directions unchanged, exactly, after data too."""
    sysm = CarFollowingSystem()
    inputs = sysm.direction_inputs
    assert [inp.names for inp in inputs] == [
        ("p2 - p3", "v3"),
        ("p2 - p3", "v3"),
        ("v4",),
        ("v4",),
        ("p3 - p5", "v5"),
        ("p3 - p5", "v5"),
        ("p1 - p2", "v2"),
    ]
    assert [(sw.low, sw.high) for sw in inputs[0].switches] == [(5.75, 6.25)]
    assert [(sw.low, sw.high) for sw in inputs[4].switches] == [(11.75, 12.25)]
    model, data = reference_model(sysm, n_episodes=2, seed=0)
    others = [0, 1, 4, 5, 6]
    for s in data["states"][::9]:
        moved = s.copy()
        moved[P4] += rng.uniform(-1.0, 1.0)
        moved[V4] += rng.uniform(-3.0, 3.0)
        a, b = model.intervals(s), model.intervals(moved)
        for j in others:
            assert (a[j].mean0, a[j].halfwidth) == (b[j].mean0, b[j].halfwidth)
    # and every direction has an interval (the public interval() of several directions)
    ivs = model.interval(data["states"][40])
    assert isinstance(ivs, tuple) and len(ivs) == 7 and {iv.source for iv in ivs} <= {"gp", "prior"}


def test_an_ambiguous_brake_switch_falls_back_to_the_prior(rng):
    """Inside a threshold's range either branch may hold: the direction's interval is then its prior's, which covers
    the brake engaged and released; a gap outside the range uses the GP."""
    sysm = CarFollowingSystem()
    model, data = reference_model(sysm, n_episodes=2, seed=0)
    s = data["states"][30].copy()
    for gap, expect in ((6.0, "prior"), (5.0, "gp"), (7.0, "gp")):
        s[P3] = s[2] - gap
        iv = model.intervals(s)[1]  # car 3's speed
        assert iv.source == expect, gap
        if expect == "prior":
            pr = sysm.residual_prior(s[None])
            assert iv.mean0 == pytest.approx(pr.mean0[0, 1]) and iv.halfwidth >= pr.radius0[0, 1]
            for b in (5.8, 6.2):  # a true threshold on either side of the gap, both in the stated range
                plant = make_system("car-following", {"brake_distance": b})
                d = sysm.disturbance_target(s, [0.0], plant.true_step(s, [0.0]))[1]
                assert abs(d - iv.mean0) <= iv.halfwidth
