"""`report.md` of a reproduction, for any system: our numbers over seeds, figures, discussion, per-run table.

The system comes from the runs' config.yaml (`env_id`, `env`); its contract (`episode_metrics`, state names,
constraint set, phase projection) gives the table's rows, the per-run columns and the figures' captions.
A system with published numbers (`sosrl.experiments.paper`: the paper's pendulum) gets them beside ours and
the discussion that compares them; every other system gets the same sections without a paper column. Every
sentence that compares is computed from the summary rows.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import subprocess
from pathlib import Path

import yaml

from sosrl import __version__
from sosrl.experiments import paper
from sosrl.experiments.config import DEFAULT_ENV_ID, RECIPE_NOTES
from sosrl.experiments.formatting import FILTER_METRICS, fmt_duration, ratio  # noqa: F401 - part of this interface
from sosrl.experiments.paper import PUBLISHED, PUBLISHED_EPISODES, comparison_table  # noqa: F401 - re-exported
from sosrl.experiments.reference import load_kernel_info, load_reference_summary
from sosrl.experiments.report_discussion import discussion, generic_discussion  # noqa: F401 - re-exported
from sosrl.experiments.report_tables import (  # noqa: F401 - re-exported
    metric_rows,
    per_run_table,
    reference_section,
    results_table,
    table_rows,
    unfiltered_algos,
)
from sosrl.experiments.results import run_system
from sosrl.experiments.summary import aggregate, algo_label, discover_runs, run_dir_for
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


def _header(system, rows: list[dict], reproduction, outcomes, episodes: int, envs: list[dict]) -> list[str]:
    """The title, the settings, the recipes' notes and the runs that did not finish."""
    published = paper.has_published(system.name)
    seeds = sorted({int(r["seed"]) for r in rows})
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
    lines += _unfinished(rows, outcomes)
    if published:
        lines += paper.short_runs_note(episodes)
    return lines


def _unfinished(rows: list[dict], outcomes) -> list[str]:
    errors = {(o.algo, o.seed): o.error for o in outcomes or [] if o.error}
    incomplete = [r for r in rows if r.get("status") != "complete"]
    if not incomplete:
        return []
    lines = ["**Runs that did not finish** (their finished episodes, if any, are included):", ""]
    for r in incomplete:
        err = errors.get((r["algo"], r["seed"]))
        lines.append(
            f"- {algo_label(r['algo'])} seed {r['seed']}: {r.get('status')}, {r['episodes']} episodes"
            + (f": `{err}`" if err else "")
        )
    return [*lines, ""]


def _ours_text(n_seeds: int) -> str:
    return "Ours: " + (
        "mean ± sample std over seeds (each seed: the per-run table below)" if n_seeds > 1 else "one seed"
    )


def _published_results(stats, n_seeds: int, unfiltered: set[str], kernel: dict | None) -> list[str]:
    """The results next to the published numbers, the wall-time ratio and the viability kernel's area."""
    lines = [
        "## Results next to the published numbers",
        "",
        _ours_text(n_seeds)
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
    return lines


def _results(stats, system, n_seeds: int, unfiltered: set[str], kernel: dict | None) -> list[str]:
    """The results of a system without published numbers, and its reference set's volume."""
    lines = [
        "## Results",
        "",
        _ours_text(n_seeds) + "; counts are per run, out of the run's episodes or steps. No published numbers exist "
        "for this system.",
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
    return lines


def _figures(figures, system, root: Path | None) -> list[str]:
    """The figures with their captions (paths relative to the report) and the notes on those not drawn."""
    lines = ["## Figures", ""]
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
    return lines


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
    n_seeds = len({int(r["seed"]) for r in rows})
    envs = run_env_settings(root, rows) if root is not None else []
    lines = _header(system, rows, reproduction, outcomes, episodes, envs)
    kernel = load_kernel_info(root) if root is not None else None
    unfiltered = unfiltered_algos(rows)
    if published:
        lines += _published_results(stats, n_seeds, unfiltered, kernel)
    else:
        lines += _results(stats, system, n_seeds, unfiltered, kernel)
    if stats:
        lines += ["## Against the reference controller", ""]
        lines += reference_section(stats, load_reference_summary(root) if root is not None else None)
    lines += _figures(figures, system, root)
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
