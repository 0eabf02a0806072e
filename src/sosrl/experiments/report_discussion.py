"""The discussion of `report.md`: the paper's comparison for a system with published numbers
(`sosrl.experiments.paper.discussion`), else bullets on the task and each algorithm's safety and cost, every
sentence computed from the summary rows."""

from __future__ import annotations

import dataclasses
import math

from sosrl.experiments import paper
from sosrl.experiments.config import DEFAULT_ENV_ID
from sosrl.experiments.formatting import fmt_spread, fmt_value, fraction, model_check_sentence, pct
from sosrl.experiments.summary import Spread, algo_label
from sosrl.systems import make_system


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
    unfiltered: frozenset[str] | set[str] = frozenset(),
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
    unfiltered: frozenset[str] | set[str] = frozenset(),
) -> list[str]:
    """The discussion's bullets: the paper's comparison for a system with published numbers (the default
    system, the pendulum: `sosrl.experiments.paper.discussion`), else `generic_discussion`."""
    system = system if system is not None else make_system(DEFAULT_ENV_ID)
    if paper.has_published(system.name):
        return paper.discussion(stats, episodes, env_settings)
    return generic_discussion(stats, episodes, system, env_settings or [], unfiltered)
