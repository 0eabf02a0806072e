"""Resolving a run's configuration: the algorithm presets, the learning recipes, the system's settings, files and
overrides, in that order (`make_config`)."""

from __future__ import annotations

import copy

from sosrl.config.presets import ALGOS, DEFAULT_RECIPE, PRESETS, RECIPES
from sosrl.config.run import DEFAULT_ENV_ID, RunConfig, from_dict, plain_tree
from sosrl.config.values import choice as _choice
from sosrl.systems import system_spec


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
    tree = plain_tree(RunConfig())
    tree.update(data)
    # the system first: its parameters are the `env` section the other layers refine
    env_id = (overrides or {}).get("env_id", (base or {}).get("env_id", tree["env_id"]))
    env_id = system_spec(env_id).ref  # a name, id or MODULE:NAME; ValueError naming the choices
    if overrides and "env_id" in overrides:
        overrides = {**overrides, "env_id": env_id}
    if base and "env_id" in base:
        base = {**base, "env_id": env_id}
    tree["env_id"] = env_id
    tree["env"] = plain_tree(system_spec(env_id).cls.make_params())
    for k, v in RECIPES[recipe].items():
        _set_dotted(tree, k, v)
    for k, v in PRESETS[algo].items():
        _set_dotted(tree, k, v)
    if tree["barrier"].get("resynthesize") and not system_spec(env_id).cls.barrier_synthesis:
        # re-synthesis only where the system supports it (the system's flag); a file or --set may still ask for it
        _set_dotted(tree, "barrier.resynthesize", False)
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


def with_system(overrides: dict, system: str | None) -> dict:
    """`overrides` with `env_id` set from a `--system` name or id (the default system adds nothing).

    ValueError when `--set env_id=...` names another system.
    """
    if system is None:
        return overrides
    env_id = system_spec(system).ref
    if "env_id" in overrides and system_spec(overrides["env_id"]).ref != env_id:
        raise ValueError(f"--system {system} and --set env_id={overrides['env_id']} name different systems")
    if env_id == DEFAULT_ENV_ID and "env_id" not in overrides:
        return overrides
    return {**overrides, "env_id": env_id}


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
