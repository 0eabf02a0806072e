"""Result files of a run: the columns of the per-episode CSV and of the per-step trace CSV."""
from __future__ import annotations

EPISODE_COLUMNS = [
    "episode", "return", "max_abs_theta", "max_abs_thetadot", "unsafe_steps", "intervention_steps",
    "uncertified_steps", "filter_time_ms_mean", "wall_time_s",
    # extensions
    "filter_time_ms_p99", "fallback_steps", "solver_failures", "slack_steps", "faults_injected", "certified_area",
    "gp_points", "start_theta", "start_thetadot", "episode_time_s",
]
STEP_COLUMNS = ["episode", "step", "theta", "thetadot", "a_rl", "a_bar", "a_nom", "a_cbf", "action", "barrier",
                "margin", "intervened", "certified", "fallback", "unsafe", "filter_time_ms", "status"]


