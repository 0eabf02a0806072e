"""Stable-Baselines3 agents with the paper's DDPG settings (docs/method.md, 'Learning loop'): DDPG, TD3 or SAC by a config key.

Additions on top of SB3:

- separate actor and critic learning rates (the paper: 1e-4 / 1e-3);
- the action stored in the replay buffer (`replay_action`): "agent" (the agent's own action, Cheng's
  and the paper's choice), "applied" (the action the safety layer applied, `info["action"]`) or
  "applied_minus_compensator" (`info["action"] - info["a_bar"]`: the agent-coordinate action that was
  effectively applied, since the layer adds the compensator's output to whatever the agent proposes);
  stored, like SB3's own, scaled to the agent's [-1, 1] action box and clipped to it;
- the shield's punished proposal (`replay_proposal`): on a step where the filter intervened, a second
  transition with the agent's own proposal, the same next state and the reward minus
  `proposal_penalty * ||a_CBF||^2` (Alshiekh et al. 2018, "Safe reinforcement learning via shielding");
- on an excitation step (`info["excited"]`, sosrl.excitation) the applied action minus the compensator's output
  is stored whatever `replay_action` says, and no proposal is replayed: the agent's own action was not used;
- exploration noise (Ornstein-Uhlenbeck or Gaussian) whose standard deviation decays linearly from
  `sigma` to `final_sigma` over the first `decay_steps` environment steps (`DecayingNoise`);
- a logger without outputs unless one is set (`agent.set_logger`, as `--tensorboard` does): SB3's default
  one makes an empty `SB3-<date>` folder in the system temp folder at every `learn` call.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sosrl.io import cache_dir


class DecayingNoise(ActionNoise):
    """`sigma_t * base()`, `sigma_t = sigma + (final_sigma - sigma) min(1, t / decay_steps)`, `base` of unit sigma.

    `t` counts the calls (one per environment step). An OU process scaled this way is the OU process
    of the scaled sigma (it is linear in sigma). Saved with the agent, so a resumed run continues the
    schedule.
    """

    def __init__(self, base: ActionNoise, sigma: float, final_sigma: float, decay_steps: int):
        super().__init__()
        if decay_steps < 1:
            raise ValueError(f"decay_steps must be >= 1, got {decay_steps}")
        self.base = base
        self.sigma, self.final_sigma, self.decay_steps = float(sigma), float(final_sigma), int(decay_steps)
        self.t = 0

    @property
    def current_sigma(self) -> float:
        """The standard deviation of the next draw."""
        return self.sigma + (self.final_sigma - self.sigma) * min(1.0, self.t / self.decay_steps)

    def __call__(self) -> np.ndarray:
        sigma_t = self.current_sigma
        self.t += 1
        return sigma_t * self.base()

    def reset(self) -> None:
        self.base.reset()

    def __repr__(self) -> str:
        return (
            f"DecayingNoise({self.base!r}, sigma={self.sigma}, final_sigma={self.final_sigma}, "
            f"decay_steps={self.decay_steps}, t={self.t})"
        )


def make_noise(cfg, n: int) -> ActionNoise | None:
    """The exploration noise of an AgentConfig for an `n`-dimensional action (None for "none").

    Without decay this is SB3's own noise object with sigma `noise_sigma` (the paper's OU noise).
    """
    if cfg.noise_kind == "none":
        return None
    sigma = 1.0 if cfg.noise_decay_steps else cfg.noise_sigma
    if cfg.noise_kind == "ou":
        base = OrnsteinUhlenbeckActionNoise(np.zeros(n), sigma * np.ones(n), theta=cfg.noise_theta, dt=cfg.noise_dt)
    else:
        base = NormalActionNoise(np.zeros(n), sigma * np.ones(n))
    if not cfg.noise_decay_steps:
        return base
    return DecayingNoise(base, cfg.noise_sigma, cfg.noise_final_sigma, cfg.noise_decay_steps)


class _SafeLayerMixin:
    critic_lr: float | None = None
    replay_action: str = "agent"
    replay_proposal: bool = False
    proposal_penalty: float = 0.0
    reward_scale: float = 1.0
    #: the actuator box's edges in the agent's normalised action units (1 / agent.action_scale): the applied
    #: actions stored in the replay buffer are clipped there, not at the agent's own [-1, 1]
    replay_limit: float | np.ndarray = 1.0
    #: called before each environment step is collected: the consistent point between two steps, when the
    #: previous transition is stored and trained on, where the runner does its between-episode work
    step_hook = None

    def _setup_learn(self, *args, **kwargs):
        if not self._custom_logger:  # a built or loaded agent: no folder anywhere, no output
            self.set_logger(Logger(folder=None, output_formats=[]))
        return super()._setup_learn(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "step_hook"]

    def collect_rollouts(self, *args, **kwargs):
        if self.step_hook is not None:
            self.step_hook()
        return super().collect_rollouts(*args, **kwargs)

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        if self.critic_lr is not None:
            for group in self.critic.optimizer.param_groups:
                group["lr"] = self.critic_lr

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        excited = any(info.get("excited") for info in infos)
        # an excitation step (sosrl.excitation): the agent's action was not used; the applied one is stored
        kind = "applied_minus_compensator" if excited else self.replay_action
        stored = replay_buffer_action(kind, self.policy.scale_action, buffer_action, infos, self.replay_limit)
        if self.replay_proposal and not excited:
            if len(infos) != 1:
                raise ValueError(f"agent.replay_proposal needs a single environment, got {len(infos)}")
            if infos[0].get("intervened"):
                a_cbf = np.asarray(infos[0]["a_cbf"], dtype=np.float64).reshape(-1)
                pen = self.proposal_penalty * (a_cbf @ a_cbf)
                if self.reward_scale != 1.0:  # the training reward's units (agent.reward_scale)
                    pen = self.reward_scale * pen
                punished = np.asarray(reward, dtype=np.float32) - np.float32(pen)
                last = self._last_obs  # the base class moves it on to new_obs; the applied transition needs it
                super()._store_transition(replay_buffer, buffer_action, new_obs, punished, dones, infos)
                self._last_obs = last
        super()._store_transition(replay_buffer, stored, new_obs, reward, dones, infos)


def replay_buffer_action(
    kind: str, scale_action, buffer_action: np.ndarray, infos: list[dict], limit: float | np.ndarray = 1.0
) -> np.ndarray:
    """The action to store for `kind` (see the module docstring), in the agent's normalised units and clipped to
    `+-limit` there (1: the agent's own box; with agent.action_scale the actuator box, 1 / action_scale)."""
    if kind == "agent":
        return buffer_action
    if kind == "applied":
        actions = [np.asarray(info["action"], dtype=np.float64) for info in infos]
    elif kind == "applied_minus_compensator":
        actions = [
            np.asarray(info["action"], dtype=np.float64) - np.asarray(info["a_bar"], dtype=np.float64) for info in infos
        ]
    else:
        raise ValueError(f"agent.replay_action must be agent, applied or applied_minus_compensator; got {kind!r}")
    scaled = scale_action(np.array(actions, dtype=np.float32))
    return np.clip(scaled, -limit, limit).astype(np.float32)


class SafeDDPG(_SafeLayerMixin, DDPG):
    pass


class SafeTD3(_SafeLayerMixin, TD3):
    pass


class SafeSAC(_SafeLayerMixin, SAC):
    pass


AGENT_CLASSES = {"ddpg": SafeDDPG, "td3": SafeTD3, "sac": SafeSAC}


def make_agent(cfg, env, seed: int):
    """Build the SB3 agent for `cfg` (an AgentConfig) on a (vectorised or plain) env.

    Building torch's optimizers creates torch's compile-cache folder (empty: nothing is compiled); unless
    TORCHINDUCTOR_CACHE_DIR names one, it goes into sosrl's cache folder instead of the system temp folder.
    """
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(cache_dir() / "torchinductor"))
    torch.set_num_threads(cfg.torch_threads)
    cls = AGENT_CLASSES[cfg.kind]
    kwargs = {
        "learning_rate": cfg.actor_lr,
        "buffer_size": cfg.buffer_size,
        "learning_starts": cfg.learning_starts,
        "batch_size": cfg.batch_size,
        "tau": cfg.tau,
        "gamma": cfg.gamma,
        "train_freq": cfg.train_freq,
        "gradient_steps": cfg.gradient_steps,
        "seed": seed,
        "device": "cpu",
        "verbose": 0,
        "policy_kwargs": {"net_arch": {"pi": list(cfg.actor_layers), "qf": list(cfg.critic_layers)}},
    }
    if cfg.kind != "sac":  # SAC explores with its stochastic policy
        kwargs["action_noise"] = make_noise(cfg, env.action_space.shape[0])
    if cfg.kind == "td3":
        kwargs["target_policy_noise"] = cfg.target_policy_noise
        kwargs["target_noise_clip"] = cfg.target_noise_clip
    agent = cls("MlpPolicy", env, **kwargs)
    agent.step_hook = None
    set_replay(agent, cfg)
    return agent


def set_replay(agent, cfg) -> None:
    """Give `agent` the replay settings of `cfg` (an AgentConfig): a loaded agent gets them from its config."""
    agent.critic_lr = cfg.critic_lr
    agent.replay_action = cfg.replay_action
    agent.replay_proposal, agent.proposal_penalty = cfg.replay_proposal, cfg.proposal_penalty
    agent.reward_scale = cfg.reward_scale
    agent.replay_limit = 1.0 / np.asarray(cfg.action_scale, dtype=np.float64) if cfg.action_scale else 1.0


class EndEpisodeCallback(BaseCallback):
    """A Stable-Baselines3 callback that runs the safe env's between-episode work after every finished episode.

    SB3's vectorised env resets inside `step()`, so the callback calls `end_episode()` of the i-th safe env
    (`sosrl.make_safe_env(...)`) whenever `dones[i]` is set: the model refit, the online check's episode-end rules,
    the barrier re-synthesis and the compensator refit happen between the episodes, as in `sosrl train`.
    `safe_envs`: one safe env, or one per environment of the VecEnv in its order. `on_episode(i, update, row)`, if
    given, is called after each with the env's index, its `EpisodeUpdate` and the episode's metrics row.

    SB3's replay buffer stores the action SB3 passed to `step()`: the agent's own proposal, not the filtered action
    that was applied (`info["action"]`); `sosrl train` offers both (`agent.replay_action`).

    >>> import sosrl
    >>> from stable_baselines3 import TD3
    >>> env = sosrl.make_safe_env("pendulum", filter="qp", **{"env.episode_steps": 20})
    >>> agent = TD3("MlpPolicy", env, learning_starts=20, seed=0, device="cpu")
    >>> _ = agent.learn(total_timesteps=40, callback=EndEpisodeCallback(env))
    >>> [u.episode for u in env.updates]
    [1, 2]
    """

    def __init__(self, safe_envs, on_episode=None):
        super().__init__()
        self.safe_envs = list(safe_envs) if isinstance(safe_envs, (list, tuple)) else [safe_envs]
        self.on_episode = on_episode

    def _on_step(self) -> bool:
        dones = np.atleast_1d(self.locals["dones"])
        if len(dones) != len(self.safe_envs):
            raise ValueError(
                f"EndEpisodeCallback has {len(self.safe_envs)} safe env(s) for a VecEnv of {len(dones)} environments"
            )
        for i, done in enumerate(dones):
            if done:
                env = self.safe_envs[i]
                update = env.end_episode()
                if self.on_episode is not None and update is not None:
                    self.on_episode(i, update, env.episode_rows[-1])
        return True
