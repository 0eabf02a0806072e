"""Result files of a run: the columns of the per-episode CSV (episodes.csv) and the per-step trace (steps.csv).

Columns come from the run's system: `episode, return`, the system's episode metrics (the pendulum's
`max_abs_theta, max_abs_thetadot`), the safety and filter counts (with the online model check's
`model_violations`, `void_certified_steps`, `model_margin`, `start_outside_certified`,
`barrier_covers_model`, `recovering_steps`), and `start_<state name>` for the initial state; steps.csv has the
state coordinates by name (periodic ones wrapped, `system.wrap_state`), the action's components (`a_rl`, ... for
one action, `a_rl_1`, `a_rl_2`, ... for several), the model check's `model_residual`, `model_halfwidth`,
`model_violation`, and `recovering`.

Certified, recovering, uncertified (sosrl.filters.base): a step is `certified` only when it starts in the
filter's certified set `C`; a step that starts outside `C` is `recovering` (steps.csv `recovering` = 1, and
`status` "recovering" when its condition was proved) and never certified. So `uncertified_steps` counts every
step that is not certified, the episode's `recovering_steps` among them; for steps that start in `C` every
column keeps its meaning. A run without a filter (`filter.kind` "none", plain DDPG) certifies nothing: every one
of its steps is uncertified (`uncertified_steps` = the episode's length), and its model-check columns are empty.
A QP step whose action holds for the filter's interval but not for `filter.certify_k_delta`'s has status "weak"
and is uncertified.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from sosrl.experiments.config import DEFAULT_ENV_ID
from sosrl.systems import make_system

#: columns after the system's metrics, before the extensions (the published table's order)
_CORE = ["unsafe_steps", "intervention_steps", "uncertified_steps", "filter_time_ms_mean", "wall_time_s"]
_EXTENSIONS = [
    "filter_time_ms_p99",
    "fallback_steps",
    "solver_failures",
    "slack_steps",
    "faults_injected",
    "certified_area",
    "gp_points",
    # the online model check (sosrl.layer): residuals outside W, certified steps among them
    # (their guarantee is void), the response's margin after the episode's refit, whether the
    # episode started outside the filter's certified set, and whether the barrier's certificate
    # covers the refitted model's bound over C (re-synthesis on; empty otherwise)
    "model_violations",
    "void_certified_steps",
    "model_margin",
    "start_outside_certified",
    "barrier_covers_model",
    # steps that started outside the filter's certified set (never certified; empty without a filter)
    "recovering_steps",
]
#: the action's components in steps.csv
ACTION_PARTS = ("a_rl", "a_bar", "a_nom", "a_cbf", "action")
_STEP_TAIL = [
    "barrier",
    "margin",
    "intervened",
    "certified",
    "fallback",
    "unsafe",
    "filter_time_ms",
    "status",
    "model_residual",
    "model_halfwidth",
    "model_violation",
    "recovering",
]


def episode_columns(system) -> list[str]:
    """The episodes.csv header of a run of `system`."""
    metrics = [m.name for m in system.episode_metrics]
    starts = [f"start_{name}" for name in system.state_names]
    return ["episode", "return", *metrics, *_CORE, *_EXTENSIONS, *starts, "episode_time_s"]


def action_columns(system, part: str) -> list[str]:
    """steps.csv column(s) of one action component: `part` for one action, `part_1..part_m` for several."""
    m = system.action_dim
    return [part] if m == 1 else [f"{part}_{j + 1}" for j in range(m)]


def step_columns(system) -> list[str]:
    """The steps.csv header of a run of `system`."""
    actions = [c for part in ACTION_PARTS for c in action_columns(system, part)]
    return ["episode", "step", *system.state_names, *actions, *_STEP_TAIL]


def run_system(run_dir):
    """The system a result folder's run used, rebuilt from its config.yaml (`env_id` and `env`)."""
    path = Path(run_dir) / "config.yaml"
    cfg = (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}
    return make_system(cfg.get("env_id", DEFAULT_ENV_ID), cfg.get("env") or None)
