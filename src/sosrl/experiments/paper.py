"""The published numbers a reproduction is compared with, by system: the pendulum of Huang, Li, Han (CCTA 2022).

The numbers are package data, `sosrl/data/published.json` (`PUBLISHED_SOURCE`), with their provenance: the
paper, the code repositories, and how each number was read off the logged data (the first 150 episodes of
each logged run of their code). The sentences that compare them with ours are computed from the summary rows
and state the known differences between the published runs and ours (docs/results.md, 'The published runs').
Only a system with an entry in `PUBLISHED_BY_SYSTEM` gets these columns and sentences; every other system's
report is the generic one of `sosrl.experiments.report`.
"""

from __future__ import annotations

import json
import math
from importlib import resources

from sosrl.experiments.formatting import (
    FILTER_METRICS,
    cell_ours,
    fmt_spread,
    fmt_value,
    model_check_sentence,
)
from sosrl.experiments.formatting import fraction as _fraction
from sosrl.experiments.formatting import pct as _pct
from sosrl.experiments.summary import ALGOS, Spread, algo_label

#: the package data file of the published numbers, as the report cites it
PUBLISHED_SOURCE = "sosrl/data/published.json"
#: the keys every system's entry of the file has (`load_published` checks them)
ENTRY_KEYS = ("paper", "code", "how_read", "episodes", "steps", "task", "results", "notes", "published_runs")
#: the metrics every algorithm's published results give (summary.csv column names)
RESULT_KEYS = (
    "label",
    "violating_episodes",
    "unsafe_steps",
    "max_abs_theta",
    "max_abs_thetadot",
    "mean_return",
    "mean_return_last10",
    "wall_time_per_step_s",
    "wall_time_s",
)


def load_published() -> dict:
    """The published numbers by system name, read from the package data `sosrl/data/published.json`.

    Each entry holds the provenance (`paper`, `code`, `how_read`), the published run length (`episodes`,
    `steps`), the task's settings as `env.*` keys (`task`), the results per algorithm (`results`, summary.csv
    metric names), cell texts that replace a number (`notes`) and what the published runs did
    (`published_runs`). Raises ValueError naming the file and the missing key when the file is incomplete.
    """
    text = resources.files("sosrl").joinpath("data/published.json").read_text(encoding="utf-8")
    data = json.loads(text)
    systems = data.get("systems")
    if not isinstance(systems, dict) or not systems:
        raise ValueError(f"{PUBLISHED_SOURCE} holds no 'systems' mapping")
    for name, entry in systems.items():
        missing = [k for k in ENTRY_KEYS if k not in entry]
        if missing:
            raise ValueError(f"{PUBLISHED_SOURCE}: system {name!r} lacks {', '.join(missing)}")
        for algo, res in entry["results"].items():
            gaps = [k for k in RESULT_KEYS if k not in res]
            if gaps:
                raise ValueError(f"{PUBLISHED_SOURCE}: {name} results of {algo!r} lack {', '.join(gaps)}")
    return systems


#: the published numbers by system name (`load_published`)
PUBLISHED_DATA = load_published()
_PENDULUM = PUBLISHED_DATA["pendulum"]
PUBLISHED_EPISODES = int(_PENDULUM["episodes"])
PUBLISHED_STEPS = int(_PENDULUM["steps"])
#: the published results of the pendulum (the first 150 episodes of each logged run), per algorithm
PUBLISHED = _PENDULUM["results"]
#: the paper's pendulum for DDPG-QP and DDPG-SOSP (docs/systems/pendulum.md), as `env.*` config keys
PAPER_ENV = _PENDULUM["task"]
PUBLISHED_NOTES = _PENDULUM["notes"]
#: what the published runs did (the applied law of DDPG-SOSP, its ellipse, the GP's initial std of DDPG-QP, ...)
PUBLISHED_RUNS = _PENDULUM["published_runs"]

# (metric, row label, kind): kind picks the formatting
TABLE_ROWS = [
    ("violating_episodes", "violating episodes (max \\|theta\\| > 1)", "count_of_episodes"),
    ("unsafe_steps", "unsafe steps", "count_of_steps"),
    ("max_abs_theta", "max \\|theta\\| (rad)", "float4"),
    ("max_abs_thetadot", "max \\|thetadot\\| (rad/s)", "float4"),
    ("mean_return", "mean episode return", "float2"),
    ("mean_return_last10", "mean return, last 10 episodes", "float2"),
    ("intervention_rate", "intervention rate (of steps)", "percent"),
    ("uncertified_rate", "uncertified rate (of steps)", "percent"),
    ("filter_time_ms_mean", "filter time per step (ms)", "float3"),
    ("wall_time_per_step_s", "wall time per step (s)", "float4"),
    ("wall_time_s", "wall time per run", "duration"),
]


def _cell_paper(algo: str, metric: str, kind: str) -> str:
    pub = PUBLISHED.get(algo, {})
    if metric in PUBLISHED_NOTES.get(algo, {}):
        return PUBLISHED_NOTES[algo][metric]
    if metric not in pub:
        return "–"
    text = fmt_value(pub[metric], kind)
    if kind == "count_of_episodes":
        text += f" / {PUBLISHED_EPISODES}"
    if kind == "count_of_steps":
        text += f" / {PUBLISHED_STEPS:,}"
    return text


def comparison_table(
    stats: dict[str, dict[str, Spread]], unfiltered: set[str] = frozenset(), kernel_area: float | None = None
) -> list[str]:
    """The markdown table: one row per metric, our column and the paper's column for each algorithm.

    `kernel_area`: the true plant's viability kernel area (kernel.json) the certified area is compared with.
    """
    algos = [a for a in ALGOS if a in stats] + [a for a in stats if a not in ALGOS]
    head = ["metric"]
    for a in algos:
        head += [f"{algo_label(a)} (ours)", f"{PUBLISHED.get(a, {}).get('label', algo_label(a))} (paper)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for metric, label, kind in TABLE_ROWS:
        cells = [label]
        for a in algos:
            ours = "no filter" if a in unfiltered and metric in FILTER_METRICS else cell_ours(stats[a], metric, kind)
            cells += [ours, _cell_paper(a, metric, kind)]
        lines.append("| " + " | ".join(cells) + " |")
    if "ddpg-sosp" in stats and stats["ddpg-sosp"]["final_certified_area"].n:
        s = stats["ddpg-sosp"]["final_certified_area"]
        label = "certified set area, last episode" + (f" (kernel {kernel_area:.1f})" if kernel_area else "")
        ours = fmt_spread(s, "float2") + (f" ({100 * s.mean / kernel_area:.0f}% of kernel)" if kernel_area else "")
        cells = [label]
        for a in algos:
            pub_area = f"{PUBLISHED_RUNS['ddpg-sosp']['safe_set_area']:g} (fixed ellipse)"
            cells += [ours if a == "ddpg-sosp" else "–", pub_area if a == "ddpg-sosp" else "–"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def wall_time_ratio(stats: dict[str, dict[str, Spread]]) -> tuple[float, float]:
    """(ours, paper): DDPG-SOSP's wall time per step over DDPG's."""
    paper = PUBLISHED["ddpg-sosp"]["wall_time_per_step_s"] / PUBLISHED["ddpg"]["wall_time_per_step_s"]
    if "ddpg" in stats and "ddpg-sosp" in stats:
        num, den = stats["ddpg-sosp"]["wall_time_per_step_s"].mean, stats["ddpg"]["wall_time_per_step_s"].mean
        if den and not math.isnan(den) and not math.isnan(num):
            return num / den, paper
    return math.nan, paper


def _task_bullet(envs: list[dict]) -> str:
    """What pendulum and starts the runs used, against the paper's and its DDPG-ONLY run's."""
    env = envs[0]
    text = (
        "**Same task for every algorithm.** "
        if len(envs) == 1
        else "**Warning: the runs did not all use the same pendulum** (different `env.*` settings); the first: "
    )
    text += (
        f"All our runs use torque limit {env['max_torque']:g}, speed limit {env['max_speed']:g}, nominal model "
        f"m = {env['nominal_mass']:g}, l = {env['nominal_length']:g}, and, for each seed, the same sequence "
        f"of initial states theta0 in [-{env['theta0_bound']:g}, {env['theta0_bound']:g}], thetadot0 in "
        f"[-{env['thetadot0_bound']:g}, {env['thetadot0_bound']:g}]"
    )
    changed = [k for k in PAPER_ENV if env.get(k) != PAPER_ENV[k]]
    if changed:
        text += (
            ". This differs from the paper's setting ("
            + ", ".join(f"{k} = {PAPER_ENV[k]:g}" for k in changed)
            + "), so every comparison below is with a different task"
        )
    else:
        text += ", the paper's setting"
    run = PUBLISHED_RUNS["ddpg"]
    return text + (
        f". The published DDPG-ONLY run used the unmodified Pendulum-v1 instead (torque limit {run['max_torque']:g}, "
        f"speed limit {run['max_speed']:g}, starts over the whole circle): with torque 2 nothing can hold |theta| > "
        f"0.41, so its {PUBLISHED['ddpg']['violating_episodes']}/{PUBLISHED_EPISODES} violating episodes and its "
        f"max |thetadot| of {PUBLISHED['ddpg']['max_abs_thetadot']:.2f} (the speed clip) are "
        "not comparable with our DDPG column."
    )


def discussion(
    stats: dict[str, dict[str, Spread]],
    episodes: int,
    env_settings: list[dict] | None = None,
) -> list[str]:
    """Bullets comparing our numbers with the published ones, with the reasons docs/results.md gives.

    `env_settings`: the distinct `env` sections of the runs' config.yaml (default: the paper's).
    """
    out = []
    n_seeds = max((s["episodes"].n for s in stats.values()), default=0)
    out.append(_task_bullet(env_settings or [PAPER_ENV]))
    if episodes < PUBLISHED_EPISODES:
        out.append(
            f"**Short runs.** These runs have {episodes} episodes, the published numbers are over "
            f"{PUBLISHED_EPISODES}. Early episodes are the agent's worst, so mean returns here are not "
            "comparable with the published ones, and 'last 10 episodes' covers "
            + ("the whole run." if episodes <= 10 else f"episodes {episodes - 9}-{episodes}.")
        )
    if n_seeds:
        out.append(
            f"**Seeds.** Our numbers are over {n_seeds} seed{'s' if n_seeds > 1 else ''} "
            f"({'mean ± sample std' if n_seeds > 1 else 'a single run, no spread'}); "
            "each published number is one run."
        )

    bullets = {"ddpg": _ddpg_bullet, "ddpg-qp": _qp_bullet, "ddpg-sosp": _sosp_bullet}
    out += [bullet(stats[algo]) for algo, bullet in bullets.items() if algo in stats]
    cost = _cost_bullet(stats)
    return out + ([cost] if cost else [])


def _ddpg_bullet(s: dict[str, Spread]) -> str:
    """DDPG (no filter): its violations, unsafe steps and extremes, the baseline of the filtered runs."""
    frac = _fraction(s, "violating_episodes", "episodes")
    return (
        f"**DDPG (no filter).** {fmt_spread(s['violating_episodes'], 'count_of_episodes')} of "
        f"{fmt_value(s['episodes'].max, 'int')} episodes violate |theta| <= 1 ({_pct(frac)}), "
        f"{fmt_spread(s['unsafe_steps'], 'count_of_steps')} unsafe steps; max |theta| "
        f"{fmt_spread(s['max_abs_theta'], 'float4')}"
        + (" (the pendulum swings over the top)" if s["max_abs_theta"].max > 3.0 else "")
        + f", max |thetadot| {fmt_spread(s['max_abs_thetadot'], 'float2')}"
        + (" (the speed limit 60: it spins)" if s["max_abs_thetadot"].max >= 59.99 else "")
        + ". This is the unconstrained baseline on the "
        "same plant as the filtered runs, the reference the filters must improve on."
    )


def _qp_bullet(s: dict[str, Spread]) -> str:
    """DDPG-QP against the paper's run, and why its diamond barrier needs the slack."""
    pub = PUBLISHED["ddpg-qp"]
    worse = _worse_than_paper(s, pub)
    frac, pub_frac = _fraction(s, "violating_episodes", "episodes"), pub["violating_episodes"] / PUBLISHED_EPISODES
    text = (
        f"**DDPG-QP.** {_pct(frac)} of episodes violate the constraint (paper: {_pct(pub_frac)}), "
        f"{fmt_spread(s['unsafe_steps'], 'count_of_steps')} unsafe steps, uncertified (slack) rate "
        f"{fmt_spread(s['uncertified_rate'], 'percent')}. "
    )
    if worse:
        text += "Worse than the paper in " + ", ".join(worse) + ". "
    else:
        text += "Not worse than the paper in any of violations, unsafe steps, max |theta| or returns. "
    diamond = (
        "Its barrier is the diamond |theta| + 0.05 |thetadot| <= 1, about 28% of which lies outside "
        "the true viability kernel: from there no torque within the limit keeps the state safe and the QP "
        "needs its slack (an uncertified step). "
    )
    if s["unsafe_steps"].max > 0:
        text += diamond + "That is where violations come from, in our runs as in the paper's. "
    else:
        text += diamond + "In our runs no state left the safe set"
        text += (
            (f", although the QP needed its slack on {fmt_spread(s['uncertified_rate'], 'percent')} of steps. ")
            if s["uncertified_rate"].max > 0
            else " and the QP never needed its slack. "
        )
        if pub["violating_episodes"] > 0:
            text += (
                f"Fewer violations than the paper's run, whose untrained GP (std "
                f"{PUBLISHED_RUNS['ddpg-qp']['initial_gp_std']:g}) made every "
                "constraint contradictory in episode 1 (bang-bang +-15 torque); ours starts from an "
                "explicit prior bound on the unknown term. "
            )
    if s["unsafe_steps"].max > 0:
        text += (
            "Unlike the published run, our model interval before any data comes from an explicit prior "
            "bound, not from an untrained GP."
        )
    return text


def _sosp_bullet(s: dict[str, Spread]) -> str:
    """DDPG-SOSP's safety and interventions, and what the published run did instead."""
    pub = PUBLISHED["ddpg-sosp"]
    worse = _worse_than_paper(s, pub)
    unsafe = s["unsafe_steps"]
    if unsafe.n and unsafe.max == 0:
        safety = "No unsafe step in any run."
        if s["uncertified_rate"].max > 0:
            safety += (
                f" {fmt_spread(s['uncertified_rate'], 'percent')} of steps were uncertified (no "
                "certified action for the model interval: the max-margin fallback applied), yet stayed safe."
            )
    else:
        safety = (
            f"{fmt_spread(unsafe, 'count_of_steps')} unsafe steps and "
            f"{fmt_spread(s['violating_episodes'], 'count_of_episodes')} violating episodes: the "
            "certificate did not hold at every step (uncertified rate "
            f"{fmt_spread(s['uncertified_rate'], 'percent')}; a step is uncertified when no action "
            "in the torque box has a non-negative worst-case margin for the current model interval, "
            "or the interval missed the true disturbance)."
        )
    text = f"**DDPG-SOSP.** {safety} Intervention rate {fmt_spread(s['intervention_rate'], 'percent')}. "
    text += model_check_sentence(s)
    if worse:
        text += "Worse than the paper in " + ", ".join(worse) + ". "
    run = PUBLISHED_RUNS["ddpg-sosp"]
    law = run["applied_law"]
    text += (
        "The published DDPG-SOSP run did not filter the agent: its SOS program contained neither the "
        "state nor the GP, and the torque it applied at every step was the fixed linear law "
        f"a = {law['theta']:g} theta - {-law['thetadot']:g} thetadot (re-simulating that law with no learning "
        f"reproduces every logged return), with a fixed ellipse {run['safe_set']} "
        f"(about {100 * run['safe_set_kernel_fraction']:.0f}% of the viability kernel) as its safe set. Its "
        f"returns ({pub['mean_return']:.2f}) and its max |theta| "
        f"({pub['max_abs_theta']:.3f}) are those of a stabilising controller from small starts. Ours applies the learning "
        "agent's action and corrects it only when it cannot be certified, so its returns follow the "
        "agent's learning curve and its states may use the whole certified set."
    )
    return text


def _cost_bullet(stats: dict[str, dict[str, Spread]]) -> str:
    """DDPG-SOSP's wall time per step over DDPG's, ours and the paper's ("" without both)."""
    ours, paper = wall_time_ratio(stats)
    if math.isnan(ours):
        return ""
    filt = stats["ddpg-sosp"]["filter_time_ms_mean"].mean
    return (
        f"**Cost.** DDPG-SOSP takes {ours:.2f}x DDPG's wall time per step here (paper: {paper:.1f}x; "
        f"{PUBLISHED['ddpg-sosp']['wall_time_per_step_s']} s against "
        f"{PUBLISHED['ddpg']['wall_time_per_step_s']} s per step on their GPU host), the SOS filter "
        f"costing {fmt_value(filt, 'float3')} ms per step. The published "
        f"{PUBLISHED['ddpg-sosp']['wall_time_per_step_s']} s per step came from "
        f"solving the same constant program {PUBLISHED_RUNS['ddpg-sosp']['solves_per_step']} times per step "
        "through MATLAB (SOSOPT + MOSEK)."
    )


def _worse_than_paper(s: dict[str, Spread], pub: dict) -> list[str]:
    """Which of the comparable metrics are worse than the published ones (rates per episode / step)."""
    worse = []
    frac = _fraction(s, "violating_episodes", "episodes")
    if frac > pub["violating_episodes"] / PUBLISHED_EPISODES:
        worse.append(
            f"violating episodes ({_pct(frac)} against {_pct(pub['violating_episodes'] / PUBLISHED_EPISODES)})"
        )
    frac = _fraction(s, "unsafe_steps", "steps")
    if frac > pub["unsafe_steps"] / PUBLISHED_STEPS:
        worse.append(
            f"unsafe steps ({_pct(frac, 2)} of steps against {_pct(pub['unsafe_steps'] / PUBLISHED_STEPS, 2)})"
        )
    if s["max_abs_theta"].mean > pub["max_abs_theta"]:
        worse.append(f"max |theta| ({s['max_abs_theta'].mean:.4f} against {pub['max_abs_theta']:.4f})")
    for metric, label in (("mean_return", "mean return"), ("mean_return_last10", "last-10 return")):
        if s[metric].mean < pub[metric]:
            worse.append(f"{label} ({s[metric].mean:.2f} against {pub[metric]:.2f})")
    return worse


FIGURE_CAPTIONS = {
    "max_theta": "Max |theta| per episode (the paper's Fig. 2); dashed: the safe boundary |theta| = 1.",
    "max_thetadot": "Max |thetadot| per episode (Fig. 3).",
    "return": "Return per episode (Fig. 4); dotted: the reference controller's mean return.",
    "sample_efficiency": (
        "Sample efficiency: each algorithm's return over the reference controller's from the same "
        "starts (moving mean of 10 episodes; 1 = the reference, dashed: 2x its cost)."
    ),
    "traces_ddpg-qp": "DDPG-QP, 2nd and last episode of the first seed: theta and the action's components (Fig. 5).",
    "traces_ddpg-sosp": "DDPG-SOSP, 2nd and last episode of the first seed (Fig. 5).",
    "certified_area": (
        "Area of the certified set C per episode (DDPG-SOSP; band: min-max over seeds), next to the "
        "true plant's viability kernel: C grows as the GP's bound shrinks and the barrier is "
        "re-synthesized."
    ),
    "phase": (
        "Phase portrait, first DDPG-SOSP seed: the true plant's viability kernel (filled), the certified "
        "set(s) the filter enforced, the QP diamond and the published code's ellipse."
    ),
}


#: the pendulum report's title, figure file names and the labels of its figures (the paper's Figs. 2-5)
TITLE = "# Reproduction: DDPG, DDPG-QP and DDPG-SOSP on the paper's pendulum"
#: episodes.csv metric -> (figure name, y label, title, boundary label, log scale when the values span > 30x)
EPISODE_FIGURES = {
    "max_abs_theta": (
        "max_theta",
        "max |theta| per episode (rad)",
        "Maximum angle per episode",
        "safe boundary |theta| = 1",
        False,
    ),
    "max_abs_thetadot": (
        "max_thetadot",
        "max |thetadot| per episode (rad/s)",
        "Maximum angular rate per episode",
        None,
        True,
    ),
}
#: Fig. 5: the state coordinate drawn signed above the action components, and the action's axis label
TRACE_STATE = ("theta", "theta (rad)")
ACTION_LABEL = "torque"
AREA_LABEL = "area of the certified set C (rad^2/s)"
DEFINITIONS = (
    "A violating episode has a step with |wrap(theta)| > 1 (post-step states); unsafe steps are "
    "those steps. Rates are over all steps of a run. An uncertified step is one where the filter "
    "could not prove the applied action safe for the model's uncertainty interval (QP: slack > 0). "
    "Filter time is the safety filter's time per step; wall time includes training. Per-run "
    "numbers: `summary.csv`; per-episode and per-step data: `runs/{algo}/seed_{k}/`."
)
#: systems (registry names) whose reproduction is compared with published numbers
PUBLISHED_BY_SYSTEM = {"pendulum": PUBLISHED}


def has_published(system_name: str) -> bool:
    """True when the system's reproduction is compared with a paper's numbers (this module's)."""
    return system_name in PUBLISHED_BY_SYSTEM


def short_runs_note(episodes: int) -> list[str]:
    """The warning above the results when the runs are shorter than the published ones (else nothing)."""
    if episodes >= PUBLISHED_EPISODES:
        return []
    return [
        (
            f"> These runs have {episodes} episodes; the published numbers are over "
            f"{PUBLISHED_EPISODES}. Read the comparison as a check of the pipeline, not of the results."
        ),
        "",
    ]
