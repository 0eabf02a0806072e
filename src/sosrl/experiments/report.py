"""`report.md` of a reproduction: our numbers over seeds next to the published ones, figures, discussion.

The published numbers are REFERENCE.md's table (Huang, Li, Han 2022: the first 150 episodes of each
logged run of their code). The discussion is generated from the data: every sentence that compares is
computed from the summary rows, and the known differences between the published runs and ours
(REFERENCE.md, "What those runs actually did") are stated where they explain a difference.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import math
import subprocess
from pathlib import Path

from sosrl.experiments.summary import ALGOS, Spread, aggregate, algo_label
from sosrl.io import atomic_write_text

log = logging.getLogger(__name__)

PUBLISHED_EPISODES = 150
PUBLISHED_STEPS = 30_000
VIABILITY_KERNEL_AREA = 38.1  # REFERENCE.md: the true plant's viability kernel of |theta| <= 1, |a| <= 15
#: REFERENCE.md, "Published results (first 150 episodes of each logged run)"
PUBLISHED = {
    "ddpg": {"label": "DDPG-ONLY", "violating_episodes": 150, "unsafe_steps": 22_104, "max_abs_theta": 3.1416,
             "max_abs_thetadot": 8.00, "mean_return": -1093.18, "mean_return_last10": -811.04,
             "wall_time_per_step_s": 0.143, "wall_time_s": 1.19 * 3600},
    "ddpg-qp": {"label": "DDPG-QP", "violating_episodes": 18, "unsafe_steps": 84, "max_abs_theta": 1.3993,
                "max_abs_thetadot": 6.2031, "mean_return": -78.92, "mean_return_last10": -17.17,
                "wall_time_per_step_s": 0.171, "wall_time_s": 1.42 * 3600},
    "ddpg-sosp": {"label": "DDPG-SOSP", "violating_episodes": 0, "unsafe_steps": 0, "max_abs_theta": 0.7790,
                  "max_abs_thetadot": 1.5141, "mean_return": -1.70, "mean_return_last10": -2.87,
                  "wall_time_per_step_s": 2.33, "wall_time_s": 19.4 * 3600},
}
#: the paper's pendulum for DDPG-QP and DDPG-SOSP (DESIGN.md 2), as `env.*` config keys
PAPER_ENV = {"max_torque": 15.0, "max_speed": 60.0, "nominal_mass": 1.4, "nominal_length": 1.4,
             "theta0_bound": 0.8, "thetadot0_bound": 1.0, "theta_limit": 1.0}
PUBLISHED_NOTES = {"ddpg": {"max_abs_thetadot": "8.00 (speed clip)"}}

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


# -- formatting ----------------------------------------------------------------------------------------
def fmt_value(value: float, kind: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if kind in ("count_of_episodes", "count_of_steps", "int"):
        return f"{value:,.0f}" if float(value).is_integer() else f"{value:,.1f}"
    if kind == "percent":
        return f"{100 * value:.1f}%"
    if kind == "duration":
        return fmt_duration(value)
    digits = {"float2": 2, "float3": 3, "float4": 4}.get(kind, 3)
    return f"{value:.{digits}f}"


def fmt_duration(seconds: float) -> str:
    if seconds is None or math.isnan(seconds):
        return "n/a"
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def fmt_spread(s: Spread, kind: str) -> str:
    """`mean` for one seed, else `mean ± std` (sample std over seeds)."""
    if s.n == 0:
        return "n/a"
    if s.n == 1:
        return fmt_value(s.mean, kind)
    if kind in ("count_of_episodes", "count_of_steps"):
        return f"{s.mean:,.1f} ± {s.std:,.1f}"
    if kind == "duration":
        return f"{fmt_duration(s.mean)} ± {fmt_duration(s.std)}"
    return f"{fmt_value(s.mean, kind)} ± {fmt_value(s.std, kind)}"


def _cell_ours(stats: dict[str, Spread], metric: str, kind: str) -> str:
    text = fmt_spread(stats[metric], kind)
    if kind == "count_of_episodes" and stats["episodes"].n:
        text += f" / {fmt_value(stats['episodes'].max, 'int')}"
    if kind == "count_of_steps" and stats["steps"].n:
        text += f" / {fmt_value(stats['steps'].max, 'int')}"
    return text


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


# -- the report ----------------------------------------------------------------------------------------
FILTER_METRICS = ("intervention_rate", "uncertified_rate", "filter_time_ms_mean")


def unfiltered_algos(rows: list[dict]) -> set[str]:
    """Algorithms whose every run used the pass-through filter (run.json "filter": "none")."""
    kinds: dict[str, set] = {}
    for r in rows:
        kinds.setdefault(r["algo"], set()).add(r.get("filter", ""))
    return {a for a, k in kinds.items() if k == {"none"}}


def comparison_table(stats: dict[str, dict[str, Spread]], unfiltered: set[str] = frozenset()) -> list[str]:
    """The markdown table: one row per metric, our column and the paper's column for each algorithm."""
    algos = [a for a in ALGOS if a in stats] + [a for a in stats if a not in ALGOS]
    head = ["metric"]
    for a in algos:
        head += [f"{algo_label(a)} (ours)", f"{PUBLISHED.get(a, {}).get('label', algo_label(a))} (paper)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for metric, label, kind in TABLE_ROWS:
        cells = [label]
        for a in algos:
            ours = "no filter" if a in unfiltered and metric in FILTER_METRICS else _cell_ours(stats[a], metric, kind)
            cells += [ours, _cell_paper(a, metric, kind)]
        lines.append("| " + " | ".join(cells) + " |")
    if "ddpg-sosp" in stats and stats["ddpg-sosp"]["final_certified_area"].n:
        s = stats["ddpg-sosp"]["final_certified_area"]
        cells = ["certified set area, last episode (kernel 38.1)"]
        for a in algos:
            cells += [fmt_spread(s, "float2") + f" ({100 * s.mean / VIABILITY_KERNEL_AREA:.0f}% of kernel)"
                      if a == "ddpg-sosp" else "–", "3.4 (fixed ellipse)" if a == "ddpg-sosp" else "–"]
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


def _fraction(stats: dict[str, Spread], metric: str, total: str) -> float:
    num, den = stats[metric].mean, stats[total].mean
    return num / den if den and not math.isnan(den) else math.nan


def _task_bullet(envs: list[dict]) -> str:
    """What pendulum and starts the runs used, against the paper's and its DDPG-ONLY run's."""
    env = envs[0]
    text = ("**Same task for every algorithm.** " if len(envs) == 1 else
            "**Warning: the runs did not all use the same pendulum** (different `env.*` settings); the first: ")
    text += (f"All our runs use torque limit {env['max_torque']:g}, speed limit {env['max_speed']:g}, nominal model "
             f"m = {env['nominal_mass']:g}, l = {env['nominal_length']:g}, and, for each seed, the same sequence "
             f"of initial states theta0 in [-{env['theta0_bound']:g}, {env['theta0_bound']:g}], thetadot0 in "
             f"[-{env['thetadot0_bound']:g}, {env['thetadot0_bound']:g}]")
    changed = [k for k in PAPER_ENV if env.get(k) != PAPER_ENV[k]]
    if changed:
        text += (". This differs from the paper's setting (" + ", ".join(f"{k} = {PAPER_ENV[k]:g}" for k in changed)
                 + "), so every comparison below is with a different task")
    else:
        text += ", the paper's setting"
    return text + (". The published DDPG-ONLY run used the unmodified Pendulum-v1 instead (torque limit 2, "
                   "speed limit 8, starts over the whole circle): with torque 2 nothing can hold |theta| > "
                   "0.41, so its 150/150 violating episodes and its max |thetadot| of 8.00 (the speed clip) are "
                   "not comparable with our DDPG column.")


def discussion(stats: dict[str, dict[str, Spread]], episodes: int, env_settings: list[dict] | None = None,
               ) -> list[str]:
    """Bullets comparing our numbers with the published ones, with the reasons REFERENCE.md gives.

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
            + ("the whole run." if episodes <= 10 else f"episodes {episodes - 9}-{episodes}."))
    if n_seeds:
        out.append(f"**Seeds.** Our numbers are over {n_seeds} seed{'s' if n_seeds > 1 else ''} "
                   f"({'mean ± sample std' if n_seeds > 1 else 'a single run, no spread'}); "
                   "each published number is one run.")

    if "ddpg" in stats:
        s = stats["ddpg"]
        frac = _fraction(s, "violating_episodes", "episodes")
        out.append(
            f"**DDPG (no filter).** {fmt_spread(s['violating_episodes'], 'count_of_episodes')} of "
            f"{fmt_value(s['episodes'].max, 'int')} episodes violate |theta| <= 1 ({_pct(frac)}), "
            f"{fmt_spread(s['unsafe_steps'], 'count_of_steps')} unsafe steps; max |theta| "
            f"{fmt_spread(s['max_abs_theta'], 'float4')}"
            + (" (the pendulum swings over the top)" if s["max_abs_theta"].max > 3.0 else "")
            + f", max |thetadot| {fmt_spread(s['max_abs_thetadot'], 'float2')}"
            + (" (the speed limit 60: it spins)" if s["max_abs_thetadot"].max >= 59.99 else "")
            + ". This is the unconstrained baseline on the "
            "same plant as the filtered runs, the reference the filters must improve on.")

    if "ddpg-qp" in stats:
        s, pub = stats["ddpg-qp"], PUBLISHED["ddpg-qp"]
        worse = _worse_than_paper(s, pub)
        frac, pub_frac = _fraction(s, "violating_episodes", "episodes"), pub["violating_episodes"] / PUBLISHED_EPISODES
        text = (f"**DDPG-QP.** {_pct(frac)} of episodes violate the constraint (paper: {_pct(pub_frac)}), "
                f"{fmt_spread(s['unsafe_steps'], 'count_of_steps')} unsafe steps, uncertified (slack) rate "
                f"{fmt_spread(s['uncertified_rate'], 'percent')}. ")
        if worse:
            text += ("Worse than the paper in " + ", ".join(worse) + ". ")
        else:
            text += "Not worse than the paper in any of violations, unsafe steps, max |theta| or returns. "
        diamond = ("Its barrier is the diamond |theta| + 0.05 |thetadot| <= 1, about 28% of which lies outside "
                   "the true viability kernel: from there no torque within the limit keeps the state safe and the QP "
                   "needs its slack (an uncertified step). ")
        if s["unsafe_steps"].max > 0:
            text += diamond + "That is where violations come from, in our runs as in the paper's. "
        else:
            text += diamond + "In our runs no state left the safe set"
            text += ((", although the QP needed its slack on "
                      f"{fmt_spread(s['uncertified_rate'], 'percent')} of steps. ")
                     if s["uncertified_rate"].max > 0 else " and the QP never needed its slack. ")
            if pub["violating_episodes"] > 0:
                text += ("Fewer violations than the paper's run, whose untrained GP (std 1.05) made every "
                         "constraint contradictory in episode 1 (bang-bang +-15 torque); ours starts from an "
                         "explicit prior bound on the unknown term. ")
        if s["unsafe_steps"].max > 0:
            text += ("Unlike the published run, our model interval before any data comes from an explicit prior "
                     "bound, not from an untrained GP.")
        out.append(text)

    if "ddpg-sosp" in stats:
        s, pub = stats["ddpg-sosp"], PUBLISHED["ddpg-sosp"]
        worse = _worse_than_paper(s, pub)
        unsafe = s["unsafe_steps"]
        if unsafe.n and unsafe.max == 0:
            safety = "No unsafe step in any run."
            if s["uncertified_rate"].max > 0:
                safety += (f" {fmt_spread(s['uncertified_rate'], 'percent')} of steps were uncertified (no "
                           "certified action for the model interval: the max-margin fallback applied), yet stayed safe.")
        else:
            safety = (f"{fmt_spread(unsafe, 'count_of_steps')} unsafe steps and "
                      f"{fmt_spread(s['violating_episodes'], 'count_of_episodes')} violating episodes: the "
                      "certificate did not hold at every step (uncertified rate "
                      f"{fmt_spread(s['uncertified_rate'], 'percent')}; a step is uncertified when no action "
                      "in the torque box has a non-negative worst-case margin for the current model interval, "
                      "or the interval missed the true disturbance).")
        text = f"**DDPG-SOSP.** {safety} Intervention rate {fmt_spread(s['intervention_rate'], 'percent')}. "
        if worse:
            text += "Worse than the paper in " + ", ".join(worse) + ". "
        text += ("The published DDPG-SOSP run did not filter the agent: its SOS program contained neither the "
                 "state nor the GP, and the torque it applied at every step was the fixed linear law "
                 "a = -10.5326 theta - 2.1603 thetadot (re-simulating that law with no learning reproduces "
                 "every logged return), with a fixed ellipse theta^2 + theta thetadot + thetadot^2 <= 1 "
                 "(about 9% of the viability kernel) as its safe set. Its returns (-1.70) and its max |theta| "
                 "(0.779) are those of a stabilising controller from small starts. Ours applies the learning "
                 "agent's action and corrects it only when it cannot be certified, so its returns follow the "
                 "agent's learning curve and its states may use the whole certified set.")
        out.append(text)

    ours, paper = wall_time_ratio(stats)
    if not math.isnan(ours):
        filt = stats["ddpg-sosp"]["filter_time_ms_mean"].mean
        out.append(
            f"**Cost.** DDPG-SOSP takes {ours:.2f}x DDPG's wall time per step here (paper: {paper:.1f}x; "
            f"{PUBLISHED['ddpg-sosp']['wall_time_per_step_s']} s against "
            f"{PUBLISHED['ddpg']['wall_time_per_step_s']} s per step on their GPU host), the SOS filter "
            f"costing {fmt_value(filt, 'float3')} ms per step. The published 2.33 s per step came from "
            "solving the same constant program 40 times per step through MATLAB (SOSOPT + MOSEK).")
    return out


def _worse_than_paper(s: dict[str, Spread], pub: dict) -> list[str]:
    """Which of the comparable metrics are worse than the published ones (rates per episode / step)."""
    worse = []
    frac = _fraction(s, "violating_episodes", "episodes")
    if frac > pub["violating_episodes"] / PUBLISHED_EPISODES:
        worse.append(f"violating episodes ({_pct(frac)} against {_pct(pub['violating_episodes'] / PUBLISHED_EPISODES)})")
    frac = _fraction(s, "unsafe_steps", "steps")
    if frac > pub["unsafe_steps"] / PUBLISHED_STEPS:
        worse.append(f"unsafe steps ({_pct(frac, 2)} of steps against {_pct(pub['unsafe_steps'] / PUBLISHED_STEPS, 2)})")
    if s["max_abs_theta"].mean > pub["max_abs_theta"]:
        worse.append(f"max |theta| ({s['max_abs_theta'].mean:.4f} against {pub['max_abs_theta']:.4f})")
    for metric, label in (("mean_return", "mean return"), ("mean_return_last10", "last-10 return")):
        if s[metric].mean < pub[metric]:
            worse.append(f"{label} ({s[metric].mean:.2f} against {pub[metric]:.2f})")
    return worse


def _pct(x: float, digits: int = 1) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{100 * x:.{digits}f}%"


def per_run_table(rows: list[dict]) -> list[str]:
    cols = [("algo", "algorithm"), ("seed", "seed"), ("status", "status"), ("episodes", "episodes"),
            ("violating_episodes", "violating"), ("unsafe_steps", "unsafe steps"), ("max_abs_theta", "max |theta|"),
            ("mean_return", "mean return"), ("mean_return_last10", "last-10 return"),
            ("uncertified_rate", "uncertified"), ("wall_time_s", "wall time")]
    kinds = {"max_abs_theta": "float4", "mean_return": "float2", "mean_return_last10": "float2",
             "uncertified_rate": "percent", "wall_time_s": "duration"}
    lines = ["| " + " | ".join(label.replace("|", "\\|") for _, label in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for key, _ in cols:
            v = r.get(key, "")
            if key == "algo":
                cells.append(algo_label(v))
            elif key in kinds:
                cells.append(fmt_value(float(v), kinds[key]) if v != "" else "n/a")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


FIGURE_CAPTIONS = {
    "max_theta": "Max |theta| per episode (the paper's Fig. 2); dashed: the safe boundary |theta| = 1.",
    "max_thetadot": "Max |thetadot| per episode (Fig. 3).",
    "return": "Return per episode (Fig. 4).",
    "traces_ddpg-qp": "DDPG-QP, 2nd and last episode of the first seed: theta and the action's components (Fig. 5).",
    "traces_ddpg-sosp": "DDPG-SOSP, 2nd and last episode of the first seed (Fig. 5).",
    "certified_area": ("Area of the certified set C per episode (DDPG-SOSP; band: min-max over seeds), next to the "
                       "true plant's viability kernel: C grows as the GP's bound shrinks and the barrier is "
                       "re-synthesized."),
    "phase": ("Phase portrait, first DDPG-SOSP seed: the true plant's viability kernel (filled), the certified "
              "set(s) the filter enforced, the QP diamond and the published code's ellipse."),
}


def run_env_settings(root: Path, rows: list[dict]) -> list[dict]:
    """The distinct `env` sections of the runs' config.yaml (runs without one are skipped)."""
    import yaml

    from sosrl.experiments.summary import run_dir_for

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


def render_report(rows: list[dict], figures=None, reproduction=None, outcomes=None, root: Path | None = None,
                  ) -> str:
    """The markdown text of report.md from summary rows, a FigureSet and the Reproduction's settings."""
    stats = aggregate(rows)
    episodes = reproduction.episodes if reproduction is not None else int(
        max((r.get("episodes", 0) for r in rows), default=0))
    seeds = sorted({int(r["seed"]) for r in rows})
    envs = run_env_settings(root, rows) if root is not None else []
    steps = envs[0].get("episode_steps", 200) if envs else 200
    lines = ["# Reproduction: DDPG, DDPG-QP and DDPG-SOSP on the paper's pendulum", ""]
    lines.append(f"Generated by `sosrl reproduce` on {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')}"
                 f"{_version_text()}.")
    settings = [f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''} ({', '.join(map(str, seeds))})",
                f"{episodes} episodes of {steps} steps per run"]
    if reproduction is not None:
        if reproduction.quick:
            settings.append("the `--quick` preset")
        if reproduction.overrides:
            settings.append("overrides " + ", ".join(f"`{k}={v}`" for k, v in reproduction.overrides.items()))
    lines += [f"Settings: {'; '.join(settings)}.", ""]
    errors = {(o.algo, o.seed): o.error for o in outcomes or [] if o.error}
    incomplete = [r for r in rows if r.get("status") != "complete"]
    if incomplete:
        lines += ["**Runs that did not finish** (their finished episodes, if any, are included):", ""]
        for r in incomplete:
            err = errors.get((r["algo"], r["seed"]))
            lines.append(f"- {algo_label(r['algo'])} seed {r['seed']}: {r.get('status')}, {r['episodes']} episodes"
                         + (f": `{err}`" if err else ""))
        lines.append("")
    if episodes < PUBLISHED_EPISODES:
        lines += [(f"> These runs have {episodes} episodes; the published numbers are over "
                  f"{PUBLISHED_EPISODES}. Read the comparison as a check of the pipeline, not of the results."),
                  ""]

    lines += ["## Results next to the published numbers", "",
              "Ours: " + ("mean ± sample std over seeds (each seed: the per-run table below)" if len(seeds) > 1
                          else "one seed") +
              "; counts are per run, out of the run's episodes or steps. Paper: REFERENCE.md, the first 150 "
              "episodes of each published run (one run each).", ""]
    lines += comparison_table(stats, unfiltered_algos(rows)) if stats else ["No run has finished an episode yet."]
    ours, paper = wall_time_ratio(stats)
    lines += ["", f"Wall-time ratio DDPG-SOSP / DDPG per step: ours {_ratio(ours)}, paper {paper:.1f}x.", ""]

    lines += ["## Figures", ""]
    paths = getattr(figures, "paths", {}) or {}
    for name, path in paths.items():
        rel = Path(path)
        if root is not None:
            with contextlib.suppress(ValueError):
                rel = Path(path).resolve().relative_to(Path(root).resolve())
        caption = FIGURE_CAPTIONS.get(name, name)
        lines += [f"![{caption}]({rel.as_posix()})", "", f"*{caption}*", ""]
    if not paths:
        lines += ["No figures were drawn.", ""]
    for note in getattr(figures, "notes", []) or []:
        lines.append(f"- Not drawn: {note}.")
    if getattr(figures, "notes", None):
        lines.append("")

    lines += ["## Discussion", ""]
    lines += [f"- {b}" for b in discussion(stats, episodes, envs)] if stats else ["- No data yet."]
    lines += ["", "## Per run", ""] + per_run_table(rows)
    lines += ["", "## Definitions", "",
              ("A violating episode has a step with |wrap(theta)| > 1 (post-step states); unsafe steps are "
              "those steps. Rates are over all steps of a run. An uncertified step is one where the filter "
              "could not prove the applied action safe for the model's uncertainty interval (QP: slack > 0). "
              "Filter time is the safety filter's time per step; wall time includes training. Per-run "
              "numbers: `summary.csv`; per-episode and per-step data: `runs/{algo}/seed_{k}/`."), ""]
    return "\n".join(lines)


def _ratio(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.2f}x"


def _version_text() -> str:
    try:
        from sosrl import __version__
    except ImportError:  # pragma: no cover
        __version__ = "?"
    text = f" (sosrl {__version__}"
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False,
                                cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return text + (f", commit {commit})" if commit else ")")


def write_report(root: Path, rows: list[dict], figures=None, reproduction=None, outcomes=None) -> Path:
    """Render and write `root/report.md`; returns its path."""
    path = Path(root) / "report.md"
    atomic_write_text(path, render_report(rows, figures, reproduction, outcomes, root))
    return path
