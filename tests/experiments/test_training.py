"""In-process training: the layer's composition and info, result files, determinism, interruption, resume."""

import json

import gymnasium as gym
import numpy as np
import pytest
import yaml
from support import SMALL_RUN

from sosrl.experiments import runner as runner_mod
from sosrl.experiments.config import make_config
from sosrl.experiments.results import episode_columns
from sosrl.experiments.runner import run
from sosrl.filters import make_filter
from sosrl.io import read_csv, rows_to_csv
from sosrl.layer import SafetyLayer
from sosrl.models import LearnedModel
from sosrl.systems import PendulumSystem, wrap_angle

#: small and fast; one buffer slot per step (the default recipe's proposal replay off: buffer-layout tests)
SMALL = {**SMALL_RUN, "agent.replay_proposal": False}
TIMING = {"filter_time_ms_mean", "filter_time_ms_p99", "wall_time_s", "episode_time_s"}


class ConstantCompensator:
    def __init__(self, v):
        self.v = v

    def predict(self, s):
        return np.array([self.v])


def test_layer_composes_the_action_and_reports_info():
    env = gym.make("sosrl/SafePendulum-v0").unwrapped
    sysm = env.system
    flt = make_filter("qp", sysm, LearnedModel(sysm, prior_bound=0.0, min_halfwidth=0.0))
    layer = SafetyLayer(env, flt, ConstantCompensator(1.5))
    layer.reset(seed=0, options={"state": [0.85, 1.5]})
    s0 = env.state.copy()
    _, _, _, _, info = layer.step(np.array([10.0], dtype=np.float32))
    assert info["a_rl"][0] == 10.0 and info["a_bar"][0] == 1.5 and info["a_nom"][0] == 11.5
    expected = flt.certify(s0, np.array([11.5]))
    assert info["action"][0] == pytest.approx(expected.action[0], abs=1e-12)
    assert info["a_cbf"][0] == pytest.approx(expected.action[0] - 11.5, abs=1e-12)
    assert info["intervened"] and info["certified"]
    assert info["barrier"] == pytest.approx(1 - 0.85 - 0.05 * 1.5)
    for key in ("margin", "filter_time_ms", "filter_status", "fallback", "state", "unsafe"):
        assert key in info
    # the plant received the applied action
    np.testing.assert_allclose(env.state, sysm.true_step(s0, expected.action), atol=1e-6)


def test_layer_refuses_a_non_finite_action():
    env = gym.make("sosrl/SafePendulum-v0").unwrapped
    layer = SafetyLayer(env, make_filter("none", env.system, LearnedModel(env.system)))
    layer.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        layer.step(np.array([np.nan]))


def _values(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.mark.parametrize("algo", ["ddpg", "ddpg-qp"])
def test_training_smoke_writes_consistent_results(tmp_path, algo):
    cfg = make_config(algo, seed=1, episodes=3, overrides=SMALL)
    res = run(cfg, tmp_path / algo, progress=False)
    assert res.status == "complete" and len(res.episodes) == 3
    rows = read_csv(tmp_path / algo / "episodes.csv")
    assert list(rows[0].keys()) == episode_columns(PendulumSystem())
    steps = read_csv(tmp_path / algo / "steps.csv")
    assert len(steps) == 3 * 40
    sysm = PendulumSystem()
    for ep, row in enumerate(rows, start=1):
        st = [s for s in steps if int(s["episode"]) == ep]
        # the return equals the sum of the reward formula over the logged states and applied actions
        ret = sum(sysm.reward([float(s["theta"]), float(s["thetadot"])], [float(s["action"])]) for s in st)
        assert float(row["return"]) == pytest.approx(ret, rel=1e-9)
        assert int(row["intervention_steps"]) == sum(int(s["intervened"]) for s in st)
        assert int(row["uncertified_steps"]) == sum(1 - int(s["certified"]) for s in st)
        for s in st:  # a_nom = a_rl + a_bar and a_cbf = applied - a_nom
            assert float(s["a_nom"]) == pytest.approx(float(s["a_rl"]) + float(s["a_bar"]), abs=1e-9)
            assert float(s["a_cbf"]) == pytest.approx(float(s["action"]) - float(s["a_nom"]), abs=1e-9)
            assert abs(float(s["action"])) <= 15.0
        # the metric is over the post-step states: at least every later step's pre-step angle, at most pi
        later = [abs(wrap_angle(float(s["theta"]))) for s in st[1:]]
        assert max(later) - 1e-12 <= float(row["max_abs_theta"]) <= np.pi
    meta = json.loads((tmp_path / algo / "run.json").read_text())
    assert meta["status"] == "complete" and meta["episodes_done"] == 3
    # identical start sequence for every algorithm of a seed
    assert float(rows[0]["start_theta"]) == pytest.approx(
        gym.make("sosrl/SafePendulum-v0").unwrapped.reset(seed=1)[1]["state"][0], abs=1e-12
    )


def test_same_seed_gives_identical_results(tmp_path):
    cfg = make_config("ddpg-qp", seed=3, episodes=3, overrides=SMALL)
    a = run(cfg, tmp_path / "a", progress=False)
    b = run(cfg, tmp_path / "b", progress=False)
    assert _values(read_csv(tmp_path / "a" / "episodes.csv")) == _values(read_csv(tmp_path / "b" / "episodes.csv"))
    assert a.status == b.status == "complete"


def interrupt_after(monkeypatch, cfg, out, n_done):
    """Run `cfg` into `out` and interrupt it (Ctrl-C) while episode n_done + 1 is being closed."""
    original = runner_mod.Trainer.end_episode

    def interrupting(self, recs):
        if len(self.rows) == n_done:
            raise KeyboardInterrupt("interrupted by the test")
        original(self, recs)

    monkeypatch.setattr(runner_mod.Trainer, "end_episode", interrupting)
    with pytest.raises(KeyboardInterrupt, match="interrupted by the test"):
        run(cfg, out, progress=False)
    monkeypatch.setattr(runner_mod.Trainer, "end_episode", original)


def test_interrupted_run_resumes_to_the_same_results(tmp_path, monkeypatch):
    cfg = make_config("ddpg-qp", seed=4, episodes=4, overrides=SMALL)
    run(cfg, tmp_path / "full", progress=False)
    interrupt_after(monkeypatch, cfg, tmp_path / "cut", 2)
    assert len(read_csv(tmp_path / "cut" / "episodes.csv")) == 2  # at most the episode in progress is lost
    assert json.loads((tmp_path / "cut" / "run.json").read_text())["status"] == "running"
    with pytest.raises(FileExistsError, match="--resume"):
        run(cfg, tmp_path / "cut", progress=False)
    res = run(cfg, tmp_path / "cut", resume=True, progress=False)
    assert res.status == "complete"
    full, cut = read_csv(tmp_path / "full" / "episodes.csv"), read_csv(tmp_path / "cut" / "episodes.csv")
    assert _values(cut) == _values(full)  # bitwise equal, timing columns aside
    assert len(read_csv(tmp_path / "cut" / "steps.csv")) == 4 * 40


def test_a_save_interrupted_before_removing_the_old_checkpoint_does_not_block_the_resume(tmp_path, monkeypatch):
    """Killed between `.checkpoint.old`'s creation and its removal: both folders exist; the resume goes on
    from `checkpoint` and its next save replaces the stale one."""
    cfg = make_config("ddpg", seed=2, episodes=3, overrides=SMALL)
    run(cfg, tmp_path / "full", progress=False)
    interrupt_after(monkeypatch, cfg, tmp_path / "cut", 2)
    stale = tmp_path / "cut" / ".checkpoint.old"
    stale.mkdir()
    (stale / "state.pkl").write_bytes(b"an older checkpoint")
    res = run(cfg, tmp_path / "cut", resume=True, progress=False)
    assert res.status == "complete" and not stale.exists()
    assert _values(read_csv(tmp_path / "cut" / "episodes.csv")) == _values(read_csv(tmp_path / "full" / "episodes.csv"))


def test_a_folder_with_another_run_is_not_overwritten(tmp_path):
    run(make_config("ddpg", seed=0, episodes=1, overrides=SMALL), tmp_path / "r", progress=False)
    before = (tmp_path / "r" / "episodes.csv").read_text()
    with pytest.raises(FileExistsError, match="different run"):
        run(make_config("ddpg", seed=1, episodes=1, overrides=SMALL), tmp_path / "r", progress=False)
    assert (tmp_path / "r" / "episodes.csv").read_text() == before
    # the same complete run is returned as is, not redone
    res = run(make_config("ddpg", seed=0, episodes=1, overrides=SMALL), tmp_path / "r", progress=False)
    assert res.status == "complete" and len(res.episodes) == 1


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_other_agents_train_through_the_same_layer(tmp_path, kind):
    cfg = make_config("ddpg-qp", seed=0, episodes=1, overrides={**SMALL, "agent.kind": kind})
    res = run(cfg, tmp_path / kind, progress=False)
    steps = read_csv(tmp_path / kind / "steps.csv")
    assert res.status == "complete" and len(steps) == 40
    assert yaml.safe_load((tmp_path / kind / "config.yaml").read_text())["agent"]["kind"] == kind
    # the QP filter keeps this agent safe too, and the count is the trace's
    assert int(res.episodes[0]["unsafe_steps"]) == sum(int(s["unsafe"]) for s in steps) == 0


def test_replay_buffer_can_store_the_applied_action(tmp_path):
    cfg = make_config("ddpg-qp", seed=0, episodes=1, overrides={**SMALL, "agent.replay_action": "applied"})
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    trainer.train()
    steps = trainer.agent.replay_buffer
    n = steps.pos
    stored = trainer.agent.policy.unscale_action(steps.actions[:n, 0])
    applied = np.array([float(s["action"]) for s in read_csv(tmp_path / "r" / "steps.csv")])[:n]
    np.testing.assert_allclose(stored[:, 0], applied, atol=1e-4)


def test_a_barrier_that_misses_the_start_box_is_refused(tmp_path):
    cfg = make_config(
        "ddpg-qp",
        seed=0,
        episodes=1,
        overrides={**SMALL, "filter.H": [[2.0, 0.05], [2.0, -0.05], [-2.0, 0.05], [-2.0, -0.05]]},
    )
    with pytest.raises(ValueError, match="start box"):
        run(cfg, tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()  # nothing written


SOSP_FIXED = {**SMALL, "barrier.resynthesize": False, "filter.barrier": "pendulum-warm", "filter.fault_rate": 0.05}


def test_sosp_with_faults_resumes_exactly_and_counts_every_fault(tmp_path, monkeypatch):
    cfg = make_config("ddpg-sosp", seed=2, episodes=3, overrides=SOSP_FIXED)
    full = run(cfg, tmp_path / "full", progress=False)
    rows = read_csv(tmp_path / "full" / "episodes.csv")
    injected = sum(int(r["faults_injected"]) for r in rows)
    assert injected > 0
    # each injected fault ends its step in the declared fallback, counted as a solver failure
    assert sum(int(r["solver_failures"]) for r in rows) == injected
    assert sum(int(r["unsafe_steps"]) for r in rows) == 0
    interrupt_after(monkeypatch, cfg, tmp_path / "cut", 1)
    run(cfg, tmp_path / "cut", resume=True, progress=False)
    assert _values(read_csv(tmp_path / "cut" / "episodes.csv")) == _values(rows)
    assert full.status == "complete"


def test_sosp_with_resynthesis_is_deterministic(tmp_path):
    """Barriers are re-synthesized for a fixed number of rounds, not a time budget: same seed, same run."""
    # full-length episodes: the honest interval needs about two episodes of data before a set can be certified
    over = {**SMALL, "env.episode_steps": 200, "barrier.update_max_rounds": 2, "barrier.resynthesize_at": [1, 2]}
    # the paper's exploration (OU 0.3) covers enough of the set in two episodes for the honest interval to certify one
    cfg = make_config("ddpg-sosp", seed=6, episodes=3, overrides=over, recipe="paper")
    run(cfg, tmp_path / "a", progress=False)
    run(cfg, tmp_path / "b", progress=False)
    a, b = read_csv(tmp_path / "a" / "episodes.csv"), read_csv(tmp_path / "b" / "episodes.csv")
    assert _values(a) == _values(b)
    assert float(a[-1]["certified_area"]) > 0
    # a row describes the set its episode used: episode 2's was not certified (nothing was after episode 1), episode
    # 3's was (after episode 2); its volume is the certified area over the constraint set's within the model box,
    # |theta| <= 1 x |thetadot| <= 20: 80
    assert [r["set_certified"] for r in a] == ["0", "0", "1"]
    assert float(a[0]["certified_area"]) == 0.0 and float(a[1]["certified_area"]) > 0
    assert float(a[2]["certified_volume"]) == pytest.approx(float(a[1]["certified_area"]) / 80.0, rel=1e-12)
    assert (tmp_path / "a" / "barrier.json").read_text() == (tmp_path / "b" / "barrier.json").read_text()


def test_plot_keeps_one_trace_figure_per_run(tmp_path):
    from sosrl.cli import main

    dirs = []
    for algo in ("ddpg", "ddpg-qp"):
        d = tmp_path / algo / "seed_0"  # same leaf name, as in a reproduction folder
        run(make_config(algo, seed=0, episodes=2, overrides=SMALL), d, progress=False)
        dirs.append(str(d))
    assert main(["plot", *dirs, "--out", str(tmp_path / "figs")]) == 0
    names = sorted(p.name for p in (tmp_path / "figs").glob("traces_*.png"))
    assert names == ["traces_ddpg-qp_seed0.png", "traces_ddpg_seed0.png"]
    # no run had a certified set: no volume figure; once one has (set_certified 1), its volume per episode is drawn
    assert not (tmp_path / "figs" / "certified_volume.png").exists()
    path = tmp_path / "ddpg-qp" / "seed_0" / "episodes.csv"
    rows = read_csv(path)
    for r, v in zip(rows, ("0.25", "0.5")):
        r.update(set_certified="1", certified_volume=v)
    path.write_text(rows_to_csv(rows, list(rows[0])))
    assert main(["plot", *dirs, "--out", str(tmp_path / "figs2")]) == 0
    assert (tmp_path / "figs2" / "certified_volume.png").stat().st_size > 0


def test_checkpoint_keeps_the_filled_part_of_the_replay_buffer_and_restores_it(tmp_path):
    import pickle

    cfg = make_config("ddpg-qp", seed=0, episodes=2, overrides=SMALL)
    run(cfg, tmp_path / "r", progress=False)
    ck = tmp_path / "r" / "checkpoint"
    contents = pickle.loads((ck / "replay.pkl").read_bytes())
    n = 2 * cfg.env.episode_steps
    assert (contents["pos"], contents["full"], contents["buffer_size"]) == (n, False, cfg.agent.buffer_size)
    assert {k: len(v) for k, v in contents["arrays"].items()} == dict.fromkeys(runner_mod.REPLAY_ARRAYS, n)
    # the whole buffer would hold >= 4 bytes per slot and array; the slimmed one a few times n
    assert (ck / "replay.pkl").stat().st_size < cfg.agent.buffer_size * 4
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    trainer.load_checkpoint()
    buf = trainer.agent.replay_buffer
    assert (buf.pos, buf.full, buf.buffer_size) == (n, False, cfg.agent.buffer_size)
    for name, value in contents["arrays"].items():
        np.testing.assert_array_equal(getattr(buf, name)[:n], value)
        assert not getattr(buf, name)[n:].any()
    assert float(np.abs(buf.observations[:n]).sum()) > 0  # real transitions, not a fresh buffer
    with pytest.raises(ValueError, match=r"agent\.buffer_size"):
        runner_mod.restore_replay(buf, {**contents, "buffer_size": cfg.agent.buffer_size + 1})
    # a checkpoint of an earlier version holds SB3's own pickled buffer: it still resumes
    trainer.agent.save_replay_buffer(ck / "replay.pkl")
    old = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    old.load_checkpoint()
    assert old.agent.replay_buffer.pos == n
    np.testing.assert_array_equal(old.agent.replay_buffer.actions[:n], contents["arrays"]["actions"])
    # the bench's reading of the run's final model (sosrl.experiments.results.run_model) is the model a resumed run continues
    # with: the same intervals bit for bit
    from sosrl.experiments.results import run_model

    system, model = run_model(tmp_path / "r")
    S = system.sample_valid_states(np.random.default_rng(0), 50)
    for ours, theirs in zip(model.interval_arrays(S), old.model.interval_arrays(S)):
        np.testing.assert_array_equal(ours, theirs)
    assert model.n_refits == old.model.n_refits == 2
    (ck / "state.pkl").unlink()
    with pytest.raises(FileNotFoundError, match=r"holds no checkpoint/state\.pkl"):
        run_model(tmp_path / "r")


class RecordingManager:
    """The BarrierManager's interface to the between-episode update, recording how it is asked to update."""

    def __init__(self, covers: bool):
        self.covers, self.calls = covers, []
        self.has_certified, self.last_reason, self.certified_area = True, "", 1.0

    def still_certified(self, model):
        return self.covers

    def due(self, episode):
        return False

    def update(self, model, recertify=False):
        self.calls.append(recertify)
        return "new barrier"


class RecordingFilter:
    def __init__(self):
        self.barriers = []

    def set_barrier(self, b):
        self.barriers.append(b)


@pytest.mark.parametrize(
    "episode, covers, force, expected",
    [
        (2, False, False, [True]),  # only the bound moved: the current barrier's certificate is tried first
        (3, False, False, [False]),  # on the schedule: a synthesis that may grow the set
        (2, False, True, [False]),  # after a model violation: a synthesis, as the response rule says
        (3, True, False, [False]),
        (2, True, False, []),  # still certified and not scheduled: nothing to do
    ],
)
def test_a_resynthesis_is_a_recertification_only_when_the_bound_alone_moved(episode, covers, force, expected):
    upd = runner_mod.EpisodeUpdater(
        PendulumSystem(),
        LearnedModel(PendulumSystem()),
        RecordingFilter(),
        None,
        {"resynthesize": False},
        filtered=True,
    )
    upd.manager, upd.resynthesize_at = RecordingManager(covers), {1, 3}
    barrier, covered = upd._maybe_resynthesize(episode, force=force)
    assert upd.manager.calls == expected
    assert upd.filter.barriers == (["new barrier"] if expected else [])
    assert (barrier, covered) == (("new barrier", True) if expected else (None, True))
