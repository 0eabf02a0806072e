"""The between-episode work of Algorithm 1 (docs/method.md): model refit, filter update, barrier re-synthesis and
compensator refit after each episode, one implementation for the runner and `SafeEnv.end_episode()`."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.presets import resolve_barrier
from sosrl.layer import StepRecord
from sosrl.models.learned import LearnedModel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeUpdate:
    """What the between-episode work did after one episode (`EpisodeUpdater.update`).

    `model_refit`: a fitted GP is in use after the refit (False: the prior interval, or no filter).
    `barrier`: the barrier re-synthesized and set after this episode (None: the previous one stays).
    `barrier_covers_model` and `certified_area` [state units^2]: None without barrier re-synthesis.
    `filter_stats`: the filter's per-episode quantities (`SafetyFilter.episode_stats`).
    """

    episode: int
    steps: int
    model_violations: int
    void_certified_steps: int
    model_refit: bool
    model_margin: float
    gp_points: int
    barrier: object | None
    barrier_covers_model: bool | None
    certified_area: float | None
    compensator_refit: bool
    filter_stats: dict = field(default_factory=dict)

    @property
    def barrier_resynthesized(self) -> bool:
        """Whether a new barrier was certified and set after this episode."""
        return self.barrier is not None


class EpisodeUpdater:
    """The between-episode work of Algorithm 1, the one implementation the runner and any driver call.

    After each episode (`update(records, episode)`), with a filter: the episode's transitions join the
    model's data, the GP is refit (the online check's response rules run in `LearnedModel.refit`), the
    filter takes the new model, and with `barrier.resynthesize` (SOS filter) the barrier is re-synthesized
    on the schedule `barrier.resynthesize_at`, after an episode with a model violation, and whenever the
    model's bound over C outgrew the barrier's certificate; then the compensator is refit on the
    accumulated corrections. Without a filter only the compensator (if any) is refit.

    `barrier_options`: the config's `barrier` section. Building it with re-synthesis synthesizes the
    first barrier for the prior model (needs pydrake; ValueError for a system without a polynomial model).
    The section's schedule keys: resynthesize: re-synthesize the barrier between episodes (SOS filter only).
    resynthesize_at: the episodes after which a re-synthesis is scheduled. warm_start: the barrier preset the
    first re-synthesis after data starts from (None: the system's `warm_start_barrier`). The other keys are
    BarrierManager's.
    """

    def __init__(
        self, system, model: LearnedModel, safety_filter, compensator, barrier_options: Mapping, filtered: bool
    ):
        self.system = system
        self.model = model
        self.filter = safety_filter
        self.compensator = compensator
        self.filtered = bool(filtered)
        self.manager: Any = None  # a BarrierManager when re-synthesis is on
        self.resynthesize_at: set[int] = set()
        self._init_barrier_manager(dict(barrier_options))

    def _init_barrier_manager(self, opts: dict) -> None:
        if not opts.pop("resynthesize", False) or not hasattr(self.filter, "set_barrier"):
            return
        # a system without a polynomial model on a box refuses re-synthesis here, before any work (ValueError)
        self.system.polynomial_nominal()
        self.resynthesize_at = set(opts.pop("resynthesize_at", []))
        warm = opts.pop("warm_start", None) or self.system.warm_start_barrier
        for k in ("box_lo", "box_hi", "bound_grid"):
            if k in opts:
                opts[k] = tuple(opts[k])
        self.manager = BarrierManager(**opts)
        b = self.manager.initial(self.model)  # for the prior model: often nothing can be certified
        if b is not None:
            self.filter.set_barrier(b)
        else:
            log.warning(
                "no barrier can be certified for the prior model (%s): episode 1 uses the configured "
                "barrier %r, and its steps are certified only where the filter proves them",
                self.model.source,
                self.filter.barrier.name,
            )
            if warm:
                # the first re-synthesis after data starts from this barrier (fast warm start, not a certificate)
                self.manager.barrier = resolve_barrier(warm, self.system)

    def _maybe_resynthesize(self, ep: int, force: bool = False):
        """Re-synthesize on the schedule, after a model violation (`force`), and whenever the model's bound
        over C outgrew the barrier's certificate. Returns (the new barrier or None, whether the barrier in use
        is certified for the refitted model: its certificate covers the model's bound over C)."""
        covers = self.manager.has_certified and self.manager.still_certified(self.model)
        grown = self.manager.has_certified and not covers
        scheduled = ep in self.resynthesize_at
        if not scheduled and not grown and not force:
            return None, covers
        # only the bound moved: the current barrier's own certificate is tried first (BarrierManager docstring)
        b = self.manager.update(self.model, recertify=grown and not scheduled and not force)
        if b is not None:
            self.filter.set_barrier(b)
            return b, True
        if grown:
            log.warning(
                "episode %d: the model's bound outgrew the barrier's certificate and re-synthesis failed "
                "(%s); steps the filter cannot certify are counted",
                ep,
                self.manager.last_reason,
            )
        return None, covers

    def update(self, records: list[StepRecord], episode: int) -> EpisodeUpdate:
        """Run the between-episode work for one finished episode (1-based `episode`, which the re-synthesis
        schedule reads) from its step records; returns what was done."""
        if not records:
            raise ValueError("the between-episode update needs the records of a finished episode, got none")
        violations = int(sum(r.model_violation for r in records))
        void = int(sum(bool(r.certificate_violation) for r in records))
        refit, barrier, covers = False, None, None
        if self.filtered:
            if violations:
                log.warning(
                    "episode %d: %d model violations (%d of them on certified steps, whose guarantee is "
                    "void); response: W widened at once (margin %.4g), GP refit now%s",
                    episode,
                    violations,
                    void,
                    self.model.margin,
                    ", barrier re-synthesis forced" if self.manager is not None else "",
                )
            self.model.add_episode(
                [r.state for r in records], [r.action for r in records], [r.next_state for r in records]
            )
            refit = bool(self.model.refit())
            self.filter.on_model_update()
            if self.manager is not None:
                barrier, covers = self._maybe_resynthesize(episode, force=violations > 0)
                covers = bool(covers)
        if self.compensator is not None:
            self.compensator.add_episode(
                [r.state for r in records], [r.a_bar for r in records], [r.a_cbf for r in records]
            )
            self.compensator.fit()
        stats = self.filter.episode_stats()
        return EpisodeUpdate(
            episode=episode,
            steps=len(records),
            model_violations=violations if self.filtered else 0,
            void_certified_steps=void if self.filtered else 0,
            model_refit=refit,
            model_margin=self.model.margin,
            gp_points=len(self.model.data),
            barrier=barrier,
            barrier_covers_model=covers,
            certified_area=self.manager.certified_area if self.manager is not None else None,
            compensator_refit=self.compensator is not None,
            filter_stats=stats,
        )
