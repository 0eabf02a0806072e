"""Barrier re-synthesis between episodes: a certified barrier for the current learned model (DESIGN.md 1, 5).

The training runner calls `initial(model)` once and `update(model)` after every GP refit. Each call turns
the learned model into a PolynomialModel on a box (the GP's polynomial mean folded into F and G, the
bound widened by the residual and the Chebyshev remainder), synthesizes warm-started from the last
certified barrier within a time budget, and returns the new certified barrier, or None (keeping the last
one, with the reason logged and stored in `last_reason`) when nothing better could be certified.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.synthesis import SynthesisResult, synthesize
from sosrl.models.learned import polynomial_model

log = logging.getLogger(__name__)


@dataclass
class BarrierManager:
    """Keeps the last certified barrier; `update` re-synthesizes it for a refitted model.

    degree, controller_degree, gamma: of the synthesis. initial_budget_s: the first (from-scratch, cached)
    synthesis; update_budget_s: each warm-started re-synthesis. box_lo, box_hi: where the polynomial
    model's bound is computed (must contain C). A certified result always replaces the current barrier,
    even when smaller: the current one need not be certified for the refitted model.
    """

    degree: int = 4
    controller_degree: int = 1
    gamma: float = 0.1
    initial_budget_s: float = 180.0
    update_budget_s: float = 10.0
    #: round limits: with these set, a synthesis stops after a fixed number of rounds (deterministic, the
    #: same barrier on any machine) and the time budgets only guard against a stalled solve (logged when hit)
    initial_max_rounds: int | None = None
    update_max_rounds: int | None = None
    box_lo: tuple[float, ...] | None = None   # None: the system's model box
    box_hi: tuple[float, ...] | None = None
    cheb_degree: int = 7
    solver: str = "clarabel"
    #: synthesis structure (see SynthesisConfig): the switched backup law and the walls' decay rate
    regions: int = 1
    wall_gamma: float | None = None
    cache: object = None
    barrier: PolynomialBarrier | None = None
    history: list = field(default_factory=list)
    last_reason: str = ""

    @property
    def certified_area(self) -> float:
        """Area of the current certified set (0 before any)."""
        return float(self.barrier.metadata.get("area_certified", 0.0)) if self.barrier is not None else 0.0

    def polynomial_model(self, learned_model):
        """The learned model as a PolynomialModel on the manager's box (default: the system's model box)."""
        lo, hi = learned_model.system.model_box
        lo = lo if self.box_lo is None else np.asarray(self.box_lo, float)
        hi = hi if self.box_hi is None else np.asarray(self.box_hi, float)
        return polynomial_model(learned_model, lo, hi, self.cheb_degree)

    def _run(self, learned_model, budget_s: float, warm, max_rounds: int | None = None) -> SynthesisResult:
        poly = self.polynomial_model(learned_model)
        extra = {} if max_rounds is None else {"max_rounds": int(max_rounds)}
        extra.update(regions=self.regions, wall_gamma=self.wall_gamma)
        res = synthesize(poly, degree=self.degree, gamma=self.gamma, budget_s=budget_s, warm_start=warm,
                         controller_degree=self.controller_degree, solver=self.solver, cache=self.cache, **extra)
        if max_rounds is not None and res.barrier is not None and res.rounds < max_rounds \
                and res.time_s >= 0.9 * budget_s:
            log.warning("barrier synthesis stopped by its time guard after %d of %d rounds: this run's barriers "
                        "depend on the machine's speed", res.rounds, max_rounds)
        return res

    def initial(self, learned_model) -> PolynomialBarrier | None:
        """From-scratch synthesis for the model (cached by the model's hash)."""
        t0 = time.perf_counter()
        try:
            res = self._run(learned_model, self.initial_budget_s, None, self.initial_max_rounds)
        except ValueError as err:
            return self._fail(f"initial synthesis failed: {err}", t0)
        if res.barrier is None:
            return self._fail(f"initial synthesis failed: {res.reason}", t0)
        return self._accept(res, t0, "initial")

    def update(self, learned_model) -> PolynomialBarrier | None:
        """Warm-started re-synthesis after a GP refit; None keeps the current barrier (reason logged)."""
        t0 = time.perf_counter()
        if self.barrier is None:
            return self.initial(learned_model)
        try:
            res = self._run(learned_model, self.update_budget_s, self.barrier, self.update_max_rounds)
        except ValueError as err:
            return self._fail(f"re-synthesis failed: {err}", t0)
        if res.barrier is None:
            return self._fail(f"re-synthesis failed: {res.reason}", t0)
        return self._accept(res, t0, "update")

    def _accept(self, res: SynthesisResult, t0: float, kind: str) -> PolynomialBarrier:
        self.barrier = res.barrier
        self.last_reason = ""
        self.history.append({"kind": kind, "area": res.area, "rounds": res.rounds, "time_s": time.perf_counter() - t0,
                             "w_lo": res.barrier.certified_for.get("w_lo"), "w_hi": res.barrier.certified_for.get("w_hi")})
        log.info("barrier %s: area %.2f after %d rounds in %.1f s", kind, res.area, res.rounds,
                 time.perf_counter() - t0)
        return res.barrier

    def _fail(self, reason: str, t0: float) -> None:
        self.last_reason = reason
        self.history.append({"kind": "failed", "reason": reason, "time_s": time.perf_counter() - t0})
        log.warning("barrier manager: %s; keeping the last certified barrier", reason)
