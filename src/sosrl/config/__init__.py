"""Run configuration: strict dataclasses, algorithm presets, learning recipes, YAML files and `key=value` overrides.

Keys equal the constructor arguments they feed. An unknown key, a wrong type or an out-of-range value is a
`ValueError` that names the key and what is allowed, raised before any work starts. The sections: `agent`,
`model`, `compensator` (dataclasses, `sosrl.config.sections`), `filter` and `barrier` (typed options of the
filter and the barrier re-synthesis, `sosrl.config.options`) and the system's parameters `env`.
"""

from sosrl.config.options import BARRIER_KEYS, BARRIER_MANAGER_KEYS, BARRIER_RUNNER_KEYS, BarrierSection, FilterSection
from sosrl.config.presets import ALGOS, DEFAULT_RECIPE, PRESETS, RECIPE_NOTES, RECIPES
from sosrl.config.resolve import make_config, with_system
from sosrl.config.run import DEFAULT_ENV_ID, RunConfig, from_dict, plain_tree
from sosrl.config.sections import (
    AGENTS,
    COMPENSATOR_OPPOSING,
    COMPENSATOR_TARGETS,
    NOISE_KINDS,
    OBSERVATIONS,
    REPLAY_ACTIONS,
    AgentConfig,
    CompensatorConfig,
    ModelConfig,
)
from sosrl.config.text import load_config_file, load_yaml, parse_overrides

__all__ = [
    "AGENTS",
    "ALGOS",
    "BARRIER_KEYS",
    "BARRIER_MANAGER_KEYS",
    "BARRIER_RUNNER_KEYS",
    "COMPENSATOR_OPPOSING",
    "COMPENSATOR_TARGETS",
    "DEFAULT_ENV_ID",
    "DEFAULT_RECIPE",
    "NOISE_KINDS",
    "OBSERVATIONS",
    "PRESETS",
    "RECIPES",
    "RECIPE_NOTES",
    "REPLAY_ACTIONS",
    "AgentConfig",
    "BarrierSection",
    "CompensatorConfig",
    "FilterSection",
    "ModelConfig",
    "RunConfig",
    "from_dict",
    "load_config_file",
    "load_yaml",
    "make_config",
    "parse_overrides",
    "plain_tree",
    "with_system",
]
