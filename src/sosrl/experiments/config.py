"""Run configuration: strict dataclasses, algorithm presets, YAML files and `key=value` overrides.

Keys equal the constructor arguments they feed. An unknown key, a wrong type or an out-of-range value
is a `ValueError` that names the key and what is allowed, raised before any work starts.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import inspect
import json
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from sosrl.systems import env_ids, system_spec

ALGOS = ("ddpg", "ddpg-qp", "ddpg-sosp")
#: the system a run uses unless `env_id` (or `--system`) says otherwise
DEFAULT_ENV_ID = "sosrl/SafePendulum-v0"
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
    `noise_sigma` in the agent's normalised action units ([-1, 1] = the torque box), decayed linearly to
    `noise_final_sigma` over the first `noise_decay_steps` environment steps (0: never decayed).
    `replay_action`: the action stored in the replay buffer, "agent" (the agent's own action: Cheng's
    and the paper's choice), "applied" (what the safety layer applied) or "applied_minus_compensator"
    (applied minus the compensator's output: the agent-coordinate action that was effectively applied).
    `intervention_penalty` c shapes the *training* reward only: r - c * ||a_CBF||^2; every reported
    return is the environment's reward. `replay_proposal`: on every step where the filter intervened, the
    buffer also stores the agent's own (noisy) proposal with the same next state and the training reward
    minus `proposal_penalty` * ||a_CBF||^2 (the shield's punished proposal: the critic learns what proposing
    an unsafe action leads to, instead of extrapolating from actions it never saw applied). `observation`: what the agent sees, "env" (the env's own
    observation) or "state" (the true state), each component divided by `observation_scale` (empty:
    unscaled).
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
    noise_sigma: float = 0.3  # in the agent's normalised action units ([-1, 1] = the torque box)
    noise_theta: float = 0.15  # OU only
    noise_dt: float = 0.01  # OU only
    noise_final_sigma: float = 0.0
    noise_decay_steps: int = 0  # 0: sigma stays noise_sigma
    replay_action: str = "agent"
    intervention_penalty: float = 0.0
    replay_proposal: bool = False
    proposal_penalty: float = 0.0
    observation: str = "env"
    observation_scale: tuple[float, ...] = ()
    torch_threads: int = 1

    def validate(self) -> None:
        _choice("agent.kind", self.kind, AGENTS)
        _choice("agent.replay_action", self.replay_action, REPLAY_ACTIONS)
        _choice("agent.noise_kind", self.noise_kind, NOISE_KINDS)
        _choice("agent.observation", self.observation, OBSERVATIONS)
        for k in ("actor_lr", "critic_lr", "tau", "noise_dt"):
            _positive(f"agent.{k}", getattr(self, k))
        for k in ("noise_sigma", "noise_theta", "noise_final_sigma", "intervention_penalty", "proposal_penalty"):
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
    """

    enabled: bool = True
    hidden_layers: tuple[int, ...] = (30, 20)
    max_points: int = 4000
    max_iter: int = 200
    learning_rate_init: float = 1e-3
    max_output: float = 15.0
    target: str = "total"
    opposing: str = "allow"

    def validate(self) -> None:
        if not self.hidden_layers or any(n < 1 for n in self.hidden_layers):
            raise ValueError("compensator.hidden_layers must be a non-empty list of positive sizes")
        _positive("compensator.max_points", self.max_points)
        _positive("compensator.max_iter", self.max_iter)
        _positive("compensator.learning_rate_init", self.learning_rate_init)
        _nonneg("compensator.max_output", self.max_output)
        _choice("compensator.target", self.target, COMPENSATOR_TARGETS)
        _choice("compensator.opposing", self.opposing, COMPENSATOR_OPPOSING)


@dataclass(frozen=True)
class RunConfig:
    algo: str = "ddpg-qp"
    recipe: str = "paper"  # the named learning recipe the run was resolved with (RECIPES)
    seed: int = 0
    episodes: int = 150
    env_id: str = DEFAULT_ENV_ID
    env: object = field(default_factory=lambda: system_spec(DEFAULT_ENV_ID).cls.make_params())  # the system's params
    agent: AgentConfig = field(default_factory=AgentConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    compensator: CompensatorConfig = field(default_factory=CompensatorConfig)
    filter: dict = field(default_factory=dict)  # kind + the filter constructor's keyword arguments
    barrier: dict = field(default_factory=dict)  # re-synthesis options for the SOS filter
    save_steps: bool = True
    checkpoint_every: int = 1

    def validate(self) -> None:
        _choice("algo", self.algo, ALGOS)
        _choice("recipe", self.recipe, tuple(RECIPES))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {self.episodes!r}")
        _positive("checkpoint_every", self.checkpoint_every)
        _choice("env_id", self.env_id, env_ids())
        if not isinstance(self.env, system_spec(self.env_id).cls.params_class):
            raise ValueError(f"env must hold the parameters of {self.env_id}, got {type(self.env).__name__}")
        self.agent.validate()
        self.model.validate()
        self.compensator.validate()
        _validate_filter(self.filter)
        _validate_barrier(self.barrier)

    def to_dict(self) -> dict:
        return _plain(dataclasses.asdict(self))

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


#: per-algorithm defaults: the filter, and whether the compensator is used
PRESETS = {
    "ddpg": {"filter": {"kind": "none"}, "compensator.enabled": False},
    "ddpg-qp": {"filter": {"kind": "qp"}, "model.k_delta": 1.5},  # Cheng et al.: k_d = 1.5
    "ddpg-sosp": {
        "filter": {"kind": "sos"},
        # round limits make the barriers, hence the run, reproducible; the budgets only guard
        "barrier": {
            "resynthesize": True,
            "degree": 2,
            "controller_degree": 1,
            "initial_budget_s": 120.0,
            "update_budget_s": 60.0,
            "initial_max_rounds": 20,
            "update_max_rounds": 6,
            "resynthesize_at": [1, 3, 10, 30, 100],
            "warm_start": None,  # None: the system's
            # switched backup law, walls at rate 1: C about 87% of the kernel (60% without)
            "regions": 3,
            "wall_gamma": 1.0,
            # certificates for the bound widened by a quarter of its half-width per side: a
            # refit that moves the bound less than that needs no re-certification
            "bound_headroom": 0.25,
        },
    },
}


#: the td3 recipe's settings (chosen from the ablation: benchmarks/ablation.py, README "Recipes"): TD3 with small
#: networks, SB3-like rates, Gaussian exploration decayed to 0 over the first 20,000 steps, and the
#: agent-coordinate action that was effectively applied (applied minus the compensator) in the replay buffer
_TD3 = {
    "agent.kind": "td3",
    "agent.actor_layers": [64, 64],
    "agent.critic_layers": [64, 64],
    "agent.actor_lr": 1e-3,
    "agent.critic_lr": 1e-3,
    "agent.tau": 0.005,
    "agent.batch_size": 256,
    "agent.noise_kind": "gaussian",
    "agent.noise_sigma": 0.1,
    "agent.noise_final_sigma": 0.0,
    "agent.noise_decay_steps": 20000,
    "agent.replay_action": "applied_minus_compensator",
}
#: learning recipes: what the agent learns from and how, applied alike to every algorithm (a fair comparison).
#: `paper` is the paper's setting exactly (the defaults above); see the README's recipes section.
RECIPES: dict[str, dict] = {
    "paper": {},
    "td3": _TD3,
    # td3 with the compensator refit on the filter's correction alone: its output fades where the filter stops
    # correcting (with the accumulated target it keeps the early, small-set corrections and the actor pushes
    # against it); the default before td3-proposal
    "td3-correction": {**_TD3, "compensator.target": "correction"},
    # td3-correction with the agent's own proposal replayed beside the applied action on intervened steps (the
    # shield's proposal, reward unchanged): the critic sees where an outward push leads instead of extrapolating
    # to it; the default (README "Recipes")
    "td3-proposal": {**_TD3, "compensator.target": "correction", "agent.replay_proposal": True},
}
#: one line per recipe, for reports and `--help`
RECIPE_NOTES: dict[str, str] = {
    "paper": "the paper's DDPG: 400-300 networks, Adam 1e-4 / 1e-3, tau 0.001, batch 64, OU noise sigma 0.3 never "
    "decayed, the agent's own action in the replay buffer, the compensator on",
    "td3": "TD3 64-64, Adam 1e-3, tau 0.005, batch 256, Gaussian noise sigma 0.1 decayed to 0 over 20,000 steps, "
    "the applied action minus the compensator's output in the replay buffer, the compensator on",
    "td3-correction": "td3, with the compensator refit on the filter's correction a_CBF alone (not its own output "
    "plus the correction), so it fades where the filter stops correcting",
    "td3-proposal": "td3-correction, and on every intervened step the replay buffer also stores the agent's own "
    "proposal with the same next state and reward, beside the applied action",
}
#: the recipe `sosrl train` and `sosrl reproduce` run without `--recipe`
DEFAULT_RECIPE = "td3-proposal"


def make_config(
    algo: str,
    seed: int = 0,
    episodes: int = 150,
    overrides: dict | None = None,
    base: dict | None = None,
    recipe: str | None = None,
) -> RunConfig:
    """Resolve a run's configuration: defaults < recipe < algorithm preset < the system's
    `preset_overrides(algo)` < `base` (a file) < `overrides`.

    `recipe` names an entry of RECIPES (default DEFAULT_RECIPE). A `recipe` key in `base` or `overrides`
    must name the same recipe (it cannot switch recipes half-way through the resolution).
    """
    _choice("algo", algo, ALGOS)
    recipe = DEFAULT_RECIPE if recipe is None else recipe
    _choice("recipe", recipe, tuple(RECIPES))
    data = {"algo": algo, "seed": seed, "episodes": episodes, "recipe": recipe}
    tree = _plain(dataclasses.asdict(RunConfig()))
    tree.update(data)
    # the system first: its parameters are the `env` section the other layers refine
    env_id = (overrides or {}).get("env_id", (base or {}).get("env_id", tree["env_id"]))
    if env_id not in env_ids():
        raise ValueError(f"env_id must be one of {', '.join(env_ids())}; got {env_id!r}")
    tree["env_id"] = env_id
    tree["env"] = _plain(dataclasses.asdict(system_spec(env_id).cls.make_params()))
    for k, v in RECIPES[recipe].items():
        _set_dotted(tree, k, v)
    for k, v in PRESETS[algo].items():
        _set_dotted(tree, k, v)
    for k, v in system_spec(env_id).cls.preset_overrides(algo).items():  # the system's own settings
        _set_dotted(tree, k, v)
    for src in (base or {}), (overrides or {}):
        flat = _flatten(src) if src is base else src
        if "recipe" in flat and flat["recipe"] != recipe:
            raise ValueError(
                f"recipe {flat['recipe']!r} in the configuration differs from the chosen recipe "
                f"{recipe!r}: choose the recipe with --recipe"
            )
        for k, v in flat.items():
            _set_dotted(tree, k, v)
    cfg = from_dict(tree)
    cfg.validate()
    return cfg


def from_dict(tree: dict) -> RunConfig:
    return _build(RunConfig, tree, "")


def load_config_file(path: str | Path) -> dict:
    p = Path(path)
    if not p.exists():
        raise ValueError(f"config file {p} does not exist")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as err:
        raise ValueError(f"config file {p} is not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {p} must hold a mapping of keys")
    return data


def with_system(overrides: dict, system: str | None) -> dict:
    """`overrides` with `env_id` set from a `--system` name or id (the default system adds nothing).

    ValueError when `--set env_id=...` names another system.
    """
    if system is None:
        return overrides
    env_id = system_spec(system).env_id
    if "env_id" in overrides and overrides["env_id"] != env_id:
        raise ValueError(f"--system {system} and --set env_id={overrides['env_id']} name different systems")
    if env_id == DEFAULT_ENV_ID and "env_id" not in overrides:
        return overrides
    return {**overrides, "env_id": env_id}


def parse_overrides(items: list[str]) -> dict:
    """`key=value` strings -> {key: value}; values are YAML scalars or lists (never evaluated as code)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k:
            raise ValueError(f"--set expects key=value, got {item!r}")
        try:
            out[k] = yaml.safe_load(v)
        except yaml.YAMLError:
            out[k] = v
    return out


# -- internals ------------------------------------------------------------------------------------
def _choice(key, value, allowed):
    if value not in allowed:
        raise ValueError(f"{key} must be one of {', '.join(map(str, allowed))}; got {value!r}")


def _positive(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v != v:
        raise ValueError(f"{key} must be > 0, got {v!r}")


def _nonneg(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
        raise ValueError(f"{key} must be >= 0, got {v!r}")


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and key not in ("filter", "barrier") and not prefix.startswith(("filter.", "barrier.")):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _set_dotted(tree: dict, key: str, value) -> None:
    value = copy.deepcopy(value)  # never alias a preset's or the caller's objects
    parts = key.split(".")
    node = tree
    for i, p in enumerate(parts[:-1]):
        if p not in node or not isinstance(node[p], dict):
            raise ValueError(f"unknown config key {key!r} (no section {'.'.join(parts[: i + 1])!r})")
        node = node[p]
    last = parts[-1]
    free = parts[0] in ("filter", "barrier") and len(parts) >= 2
    if last not in node and not free:
        section = ".".join(parts[:-1]) or "top level"
        raise ValueError(f"unknown config key {key!r}; known keys in {section}: {', '.join(sorted(node))}")
    if isinstance(node.get(last), dict) and isinstance(value, dict):
        node[last] = {**node[last], **value} if free else value
    else:
        node[last] = value


def _build(cls, data: dict, prefix: str):
    if not isinstance(data, dict):
        raise ValueError(f"config section {prefix.rstrip('.') or 'top level'} must be a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown config key {prefix}{sorted(unknown)[0]!r}; known: {', '.join(sorted(names))}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        tp = hints[f.name]
        if cls is RunConfig and f.name == "env":  # the params dataclass of the run's system
            env_id = data.get("env_id", DEFAULT_ENV_ID)
            _choice("env_id", env_id, env_ids())
            tp = system_spec(env_id).cls.params_class
        kwargs[f.name] = _coerce(tp, data[f.name], prefix + f.name)
    try:
        return cls(**kwargs)
    except ValueError:
        raise
    except TypeError as err:
        raise ValueError(f"bad config section {prefix.rstrip('.')}: {err}") from None


def _coerce(tp, v, key):
    if dataclasses.is_dataclass(tp):
        return _build(tp, v, key + ".")
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{key} must be true or false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                return int(v)
            raise ValueError(f"{key} must be an integer, got {v!r}")
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{key} must be a number, got {v!r}")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise ValueError(f"{key} must be a string, got {v!r}")
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise ValueError(f"{key} must be a list, got {v!r}")
        item = typing.get_args(tp)[0]
        return tuple(_coerce(item, x, key) for x in v)
    if tp is dict or origin is dict:
        if not isinstance(v, dict):
            raise ValueError(f"{key} must be a mapping, got {v!r}")
        return dict(v)
    return v


def _validate_filter(opts: dict) -> None:
    from sosrl.filters import FILTERS

    kind = opts.get("kind")
    if kind not in FILTERS:
        raise ValueError(f"filter.kind must be one of {', '.join(sorted(FILTERS))}; got {kind!r}")
    params = inspect.signature(FILTERS[kind].__init__).parameters
    allowed = [p for p in params if p not in ("self", "system", "model")]
    for k in opts:
        if k != "kind" and k not in allowed:
            raise ValueError(f"unknown config key 'filter.{k}' for filter {kind!r}; known: {', '.join(allowed)}")


def _validate_barrier(opts: dict) -> None:
    allowed = BARRIER_KEYS
    for k in opts:
        if k not in allowed:
            raise ValueError(f"unknown config key 'barrier.{k}'; known: {', '.join(sorted(allowed))}")
    at = opts.get("resynthesize_at", [])
    if not isinstance(at, (list, tuple)) or any(isinstance(e, bool) or not isinstance(e, int) or e < 1 for e in at):
        raise ValueError(f"barrier.resynthesize_at must be a list of episode numbers >= 1, got {at!r}")
    if "degree" in opts and (not isinstance(opts["degree"], int) or not 2 <= opts["degree"] <= 8 or opts["degree"] % 2):
        raise ValueError(f"barrier.degree must be an even integer in 2..8, got {opts['degree']!r}")
    for k in ("initial_budget_s", "update_budget_s"):
        if k in opts:
            _positive(f"barrier.{k}", opts[k])
    if "regions" in opts and opts["regions"] not in (1, 3):
        raise ValueError(f"barrier.regions must be 1 or 3, got {opts['regions']!r}")
    if "bound_grid" in opts:
        bg = opts["bound_grid"]
        if (
            not isinstance(bg, (list, tuple))
            or not bg
            or any(isinstance(k, bool) or not isinstance(k, int) or k < 3 for k in bg)
        ):
            raise ValueError(f"barrier.bound_grid must be a list of node counts >= 3 (one per state), got {bg!r}")
    fp = opts.get("fixed_point_iters", 1)
    if isinstance(fp, bool) or not isinstance(fp, int) or fp < 1:
        raise ValueError(f"barrier.fixed_point_iters must be an integer >= 1, got {fp!r}")
    if not isinstance(opts.get("recertify_first", True), bool):
        raise ValueError(f"barrier.recertify_first must be true or false, got {opts['recertify_first']!r}")
    bh = opts.get("bound_headroom", 0.0)
    if isinstance(bh, bool) or not isinstance(bh, (int, float)) or not 0 <= bh <= 10:
        raise ValueError(f"barrier.bound_headroom must be a number in [0, 10], got {bh!r}")
    wg = opts.get("wall_gamma")
    if wg is not None and (isinstance(wg, bool) or not isinstance(wg, (int, float)) or not 0 < wg <= 1):
        raise ValueError(f"barrier.wall_gamma must be a number in (0, 1] or null, got {wg!r}")


#: options of the barrier re-synthesis between episodes (SOS filter): the runner's schedule keys and the
#: BarrierManager's constructor arguments
BARRIER_RUNNER_KEYS = {"resynthesize", "resynthesize_at", "warm_start"}
BARRIER_MANAGER_KEYS = {
    "degree",
    "controller_degree",
    "gamma",
    "initial_budget_s",
    "update_budget_s",
    "box_lo",
    "box_hi",
    "cheb_degree",
    "solver",
    "cache",
    "initial_max_rounds",
    "update_max_rounds",
    "regions",
    "wall_gamma",
    "bound_grid",
    "fixed_point_iters",
    "recertify_first",
    "bound_headroom",
}
BARRIER_KEYS: set[str] = BARRIER_RUNNER_KEYS | BARRIER_MANAGER_KEYS
