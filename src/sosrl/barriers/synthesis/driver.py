"""The synthesis driver: initial set, alternation rounds within a budget, the certified result and its cache."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier, bound_json
from sosrl.barriers.synthesis.cache import cache_key, cache_load, cache_store, model_hash
from sosrl.barriers.synthesis.certify import certify
from sosrl.barriers.synthesis.config import RoundRecord, SynthesisConfig, SynthesisResult
from sosrl.barriers.synthesis.controller import blend, ellipse_terms, lqr_start, refit_laws, screened_ellipses
from sosrl.barriers.synthesis.hstep import h_step
from sosrl.barriers.synthesis.plant import model_directions, plant_from_model
from sosrl.barriers.synthesis.problem import Barriers, Problem
from sosrl.barriers.synthesis.volume import VolumeGrid
from sosrl.barriers.viability import GridSpec, model_kernel, model_rollout_set
from sosrl.polynomial import Polynomial, coordinate_bounds

log = logging.getLogger(__name__)


def _kernel_points(model, cfg: SynthesisConfig, constraints, cache) -> np.ndarray:
    """States of the model's robust viability kernel on a coarse grid (where the h-step pushes h up)."""
    lo, hi = np.asarray(model.box_lo, float).copy(), np.asarray(model.box_hi, float).copy()
    for k, b in coordinate_bounds(constraints, lo, hi).items():
        lo[k], hi[k] = max(lo[k], -b), min(hi[k], b)
    grid = GridSpec(tuple(lo), tuple(hi), tuple(cfg.grid_n), 31)
    kern = model_kernel(model, constraints, grid, cache=cache)
    pts = grid.points()[kern.mask.ravel()]
    if len(pts) == 0:
        raise ValueError("the model's viability kernel is empty: no barrier can be certified")
    return pts


def synthesize(
    model,
    degree: int = 6,
    gamma: float = 0.1,
    budget_s: float = 180.0,
    warm_start: PolynomialBarrier | None = None,
    constraints: Sequence[Polynomial] | None = None,
    controller_degree: int = 3,
    walls: bool = True,
    solver: str = "clarabel",
    cache: str | Path | bool | None = None,
    **options,
) -> SynthesisResult:
    """Certified barrier `C = {walls >= 0, h >= 0}` and backup controller for a PolynomialModel.

    model: :class:`~sosrl.models.polynomial_model.PolynomialModel` with one action, its nonlinear part and
    actuation along its uncertainty directions (one direction `e` (n,) or several `e` (n, k) with a box
    bound). constraints: the constraint polynomials `c(s) >= 0` (default: the model's own). With `walls` they
    are part of the barrier (C is their intersection with `{h >= 0}`), otherwise `{h >= 0}` is certified to
    lie inside them. warm_start: a previous barrier of the same kind (its `h` and backup law) that the rounds
    start from; if it is not certifiable for this model it is shrunk, and failing that the search restarts
    from the LQR ellipse. Stops on convergence, `max_rounds` or `budget_s` (a round that would not fit is not
    started). Every accepted round is certified a posteriori; the result is the last certified one. `cache`
    (folder, None = default, False = off) stores from-scratch results by the hash of the model and the
    configuration. Returns `certified=False` and `barrier=None` when nothing could be certified (the reason is
    in `reason`). Further `options` are SynthesisConfig fields, notably `regions=3` (switched backup law) and
    `wall_gamma=1.0` (walls at rate 1): `sosrl barrier` and the ddpg-sosp preset use both; the defaults here
    keep the single polynomial law and one rate. For more than two states the result's `area` is the volume
    of C (`volume_samples` quasi-random states of the wall-bounded box).
    """
    t0 = time.perf_counter()
    cfg = SynthesisConfig(
        degree=degree,
        controller_degree=controller_degree,
        gamma=gamma,
        budget_s=budget_s,
        walls=walls,
        solver=solver,
        **options,
    )
    constraints, key = _resolve(model, constraints, cfg)
    if warm_start is None:
        hit = cache_load(key, cache)
        if hit is not None:
            return hit
    prob, candidates, grid = _prepare(model, constraints, cfg, cache)
    if prob.area_points is None:
        _volume_targets(prob, model, constraints, grid)
    history: list[RoundRecord] = []
    record = _recorder(history, prob, grid, t0)

    bar, cert = None, None
    if warm_start is not None:
        bar, cert = _warm(prob, warm_start, record)
    if bar is None:
        bar, cert = _initial_screened(prob, candidates, record) if candidates else _initial(prob, record)
    if bar is None:
        reason = "no initial set could be certified: " + (history[-1].note if history else "")
        log.warning("barrier synthesis: %s", reason)
        return SynthesisResult(None, 0.0, 0, tuple(history), None, time.perf_counter() - t0, False, reason)
    bar, cert, rounds = _alternate(prob, bar, cert, grid, record, t0)
    result = _result(prob, bar, cert, grid, rounds, history, model, constraints, time.perf_counter() - t0, key)
    if warm_start is None:
        cache_store(key, result, cache)
    return result


def _volume_targets(prob: Problem, model, constraints, grid: VolumeGrid) -> None:
    """More than two states: the h-step grows towards the volume samples the model's own saturated LQR laws keep
    safe (a rollout inner estimate of its kernel; all samples when none is found)."""
    viable = model_rollout_set(model, constraints, grid.S)
    prob.area_points = grid.X[viable] if viable.sum() >= 100 else grid.X
    log.info(
        "synthesis targets: %d of %d volume samples viable for the model's LQR laws", int(viable.sum()), len(viable)
    )


def _alternate(prob: Problem, bar: Barriers, cert, grid: VolumeGrid, record, t0: float):
    """The alternation rounds from a certified start: `(barriers, certificate, rounds)` of the last certified one.

    Each round refits the law every `refit_every` rounds, then runs the h-step; it stops on convergence (the area
    grew less than `tol_growth` over three rounds), `max_rounds`, or when the next round would exceed the budget."""
    cfg = prob.cfg
    areas = [grid.area(prob, bar)]
    round_times: list[float] = []
    rounds = 0
    for rounds in range(1, cfg.max_rounds + 1):
        elapsed = time.perf_counter() - t0
        est = max(round_times[-3:]) if round_times else 0.0
        if elapsed + est > cfg.budget_s:
            log.info("barrier synthesis: time budget reached after %d rounds", rounds - 1)
            rounds -= 1
            break
        tr = time.perf_counter()
        if cfg.refit_every and rounds % cfg.refit_every == 0:
            bar, cert = _refit_round(prob, bar, cert, grid, record, tr)
        bar, cert, accepted = _h_round(prob, bar, cert, record, tr)
        round_times.append(time.perf_counter() - tr)
        areas.append(grid.area(prob, bar))
        log.info(
            "barrier synthesis round %d: area %.3f (%s, %.1f s)",
            rounds,
            areas[-1],
            "accepted" if accepted else "kept",
            round_times[-1],
        )
        if len(areas) > 3 and areas[-1] - areas[-4] < cfg.tol_growth * max(areas[-1], 1e-9):
            break
    return bar, cert, rounds


def _refit_round(prob: Problem, bar: Barriers, cert, grid: VolumeGrid, record, tr: float):
    """The law refit to the middle of the safe actions, accepted through the certificate of a blend (alpha 1, 0.5,
    0.25 of the refit)."""
    fits = refit_laws(prob, bar, grid)
    if not any(f is not None for f in fits):
        return bar, cert
    for alpha in (1.0, 0.5, 0.25):
        zb = Barriers(bar.h, [z if f is None else blend(z, f, alpha) for z, f in zip(bar.zs, fits)])
        c2 = certify(prob, zb)
        if c2.ok:
            record(f"refit z (alpha {alpha})", zb, c2, True, t_start=tr)
            return zb, c2
    record("refit z", bar, cert, False, "no blend certified", t_start=tr)
    return bar, cert


def _h_round(prob: Problem, bar: Barriers, cert, record, tr: float):
    """The h-step, accepted through the certificate of a blend (beta 1, 0.6, 0.3 of the new h):
    `(barriers, certificate, accepted)`."""
    h_new = h_step(prob, bar, cert)
    if h_new is None:
        record("h-step", bar, cert, False, "h-step infeasible", t_start=tr)
        return bar, cert, False
    for beta in (1.0, 0.6, 0.3):
        hb = Barriers(blend(bar.h, h_new, beta), bar.zs)
        c2 = certify(prob, hb)
        if c2.ok:
            record(f"h-step (beta {beta})", hb, c2, True, t_start=tr)
            return hb, c2, True
    record("h-step", bar, c2, False, c2.failed, t_start=tr)
    return bar, cert, False


def recertify(
    model,
    barrier: PolynomialBarrier,
    constraints: Sequence[Polynomial] | None = None,
    cache: str | Path | bool | None = None,
    **options,
) -> SynthesisResult:
    """The certificate of an existing barrier for a new model: `barrier`'s own set C and backup law, step 1 only.

    The cheap path of a re-synthesis (no rounds, no growth): the model, the constraints and the options (degree,
    gamma, controller_degree, walls, solver and the SynthesisConfig fields, with synthesize's defaults) are those
    `synthesize` takes, `barrier` one it returned (its free polynomial and backup law). Returns the re-certified barrier
    (the same C, new multipliers and margin, `certified_for` of this model), or `certified=False` with the
    reason when the certificate fails for this model (then nothing is shrunk: the caller re-synthesizes).
    """
    t0 = time.perf_counter()
    for key in ("max_rounds", "budget_s"):
        if key in options:
            raise ValueError(f"recertify runs no rounds: {key} is not one of its options")
    cfg = SynthesisConfig(budget_s=1.0, max_rounds=0, **options)
    constraints, key = _resolve(model, constraints, cfg)
    prob, _, grid = _prepare(model, constraints, cfg, cache, targets=False)
    history: list[RoundRecord] = []
    record = _recorder(history, prob, grid, t0)

    bar, cert = _warm(prob, barrier, record, shifts=(0.0,))
    if bar is None:
        reason = "the barrier is not certified for this model: " + (
            history[-1].note if history else "it is not a synthesized barrier of this kind"
        )
        return SynthesisResult(None, 0.0, 0, tuple(history), None, time.perf_counter() - t0, False, reason)
    return _result(prob, bar, cert, grid, 0, history, model, constraints, time.perf_counter() - t0, key)


def _recorder(history: list, prob: Problem, grid: VolumeGrid, t0: float):
    """`record(step, barriers, certificate, ok, note, t_start)`: appends a RoundRecord to `history` (a step that
    was not accepted keeps the last accepted area)."""

    def record(step, bar_, cert_, ok, note="", t_start=None):
        history.append(
            RoundRecord(
                len(history),
                grid.area(prob, bar_) if ok else (history[-1].area if history else 0.0),
                ok,
                step,
                cert_.solver if cert_ else "",
                cert_.margin if cert_ else float("nan"),
                time.perf_counter() - (t_start or t0),
                note,
            )
        )

    return record


def _resolve(model, constraints, cfg: SynthesisConfig):
    """The constraint polynomials (default: the model's own) and the cache key of a synthesis."""
    if constraints is None:
        constraints = tuple(model.constraints)
    if not constraints:
        raise ValueError("barrier synthesis needs the constraint polynomials (the model carries none)")
    n, k = len(model.F), model_directions(model).shape[1]
    cfg.uncertainty_form(k)  # refuses a form the model cannot have, before any work
    scale = cfg.scale_for(n, coordinate_bounds(constraints, model.box_lo, model.box_hi), model.box_lo, model.box_hi)
    return constraints, cache_key(model, constraints, cfg, scale)


def _prepare(model, constraints, cfg: SynthesisConfig, cache, targets: bool = True):
    """The program (`Problem`), the screened initial ellipses (vertex form) and the volume grid.

    `targets`: also the states the h-step grows towards (two states: the model's kernel on a coarse grid);
    a certificate alone (`recertify`) needs none.
    """
    n = len(model.F)
    form = cfg.uncertainty_form(model_directions(model).shape[1])
    # the lifted interval's conditioning needs a minimum width; the vertex form uses the model's bound as is
    plant = plant_from_model(model, constraints, cfg.min_halfwidth if form == "lift" else 0.0)
    prob = Problem(plant, cfg, _kernel_points(model, cfg, constraints, cache) if n == 2 and targets else None)
    candidates = screened_ellipses(prob) if prob.form == "vertices" and targets else []
    if cfg.regions == 3:
        prob.set_regions(candidates[0][2] if candidates else lqr_start(prob)[2])
    return prob, candidates, VolumeGrid(prob)


def _initial(prob: Problem, record):
    """The LQR ellipse of the linearisation at the largest level inside the walls, shrunk up to 12 times."""
    tr = time.perf_counter()
    P, z, _ = lqr_start(prob)
    # largest level inside the walls |x_k| <= b_k: level = min_k b_k^2 / (P^-1)_kk
    Pinv = np.linalg.inv(P)
    bounds = prob.wall_bounds or {0: 1.0}
    level = min(b * b / float(Pinv[k, k]) for k, b in bounds.items())
    return _first_certified(prob, [(P, z, level)], 12, "", record, tr)


#: certificates tried per screened candidate (the screened level, then shrunk by 0.6 each), and candidates tried
SCREENED_SHRINKS = 3
SCREENED_CANDIDATES = 4


def _initial_screened(prob: Problem, candidates: list, record):
    """The vertex form's initial set: the largest screened LQR ellipses (`screened_ellipses`), certified in order."""
    starts = [(P, law, level) for _, P, law, level in candidates[:SCREENED_CANDIDATES]]
    return _first_certified(prob, starts, SCREENED_SHRINKS, "screened", record, time.perf_counter())


def _first_certified(prob: Problem, starts: list, shrinks: int, tag: str, record, tr: float):
    """The first certified ellipse `1 - s^T P s / level` of the starts `(P, law, level)`, each level shrunk by 0.6
    up to `shrinks` times: `(barriers, certificate)`, or `(None, None)` with the last failure recorded."""
    bar, cert = None, None
    for P, law, level in starts:
        zs = [law] * prob.n_regions
        for _ in range(shrinks):
            bar = Barriers(ellipse_terms(P, level, prob.scale), zs)
            cert = certify(prob, bar)
            if cert.ok:
                record(
                    f"initial LQR ellipse ({tag + ', ' if tag else ''}level {level:.3g})", bar, cert, True, t_start=tr
                )
                return bar, cert
            level *= 0.6
    label = "initial LQR ellipse" + (f" ({tag})" if tag else "")
    record(label, bar, cert, False, cert.failed if cert else "no candidate", t_start=tr)
    return None, None


#: barrier metadata keys of the backup law, by the law's form: the single law, and a switched piece's law
LAW_KEYS = {"increment": ("backup_increment", "increment"), "action": ("backup_action", "action")}


#: sublevel shifts of a warm start tried in turn (h - shift, renormalised): the warm set, then smaller ones
WARM_SHIFTS = (0.0, 0.05, 0.15, 0.3, 0.5, 0.7)


def _warm(prob: Problem, barrier: PolynomialBarrier, record, shifts=WARM_SHIFTS):
    tr = time.perf_counter()
    law_key, piece_key = LAW_KEYS[prob.law]
    if law_key not in barrier.metadata:
        return None, None
    free = barrier.polynomials[-1]
    if free.n_vars != prob.n or free.degree > prob.cfg.degree:
        return None, None
    h = prob.in_x(free)
    zs = [prob.in_x(Polynomial.from_json(barrier.metadata[law_key]))] * prob.n_regions
    h0 = h.affine_part()[0]
    if h0 <= 0:
        return None, None
    pieces = barrier.metadata.get("backup_pieces") or []
    if prob.region_terms and len(pieces) == prob.n_regions and all(piece_key in pc for pc in pieces):
        # the warm start's own switched law: its regions replace the LQR ones for this synthesis
        prob.region_terms = [prob.in_x(Polynomial.from_json(pc["region"])) for pc in pieces]
        zs = [prob.in_x(Polynomial.from_json(pc[piece_key])) for pc in pieces]
    h = h / h0
    for shift in shifts:
        bar = Barriers((h - shift) / (1.0 - shift), zs)  # h - shift (h(0) = 1): a smaller sublevel set
        cert = certify(prob, bar)
        if cert.ok:
            record(f"warm start (shift {shift})", bar, cert, True, t_start=tr)
            return bar, cert
    record("warm start", bar, cert, False, cert.failed, t_start=tr)
    return None, None


def _result(prob, bar, cert, grid, rounds, history, model, constraints, time_s, key) -> SynthesisResult:
    p, cfg = prob.p, prob.cfg
    names = p.names
    h = bar.h.unscaled(prob.scale).with_variables(names)
    zs = [z.unscaled(prob.scale).with_variables(names) for z in bar.zs]
    polys = (tuple(constraints) if cfg.walls else ()) + (h,)
    area = grid.area(prob, bar)
    one = Polynomial.constant(1.0, prob.n, names)
    if prob.law == "increment":
        nums, den = [(z - p.n).drop_zeros() for z in zs], p.g  # z - n: the backup action times g
    else:
        nums, den = zs, one
    certified_for = {
        "model_hash": model_hash(model, constraints),
        "model_source": str(model.info.get("source", "")) if isinstance(model.info, dict) else "",
        "w_lo": p.bound_json(prob.lo),
        "w_hi": p.bound_json(prob.hi),
        "model_w_lo": bound_json(model.w_lo),
        "model_w_hi": bound_json(model.w_hi),
        "e": p.e.tolist() if p.k == 1 and np.asarray(model.e).ndim == 1 else p.E.tolist(),
        "box_lo": p.box_lo.tolist(),
        "box_hi": p.box_hi.tolist(),
        "torque_bound": p.a_max,
        "gamma": cfg.gamma,
        "solver": cert.solver,
        "condition": "h_i(s+) >= (1 - gamma) h_i(s) for all w in [w_lo, w_hi], some |a| <= torque_bound",
        "certificate_margin": cert.margin,
    }
    meta = {
        "area_certified": area,
        "rounds": rounds,
        LAW_KEYS[prob.law][0]: zs[0].to_json(),
        "backup_controller": {
            "numerator": nums[0].to_json(),
            "denominator": den.to_json(),
            "formula": "kappa(s) = numerator(s) / denominator(s)",
        },
        "synthesis": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
        "cache_key": key,
    }
    meta["synthesis"]["coordinate_scale"] = [float(v) for v in prob.scale]
    if prob.law == "action":
        if prob.form == "lift":
            _, lo, hi = prob.lifted(bar.zs[0])
            certified_for["lifted_w_lo"], certified_for["lifted_w_hi"] = p.bound_json(lo), p.bound_json(hi)
        certified_for["uncertainty"] = prob.form
        certified_for["condition"] = (
            "h_i(s+) >= (1 - gamma) h_i(s) for all w in the box [w_lo, w_hi], some |a| <= torque_bound"
        )
    if prob.region_terms:
        piece_key = LAW_KEYS[prob.law][1]
        regions = [t.unscaled(prob.scale).with_variables(names) for t in prob.region_terms]
        meta["backup_pieces"] = [{"region": r.to_json(), piece_key: zi.to_json()} for r, zi in zip(regions, zs)]
        meta["backup_controller"] = {
            "pieces": [{"region": r.to_json(), "numerator": nm.to_json()} for r, nm in zip(regions, nums)],
            "denominator": den.to_json(),
            "formula": "kappa(s) = numerator_k(s) / denominator(s) for the first piece k with region_k(s) >= 0",
        }
    gammas = None
    if cfg.walls and cfg.wall_gamma is not None and cfg.wall_gamma != cfg.gamma:
        gammas = tuple(prob.rate(j) for j in range(len(polys)))
        certified_for["gammas"] = list(gammas)
        certified_for["condition"] = (
            "h_i(s+) >= (1 - gammas[i]) h_i(s) for all w in [w_lo, w_hi], some |a| <= torque_bound"
        )
    if prob.region_terms:
        certified_for["backup_law"] = "switched: 3 regions (backup_pieces), each certified on its part of C"
    barrier = PolynomialBarrier(polys, cfg.gamma, f"sos-deg{cfg.degree}", certified_for, meta, gammas)
    return SynthesisResult(barrier, area, rounds, tuple(history), (nums[0], den), time_s, True)
