"""The tables of `report.md`: the results table of a system without published numbers, the reference controller's
section and the per-run table (markdown lines, computed from the summary rows)."""

from __future__ import annotations

import math

from sosrl.experiments.config import ALGOS
from sosrl.experiments.formatting import FILTER_METRICS, cell_ours, fmt_spread, fmt_value
from sosrl.experiments.summary import WITHIN_FACTOR, WITHIN_WINDOW, Spread, algo_label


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
    stats: dict[str, dict[str, Spread]],
    system,
    unfiltered: frozenset[str] | set[str] = frozenset(),
    kernel: dict | None = None,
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
        + "."
        + _reference_details(reference),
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


def _reference_details(reference: dict) -> str:
    """The reference's method (when it says more than its name) and its episode metrics, as a sentence."""
    out = ""
    method = reference.get("method") or ""
    if method and method != reference.get("controller"):
        out += f" Method: {method}."
    metrics = reference.get("metrics") or {}
    if metrics:
        out += " Over every rollout: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()) + "."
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
