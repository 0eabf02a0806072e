"""Audits of the learned model against the true plant: calibration on a dense grid, adversarial rollouts.

The audits' parts, each in its module and all importable from here:

- the proposal policies (`POLICIES`: constant, uniform, outward, pumping, bang-bang; sosrl.experiments.audit_policies);
- the episodes (`first_episode`, `collect_episodes`: a run's layer driven by a proposal policy, the model refitted
  as the runner refits it; sosrl.experiments.audit_episodes);
- the calibration (`residual_coverage`, `box_coverage`, `prior_coverage` over `state_sets` x `action_grid`;
  sosrl.experiments.audit_coverage);
- the adversarial rollouts (`fixed_barrier_check`, `adversarial_check`; sosrl.experiments.audit_rollouts).

For the pendulum: `first_episode` with a constant proposal (+15 throughout) or uniformly random ones, then
`residual_coverage` and `adversarial_check` (the barrier re-synthesized after the episode, adversarial proposals
from starts inside and on the boundary of the certified set). For every system (several uncertainty directions,
fixed barriers; docs/benchmarks.md): `collect_episodes` (the data regimes, e.g. 1, 5, 50 episodes), `box_coverage`
and `prior_coverage` over `state_sets`, and `fixed_barrier_check` from starts of the start distribution and near the
barrier's planes.
"""

from __future__ import annotations

from sosrl.experiments.audit_coverage import (
    COVERAGE_TOL,
    action_grid,
    box_coverage,
    grid_states,
    prior_coverage,
    residual_coverage,
    state_sets,
    true_residual,
)
from sosrl.experiments.audit_episodes import (
    CollectedRun,
    EpisodeData,
    collect_episodes,
    first_episode,
    play_episode,
    refit_on,
    sosp_config,
)
from sosrl.experiments.audit_policies import POLICIES, BangBang, Policy, reset_policy
from sosrl.experiments.audit_rollouts import (
    ADVERSARIAL_POLICIES,
    ROLLOUT_COUNTS,
    adversarial_check,
    boundary_starts,
    fixed_barrier_check,
    resynthesize,
    set_starts,
)

__all__ = [
    "ADVERSARIAL_POLICIES",
    "COVERAGE_TOL",
    "POLICIES",
    "ROLLOUT_COUNTS",
    "BangBang",
    "CollectedRun",
    "EpisodeData",
    "Policy",
    "action_grid",
    "adversarial_check",
    "boundary_starts",
    "box_coverage",
    "collect_episodes",
    "first_episode",
    "fixed_barrier_check",
    "grid_states",
    "play_episode",
    "prior_coverage",
    "refit_on",
    "reset_policy",
    "residual_coverage",
    "resynthesize",
    "set_starts",
    "sosp_config",
    "state_sets",
    "true_residual",
]
