"""One Gymnasium environment for every registered system, registered as `sosrl/<Name>-v0`.

`SafeControlEnv(system)` steps the system's true plant: observation `system.observation(s)`, reward
`system.reward(s, a)` on the pre-step state, truncation after `system.episode_steps` steps (never
termination), `info["state"]` the true state, `info["unsafe"]` whether it violates the constraint set and
`info["cost"]` the same as the per-step constraint cost of Safety-Gymnasium (1.0 on an unsafe step, else 0.0).
`reset(options={"state": s})` starts from a given state instead of the start distribution;
`env.unwrapped.state` is the true state (the safety layer reads it).

>>> import gymnasium as gym, sosrl
>>> env = gym.make("sosrl/SafePendulum-v0")
>>> obs, info = env.reset(seed=0)
>>> bool(abs(info["state"][0]) <= 0.8)
True
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sosrl.systems import SYSTEMS, ControlAffineSystem, make_system, system_spec
from sosrl.systems import register_system as _register_system


class SafeControlEnv(gym.Env):
    """Gymnasium environment of a :class:`~sosrl.systems.base.ControlAffineSystem` (see the module docstring).

    `system`: a registered name or Gymnasium id, or a system instance; `params`: its params dataclass or a
    dict of them; further keyword arguments override single parameters.
    """

    metadata = {"render_modes": []}  # noqa: RUF012  (Gymnasium's convention)

    def __init__(self, system: str | ControlAffineSystem = "pendulum", params=None, **kwargs):
        if isinstance(system, ControlAffineSystem):
            if params is not None or kwargs:
                raise ValueError("give parameters to the system instance, not to the environment")
            self.system = system
        else:
            spec = system_spec(system)
            if kwargs:
                base = spec.cls.make_params(params)
                params = {**base.__dict__, **kwargs}
            self.system = make_system(spec.name, params)
        lo, hi = self.system.action_low, self.system.action_high
        self.action_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        olo, ohi = self.system.observation_bounds
        self.observation_space = spaces.Box(np.asarray(olo, np.float32), np.asarray(ohi, np.float32), dtype=np.float32)
        self.state = np.zeros(self.system.state_dim)
        self._steps = 0

    @property
    def params(self):
        return self.system.params

    def _obs(self):
        return self.system.observation(self.state)

    def _info(self):
        unsafe = self.system.is_unsafe(self.state)
        return {"state": self.state.copy(), "unsafe": unsafe, "cost": 1.0 if unsafe else 0.0}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and "state" in options:
            s = np.asarray(options["state"], float).reshape(-1)
            if s.shape != (self.system.state_dim,) or not np.all(np.isfinite(s)):
                raise ValueError(f"reset(options={{'state': ...}}) needs {self.system.state_dim} finite numbers "
                                 f"({', '.join(self.system.state_names)}), got {options['state']!r}")
            self.state = s.copy()
        else:
            self.state = self.system.sample_start(self.np_random)
        self._steps = 0
        return self._obs(), self._info()

    def step(self, action):
        a = np.asarray(action, dtype=float).reshape(-1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{self.system.name}: non-finite action {a!r}")
        reward = self.system.reward(self.state, a)
        self.state = self.system.true_step(self.state, a)
        self._steps += 1
        truncated = self._steps >= self.system.episode_steps
        return self._obs(), float(reward), False, truncated, self._info()


def register_all() -> None:
    """Register the Gymnasium id of every registered system (idempotent)."""
    for spec in SYSTEMS.values():
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point="sosrl.envs:SafeControlEnv", kwargs={"system": spec.name})


def register_system(name: str, env_id: str):
    """Class decorator for a new system: registers it by name and its Gymnasium id in one call."""
    inner = _register_system(name, env_id)

    def deco(cls):
        cls = inner(cls)
        register_all()
        return cls
    return deco


__all__ = ["SafeControlEnv", "register_all", "register_system"]
