"""Step 1 of the alternation (Huang, Li, Han 2022, eq. 16 with h and the backup law fixed): the certificate.

One SDP per condition of `problem.conditions`, maximising the constant Gram margin `eps` of
`base - sum_i lambda_i set_i - eps` SOS (`eps <= eps_cap`). Each solution is checked a posteriori with
`sosrl.sos`: every Gram matrix clipped to its PSD part, the identity recomputed with the clipped
multipliers, and its remainder `eps + r` bounded below on the box (`box_margin`). A round is certified when
every margin is positive; the clipped multipliers are what the h-step keeps fixed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import MathematicalProgram

from sosrl.barriers.synthesis.config import FALLBACK_TIME_S
from sosrl.barriers.synthesis.problem import Barriers, Problem, conditions
from sosrl.sos.certificate import box_margin, clip_psd
from sosrl.sos.program import gram_polynomial
from sosrl.sos.solvers import solve_with_fallback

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


def degrees(prob: Problem, terms: list) -> list[int]:
    """Degrees of the barrier polynomials as the conditions count them (the free h at the configured degree)."""
    return [
        int(t[0][t[1] != 0].sum(axis=1).max()) if i < len(prob.fixed) else prob.cfg.degree for i, t in enumerate(terms)
    ]


def certify(prob: Problem, bar: Barriers, stop_at_failure: bool = True) -> Certificate:
    """Step 1: h and the law fixed, one SDP per condition maximising the Gram margin; checked a posteriori."""
    sym = prob.sym
    Hterms = bar.all(prob)
    H = [prob.poly(*t) for t in Hterms]
    degs = degrees(prob, Hterms)
    mult, worst, solvers, failed = {}, np.inf, set(), ""
    if prob.form == "vertices":
        Hc = vertex_compositions(prob, bar, lambda j, y: prob.poly(*prob.compose_vertex(Hterms[j], y)))
        for j, t in enumerate(Hterms):  # the vertices suffice only for barriers concave along the directions
            top = prob.concavity(t)
            if top > CONCAVITY_TOL:
                return Certificate(
                    {},
                    -np.inf,
                    "",
                    False,
                    f"barrier {j} is not concave along the uncertainty directions (eigenvalue {top:.3g})",
                )
    else:
        Hc = [prob.compose(*t) for t in Hterms]
    for name, base, sets, nv, bound in conditions(prob, H, Hc, bar.zs, degs):
        prog = MathematicalProgram()
        vars_ = prob.vars[:nv]
        prog.AddIndeterminates(vars_)
        expr = base
        grams = []
        for sp, m in sets:
            if len(m) == 1:
                c = prog.NewContinuousVariables(1)[0]
                prog.AddBoundingBoxConstraint(0.0, np.inf, c)
                expr = expr - c * sp
                grams.append(("const", c, None))
            else:
                lam, Q = prog.NewSosPolynomial(m)
                expr = expr - lam * sp
                grams.append(("sos", Q, m))
        eps = prog.NewContinuousVariables(1)[0]
        prog.AddBoundingBoxConstraint(-1.0, prob.cfg.eps_cap, eps)
        # constant margin: expr - eps = m^T Q m with the constant monomial in m, so expr >= eps - |residual|
        Qe, basis = prog.AddSosConstraint(expr - eps)
        prog.AddLinearCost(-eps)
        res, sname = solve_with_fallback(prog, prob.cfg.solver, fallback_time_s=FALLBACK_TIME_S)
        solvers.add(sname)
        if res is None or not res.is_success():
            worst, failed = -np.inf, f"{name}: {res.get_solution_result() if res else 'no solver'}"
            if stop_at_failure:
                break
            continue
        # a posteriori: multipliers rebuilt from PSD-clipped Grams; residual bounded on the box
        ms, val = [], base
        for (kind, obj, m), (sp, _) in zip(grams, sets):
            if kind == "const":
                lm = sym.Polynomial(sym.Expression(max(res.GetSolution(obj), 0.0)))
            else:
                lm = gram_polynomial(clip_psd(res.GetSolution(obj)), m)
            ms.append(lm)
            val = val - lm * sp
        ev = float(res.GetSolution(eps))
        gram = gram_polynomial(clip_psd(res.GetSolution(Qe)), basis)
        E, c = prob.terms(val - gram, nv)  # = eps + residual
        margin, _, resid = box_margin(E, c, bound)
        log.debug("certificate %s: margin %.3g (eps %.3g, residual %.3g)", name, margin, ev, resid)
        mult[name] = ms
        worst = min(worst, margin)
        if margin <= 0 and not failed:
            failed = f"{name}: margin {margin:.3g} (eps {ev:.3g}, residual {resid:.3g})"
            if stop_at_failure:
                break
    return Certificate(mult, float(worst), "+".join(sorted(solvers)), bool(worst > 0 and not failed), failed)
