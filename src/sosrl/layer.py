"""The safety layer: a `gymnasium.Wrapper` that turns the RL action into a filtered, applied action.

    a_nom = a_RL + abar_phi(s_t);   a_t = filter.certify(s_t, a_nom).action;   s_{t+1} = plant(s_t, a_t)

It needs the true state (`env.unwrapped.state`), which an `ActionWrapper` never sees, so any agent can
use it. Every step's decision is returned in `info` and kept as a `StepRecord` for the runner.

With `model_check=True` the layer also checks the filter's model online (issue 10): after the step, the
observed residual `disturbance_target(s_t, a_t, s_{t+1})` minus the model's mean at `(s_t, a_t)` is
compared with the interval `W(s_t)` the step was filtered with. A residual outside is a model violation
(`StepRecord.model_violation`, `info["model_violation"]`): that step's certificate rested on an interval
that missed the plant, so its guarantee is void, and the model widens `W` at once (the response rule of
sosrl.models.learned) before the next step is filtered.
"""
from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from sosrl.filters.base import SafetyFilter


@dataclass(frozen=True)
class StepRecord:
    state: np.ndarray        # s_t (before the step)
    next_state: np.ndarray   # s_{t+1}
    a_rl: np.ndarray
    a_bar: np.ndarray
    a_nom: np.ndarray
    action: np.ndarray       # applied
    reward: float
    barrier: float
    margin: float
    intervened: bool
    certified: bool
    fallback: bool
    solver_failure: bool
    slack: float
    unsafe: bool
    filter_time_s: float
    status: str
    #: the online model check (module docstring): observed residual minus the model's mean, the half-width
    #: of W(s_t), and whether the residual lay outside (NaN / False without the check)
    model_residual: float = float("nan")
    model_halfwidth: float = float("nan")
    model_violation: bool = False

    @property
    def a_cbf(self) -> np.ndarray:
        return self.action - self.a_nom


class SafetyLayer(gym.Wrapper):
    """Compose compensator + filter around an env whose `unwrapped.state` is the true state."""

    def __init__(self, env: gym.Env, safety_filter: SafetyFilter, compensator=None, model_check: bool = False):
        super().__init__(env)
        self.filter = safety_filter
        self.compensator = compensator
        self.model_check = bool(model_check)
        self.records: list[StepRecord] = []
        self.finished: list[list[StepRecord]] = []

    def reset(self, **kwargs):
        # a vectorised env resets before the caller sees the episode end: keep the finished episode
        if self.records:
            self.finished.append(self.records)
        self.records = []
        return self.env.reset(**kwargs)

    def pop_finished(self) -> list[list[StepRecord]]:
        """Episodes completed since the last call (each a list of StepRecord)."""
        out, self.finished = self.finished, []
        return out

    def step(self, action):
        a_rl = np.asarray(action, dtype=float).reshape(-1)
        if not np.all(np.isfinite(a_rl)):
            raise ValueError(f"safety layer: the agent proposed a non-finite action {a_rl!r}")
        s = np.asarray(self.env.unwrapped.state, dtype=float).copy()
        if not np.all(np.isfinite(s)):
            raise ValueError(f"safety layer: the plant state is non-finite {s!r}")
        a_bar = self.compensator.predict(s) if self.compensator is not None else np.zeros_like(a_rl)
        a_nom = a_rl + a_bar
        res = self.filter.certify(s, a_nom)
        applied = res.action.astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        s1 = np.asarray(self.env.unwrapped.state, dtype=float).copy()
        check = {}
        # -- online model check (module docstring): W(s_t) is the interval the filter just used; a violation
        # widens it at once, before the next step is filtered
        if self.model_check:
            model = self.filter.model
            chk = model.check_transition(s, applied.astype(float), s1)
            check = {"model_residual": chk.residual, "model_halfwidth": chk.w_hi, "model_violation": chk.violated}
            if chk.violated:
                model.widen(chk)
        rec = StepRecord(s, s1, a_rl, a_bar, a_nom, res.action, float(reward), res.barrier_value, res.margin,
                         res.intervened, res.certified, res.fallback, res.solver_failure, res.slack,
                         bool(info.get("unsafe", False)), res.solve_time_s, res.status, **check)
        self.records.append(rec)
        info = dict(info)
        info.update(check)
        info.update(a_rl=a_rl, a_bar=a_bar, a_nom=a_nom, a_cbf=rec.a_cbf, action=res.action,
                    intervened=res.intervened, certified=res.certified, barrier=res.barrier_value,
                    margin=res.margin, fallback=res.fallback, solver_failure=res.solver_failure,
                    filter_time_ms=1e3 * res.solve_time_s, filter_status=res.status)
        return obs, reward, terminated, truncated, info
