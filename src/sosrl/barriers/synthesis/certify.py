"""Step 1 of the alternation (Huang, Li, Han 2022, eq. 16 with h and the backup law fixed): the certificate.

One SDP per condition of `conditions`, maximising the constant Gram margin `eps` of
`base - sum_i lambda_i set_i - eps` SOS (`eps <= eps_cap`), built and solved with `sosrl.sos.SosProgram`
(`add_nonnegative_on`, `solve_with_fallback`). Each solution is checked a posteriori in the clipped form: every
Gram matrix clipped to its PSD part, the identity recomputed with the clipped multipliers, and its remainder
`eps + r` bounded below on the box (`box_margin`). A round is certified when every margin is positive; the
clipped multipliers are what the h-step keeps fixed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sosrl.barriers.synthesis.conditions import conditions
from sosrl.barriers.synthesis.config import FALLBACK_TIME_S
from sosrl.barriers.synthesis.problem import Barriers, Problem
from sosrl.sos.program import SosProgram

log = logging.getLogger(__name__)


#: largest eigenvalue of a barrier's D^T H D accepted as concave (vertex form)
CONCAVITY_TOL = 1e-9


def vertex_compositions(prob: Problem, bar: Barriers, compose):
    """`Hc(r, j, w)` for the vertex form: barrier j composed (by `compose(j, y)`) with region r's successor y at
    the directions' values w, each successor built once."""
    succ: dict = {}

    def Hc(r: int, j: int, w: dict):
        key = (r, tuple(sorted(w.items())))
        if key not in succ:
            succ[key] = prob.vertex_successor(bar.zs[r], w)
        return compose(j, succ[key])

    return Hc


@dataclass
class Certificate:
    multipliers: dict  # name -> list of numeric multiplier polynomials (one per set)
    margin: float  # worst a posteriori margin over the conditions (> 0 certifies)
    solver: str
    ok: bool
    failed: str = ""


def _not_concave(prob: Problem, barriers: list) -> Certificate | None:
    """The vertex form's precondition: every barrier concave along the uncertainty directions (else a failed
    certificate naming the first that is not)."""
    for j, t in enumerate(barriers):
        top = prob.concavity(t)
        if top > CONCAVITY_TOL:
            reason = f"barrier {j} is not concave along the uncertainty directions (eigenvalue {top:.3g})"
            return Certificate({}, -np.inf, "", False, reason)
    return None


def certify(prob: Problem, bar: Barriers, stop_at_failure: bool = True) -> Certificate:
    """Step 1: h and the law fixed, one SDP per condition maximising the Gram margin; checked a posteriori."""
    barriers = bar.all(prob)
    H = [prob.poly(t) for t in barriers]
    if prob.form == "vertices":
        refused = _not_concave(prob, barriers)  # the vertices suffice only for concave barriers
        if refused is not None:
            return refused
        Hc = vertex_compositions(prob, bar, lambda j, y: prob.poly(prob.compose_vertex(barriers[j], y)))
    else:
        Hc = [prob.compose(t) for t in barriers]
    mult, worst, solvers, failed = {}, np.inf, set(), ""
    for name, base, sets, nv, bound in conditions(prob, H, Hc, bar.zs, prob.barrier_degrees):
        sp = SosProgram(prob.vars[:nv])
        eps = sp.add_nonnegative_on(base, sets, margin=(-1.0, prob.cfg.eps_cap)).eps
        # constant margin: base - eps - sum lambda_i set_i = m^T Q m with the constant monomial in m
        sp.maximize(eps)
        sol = sp.solve_with_fallback(prob.cfg.solver, FALLBACK_TIME_S, bound)
        solvers.add(sol.outcome.solver)
        if not sol.outcome.ok:
            worst, failed = -np.inf, f"{name}: {sol.outcome.status}"
            if stop_at_failure:
                break
            continue
        assert sol.check is not None  # a solved program is checked (SosProgram.solve_with_fallback)
        margin = -np.inf if sol.check.margin is None else float(sol.check.margin)  # the margin form here
        resid = sol.check.identity_residual
        log.debug("certificate %s: margin %.3g (eps %.3g, residual %.3g)", name, margin, sol.objective, resid)
        mult[name] = sol.multipliers[0]
        worst = min(worst, margin)
        if not sol.certified and not failed:
            failed = f"{name}: margin {margin:.3g} (eps {sol.objective:.3g}, residual {resid:.3g})"
            if stop_at_failure:
                break
    return Certificate(mult, float(worst), "+".join(sorted(solvers)), bool(worst > 0 and not failed), failed)
