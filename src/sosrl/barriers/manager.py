"""Barrier re-synthesis between episodes: a certified barrier for the current learned model (docs/method.md, 'Barrier synthesis').

The training runner calls `initial(model)` once and `update(model)` after every GP refit. Each call turns
the learned model into a PolynomialModel (the GP's polynomial mean folded into F and G, the bound widened
by the residual and the Chebyshev remainder), synthesizes warm-started from the last certified barrier
within a time budget, and returns the new certified barrier, or None (keeping the last one, with the
reason logged and stored in `last_reason`) when nothing could be certified.

## A bound that holds on the set being certified
The certificate's decrease condition is required on `C` only, so its uncertainty bound need only hold on
`C`; the honest interval of the GP grows away from the data, so a bound over the whole model box would be
vast. The bound is therefore computed over the set being certified, by a fixed point:

    R_0 = the current C (initial synthesis: the start box);   bound_k = bound over R_k;
    C_k = synthesize(bound_k);   accept C_k if the bound over C_k lies inside bound_k, else R_{k+1} = R_k u C_k

for at most `fixed_point_iters` syntheses (no fixed point: None, the last barrier is kept). "Over a set"
means over the nodes of a `bound_grid` grid of the model box that lie in the set or next to one that does
(one cell of dilation covers the set between the nodes). So C is small where the data are thin and grows
as they accumulate. `still_certified(model)` recomputes the bound over the current C for a refitted model:
False means the barrier's certificate no longer covers the model's interval there.

## Re-certify before re-synthesizing
When a refit only moved the model's bound over C (no scheduled re-synthesis, no model violation),
`update(model, recertify=True)` first asks for the certificate of the current barrier itself for the new
model: one step-1 program with the bound over the current C (`synthesis.recertify`), whose set is C, so the
fixed point holds at once. Only if that fails does the warm-started synthesis run. Same guarantee (the
barrier in use is certified for the model's bound over C either way), at the cost of one program instead of
a few rounds; the set does not grow on such a call. Likewise inside the fixed point: when the bound over a
synthesized C exceeds the one it was certified with, that C itself is first re-certified for the bound over
the union, and only if that fails is the synthesis run again. `recertify_first=False` restores the synthesis
on every call and every step of the fixed point.

## Headroom in the certified bound
With `bound_headroom = h > 0` every synthesis and re-certification asks for a certificate for the model's
bound widened by `h` times its half-width on each side (`[lo - h (hi - lo) / 2, hi + h (hi - lo) / 2]`),
and the a-posteriori check compares the model's own bound over the result's C with that wider one. A
certificate for a wider interval holds for every narrower one, so the guarantee is the same; what changes is
how often it must be renewed: a refit that moves the bound by less than the headroom leaves the barrier
certified (no re-certification), and the bound over a grown C usually stays inside at the first synthesis
(no second one of the fixed point). The price is a set certified for a wider interval (a little smaller).
When a synthesis with headroom certifies nothing, the same call retries without it.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier, bound_json
from sosrl.barriers.synthesis import SynthesisResult, recertify, synthesize
from sosrl.grids import box_grid
from sosrl.models.bounds import residual_bound
from sosrl.models.conversion import polynomial_model

log = logging.getLogger(__name__)


def dilate(inside: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """The flat mask of the grid nodes (of a grid of `shape`, C order) within one cell of a node in the set
    along every axis (its 3^n neighbourhood): the dilation with which a bound over a set's nodes covers the
    set between them.

    >>> dilate(np.array([False, False, True, False, False]), (5,)).tolist()
    [False, True, True, True, False]
    """
    mask = np.asarray(inside, bool).reshape(shape)
    for axis in range(len(shape)):
        m = mask.copy()
        lead = [slice(None)] * len(shape)
        lag = [slice(None)] * len(shape)
        lead[axis], lag[axis] = slice(1, None), slice(None, -1)
        m[tuple(lead)] |= mask[tuple(lag)]
        m[tuple(lag)] |= mask[tuple(lead)]
        mask = m
    return mask.ravel()


@dataclass
class BarrierManager:
    """Keeps the last certified barrier; `update` re-synthesizes it for a refitted model.

    degree, controller_degree, gamma: of the synthesis. initial_budget_s: the first (from-scratch, cached)
    synthesis; update_budget_s: each warm-started re-synthesis. box_lo, box_hi: the polynomial model's box
    (must contain C). bound_grid: nodes per state coordinate of the grid on which the bound over a set is
    computed; fixed_point_iters: syntheses tried per call to reach a bound that holds on the result (module
    docstring). A certified result always replaces the current barrier, even when smaller: the current one
    need not be certified for the refitted model.

    initial_max_rounds, update_max_rounds: round limits of the first and of each later synthesis (None: the
    time budget alone). cheb_degree: the degree of the Chebyshev interpolant of the nominal model's smooth
    part. solver: the SDP solver of the synthesis programs. cache: where from-scratch results are cached (None
    or true: the cache folder, a path: that folder, false: no cache). regions: 1 (one polynomial backup law) or
    3 (a switched law on three saturated-LQR regions). wall_gamma: the decay rate of the constraint
    polynomials' own conditions (None: gamma; 1: the successor stays inside them). recertify_first: try the
    current barrier's certificate for the refitted model before a synthesis (module docstring).
    bound_headroom: the certified bound's widening, a fraction of the model's bound's half-width per side
    (module docstring).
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
    box_lo: tuple[float, ...] | None = None  # None: the system's model box
    box_hi: tuple[float, ...] | None = None
    cheb_degree: int = 7
    solver: str = "clarabel"
    #: synthesis structure (see SynthesisConfig): the switched backup law and the walls' decay rate
    regions: int = 1
    wall_gamma: float | None = None
    cache: object = None
    bound_grid: tuple[int, ...] = (81, 161)
    fixed_point_iters: int = 4
    #: `update(model, recertify=True)` tries the current barrier's certificate before a synthesis (docstring)
    recertify_first: bool = True
    #: the certified bound's widening (module docstring): a fraction of the model's bound's half-width per side
    bound_headroom: float = 0.0
    barrier: PolynomialBarrier | None = None
    history: list = field(default_factory=list)
    last_reason: str = ""
    #: whether the barrier in use covers the learned model the runner last refitted (set by the runner)
    covers_model: bool = True

    @property
    def certified_area(self) -> float:
        """Area of the current certified set (0 before any: a warm-start preset is not certified for the model)."""
        return float(self.barrier.metadata.get("area_certified", 0.0)) if self.has_certified else 0.0

    def due(self, episode: int) -> bool:
        """No re-synthesis beyond the runner's schedule (`barrier.resynthesize_at`) and its triggers."""
        return False

    def _box(self, system) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = system.model_box
        lo = lo if self.box_lo is None else np.asarray(self.box_lo, float)
        hi = hi if self.box_hi is None else np.asarray(self.box_hi, float)
        return np.asarray(lo, float), np.asarray(hi, float)

    def grid(self, system) -> tuple[np.ndarray, tuple[int, ...]]:
        """The nodes (N, n) of the bound grid over the manager's box, and the grid's shape."""
        lo, hi = self._box(system)
        shape = tuple(int(k) for k in self.bound_grid)
        if len(shape) != len(lo):
            raise ValueError(f"barrier.bound_grid needs {len(lo)} node counts, got {shape}")
        return box_grid(lo, hi, shape), shape

    def set_states(self, barrier: PolynomialBarrier, system) -> np.ndarray:
        """Nodes of the bound grid in `C` or next to a node in `C` (one cell of dilation), (N, n)."""
        S, shape = self.grid(system)
        return S[dilate(barrier.value(S) >= 0, shape)]

    def box_states(self, lo, hi, system) -> np.ndarray:
        """Nodes of the bound grid inside the box [lo, hi] plus the box's corners (N, n)."""
        S, _ = self.grid(system)
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        inside = S[np.all((lo <= S) & (hi >= S), axis=1)]
        corners = np.stack(np.meshgrid(*[(a, b) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, len(lo))
        return np.vstack([inside, corners])

    def polynomial_model(self, learned_model, states: np.ndarray | None = None):
        """The learned model as a PolynomialModel on the manager's box; its bound over `states`.

        `states` default: the current barrier's C (`set_states`), or the whole box when there is none.
        """
        if states is None and self.barrier is not None:
            states = self.set_states(self.barrier, learned_model.system)
        lo, hi = self._box(learned_model.system)
        return polynomial_model(learned_model, lo, hi, self.cheb_degree, states=states)

    def with_headroom(self, poly, headroom: float | None = None):
        """The polynomial model with its bound widened by the headroom (module docstring); as is for 0."""
        h = self.bound_headroom if headroom is None else float(headroom)
        if h <= 0:
            return poly
        lo, hi = np.asarray(poly.w_lo, float), np.asarray(poly.w_hi, float)
        pad = 0.5 * h * (hi - lo)
        return poly.with_bound(
            lo - pad, hi + pad, bound_headroom=h, model_bound_lo=bound_json(lo), model_bound_hi=bound_json(hi)
        )

    @property
    def has_certified(self) -> bool:
        """Whether the current barrier is one this manager certified (not a warm-start preset)."""
        return self.barrier is not None and self.barrier is getattr(self, "_accepted", None)

    def still_certified(self, learned_model) -> bool:
        """Whether the model's bound over the current C lies inside the bound the barrier was certified for."""
        if not self.has_certified or "w_lo" not in self.barrier.certified_for:
            return False
        pm = self.polynomial_model(learned_model)
        return _bound_inside(pm.w_lo, pm.w_hi, self.barrier.certified_for)

    def _synthesize(self, poly, budget_s: float, warm, max_rounds: int | None = None) -> SynthesisResult:
        extra = {} if max_rounds is None else {"max_rounds": int(max_rounds)}
        res = synthesize(poly, budget_s=budget_s, warm_start=warm, **self._synthesis_options(), **extra)
        if (
            max_rounds is not None
            and res.barrier is not None
            and res.rounds < max_rounds
            and res.time_s >= 0.9 * budget_s
        ):
            log.warning(
                "barrier synthesis stopped by its time guard after %d of %d rounds: this run's barriers "
                "depend on the machine's speed",
                res.rounds,
                max_rounds,
            )
        return res

    def _fixed_point(
        self, learned_model, region: np.ndarray, budget_s: float, warm, max_rounds: int | None
    ) -> tuple[SynthesisResult | None, str]:
        """Synthesize until the bound over the result lies inside the bound it was certified with (docstring);
        with headroom first, without it when that certifies nothing.

        Returns (result, "") or (None, the reason).
        """
        res, reason = self._fixed_point_at(learned_model, region, budget_s, warm, max_rounds, self.bound_headroom)
        if res is None and self.bound_headroom > 0:
            log.info(
                "barrier synthesis with bound headroom %.3g failed (%s); again without headroom",
                self.bound_headroom,
                reason,
            )
            res, reason = self._fixed_point_at(learned_model, region, budget_s, warm, max_rounds, 0.0)
        return res, reason

    def _fixed_point_at(
        self, learned_model, region: np.ndarray, budget_s: float, warm, max_rounds: int | None, headroom: float
    ) -> tuple[SynthesisResult | None, str]:
        system = learned_model.system
        lo, hi = self._box(system)
        last = None
        for k in range(1, self.fixed_point_iters + 1):
            poly = self.with_headroom(
                polynomial_model(learned_model, lo, hi, self.cheb_degree, states=region), headroom
            )
            if last is not None and self.recertify_first:
                # the last result's own C for the bound over the union: one program instead of the rounds again
                try:
                    again = self._certify_existing(poly, last.barrier)
                except ValueError as err:
                    log.info("barrier synthesis %d: re-certifying the last result failed (%s)", k, err)
                    again = None
                if (
                    again is not None
                    and again.barrier is not None
                    and self._bound_holds(learned_model, poly, again, k)[0]
                ):
                    log.info("barrier synthesis %d: the last result re-certified for the bound over the union", k)
                    # the set is the synthesis' own: its rounds and history, then the re-certification's
                    return dataclasses.replace(again, rounds=last.rounds, history=last.history + again.history), ""
            res = self._synthesize(poly, budget_s, warm, max_rounds)
            if res.barrier is None:
                return None, res.reason
            holds, states, b_lo, b_hi = self._bound_holds(learned_model, poly, res, k)
            if holds:
                return res, ""
            last = res
            log.info(
                "barrier synthesis %d: the bound over the new C [%s, %s] exceeds the certified [%s, %s]; again "
                "with the union",
                k,
                bound_json(b_lo),
                bound_json(b_hi),
                res.barrier.certified_for["w_lo"],
                res.barrier.certified_for["w_hi"],
            )
            region = np.vstack([region, states])
        return None, (
            f"no bound fixed point in {self.fixed_point_iters} syntheses (the set grows into states "
            "where the model's interval is wider than it was certified with)"
        )

    def initial(self, learned_model) -> PolynomialBarrier | None:
        """From-scratch synthesis for the model (cached by the model's hash); the bound starts on the start box."""
        t0 = time.perf_counter()
        region = self.box_states(*learned_model.system.start_box, learned_model.system)
        try:
            res, reason = self._fixed_point(learned_model, region, self.initial_budget_s, None, self.initial_max_rounds)
        except ValueError as err:
            return self._fail(f"initial synthesis failed: {err}", t0)
        if res is None:
            return self._fail(f"initial synthesis failed: {reason}", t0)
        return self._accept(res, t0, "initial")

    def update(self, learned_model, recertify: bool = False) -> PolynomialBarrier | None:
        """Warm-started re-synthesis after a GP refit; None keeps the current barrier (reason logged).

        The bound starts on the current C (the warm start's set). `recertify` (honoured with
        `recertify_first`): first try the current barrier's own certificate for the model (module docstring).
        """
        t0 = time.perf_counter()
        if self.barrier is None:
            return self.initial(learned_model)
        region = self.set_states(self.barrier, learned_model.system)
        if recertify and self.recertify_first and self.has_certified:
            b = self._recertify(learned_model, region, t0)
            if b is not None:
                return b
        try:
            res, reason = self._fixed_point(
                learned_model, region, self.update_budget_s, self.barrier, self.update_max_rounds
            )
        except ValueError as err:
            return self._fail(f"re-synthesis failed: {err}", t0)
        if res is None:
            return self._fail(f"re-synthesis failed: {reason}", t0)
        return self._accept(res, t0, "update")

    def _recertify(self, learned_model, region: np.ndarray, t0: float) -> PolynomialBarrier | None:
        """The current barrier certified for the model's bound over its own C, or None (the reason logged)."""
        lo, hi = self._box(learned_model.system)
        try:
            poly = self.with_headroom(polynomial_model(learned_model, lo, hi, self.cheb_degree, states=region))
            res = self._certify_existing(poly, self.barrier)
        except ValueError as err:
            log.info("barrier re-certification failed (%s); re-synthesizing", err)
            return None
        if res.barrier is None:
            log.info("barrier re-certification failed (%s); re-synthesizing", res.reason)
            return None
        # the set is the current one, so the bound over it is the one it was certified with (checked all the same)
        if not self._bound_holds(learned_model, poly, res, 0)[0]:
            log.info("barrier re-certification: the bound over C exceeds the certified one; re-synthesizing")
            return None
        return self._accept(res, t0, "recertified")

    def _certify_existing(self, poly, barrier: PolynomialBarrier) -> SynthesisResult:
        """`synthesis.recertify` of `barrier` for `poly` with this manager's synthesis options."""
        return recertify(poly, barrier, **self._synthesis_options())

    def _synthesis_options(self) -> dict:
        """The options this manager's syntheses and re-certifications share (`synthesize`, `recertify`)."""
        return {
            "degree": self.degree,
            "gamma": self.gamma,
            "controller_degree": self.controller_degree,
            "solver": self.solver,
            "cache": self.cache,
            "regions": self.regions,
            "wall_gamma": self.wall_gamma,
        }

    def _bound_holds(self, learned_model, poly, res: SynthesisResult, syntheses: int):
        """Whether the model's bound over the result's C (plus the polynomial approximation's remainder) lies
        inside the bound it was certified with; if so it is recorded in the certificate. Returns
        (holds, the bound grid's states of C, bound lo, bound hi)."""
        states = self.set_states(res.barrier, learned_model.system)
        # the approximation remainder: a float along e (one direction) or one per direction
        xi = poly.info["remainder"] if "remainder" in poly.info else poly.info.get("cheb_remainder_along_e", 0.0)
        xi = np.asarray(xi, float) if np.ndim(xi) else float(xi)
        b_lo, b_hi = residual_bound(learned_model, states)
        b_lo, b_hi = b_lo - xi, b_hi + xi
        cert = res.barrier.certified_for
        holds = _bound_inside(b_lo, b_hi, cert)
        if holds:
            cert.update(
                bound_over="C",
                bound_states=len(states),
                bound_syntheses=syntheses,
                bound_headroom=float(poly.info.get("bound_headroom", 0.0)),
                bound_lo_on_C=bound_json(b_lo),
                bound_hi_on_C=bound_json(b_hi),
            )
        return holds, states, b_lo, b_hi

    def _accept(self, res: SynthesisResult, t0: float, kind: str) -> PolynomialBarrier:
        self.barrier = self._accepted = res.barrier
        self.last_reason = ""
        cert = res.barrier.certified_for
        self.history.append(
            {
                "kind": kind,
                "area": res.area,
                "rounds": res.rounds,
                "time_s": time.perf_counter() - t0,
                "w_lo": cert.get("w_lo"),
                "w_hi": cert.get("w_hi"),
                "syntheses": cert.get("bound_syntheses", 1),
            }
        )
        log.info(
            "barrier %s: area %.2f after %d rounds in %.1f s", kind, res.area, res.rounds, time.perf_counter() - t0
        )
        return res.barrier

    def _fail(self, reason: str, t0: float) -> None:
        reason = explain_failure(reason)
        self.last_reason = reason
        self.history.append({"kind": "failed", "reason": reason, "time_s": time.perf_counter() - t0})
        meanwhile = (
            "the filter keeps its last certified barrier"
            if self.barrier is not None
            else "the filter keeps the barrier it started with (the system's default or the configured preset)"
        )
        log.warning("barrier manager: %s; %s", reason, meanwhile)


#: the synthesis' condition names (a failure reason's prefix, sosrl.barriers.synthesis.problem) in a user's words
CONDITION_WORDS = {
    "decrease": "no barrier and controller were found that meet the decrease condition h(s+) >= (1 - gamma) h(s) "
    "for every w of the model's interval",
    "input": "no controller was found whose actions stay inside the action box on the certified set",
    "box": "the certified set would leave the box the model is valid on",
    "contain": "the certified set would not contain the states it must keep (the start box or the current set)",
}


def explain_failure(reason: str) -> str:
    """A synthesis failure in a user's words, the program's own name and solver status kept in brackets:
    "re-synthesis failed: decrease1.1: SolutionResult.kInfeasibleConstraints" -> "re-synthesis failed: no barrier
    and controller were found that meet the decrease condition ... (SOS program decrease1.1:
    kInfeasibleConstraints)". A reason that names no condition is returned unchanged.

    >>> explain_failure("initial synthesis failed: box0: SolutionResult.kInfeasibleConstraints")
    'initial synthesis failed: the certified set would leave the box the model is valid on (SOS program box0: kInfeasibleConstraints)'
    """
    head, sep, rest = reason.partition(": ")
    name, sep2, status = rest.partition(": ")
    if not (sep and sep2):
        return reason
    words = next(
        (w for k, w in CONDITION_WORDS.items() if name.startswith(k) and name[len(k) : len(k) + 1].isdigit()), None
    )
    if words is None:
        return reason
    return f"{head}: {words} (SOS program {name}: {status.replace('SolutionResult.', '')})"


def _bound_inside(lo, hi, certified_for: dict, tol: float = 1e-12) -> bool:
    """Whether the bound [lo, hi] (floats, or one entry per uncertainty direction) lies inside the one a
    barrier was certified for (`certified_for["w_lo"]`, `["w_hi"]`)."""
    return bool(
        np.all(np.asarray(lo, float) >= np.asarray(certified_for["w_lo"], float) - tol)
        and np.all(np.asarray(hi, float) <= np.asarray(certified_for["w_hi"], float) + tol)
    )
