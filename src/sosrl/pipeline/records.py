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

import numpy as np

from sosrl.layer import StepRecord
from sosrl.pipeline.update import EpisodeUpdate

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
    # whether the filter's set during the episode was certified for the learned model in use (1/0), and its
    # volume as a fraction of the constraint set's within the model box (0 when not; both empty without a filter)
    "set_certified",
    "certified_volume",
    # steps whose nominal action was the excitation policy's, not the agent's (sosrl.excitation; empty when the
    # run does not excite)
    "excited_steps",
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


def episode_row(episode: int, recs: list[StepRecord], system, filtered: bool = True) -> dict:
    """The per-episode metrics (`episode_columns(system)`) from one episode's step records.

    `filtered`: the run has a safety filter (the model-check columns, `start_outside_certified` and
    `recovering_steps` are left empty without one: nothing is certified). `uncertified_steps` counts every
    step that is not certified, recovering steps (those that started outside the certified set) included.
    """
    ft = np.array([1e3 * r.filter_time_s for r in recs])
    row = {"episode": episode, "return": float(sum(r.reward for r in recs))}
    row.update(system.episode_metric_values(np.array([r.next_state for r in recs])))
    row.update(
        {
            "unsafe_steps": int(sum(r.unsafe for r in recs)),
            "intervention_steps": int(sum(r.intervened for r in recs)),
            "uncertified_steps": int(sum(not r.certified for r in recs)),
            "filter_time_ms_mean": float(ft.mean()),
            "filter_time_ms_p99": float(np.percentile(ft, 99)),
            "fallback_steps": int(sum(r.fallback for r in recs)),
            "solver_failures": int(sum(r.solver_failure for r in recs)),
            "slack_steps": int(sum(r.slack > 0 for r in recs)),
        }
    )
    if filtered:
        row.update(
            {
                "model_violations": int(sum(r.model_violation for r in recs)),
                "void_certified_steps": int(sum(bool(r.certificate_violation) for r in recs)),
                "start_outside_certified": int(not recs[0].barrier >= 0),
                "recovering_steps": int(sum(r.recovering for r in recs)),
            }
        )
        excited = int(sum(r.excited for r in recs))
        if excited:
            row["excited_steps"] = excited
    row.update({f"start_{name}": float(recs[0].state[i]) for i, name in enumerate(system.state_names)})
    return row


def update_columns(update: EpisodeUpdate, filtered: bool = True) -> dict:
    """The episode row's columns (`episode_columns`) that the between-episode update determines."""
    row: dict[str, object] = {}
    if filtered:
        if update.barrier_covers_model is not None:
            row["barrier_covers_model"] = int(update.barrier_covers_model)
        row["model_margin"] = update.model_margin
    row.update(update.filter_stats)
    if update.certified_area is not None:
        row["certified_area"] = update.certified_area
    if update.set_certified is not None:
        row["set_certified"] = int(update.set_certified)
        row["certified_volume"] = update.certified_volume
    row["gp_points"] = update.gp_points
    return row


def step_rows(episode: int, recs: list[StepRecord], system) -> list[dict]:
    """One steps.csv row per step record (`step_columns(system)`)."""
    names = system.state_names
    cols = {part: action_columns(system, part) for part in ACTION_PARTS}
    rows = []
    for k, r in enumerate(recs):
        row: dict[str, object] = {"episode": episode, "step": k}
        row.update({name: float(r.state[i]) for i, name in enumerate(names)})
        for part, value in (
            ("a_rl", r.a_rl),
            ("a_bar", r.a_bar),
            ("a_nom", r.a_nom),
            ("a_cbf", r.a_cbf),
            ("action", r.action),
        ):
            row.update({c: float(v) for c, v in zip(cols[part], value)})
        row.update(
            {
                "barrier": r.barrier,
                "margin": r.margin,
                "intervened": int(r.intervened),
                "certified": int(r.certified),
                "fallback": int(r.fallback),
                "unsafe": int(r.unsafe),
                "filter_time_ms": 1e3 * r.filter_time_s,
                "status": r.status,
                "model_residual": r.model_residual,
                "model_halfwidth": r.model_halfwidth,
                "model_violation": int(r.model_violation),
                "recovering": int(r.recovering),
            }
        )
        rows.append(row)
    return rows
