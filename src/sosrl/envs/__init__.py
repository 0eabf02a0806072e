"""One Gymnasium environment for every registered system, registered as `sosrl/<Name>-v0`.

`SafeControlEnv(system)` steps the system's true plant: observation `system.observation(s)`, reward
`system.reward(s, a)` on the pre-step state, truncation after `system.episode_steps` steps (never
termination), `info["state"]` the true state, `info["unsafe"]` whether it violates the constraint set and
`info["cost"]` the same as the per-step constraint cost of Safety-Gymnasium (1.0 on an unsafe step, else 0.0).
`reset(options={"state": s})` starts from a given state (`state_dim` finite numbers, else ValueError and
nothing changes) instead of the start distribution;
`env.unwrapped.state` is the true state (the safety layer reads it). The plant is `system.plant_step`:
the true step plus the system's out-of-model disturbances (none by default), which may start at a given
episode (`env.episode` counts the resets, 1 = the first episode) and draw from the env's generator.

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

from sosrl.systems import ControlAffineSystem, make_system, system_spec
from sosrl.systems.registry import register_all, register_system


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
        self._needs_reset = True  # before the first reset and after an episode's end
        self.episode = 0  # number of resets so far: the current episode, 1-based after the first reset

    @property
    def params(self):
        return self.system.params

    def _obs(self):
        return self.system.observation(self.state)

    def _info(self):
        unsafe = self.system.is_unsafe(self.state)
        return {"state": self.state.copy(), "unsafe": unsafe, "cost": 1.0 if unsafe else 0.0}

    def check_state(self, value) -> np.ndarray:
        """`value` as a start state: a (state_dim,) float array; ValueError naming the bad value otherwise."""
        try:
            s = np.asarray(value, float).reshape(-1)
        except (TypeError, ValueError):
            s = None
        if s is None or s.shape != (self.system.state_dim,) or not np.all(np.isfinite(s)):
            raise ValueError(
                f"reset(options={{'state': ...}}) needs {self.system.state_dim} finite numbers "
                f"({', '.join(self.system.state_names)}), got {value!r}"
            )
        return s.copy()

    def check_reset_options(self, options) -> np.ndarray | None:
        """The start state `reset(options=...)` asks for (None: sample one); ValueError for an unknown key or
        a bad state (`check_state`)."""
        if not options:
            return None
        unknown = sorted(set(options) - {"state"})
        if unknown:
            raise ValueError(f"reset options: unknown key(s) {', '.join(map(repr, unknown))} (known: 'state')")
        return self.check_state(options["state"]) if "state" in options else None

    def check_action(self, action) -> np.ndarray:
        """`action` as `action_dim` floats; ValueError naming the bad value (None, text, a wrong number of
        components, non-finite numbers). Actions outside the box are allowed (the plant clips them)."""
        m, name = self.system.action_dim, self.system.name
        a = None
        if action is not None:
            try:
                a = np.asarray(action, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                a = None
        if a is None:
            raise ValueError(f"{name}: an action is {m} number(s), got {action!r}")
        if a.size != m:
            raise ValueError(f"{name}: an action has {m} component(s), got {a.size}: {action!r}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: non-finite action {a!r}")
        return a

    def check_can_step(self) -> None:
        """RuntimeError before the first `reset()` and after an episode ended (truncated): call `reset()`."""
        if self._needs_reset:
            if self.episode == 0:
                raise RuntimeError(f"{self.system.name}: call reset() before the first step()")
            raise RuntimeError(
                f"{self.system.name}: episode {self.episode} ended (truncated after {self._steps} steps): call reset()"
            )

    def reset(self, *, seed=None, options=None):
        """Start an episode: from `options["state"]` when given (validated first: a bad option changes
        nothing, not even the generator's seed), else from `system.sample_start`."""
        start = self.check_reset_options(options)
        super().reset(seed=seed)
        self.state = start if start is not None else self.system.sample_start(self.np_random)
        self._steps = 0
        self._needs_reset = False
        self.episode += 1
        return self._obs(), self._info()

    def step(self, action):
        self.check_can_step()
        a = self.check_action(action)
        reward = self.system.reward(self.state, a)
        self.state = self.system.plant_step(self.state, a, self.np_random, max(self.episode, 1))
        self._steps += 1
        truncated = self._steps >= self.system.episode_steps
        self._needs_reset = truncated
        return self._obs(), float(reward), False, truncated, self._info()


__all__ = ["SafeControlEnv", "register_all", "register_system"]
