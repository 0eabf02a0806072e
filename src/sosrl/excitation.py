"""Safe excitation: episodes whose proposals push towards the edge of the filter's certified set, so that the
learned model gets data where the set would grow (docs/method.md, 'Certified planes', 'Excitation').

A set certified for the learned model grows only where the model's interval is narrow, and the interval is
narrow only near data; an agent that has learned to stay near the centre gathers none at the set's edge, and the
set stops growing about one grid cell past where the agent has been. An excitation episode replaces the agent's
nominal action at every step by `edge_action`: the vertex of the action box whose nominal next state has the
smallest barrier value (the most outward push). The filter certifies or corrects that action exactly as it does
the agent's, so the episode's steps keep their certificates and the state rides along the set's boundary.

`barrier.excite_every` k > 0 makes episodes 2, 2 + k, 2 + 2k, ... up to `barrier.excite_until` (None: half of the
run's episodes) excitation episodes; 0 (the default) never excites. Episode 1 is never one: the prior's set
gives no edge worth reaching. The agent learns from excitation steps as from its own (the action it stores is
the applied one, minus the compensator), its own proposal is not replayed there, and episodes.csv's
`excited_steps` counts them.

>>> sched = ExcitationSchedule(every=3, until=10)
>>> [e for e in range(1, 13) if sched.active(e)]
[2, 5, 8]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sosrl.grids import box_vertices


@dataclass(frozen=True)
class ExcitationSchedule:
    """Which episodes excite (module docstring): every `every`-th from episode 2 up to `until` (0: never)."""

    every: int = 0
    until: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 0:
            raise ValueError(f"barrier.excite_every must be an integer >= 0, got {self.every!r}")
        if isinstance(self.until, bool) or not isinstance(self.until, int) or self.until < 0:
            raise ValueError(f"barrier.excite_until must be an integer >= 0, got {self.until!r}")

    @classmethod
    def from_options(
        cls, options, episodes: int | None, caller: str = "sosrl train", filtered: bool = True
    ) -> ExcitationSchedule:
        """The schedule of a run's `barrier` section (`excite_every`, `excite_until`) for `episodes` episodes
        (None: a driver without an episode count, `make_safe_env`, which then needs `excite_until`). `filtered`:
        the run has a filter (excitation without one is refused: it pushes towards the filter's set's edge)."""
        every = int(options.get("excite_every", 0) or 0)
        until = options.get("excite_until")
        if every and not filtered:
            raise ValueError("barrier.excite_every needs a filter: excitation pushes towards the filter's set's edge")
        if until is None and every and episodes is None:
            raise ValueError(f"barrier.excite_every needs barrier.excite_until with {caller} (no episode count)")
        if not every:
            return cls(0, 0)
        return cls(every, int(until) if until is not None else int(episodes or 0) // 2)

    @property
    def enabled(self) -> bool:
        return self.every > 0 and self.until >= 2

    def active(self, episode: int) -> bool:
        """Whether episode `episode` (1-based) is an excitation episode."""
        return self.enabled and 2 <= episode <= self.until and (episode - 2) % self.every == 0


def edge_action(safety_filter, state: np.ndarray) -> np.ndarray:
    """The vertex of the action box whose nominal next state `c + B a` has the smallest barrier value of the
    filter's certified set (`safety_filter.barrier_value`, at the wrapped successor).

    >>> import sosrl
    >>> env = sosrl.make_safe_env("pendulum", filter="sos")
    >>> flt = env.safety_filter
    >>> edge_action(flt, np.array([0.3, 1.0])).tolist() == [float(flt.system.action_high[0])]  # pushes on
    True
    """
    system = safety_filter.system
    c, B = system.nominal_affine(np.asarray(state, float))
    V = box_vertices(system.action_low, system.action_high)
    X = system.wrap_state(c[None, :] + V @ np.asarray(B, float).T)
    values = [safety_filter.barrier_value(x, wrapped=True) for x in X]
    return V[int(np.argmin(values))].copy()


class EdgeExcitation:
    """The layer's excitation policy (`SafetyLayer.excitation`): `edge_action` for the filter's current set."""

    def __init__(self, safety_filter):
        self.filter = safety_filter

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return edge_action(self.filter, state)


def excite(layer, safety_filter, schedule: ExcitationSchedule, episode: int) -> None:
    """Give `layer` the excitation policy of episode `episode` under `schedule` (None when it does not excite)."""
    layer.excitation = EdgeExcitation(safety_filter) if schedule.active(episode) else None
