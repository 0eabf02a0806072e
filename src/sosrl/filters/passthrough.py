"""The pass-through filter (plain DDPG): applies the torque-box clipped proposal, certifies nothing."""

from __future__ import annotations

from sosrl.filters.base import FilterResult, SafetyFilter, register_filter


@register_filter("none")
class PassThroughFilter(SafetyFilter):
    certifies = False  # no certified set: its steps are never recovering

    def _certify(self, state, a_nom):
        return FilterResult(
            action=self.clip(a_nom),
            proposed=a_nom,
            intervened=False,
            certified=False,
            barrier_value=self.barrier_value(state),
            margin=float("nan"),
            status="passthrough",
            solve_time_s=0.0,
        )
