"""`report.md` of a reproduction, for any system: our numbers over seeds, figures, discussion, per-run table.

The system comes from the runs' config.yaml (`env_id`, `env`); its contract (`episode_metrics`, state names,
constraint set, phase projection) gives the table's rows, the per-run columns and the figures' captions.
A system with published numbers (`sosrl.experiments.paper`: the paper's pendulum) gets them beside ours and
the discussion that compares them; every other system gets the same sections without a paper column. Every
sentence that compares is computed from the summary rows.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import logging
import math
import subprocess
from pathlib import Path

import yaml

from sosrl.experiments import paper
from sosrl.experiments.config import DEFAULT_ENV_ID, RECIPE_NOTES
from sosrl.experiments.formatting import (
    FILTER_METRICS,
    cell_ours,
    fmt_duration,  # noqa: F401 - part of this module's interface
    fmt_spread,
    fmt_value,
    fraction,
    model_check_sentence,
    pct,
    ratio,
)
from sosrl.experiments.paper import PUBLISHED, PUBLISHED_EPISODES, comparison_table  # noqa: F401 - re-exported
from sosrl.experiments.reference import load_kernel_info, load_reference_summary
from sosrl.experiments.results import run_system
from sosrl.experiments.summary import (
    ALGOS,
    WITHIN_FACTOR,
    WITHIN_WINDOW,
    Spread,
    aggregate,
    algo_label,
    discover_runs,
    run_dir_for,
)
from sosrl.io import atomic_write_text
from sosrl.systems import make_system, system_spec

log = logging.getLogger(__name__)


# -- the system of a reproduction ----------------------------------------------------------------------
def reproduction_system(root: Path | None):
    """The system of a reproduction folder's runs (the first run with a config.yaml); the default system
    (the pendulum) when there is none."""
    if root is not None:
        for _algo, _seed, d in discover_runs(root):
            if (d / "config.yaml").exists():
                return run_system(d)
    return make_system(DEFAULT_ENV_ID)


def metric_rows(system) -> list[tuple[str, str, str]]:
    """(metric, row label, kind) of the system's episode metrics, as rows of the results table."""
    out = []
    for m in system.episode_metrics:
        label = m.label.replace(" per episode", "").replace("|", "\\|")
        out.append((m.name, label + (" (lowest)" if m.reduce == "min" else ""), "float4"))
    return out


def table_rows(system) -> list[tuple[str, str, str]]:
    """The results table's rows for a system without published numbers."""
    return [
        ("violating_episodes", "violating episodes (a state outside the constraint set)", "count_of_episodes"),
        ("unsafe_steps", "unsafe steps", "count_of_steps"),
        *metric_rows(system),
        ("mean_return", "mean episode return", "float2"),
        ("mean_return_last10", "mean return, last 10 episodes", "float2"),
        ("intervention_rate", "intervention rate (of steps)", "percent"),
        ("uncertified_rate", "uncertified rate (of steps)", "percent"),
        ("uncertified_steps_after_first", "uncertified steps after episode 1", "count_of_steps"),
        ("filter_time_ms_mean", "filter time per step (ms)", "float3"),
        ("wall_time_per_step_s", "wall time per step (s)", "float4"),
        ("wall_time_s", "wall time per run", "duration"),
    ]


def unfiltered_algos(rows: list[dict]) -> set[str]:
    """Algorithms whose every run used the pass-through filter (run.json "filter": "none")."""
    kinds: dict[str, set] = {}
    for r in rows:
        kinds.setdefault(r["algo"], set()).add(r.get("filter", ""))
    return {a for a, k in kinds.items() if k == {"none"}}


def results_table(
    stats: dict[str, dict[str, Spread]], system, unfiltered: set[str] = frozenset(), kernel: dict | None = None
) -> list[str]:
    """The markdown table of a system without published numbers: one row per metric, one column per algorithm.

    `kernel`: kernel.json's content; the certified set's volume is given as a fraction of its volume.
    """
    algos = [a for a in ALGOS if a in stats] + [a for a in stats if a not in ALGOS]
    lines = ["| " + " | ".join(["metric", *[algo_label(a) for a in algos]]) + " |", "|" + "---|" * (len(algos) + 1)]
    filter_metrics = (*FILTER_METRICS, "uncertified_steps_after_first")
    for metric, label, kind in table_rows(system):
        cells = [label]
        for a in algos:
            cells.append(
                "no filter" if a in unfiltered and metric in filter_metrics else cell_ours(stats[a], metric, kind)
            )
        lines.append("| " + " | ".join(cells) + " |")
    if "ddpg-sosp" in stats and stats["ddpg-sosp"]["final_certified_area"].n:
        s = stats["ddpg-sosp"]["final_certified_area"]
        ref = kernel.get("area") if kernel else None
        label = "certified set volume, last episode" + (f" (reference set {ref:.4g})" if ref else "")
        ours = fmt_spread(s, "float4") + (f" ({100 * s.mean / ref:.0f}% of the reference set)" if ref else "")
        lines.append("| " + " | ".join([label, *[ours if a == "ddpg-sosp" else "–" for a in algos]]) + " |")
    elif "ddpg-sosp" in stats:  # no re-synthesis: the configured barrier throughout, not an empty set
        cells = ["fixed barrier (not re-synthesized)" if a == "ddpg-sosp" else "–" for a in algos]
        lines.append("| " + " | ".join(["certified set", *cells]) + " |")
    return lines


def _limit_text(m) -> str:
    if m.limit is None:
        return ""
    return f" (limit {m.limit:g}: {'at least' if m.reduce == 'min' else 'at most'})"


def _metric_sentence(system, s: dict[str, Spread]) -> str:
    """The system's episode metrics over the run ("max |x| ...: value (limit ...)")."""
    parts = []
    for m in system.episode_metrics:
        if m.name in s:
            label = m.label.replace(" per episode", "")
            parts.append(f"{label} {fmt_spread(s[m.name], 'float4')}{_limit_text(m)}")
    return "; ".join(parts)


def _settings_bullet(system, envs: list[dict]) -> str:
    """Which system and settings the runs used: the `env.*` keys that differ from the system's defaults."""
    defaults = dataclasses.asdict(system.params_class())
    if len(envs) > 1:
        text = f"**Warning: the runs did not all use the same {system.name} settings** (different `env.*`); the first: "
    else:
        text = "**Same task for every algorithm.** "
    env = envs[0] if envs else defaults
    changed = {k: v for k, v in env.items() if k in defaults and defaults[k] != v}
    text += (
        f"All our runs use the `{system.name}` system with its default parameters"
        if not changed
        else f"All our runs use the `{system.name}` system with "
        + ", ".join(f"`env.{k}={v}`" for k, v in changed.items())
        + " (every other parameter its default)"
    )
    return text + (
        ", and, for each seed, the same sequence of initial states for every algorithm. Its constraint "
        f"set has {len(system.constraints)} polynomial inequalities over the states "
        f"({', '.join(system.state_names)}); the action box is "
        f"[{', '.join(f'{v:g}' for v in system.action_low)}, {', '.join(f'{v:g}' for v in system.action_high)}]."
    )


def generic_discussion(
    stats: dict[str, dict[str, Spread]],
    episodes: int,
    system,
    env_settings: list[dict],
    unfiltered: set[str] = frozenset(),
) -> list[str]:
    """Bullets for a system without published numbers: the task, and each algorithm's safety and cost
    (`unfiltered`: the algorithms without a filter, whose filter metrics are not stated)."""
    out = [_settings_bullet(system, env_settings)]
    n_seeds = max((s["episodes"].n for s in stats.values()), default=0)
    if n_seeds:
        out.append(
            f"**Seeds.** Our numbers are over {n_seeds} seed{'s' if n_seeds > 1 else ''} "
            f"({'mean ± sample std' if n_seeds > 1 else 'a single run, no spread'}), {episodes} episodes "
            f"of {system.episode_steps} steps per run."
        )
    for algo, s in stats.items():
        frac = fraction(s, "violating_episodes", "episodes")
        text = (
            f"**{algo_label(algo)}.** {fmt_spread(s['violating_episodes'], 'count_of_episodes')} of "
            f"{fmt_value(s['episodes'].max, 'int')} episodes leave the constraint set ({pct(frac)}), "
            f"{fmt_spread(s['unsafe_steps'], 'count_of_steps')} unsafe steps. {_metric_sentence(system, s)}. "
        )
        if algo not in unfiltered and s["intervention_rate"].n:
            after = s["uncertified_steps_after_first"]
            text += (
                f"Intervention rate {fmt_spread(s['intervention_rate'], 'percent')}, uncertified rate "
                f"{fmt_spread(s['uncertified_rate'], 'percent')}"
                + (
                    f" ({fmt_spread(after, 'count_of_steps')} uncertified steps after episode 1"
                    + (
                        ": every applied action after the first episode was certified"
                        if after.n and after.max == 0
                        else ""
                    )
                    + ")"
                    if after.n
                    else ""
                )
                + f"; filter time {fmt_value(s['filter_time_ms_mean'].mean, 'float3')} ms per step. "
            )
            text += model_check_sentence(s)
        if algo == "ddpg-sosp":
            unsafe = s["unsafe_steps"]
            text += (
                "No unsafe step in any run."
                if unsafe.n and unsafe.max == 0
                else "The certificate did not hold at every step (an uncertified step has no action in the box "
                "with a non-negative worst-case margin for the model interval, or the interval missed the "
                "true disturbance)."
            )
        out.append(text.strip())
    if "ddpg" in stats and "ddpg-sosp" in stats:
        num, den = stats["ddpg-sosp"]["wall_time_per_step_s"].mean, stats["ddpg"]["wall_time_per_step_s"].mean
        if den and not math.isnan(den) and not math.isnan(num):
            out.append(f"**Cost.** DDPG-SOSP takes {num / den:.2f}x DDPG's wall time per step here.")
    return out


def discussion(
    stats: dict[str, dict[str, Spread]],
    episodes: int,
    env_settings: list[dict] | None = None,
    system=None,
    unfiltered: set[str] = frozenset(),
) -> list[str]:
    """The discussion's bullets: the paper's comparison for a system with published numbers (the default
    system, the pendulum: `sosrl.experiments.paper.discussion`), else `generic_discussion`."""
    system = system if system is not None else make_system(DEFAULT_ENV_ID)
    if paper.has_published(system.name):
        return paper.discussion(stats, episodes, env_settings)
    return generic_discussion(stats, episodes, system, env_settings or [], unfiltered)


def _iqm_cell(s: dict[str, Spread], name: str) -> str:
    """`IQM [low, high]` of an interval-estimate column (one value per algorithm), or a dash."""
    if name not in s or not s[name].n or math.isnan(s[name].mean):
        return "–"
    lo, hi = s[f"{name}_ci_low"].mean, s[f"{name}_ci_high"].mean
    return f"{s[name].mean:.2f} [{lo:.2f}, {hi:.2f}]"


def reference_section(stats: dict[str, dict[str, Spread]], reference: dict | None) -> list[str]:
    """The reference controller's returns and each algorithm's gap to it and sample efficiency (markdown)."""
    if not reference:
        return [
            (
                "No reference returns (`reference.json`): the runs recorded no initial states, or the system "
                "has no reference controller."
            ),
            "",
        ]
    n_seeds = len(reference.get("seeds", {}))
    gain = reference.get("gain") or []
    gain_text = (
        f", gain K = [{', '.join(f'{g:.2f}' for g in (gain[0] if gain and isinstance(gain[0], list) else gain))}]"
        if gain
        else ""
    )
    out = [
        f"The yardstick is the **{reference['controller']}**{gain_text}, computed by the project and rolled "
        f"out on the true plant from every initial state our runs saw ({n_seeds} seed{'s' if n_seeds != 1 else ''}), "
        f"{reference['episode_steps']} steps, unshaped reward: mean return "
        f"**{reference['mean_return']:.3f}** per episode, {reference['mean_return_last10']:.3f} over the "
        f"last 10 episodes' starts, {reference['unsafe_steps']} unsafe steps"
        + (
            ""
            if reference.get("starts_agree", True)
            else " (warning: the algorithms of a seed did not all start from the same states)"
        )
        + ".",
        "",
    ]
    head = ["", *[algo_label(a) for a in stats]]
    rows = [
        ("mean return, last 10 episodes", lambda s: fmt_spread(s["mean_return_last10"], "float2")),
        ("reference, same starts", lambda s: fmt_spread(s["reference_return_last10"], "float3")),
        ("gap (ours - reference)", lambda s: fmt_spread(s["return_gap_last10"], "float2")),
        ("mean return, last 10: IQM [95% CI]", lambda s: _iqm_cell(s, "iqm_return_last10")),
        ("gap, last 10: IQM [95% CI]", lambda s: _iqm_cell(s, "iqm_gap_last10")),
        ("cost ratio (ours / reference)", lambda s: _ratio_cell(s)),
        (f"episodes until the return stays within {WITHIN_FACTOR:g}x of the reference", _efficiency_cell),
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, cell in rows:
        lines.append("| " + " | ".join([label, *[cell(stats[a]) for a in stats]]) + " |")
    out += lines
    out += [
        "",
        (
            f"*Sample efficiency:* the first episode k from which the moving mean of the return over the "
            f"last {WITHIN_WINDOW} episodes (fewer at the start) stays at least {WITHIN_FACTOR:g}x the "
            "reference's moving mean over the same episodes' starts (return >= "
            f"{WITHIN_FACTOR:g} x reference return, both negative) through the run's last episode; "
            "mean ± std over the seeds that get there, and how many do. *Cost ratio:* the last-10 mean "
            "return over the reference's on the same starts (1 = the reference). *IQM [95% CI]:* the "
            "interquartile mean over the seeds and its stratified-bootstrap confidence interval (Agarwal et al. "
            "2021; `sosrl.experiments.stats`), next to the mean ± std."
        ),
        "",
    ]
    return out


def _ratio_cell(s: dict[str, Spread]) -> str:
    ours, ref = s["mean_return_last10"].mean, s["reference_return_last10"].mean
    if math.isnan(ours) or math.isnan(ref) or ref >= 0:
        return "n/a"
    return f"{ours / ref:.2f}x"


def _efficiency_cell(s: dict[str, Spread]) -> str:
    reached, total = s["episodes_to_2x_reference"], s["episodes"].n
    if total == 0:
        return "n/a"
    if reached.n == 0:
        return f"never (0 / {total} seeds)"
    return f"{fmt_spread(reached, 'float1')} ({reached.n} / {total} seeds)"


def per_run_table(rows: list[dict], metrics: list[tuple[str, str]] | None = None) -> list[str]:
    """One line per run; filter metrics of a run without a filter (DDPG) show "–".

    `metrics`: (column, label) of the system's episode metrics shown (default the pendulum's max |theta|).
    """
    metrics = [("max_abs_theta", "max |theta|")] if metrics is None else metrics
    cols = [
        ("algo", "algorithm"),
        ("seed", "seed"),
        ("status", "status"),
        ("episodes", "episodes"),
        ("violating_episodes", "violating"),
        ("unsafe_steps", "unsafe steps"),
        *metrics,
        ("mean_return", "mean return"),
        ("mean_return_last10", "last-10 return"),
        ("return_gap_last10", "gap to reference"),
        ("episodes_to_2x_reference", "episodes to 2x reference"),
        ("uncertified_rate", "uncertified"),
        ("wall_time_s", "wall time"),
    ]
    kinds = {
        **{name: "float4" for name, _ in metrics},
        "mean_return": "float2",
        "mean_return_last10": "float2",
        "return_gap_last10": "float2",
        "episodes_to_2x_reference": "int",
        "uncertified_rate": "percent",
        "wall_time_s": "duration",
    }
    lines = ["| " + " | ".join(label.replace("|", "\\|") for _, label in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for key, _ in cols:
            v = r.get(key, "")
            if key == "algo":
                cells.append(algo_label(v))
            elif key in FILTER_METRICS and r.get("filter") == "none":
                cells.append("–")
            elif (
                key == "episodes_to_2x_reference"
                and v != ""
                and math.isnan(float(v))
                and not math.isnan(float(r.get("reference_return_last10", math.nan)))
            ):
                cells.append("never")
            elif key in kinds:
                cells.append(fmt_value(float(v), kinds[key]) if v != "" else "n/a")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def figure_captions(system) -> dict[str, str]:
    """Captions of a reproduction's figures by figure name: the paper's for the pendulum, else from the system's
    metrics and phase projection."""
    if paper.has_published(system.name):
        return dict(paper.FIGURE_CAPTIONS)
    caps = {
        m.name: f"{m.label[0].upper()}{m.label[1:]}"
        + (f"; dashed: the safe boundary {m.limit:g}." if m.limit is not None else ".")
        for m in system.episode_metrics
    }
    proj = system.phase_projection
    caps.update(
        {
            "return": "Return per episode; dotted: the reference controller's mean return.",
            "sample_efficiency": paper.FIGURE_CAPTIONS["sample_efficiency"],
            "traces_ddpg-qp": (
                "DDPG-QP, 2nd and last episode of the first seed: the episode metrics per step against "
                "their limits, and the action's components."
            ),
            "traces_ddpg-sosp": "DDPG-SOSP, 2nd and last episode of the first seed (as for DDPG-QP).",
            "certified_area": (
                "Volume of the certified set C per episode (DDPG-SOSP; band: min-max over seeds), next to "
                "the true plant's reference set."
            ),
            "phase": (
                f"Phase portrait, first DDPG-SOSP seed, in the plane ({proj.labels[0].strip()}, "
                f"{proj.labels[1].strip()})"
                + (" through the origin of the other coordinates" if system.state_dim > 2 else "")
                + ": the reference set (filled, projected), the certified set(s), the QP polytope."
            ),
            "constraints_over_time": (
                "The episode metrics per step (each over the single post-step state) in the last "
                "episode of the first seed of each algorithm, against their limits (dashed)."
            ),
        }
    )
    return caps


def run_env_settings(root: Path, rows: list[dict]) -> list[dict]:
    """The distinct `env` sections of the runs' config.yaml (runs without one are skipped)."""
    seen: list[dict] = []
    for r in rows:
        path = run_dir_for(root, r["algo"], int(r["seed"])) / "config.yaml"
        try:
            env = (yaml.safe_load(path.read_text()) or {}).get("env")
        except (OSError, yaml.YAMLError):
            continue
        if isinstance(env, dict) and env not in seen:
            seen.append(env)
    return seen


def render_report(
    rows: list[dict], figures=None, reproduction=None, outcomes=None, root: Path | None = None, system=None
) -> str:
    """The markdown text of report.md from summary rows, a FigureSet and the Reproduction's settings.

    `system`: the runs' system (default: from the runs' config.yaml under `root`, else the pendulum).
    """
    system = system if system is not None else reproduction_system(root)
    published = paper.has_published(system.name)
    stats = aggregate(rows)
    episodes = (
        reproduction.episodes if reproduction is not None else int(max((r.get("episodes", 0) for r in rows), default=0))
    )
    seeds = sorted({int(r["seed"]) for r in rows})
    envs = run_env_settings(root, rows) if root is not None else []
    steps = envs[0].get("episode_steps", system.episode_steps) if envs else system.episode_steps
    lines = [
        paper.TITLE
        if published
        else f"# Reproduction: DDPG, DDPG-QP and DDPG-SOSP on the {system.name} system (`{_env_id(system)}`)",
        "",
    ]
    lines.append(f"Generated by `sosrl reproduce` on {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')}{_version_text()}.")
    settings = [
        f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''} ({', '.join(map(str, seeds))})",
        f"{episodes} episodes of {steps} steps per run",
    ]
    recipes = recipe_names(rows, reproduction)
    if recipes:
        settings.append(
            ("learning recipe " if len(recipes) == 1 else "learning recipes (mixed!) ")
            + ", ".join(f"`{r}`" for r in recipes)
            + " for every algorithm"
        )
    if reproduction is not None:
        if reproduction.quick:
            settings.append("the `--quick` preset")
        if reproduction.overrides:
            settings.append("overrides " + ", ".join(f"`{k}={v}`" for k, v in reproduction.overrides.items()))
    lines += [f"Settings: {'; '.join(settings)}.", ""]
    lines += [f"- Recipe `{r}`: {RECIPE_NOTES[r]}." for r in recipes if r in RECIPE_NOTES]
    if any(r in RECIPE_NOTES for r in recipes):
        lines.append("")
    errors = {(o.algo, o.seed): o.error for o in outcomes or [] if o.error}
    incomplete = [r for r in rows if r.get("status") != "complete"]
    if incomplete:
        lines += ["**Runs that did not finish** (their finished episodes, if any, are included):", ""]
        for r in incomplete:
            err = errors.get((r["algo"], r["seed"]))
            lines.append(
                f"- {algo_label(r['algo'])} seed {r['seed']}: {r.get('status')}, {r['episodes']} episodes"
                + (f": `{err}`" if err else "")
            )
        lines.append("")
    if published:
        lines += paper.short_runs_note(episodes)

    kernel = load_kernel_info(root) if root is not None else None
    unfiltered = unfiltered_algos(rows)
    if published:
        lines += [
            "## Results next to the published numbers",
            "",
            "Ours: "
            + ("mean ± sample std over seeds (each seed: the per-run table below)" if len(seeds) > 1 else "one seed")
            + f"; counts are per run, out of the run's episodes or steps. Paper: {paper.PUBLISHED_SOURCE}, the first "
            f"{paper.PUBLISHED_EPISODES} episodes of each published run (one run each).",
            "",
        ]
        lines += (
            comparison_table(stats, unfiltered, kernel["area"] if kernel else None)
            if stats
            else ["No run has finished an episode yet."]
        )
        ours, paper_ratio = paper.wall_time_ratio(stats)
        lines += ["", f"Wall-time ratio DDPG-SOSP / DDPG per step: ours {ratio(ours)}, paper {paper_ratio:.1f}x.", ""]
        if kernel:
            lines += [
                (
                    f"Viability kernel of the true plant (computed for this reproduction, `kernel.json`): area "
                    f"{kernel['area']:.1f} on a {' x '.join(str(n) for n in kernel['grid']['shape'])} grid."
                ),
                "",
            ]
    else:
        lines += [
            "## Results",
            "",
            "Ours: "
            + ("mean ± sample std over seeds (each seed: the per-run table below)" if len(seeds) > 1 else "one seed")
            + "; counts are per run, out of the run's episodes or steps. No published numbers exist for this "
            "system.",
            "",
        ]
        lines += results_table(stats, system, unfiltered, kernel) if stats else ["No run has finished an episode yet."]
        lines.append("")
        if kernel:
            lines += [
                (
                    f"Reference set of the true plant (computed for this reproduction, `kernel.json`, method "
                    f"{kernel.get('method', 'grid viability')}): volume {kernel['area']:.4g} on a "
                    f"{' x '.join(str(n) for n in kernel['grid']['shape'])} grid."
                ),
                "",
            ]
    if stats:
        lines += ["## Against the reference controller", ""]
        lines += reference_section(stats, load_reference_summary(root) if root is not None else None)

    lines += ["## Figures", ""]
    paths = getattr(figures, "paths", {}) or {}
    captions = figure_captions(system)
    for name, path in paths.items():
        rel = Path(path)
        if root is not None:
            with contextlib.suppress(ValueError):
                rel = Path(path).resolve().relative_to(Path(root).resolve())
        caption = captions.get(name, name)
        lines += [f"![{caption}]({rel.as_posix()})", "", f"*{caption}*", ""]
    if not paths:
        lines += ["No figures were drawn.", ""]
    for note in getattr(figures, "notes", []) or []:
        lines.append(f"- Not drawn: {note}.")
    if getattr(figures, "notes", None):
        lines.append("")

    lines += ["## Discussion", ""]
    lines += [f"- {b}" for b in discussion(stats, episodes, envs, system, unfiltered)] if stats else ["- No data yet."]
    metrics = None if published else [(m.name, m.label.replace(" per episode", "")) for m in system.episode_metrics]
    lines += ["", "## Per run", ""] + per_run_table(rows, metrics)
    lines += ["", "## Definitions", "", paper.DEFINITIONS if published else _definitions(system), ""]
    return "\n".join(lines)


def _definitions(system) -> str:
    limits = [
        f"{m.name} {'>=' if m.reduce == 'min' else '<='} {m.limit:g}"
        for m in system.episode_metrics
        if m.limit is not None
    ]
    return (
        "An unsafe step is a step whose post-step state violates the constraint set (`system.is_unsafe`); a "
        "violating episode has an unsafe step"
        + (f" or breaks a metric limit ({', '.join(limits)})" if limits else "")
        + ". Rates are over all steps of a run. An uncertified step is one where the filter could not prove "
        "the applied action safe for the model's uncertainty interval (QP: slack > 0). Filter time is the "
        "safety filter's time per step; wall time includes training. Per-run numbers: `summary.csv`; "
        "per-episode and per-step data: `runs/{algo}/seed_{k}/`."
    )


def _env_id(system) -> str:
    try:
        return system_spec(system.name).env_id
    except ValueError:
        return system.name


def recipe_names(rows: list[dict], reproduction=None) -> list[str]:
    """The learning recipe(s) the runs were resolved with (run.json), else the reproduction's."""
    names = list(dict.fromkeys(r.get("recipe") for r in rows if r.get("recipe")))
    if not names and reproduction is not None and getattr(reproduction, "recipe", None):
        names = [reproduction.recipe]
    return names


def _version_text() -> str:
    try:
        from sosrl import __version__
    except ImportError:  # pragma: no cover
        __version__ = "?"
    text = f" (sosrl {__version__}"
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=False,
            cwd=Path(__file__).parent,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return text + (f", commit {commit})" if commit else ")")


def write_report(root: Path, rows: list[dict], figures=None, reproduction=None, outcomes=None, system=None) -> Path:
    """Render and write `root/report.md` (`system`: as `render_report`); returns its path."""
    path = Path(root) / "report.md"
    atomic_write_text(path, render_report(rows, figures, reproduction, outcomes, root, system))
    return path
