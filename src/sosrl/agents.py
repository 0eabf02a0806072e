"""Stable-Baselines3 agents with the paper's DDPG settings (DESIGN.md 6): DDPG, TD3 or SAC by a config key.

Two additions on top of SB3: separate actor and critic learning rates (the paper: 1e-4 / 1e-3), and
the choice of the action stored in the replay buffer ("agent": the agent's own action, Cheng's and the
paper's choice; "applied": the action the safety layer applied, read from `info["action"]`).
"""
from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise


class _SafeLayerMixin:
    critic_lr: float | None = None
    replay_action: str = "agent"
    #: called before each environment step is collected: the consistent point between two steps, when the
    #: previous transition is stored and trained on, where the runner does its between-episode work
    step_hook = None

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
        if self.replay_action == "applied":
            applied = np.array([np.asarray(info["action"], dtype=np.float32) for info in infos])
            buffer_action = self.policy.scale_action(applied)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)


class SafeDDPG(_SafeLayerMixin, DDPG):
    pass


class SafeTD3(_SafeLayerMixin, TD3):
    pass


class SafeSAC(_SafeLayerMixin, SAC):
    pass


AGENT_CLASSES = {"ddpg": SafeDDPG, "td3": SafeTD3, "sac": SafeSAC}


def make_agent(cfg, env, seed: int):
    """Build the SB3 agent for `cfg` (an AgentConfig) on a (vectorised or plain) env."""
    torch.set_num_threads(cfg.torch_threads)
    cls = AGENT_CLASSES[cfg.kind]
    kwargs = {"learning_rate": cfg.actor_lr, "buffer_size": cfg.buffer_size, "learning_starts": cfg.learning_starts,
                  "batch_size": cfg.batch_size, "tau": cfg.tau, "gamma": cfg.gamma, "train_freq": 1, "gradient_steps": 1,
                  "seed": seed, "device": "cpu", "verbose": 0,
                  "policy_kwargs": {"net_arch": {"pi": list(cfg.actor_layers), "qf": list(cfg.critic_layers)}}}
    if cfg.kind != "sac":
        n = env.action_space.shape[0]
        kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(n), cfg.noise_sigma * np.ones(n),
                                                              theta=cfg.noise_theta, dt=cfg.noise_dt)
    agent = cls("MlpPolicy", env, **kwargs)
    agent.step_hook = None
    agent.critic_lr = cfg.critic_lr
    agent.replay_action = cfg.replay_action
    return agent
