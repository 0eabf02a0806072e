"""The pass-through filter (plain DDPG): applies the torque-box clipped proposal, certifies nothing."""

from __future__ import annotations

from sosrl.filters.base import SafetyFilter, register_filter


@register_filter("none")
class PassThroughFilter(SafetyFilter):
    certifies = False  # no certified set: its steps are never recovering

    def _certify(self, state, a_nom):
        hval = self.barrier_value(state)
        return self.make_result(self.clip(a_nom), a_nom, hval, float("nan"), "passthrough", intervened=False)
