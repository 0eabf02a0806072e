"""The safety layer: a `gymnasium.Wrapper` that turns the RL action into a filtered, applied action.

    a_nom = a_RL + abar_phi(s_t);   a_t = filter.certify(s_t, a_nom).action;   s_{t+1} = plant(s_t, a_t)

It needs the true state (`env.unwrapped.state`), which an `ActionWrapper` never sees, so any agent can
use it. Every step's decision is returned in `info` and kept as a `StepRecord` for the runner.

The plant's state is wrapped once per step with the system's `wrap_state` (its periodic coordinates,
sosrl.systems.base): the compensator, the filter, the model check and the `StepRecord` (`state`,
`next_state`) all see `s_t` and `s_{t+1}` in the wrapped chart; the plant keeps its own continuous state.

Each step is certified, recovering (it started outside the filter's certified set: `StepRecord.recovering`,
`info["recovering"]`; never certified) or neither, as the filter contract defines them (sosrl.filters.base).

With `model_check=True` the layer also checks the filter's model online (docs/guarantees.md): after the step, the
observed residual `disturbance_target(s_t, a_t, s_{t+1})` minus the model's mean at `(s_t, a_t)` is
compared with the interval `W(s_t)` the step was filtered with. A residual outside is a model violation
(`StepRecord.model_violation`, `info["model_violation"]`): that step's certificate rested on an interval
that missed the plant, so its guarantee is void, and the model widens `W` at once (the response rule of
sosrl.models.learned) before the next step is filtered. A filter whose certificate assumes a wider interval
than the one it chose the action with (`SafetyFilter.certificate_k_delta`, the QP filter's `certify_k_delta`)
has its certified steps checked against that wider interval too: `StepRecord.certificate_violation`,
`info["certificate_violation"]` (a certified step whose guarantee is void; the widening still follows the model's
own check).

The reward handed to the agent may be shaped for training only: `k (r_t - c ||a_CBF||^2)` with
`intervention_penalty = c` and `reward_scale = k` (0 and 1: the environment's reward). `info["env_reward"]` and every `StepRecord`
keep the environment's own reward, which is what every reported return sums.

`ObservationFeatures` chooses what the agent observes: the env's own observation or the true state,
optionally divided component-wise by a scale. `ProposalBox` narrows the box the agent proposes in (its normalised
output then spans the part of the actuator box that is of use) and passes its actions on unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from sosrl.filters.base import FilterResult, SafetyFilter


@dataclass(frozen=True)
class StepRecord:
    state: np.ndarray  # s_t (before the step)
    next_state: np.ndarray  # s_{t+1}
    a_rl: np.ndarray
    a_bar: np.ndarray
    a_nom: np.ndarray
    action: np.ndarray  # applied
    reward: float  # the environment's reward (never shaped)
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
    penalty: float = 0.0  # intervention penalty subtracted from the agent's training reward
    #: the step started outside the filter's certified set (sosrl.filters.base); `certified` is then False
    recovering: bool = False
    #: a certified step whose residual lay outside the interval its certificate assumed (the model's W, or the
    #: wider one of the filter's `certificate_k_delta`): its guarantee is void. None: `model_violation and
    #: certified` (the certificate assumed the model's own W)
    certificate_violation: bool | None = None
    #: the nominal action came from the layer's excitation policy, not the agent (sosrl.excitation)
    excited: bool = False

    def __post_init__(self):
        if self.certificate_violation is None:
            object.__setattr__(self, "certificate_violation", bool(self.model_violation and self.certified))

    @property
    def a_cbf(self) -> np.ndarray:
        return self.action - self.a_nom


@dataclass(frozen=True)
class Proposal:
    """A step's nominal action before the filter (`SafetyLayer.propose`): the wrapped state s, the agent's a_RL,
    the compensator's abar_phi(s) and their sum a_nom = a_RL + abar_phi(s). Shapes: state (n,), actions (m,)."""

    state: np.ndarray
    a_rl: np.ndarray
    a_bar: np.ndarray
    a_nom: np.ndarray
    excited: bool = False


class SafetyLayer(gym.Wrapper):
    """Compose compensator + filter around an env whose `unwrapped.state` is the true state.

    `model_check`: the online model check (module docstring). `intervention_penalty` c >= 0 and `reward_scale`
    k > 0: the agent's reward is `k (r - c ||a_CBF||^2)` (training only). `excitation` (None: off), a callable
    `state -> action` set between episodes by the runner (sosrl.excitation): while it is set, its action replaces
    the nominal action of every step (`info["excited"]`).
    """

    def __init__(
        self,
        env: gym.Env,
        safety_filter: SafetyFilter,
        compensator=None,
        model_check: bool = False,
        intervention_penalty: float = 0.0,
        reward_scale: float = 1.0,
    ):
        super().__init__(env)
        if not (np.isfinite(intervention_penalty) and intervention_penalty >= 0):
            raise ValueError(f"agent.intervention_penalty must be a finite number >= 0, got {intervention_penalty!r}")
        self.filter = safety_filter
        self.compensator = compensator
        self.model_check = bool(model_check)
        self.intervention_penalty = float(intervention_penalty)
        if not (np.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"agent.reward_scale must be a finite number > 0, got {reward_scale!r}")
        self.reward_scale = float(reward_scale)
        self.records: list[StepRecord] = []
        self.finished: list[list[StepRecord]] = []
        self.excitation = None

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

    def _compensation(self, s: np.ndarray, a_rl: np.ndarray) -> np.ndarray:
        if self.compensator is None:
            return np.zeros_like(a_rl)
        output = getattr(self.compensator, "output", None)  # Compensator.output applies its `opposing` rule
        return np.asarray(output(s, a_rl) if output is not None else self.compensator.predict(s), float)

    def _check_model(self, s, applied, s1, certified: bool) -> dict:
        """The online model check (module docstring): W(s_t) is the interval the filter just used; a violation
        widens it at once, before the next step is filtered. A certified step is also checked against the wider
        interval its certificate assumed, when the filter's differs from the model's."""
        model = self.filter.model
        chk = model.check_transition(s, applied, s1)
        void = chk.violated
        kc = self.filter.certificate_k_delta
        if certified and kc != float(model.k_delta):
            void = model.check_transition(s, applied, s1, k_delta=kc).violated
        if chk.violated:
            model.widen(chk)
        return {
            "model_residual": chk.residual,
            "model_halfwidth": chk.w_hi,
            "model_violation": chk.violated,
            "certificate_violation": bool(void and certified),
        }

    def step(self, action):
        prop = self.propose(action)
        return self.apply(prop, self.filter.certify(prop.state, prop.a_nom))

    def propose(self, action) -> Proposal:
        """The first half of `step`: the checks, the (wrapped) state and the nominal action a_RL + abar_phi(s) the
        filter is to certify; nothing is applied. `apply` takes it with the filter's answer (a vectorised env
        certifies many proposals in one `filter_batch` call between the two)."""
        plant = self.env.unwrapped
        if hasattr(plant, "check_can_step"):  # the package's env: its ordering and action checks come first
            plant.check_can_step()
            plant.check_action(action)
        a_rl = np.asarray(action, dtype=float).reshape(-1)
        if not np.all(np.isfinite(a_rl)):
            raise ValueError(f"safety layer: the agent proposed a non-finite action {a_rl!r}")
        s = np.asarray(self.env.unwrapped.state, dtype=float).copy()
        if not np.all(np.isfinite(s)):
            raise ValueError(f"safety layer: the plant state is non-finite {s!r}")
        s = self.filter.system.wrap_state(s)  # once per step, for everything below (module docstring)
        a_bar = self._compensation(s, a_rl)
        if self.excitation is not None:
            a_nom = np.asarray(self.excitation(s), dtype=float).reshape(a_rl.shape)
            return Proposal(s, a_nom - a_bar, a_bar, a_nom, excited=True)
        return Proposal(s, a_rl, a_bar, a_rl + a_bar)

    def apply(self, prop: Proposal, res: FilterResult):
        """The second half of `step`: apply the filter's answer `res` for `prop` to the plant, check the model,
        record the step; returns what `step` returns."""
        s, a_rl, a_bar, a_nom = prop.state, prop.a_rl, prop.a_bar, prop.a_nom
        system = self.filter.system
        applied = res.action.astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        s1 = system.wrap_state(np.asarray(self.env.unwrapped.state, dtype=float))
        check = self._check_model(s, applied.astype(float), s1, res.certified) if self.model_check else {}
        a_cbf = res.action - a_nom
        penalty = self.intervention_penalty * float(a_cbf @ a_cbf) if self.intervention_penalty else 0.0
        rec = StepRecord(
            s,
            s1,
            a_rl,
            a_bar,
            a_nom,
            res.action,
            float(reward),
            res.barrier_value,
            res.margin,
            res.intervened,
            res.certified,
            res.fallback,
            res.solver_failure,
            res.slack,
            bool(info.get("unsafe", False)),
            res.solve_time_s,
            res.status,
            **check,
            penalty=penalty,
            recovering=res.recovering,
            excited=prop.excited,
        )
        self.records.append(rec)
        info = dict(info)
        info.update(check)
        info.update(
            a_rl=a_rl,
            a_bar=a_bar,
            a_nom=a_nom,
            a_cbf=rec.a_cbf,
            action=res.action,
            intervened=res.intervened,
            certified=res.certified,
            recovering=res.recovering,
            barrier=res.barrier_value,
            margin=res.margin,
            fallback=res.fallback,
            solver_failure=res.solver_failure,
            filter_time_ms=1e3 * res.solve_time_s,
            filter_status=res.status,
            env_reward=float(reward),
            intervention_penalty=penalty,
            excited=prop.excited,
        )
        shaped = float(reward) - penalty if penalty else reward
        if self.reward_scale != 1.0:
            shaped = self.reward_scale * float(shaped)
        return obs, shaped, terminated, truncated, info


OBSERVATIONS = ("env", "state")


class ObservationFeatures(gym.ObservationWrapper):
    """The agent's observation: "env" (the wrapped env's own) or "state" (`env.unwrapped.state`), / `scale`.

    `scale` (empty: none) divides the features component-wise; its length must match theirs.
    """

    def __init__(self, env: gym.Env, features: str = "env", scale=()):
        super().__init__(env)
        if features not in OBSERVATIONS:
            raise ValueError(f"agent.observation must be one of {', '.join(OBSERVATIONS)}; got {features!r}")
        self.features = features
        if features == "env":
            low, high = np.asarray(env.observation_space.low, float), np.asarray(env.observation_space.high, float)
        else:
            n = np.asarray(env.unwrapped.state).reshape(-1).size
            low, high = np.full(n, -np.inf), np.full(n, np.inf)
        scale = np.asarray(scale, float).reshape(-1)
        if scale.size == 0:
            scale = np.ones(low.size)
        if scale.size != low.size:
            raise ValueError(
                f"agent.observation_scale has {scale.size} entries, the {features!r} observation "
                f"has {low.size} components"
            )
        if not np.all(np.isfinite(scale) & (scale > 0)):
            raise ValueError(f"agent.observation_scale must hold positive finite numbers, got {scale.tolist()}")
        self.scale = scale
        self.observation_space = gym.spaces.Box(
            (low / scale).astype(np.float32), (high / scale).astype(np.float32), dtype=np.float32
        )

    def observation(self, observation):
        x = observation if self.features == "env" else self.env.unwrapped.state
        return (np.asarray(x, float).reshape(-1) / self.scale).astype(np.float32)


class ProposalBox(gym.Wrapper):
    """The agent's action box: the wrapped env's box centre +- `scale` times its half-width (`scale`: one fraction in
    (0, 1] for every component or one per component). Actions pass through unchanged: the layer below filters them
    and may apply any action of the actuator box.

    >>> import sosrl
    >>> env = ProposalBox(sosrl.make_safe_env("car-following", filter="none"), [0.1])
    >>> env.action_space.low.tolist(), env.action_space.high.tolist()
    ([-10.0], [10.0])
    """

    def __init__(self, env: gym.Env, scale):
        super().__init__(env)
        low, high = np.asarray(env.action_space.low, float), np.asarray(env.action_space.high, float)
        s = np.asarray(scale, float).reshape(-1)
        if s.size == 1:
            s = np.full(low.size, s[0])
        if s.size != low.size:
            raise ValueError(f"agent.action_scale has {s.size} entries, the action has {low.size} components")
        if not np.all((s > 0) & (s <= 1)):
            raise ValueError(f"agent.action_scale must hold fractions in (0, 1], got {s.tolist()}")
        self.scale = s
        centre, half = 0.5 * (low + high), 0.5 * (high - low)
        self.action_space = gym.spaces.Box(
            (centre - s * half).astype(np.float32), (centre + s * half).astype(np.float32), dtype=np.float32
        )
