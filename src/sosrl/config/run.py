"""The run configuration (`config.yaml` of a result folder): RunConfig, built from a plain tree and back."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from sosrl.config.options import BarrierSection, FilterSection
from sosrl.config.presets import ALGOS, RECIPES
from sosrl.config.sections import AgentConfig, CompensatorConfig, ModelConfig
from sosrl.config.values import build_section, plain
from sosrl.config.values import choice as _choice
from sosrl.config.values import positive as _positive
from sosrl.systems import system_spec

#: the system a run uses unless `env_id` (or `--system`) says otherwise
DEFAULT_ENV_ID = "sosrl/SafePendulum-v0"


@dataclass(frozen=True)
class RunConfig:
    """One run's whole configuration: the top-level keys and the sections (`config.yaml` of a result folder).

    algo: the algorithm, "ddpg" (no filter), "ddpg-qp" (the QP filter) or "ddpg-sosp" (the SOS filter); it
    picks the preset (PRESETS). recipe: the learning recipe the run was resolved with (RECIPES). seed: the run's
    seed (the agent and its environment, hence the starts; the GPs; the compensator). episodes: episodes of the run. env_id: the
    system's Gymnasium id (`--system NAME` sets it). save_steps: write steps.csv (every step's record).
    checkpoint_every: episodes between checkpoints (the last episode always writes one).
    """

    algo: str = "ddpg-qp"
    recipe: str = "paper"  # the named learning recipe the run was resolved with (RECIPES)
    seed: int = 0
    episodes: int = 150
    env_id: str = DEFAULT_ENV_ID
    env: object = field(default_factory=lambda: system_spec(DEFAULT_ENV_ID).cls.make_params())  # the system's params
    agent: AgentConfig = field(default_factory=AgentConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    compensator: CompensatorConfig = field(default_factory=CompensatorConfig)
    filter: FilterSection = field(default_factory=lambda: FilterSection({"kind": "none"}))  # kind + its options
    barrier: BarrierSection = field(default_factory=BarrierSection)  # re-synthesis options for the SOS filter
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
        spec = system_spec(self.env_id)  # a name, id or MODULE:NAME: ValueError naming the choices
        if self.env_id != spec.ref:
            raise ValueError(f"env_id {self.env_id!r} must be the system's id {spec.ref!r}")
        if not isinstance(self.env, spec.cls.params_class):
            raise ValueError(f"env must hold the parameters of {self.env_id}, got {type(self.env).__name__}")
        self.agent.validate()
        self.model.validate()
        self.compensator.validate()
        if not isinstance(self.filter, FilterSection) or not isinstance(self.barrier, BarrierSection):
            raise ValueError("filter and barrier must be checked sections (built by make_config or from_dict)")

    def to_dict(self) -> dict:
        return plain_tree(self)

    def __reduce__(self):
        # pickled as its plain tree: unpickling resolves the system first (importing an outside system's module in
        # a pool worker or a Ray task), then rebuilds the params dataclass
        return (_restore, (self.to_dict(), _module_dir(self.env_id)))

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def from_dict(tree: dict) -> RunConfig:
    """A RunConfig from its plain tree (`to_dict`'s form, config.yaml's content): every value checked and coerced."""
    if not isinstance(tree, dict):
        raise ValueError("the configuration must be a mapping of keys")
    data = dict(tree)
    env_type = system_spec(data.get("env_id", DEFAULT_ENV_ID)).cls.params_class  # the run's system's params
    sections = {}
    for name, cls in (("filter", FilterSection), ("barrier", BarrierSection)):
        if name in data:
            value = data.pop(name)
            if not isinstance(value, dict):
                raise ValueError(f"config section {name} must be a mapping, got {value!r}")
            sections[name] = cls(value)
    cfg = build_section(RunConfig, data, "", field_types={"env": env_type})
    return dataclasses.replace(cfg, **sections) if sections else cfg


def plain_tree(obj) -> dict:
    """A configuration dataclass (RunConfig, a section, a system's params) as plain dicts, lists and scalars."""
    if isinstance(obj, (FilterSection, BarrierSection)):
        return plain(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain_tree(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    return plain(obj)


def _module_dir(env_id: str) -> str | None:
    """The folder an outside system's module was imported from (None for the package's own systems)."""
    module = system_spec(env_id).module
    mod = sys.modules.get(module) if module else None
    path = getattr(mod, "__file__", None)
    if not path:
        return None
    depth = module.count(".") + (1 if Path(path).name == "__init__.py" else 0) if module else 0
    return str(Path(path).resolve().parents[depth])


def _restore(tree: dict, module_dir: str | None) -> RunConfig:
    # the module's folder goes on the search path only if the module is not importable as it is
    if module_dir and module_dir not in sys.path:
        module = tree["env_id"].split(":", 1)[0] if ":" in tree["env_id"] else None
        if module and importlib.util.find_spec(module.split(".")[0]) is None:
            sys.path.append(module_dir)
    return from_dict(tree)
