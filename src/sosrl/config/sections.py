"""The typed sections of a run configuration: the agent, the learned model and the compensator.

Keys equal the constructor arguments they feed; `validate()` raises a ValueError that names the key.
"""

from __future__ import annotations

from dataclasses import dataclass

from sosrl.config.values import choice as _choice
from sosrl.config.values import nonneg as _nonneg
from sosrl.config.values import positive as _positive

AGENTS = ("ddpg", "td3", "sac")
REPLAY_ACTIONS = ("agent", "applied", "applied_minus_compensator")
NOISE_KINDS = ("ou", "gaussian", "none")
OBSERVATIONS = ("env", "state")
COMPENSATOR_TARGETS = ("total", "correction")
COMPENSATOR_OPPOSING = ("allow", "zero", "clip")


@dataclass(frozen=True)
class AgentConfig:
    """Stable-Baselines3 agent and what it learns from; defaults are the paper's DDPG (docs/method.md, 'Learning loop').

    Exploration noise (ddpg, td3; SAC explores with its stochastic policy and ignores these keys):
    `noise_kind` "ou" (Ornstein-Uhlenbeck, the paper's) or "gaussian" or "none", standard deviation
    `noise_sigma` in the agent's normalised action units ([-1, 1] = the action box), decayed linearly to
    `noise_final_sigma` over the first `noise_decay_steps` environment steps (0: never decayed).
    `replay_action`: the action stored in the replay buffer, "agent" (the agent's own action: Cheng's
    and the paper's choice), "applied" (what the safety layer applied) or "applied_minus_compensator"
    (applied minus the compensator's output: the agent-coordinate action that was effectively applied).
    `reward_scale` k > 0 multiplies the *training* reward (the agent sees k (r - c ||a_CBF||^2); a system sets
    it where its rewards are far from order one: its `preset_overrides`).
    `intervention_penalty` c shapes the *training* reward only: r - c * ||a_CBF||^2; every reported
    return is the environment's reward. `replay_proposal`: on every step where the filter intervened, the
    buffer also stores the agent's own (noisy) proposal with the same next state and the training reward
    minus `proposal_penalty` * ||a_CBF||^2 (the shield's punished proposal: the critic learns what proposing
    an unsafe action leads to, instead of extrapolating from actions it never saw applied). `observation`: what the agent sees, "env" (the env's own
    observation) or "state" (the true state), each component divided by `observation_scale` (empty:
    unscaled). `action_scale` (empty: the whole action box): the agent proposes in the box's centre +- this
    fraction of its half-width, one entry for every component or one per component, each in (0, 1]; the filter
    still applies any action of the actuator box, and the replay buffer stores applied actions in the agent's
    normalised units (so up to 1 / action_scale). A system whose useful actions are a small part of its box sets it
    in its `preset_overrides` (the agent's normalised output then spans them, and `noise_sigma` is in the same
    units). `target_policy_noise`, `target_noise_clip` (TD3 only): the standard deviation and the clip of
    the target policy's smoothing noise, in the same normalised action units as `noise_sigma` (SB3's 0.2 and
    0.5 by default; a system whose useful actions are a small part of its action box may set them in its own
    `preset_overrides`: no shipped system does, since on car-following they made no difference beyond a seed's
    noise, docs/results.md).

    kind: the algorithm, "ddpg", "td3" or "sac" (TD3 and SAC keep SB3's defaults for their other settings).
    actor_layers, critic_layers: hidden layer sizes of the actor and the critic. actor_lr, critic_lr: their
    Adam learning rates. tau: the target networks' soft-update rate. gamma: the discount factor. batch_size,
    buffer_size: SB3's minibatch and replay buffer sizes. learning_starts: environment steps before the first
    training phase. torch_threads: torch's threads in the run's process.
    """

    kind: str = "ddpg"
    actor_layers: tuple[int, ...] = (400, 300)
    critic_layers: tuple[int, ...] = (400, 300)
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    tau: float = 0.001
    gamma: float = 0.99
    batch_size: int = 64
    buffer_size: int = 1_000_000
    learning_starts: int = 200
    train_freq: int = 1  # environment steps between two training phases
    gradient_steps: int = 1  # gradient steps per training phase
    noise_kind: str = "ou"
    noise_sigma: float = 0.3  # in the agent's normalised action units ([-1, 1] = the action box)
    noise_theta: float = 0.15  # OU only
    noise_dt: float = 0.01  # OU only
    noise_final_sigma: float = 0.0
    noise_decay_steps: int = 0  # 0: sigma stays noise_sigma
    replay_action: str = "agent"
    intervention_penalty: float = 0.0
    reward_scale: float = 1.0
    replay_proposal: bool = False
    proposal_penalty: float = 0.0
    observation: str = "env"
    observation_scale: tuple[float, ...] = ()
    action_scale: tuple[float, ...] = ()  # fractions of the action box's half-width (empty: the whole box)
    target_policy_noise: float = 0.2  # TD3 only, in the normalised action units
    target_noise_clip: float = 0.5  # TD3 only, in the normalised action units
    torch_threads: int = 1

    def validate(self) -> None:
        _choice("agent.kind", self.kind, AGENTS)
        _choice("agent.replay_action", self.replay_action, REPLAY_ACTIONS)
        _choice("agent.noise_kind", self.noise_kind, NOISE_KINDS)
        _choice("agent.observation", self.observation, OBSERVATIONS)
        for k in ("actor_lr", "critic_lr", "tau", "noise_dt", "reward_scale"):
            _positive(f"agent.{k}", getattr(self, k))
        for k in (
            "noise_sigma",
            "noise_theta",
            "noise_final_sigma",
            "intervention_penalty",
            "proposal_penalty",
            "target_policy_noise",
            "target_noise_clip",
        ):
            _nonneg(f"agent.{k}", getattr(self, k))
        if not isinstance(self.replay_proposal, bool):
            raise ValueError(f"agent.replay_proposal must be true or false, got {self.replay_proposal!r}")
        if self.replay_proposal and self.replay_action == "agent":
            raise ValueError(
                "agent.replay_proposal stores the agent's proposal beside the applied action: it needs "
                "agent.replay_action applied or applied_minus_compensator, not agent"
            )
        if not 0 < self.gamma <= 1:
            raise ValueError(f"agent.gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"agent.tau must be in (0, 1], got {self.tau}")
        for k in ("batch_size", "buffer_size", "torch_threads", "train_freq", "gradient_steps"):
            _positive(f"agent.{k}", getattr(self, k))
        _nonneg("agent.learning_starts", self.learning_starts)
        _nonneg("agent.noise_decay_steps", self.noise_decay_steps)
        for k in ("actor_layers", "critic_layers"):
            if not getattr(self, k) or any(n < 1 for n in getattr(self, k)):
                raise ValueError(f"agent.{k} must be a non-empty list of positive layer sizes")
        if any(not (x > 0 and x != float("inf")) for x in self.observation_scale):
            raise ValueError(
                f"agent.observation_scale must be a list of positive finite numbers (or empty), "
                f"got {list(self.observation_scale)}"
            )
        if any(not 0 < x <= 1 for x in self.action_scale):
            raise ValueError(
                f"agent.action_scale must be a list of fractions in (0, 1] (or empty), got {list(self.action_scale)}"
            )


@dataclass(frozen=True)
class ModelConfig:
    """The learned model of the unknown term (docs/method.md; sosrl.models.gp and sosrl.models.learned).

    prior_bound: null = the interval before data comes from the system's stated parameter box (the
    pendulum's `env.mass_min` .. `env.length_max`); a number = the uniform `[-prior_bound, prior_bound]`
    instead (an assumption). prior_scale: the stated magnitude of the unknown term, the GP's weight prior
    std (null = half the largest `|d|` the parameter box allows). min_signal_fraction: the floor of each GP
    term's signal std as a fraction of prior_scale (keeps the variance from collapsing away from the data).
    min_noise_level: the floor of the GP's noise variance. min_noise_fraction: null, or the floor of each GP's
    noise std as a fraction of its direction's prior scale (the larger of the two floors applies; the floor
    bounds how precisely data determine the basis weights, hence how narrow the interval stays away from
    the data, and a fraction keeps it in each direction's units). margin_factor: the online model check's
    widening, `margin += margin_factor * excess`; forget_on_change: drop the transitions from before a
    detected plant change (rule 4 of sosrl.models.learned). action_grid: kept
    so that older configuration files load; W is exact over the action box and uses no grid.

    learn: false keeps the prior interval for the whole run (the GP is never fitted). k_delta: the interval's
    half-width in posterior standard deviations. mean_degree, action_mean_degree: the degrees of the GP's
    polynomial mean in the state and of its action gain. max_points: the GP's data are subsampled to this
    many transitions. min_points: transitions needed before the GP replaces the prior. min_halfwidth: the
    floor of the interval's half-width, in the unknown term's units, capped at 1% of the largest term the prior
    allows per direction (so that it never swamps a small term: a system in other units keeps a proportionate
    floor). optimize_every: the GP's hyperparameters are re-optimised on the first
    fits and then every this many fits (in between, the refit keeps the last hyperparameters).
    """

    learn: bool = True
    k_delta: float = 2.0
    prior_bound: float | None = None
    mean_degree: int = 3
    action_mean_degree: int = 0
    max_points: int = 300
    min_points: int = 20
    min_halfwidth: float = 0.01
    action_grid: int = 5
    optimize_every: int = 10
    prior_scale: float | None = None
    min_signal_fraction: float = 0.02
    min_noise_level: float = 1e-8
    min_noise_fraction: float | None = None
    margin_factor: float = 2.0
    forget_on_change: bool = True

    def validate(self) -> None:
        _positive("model.k_delta", self.k_delta)
        if self.prior_bound is not None:
            _nonneg("model.prior_bound", self.prior_bound)
        if self.prior_scale is not None:
            _positive("model.prior_scale", self.prior_scale)
        _positive("model.min_signal_fraction", self.min_signal_fraction)
        if not self.min_signal_fraction < 10:
            raise ValueError(
                f"model.min_signal_fraction must be below 10 (the signal std's upper bound is 10 "
                f"prior_scale), got {self.min_signal_fraction!r}"
            )
        _positive("model.min_noise_level", self.min_noise_level)
        if not self.min_noise_level < 1e-3:
            raise ValueError(
                f"model.min_noise_level must be below 1e-3 (the initial noise variance), got {self.min_noise_level!r}"
            )
        if self.min_noise_fraction is not None:
            _positive("model.min_noise_fraction", self.min_noise_fraction)
            if not self.min_noise_fraction < 1:
                raise ValueError(f"model.min_noise_fraction must be below 1, got {self.min_noise_fraction!r}")
        _positive("model.margin_factor", self.margin_factor)
        if self.margin_factor < 1:
            raise ValueError(f"model.margin_factor must be >= 1, got {self.margin_factor!r}")
        _nonneg("model.mean_degree", self.mean_degree)
        _nonneg("model.action_mean_degree", self.action_mean_degree)
        _positive("model.max_points", self.max_points)
        _positive("model.min_points", self.min_points)
        _nonneg("model.min_halfwidth", self.min_halfwidth)
        _positive("model.optimize_every", self.optimize_every)
        if self.action_grid < 2:
            raise ValueError(f"model.action_grid must be >= 2, got {self.action_grid}")


@dataclass(frozen=True)
class CompensatorConfig:
    """The MLP `abar_phi(s)` that learns the accumulated CBF corrections (Cheng et al.'s boosting term).

    `target`: what it is refit on at each visited state, "total" (its own output there plus the filter's
    correction, `abar_phi(s) + a_CBF(s)`: Cheng et al.'s accumulated correction) or "correction" (the
    filter's correction `a_CBF(s)` alone). `opposing`: its output where it opposes the actor's action
    (opposite signs), "allow" (unchanged), "zero" (dropped) or "clip" (limited to `|a_RL|`, so that
    `a_RL + abar_phi` never reverses the actor's sign).

    enabled: whether a filtered run uses the compensator (a run without a filter never does). hidden_layers:
    the MLP's hidden layer sizes. max_points: it is refit on the most recent this many visited states.
    max_iter, learning_rate_init: scikit-learn `MLPRegressor`'s iterations and initial learning rate per fit.
    max_output: the bound of its output, in action units (null: the action box's half-width, per component).
    """

    enabled: bool = True
    hidden_layers: tuple[int, ...] = (30, 20)
    max_points: int = 4000
    max_iter: int = 200
    learning_rate_init: float = 1e-3
    max_output: float | None = None
    target: str = "total"
    opposing: str = "allow"

    def validate(self) -> None:
        if not self.hidden_layers or any(n < 1 for n in self.hidden_layers):
            raise ValueError("compensator.hidden_layers must be a non-empty list of positive sizes")
        _positive("compensator.max_points", self.max_points)
        _positive("compensator.max_iter", self.max_iter)
        _positive("compensator.learning_rate_init", self.learning_rate_init)
        if self.max_output is not None:
            _nonneg("compensator.max_output", self.max_output)
        _choice("compensator.target", self.target, COMPENSATOR_TARGETS)
        _choice("compensator.opposing", self.opposing, COMPENSATOR_OPPOSING)
