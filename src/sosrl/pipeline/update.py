"""The between-episode work of Algorithm 1 (docs/method.md): model refit, filter update, barrier re-synthesis and
compensator refit after each episode, one implementation for the runner and `SafeEnv.end_episode()`."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.planes_manager import PlanesManager
from sosrl.barriers.presets import resolve_barrier
from sosrl.layer import StepRecord
from sosrl.models.learned import LearnedModel

log = logging.getLogger(__name__)

#: the barrier managers by `barrier.method`
MANAGERS = {"sos": BarrierManager, "planes": PlanesManager}
#: seeded uniform samples of the model box for the constraint set's volume
VOLUME_SAMPLES = 100_000


def make_manager(method: str, system, opts: dict):
    """The barrier manager of `barrier.method` with the section's options that it takes (the recipes set the SOS
    synthesis' options, which the planes manager does not read: they are left out, and logged), built before any
    work; ValueError naming a bad method or a system the method cannot handle."""
    if method not in MANAGERS:
        raise ValueError(f"barrier.method must be one of {sorted(MANAGERS)}, got {method!r}")
    cls = MANAGERS[method]
    fields = {f.name for f in dataclasses.fields(cls)}
    unused = sorted(set(opts) - fields)
    if unused:
        log.info("barrier.method %r does not read %s", method, ", ".join(f"barrier.{k}" for k in unused))
    opts = {k: v for k, v in opts.items() if k in fields}
    if method == "sos":
        # a system without a polynomial model on a box refuses re-synthesis here, before any work (ValueError)
        system.polynomial_nominal()
    elif system.action_dim != 1:
        raise ValueError(f"barrier.method 'planes' handles one input; {system.name!r} has {system.action_dim}")
    return cls(**opts)


def constraint_volume(system) -> float:
    """The volume of the constraint set within the model box: the box's volume times the fraction of
    `VOLUME_SAMPLES` seeded uniform states of it inside the constraint set."""
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    S = np.random.default_rng(0).uniform(lo, hi, (VOLUME_SAMPLES, len(lo)))
    return float(np.prod(hi - lo) * np.mean(system.in_constraints(S)))


@dataclass(frozen=True)
class EpisodeUpdate:
    """What the between-episode work did after one episode (`EpisodeUpdater.update`).

    `model_refit`: a fitted GP is in use after the refit (False: the prior interval, or no filter).
    `barrier`: the barrier re-synthesized and set after this episode (None: the previous one stays).
    `barrier_covers_model` and `certified_area` [state units^2]: None without barrier re-synthesis.
    `filter_stats`: the filter's per-episode quantities (`SafetyFilter.episode_stats`).
    `set_certified`, `certified_volume`: the filter's set during the episode (the field comments).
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
    #: whether the filter's set during this episode was certified for the learned model in use, and its volume as
    #: a fraction of the constraint set's within the model box (0 when not certified); None without a filter
    set_certified: bool | None = None
    certified_volume: float | None = None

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
    first re-synthesis after data starts from (None: the system's `warm_start_barrier`). method: which manager
    re-synthesizes, "sos" (a polynomial barrier by SOS synthesis, `sosrl.barriers.manager`) or "planes" (a polytope
    certified for the learned model's linear abstraction, one-input systems on a box, every episode,
    `sosrl.barriers.planes_manager`). excite_every: every how many episodes, from episode 2, an episode's nominal
    actions push towards the certified set's edge to gather data where it would grow (0: never;
    `sosrl.excitation`). excite_until: the last episode that may excite (null: half of the run's episodes). The
    other keys are the manager's (BarrierManager's or PlanesManager's).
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
        self._constraint_volume: float | None = None
        self._init_barrier_manager(dict(barrier_options))

    def _init_barrier_manager(self, opts: dict) -> None:
        method = opts.pop("method", "sos")
        for k in ("excite_every", "excite_until"):  # the runner's (sosrl.excitation)
            opts.pop(k, None)
        if not opts.pop("resynthesize", False) or not hasattr(self.filter, "set_barrier"):
            return
        self.resynthesize_at = set(opts.pop("resynthesize_at", []))
        warm = opts.pop("warm_start", None) or self.system.warm_start_barrier
        for k in ("box_lo", "box_hi", "bound_grid", "lqr_r", "box_scales", "tube_at"):
            if k in opts:
                opts[k] = tuple(opts[k])
        self.manager = make_manager(method, self.system, opts)
        b = self.manager.initial(self.model)  # for the prior model: often nothing can be certified
        self.manager.covers_model = b is not None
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
        scheduled = ep in self.resynthesize_at or self.manager.due(ep)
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
        set_certified, volume = self.set_status() if self.filtered else (None, None)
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
                self.manager.covers_model = covers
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
            set_certified=set_certified,
            certified_volume=volume,
        )

    def set_status(self) -> tuple[bool, float]:
        """Whether the filter's set is certified for the learned model in use (a manager's set that covers it), and
        its volume as a fraction of the constraint set's within the model box (0 when not certified)."""
        m = self.manager
        if m is None or not (m.has_certified and getattr(m, "covers_model", True)):
            return False, 0.0
        if self._constraint_volume is None:
            self._constraint_volume = constraint_volume(self.system)
        return True, float(m.certified_area) / self._constraint_volume
