"""Step 2 of the alternation (Huang, Li, Han 2022, eq. 15 with the multipliers fixed): enlarge C.

With the multipliers of the last certificate and the backup law fixed, every condition is linear in the
coefficients of the free h. The program maximises a hinge sum `sum_p min(h(p), 0)` over target states just
outside C (within `band`, scaled units: the area proxy) plus a small reward for the mean of h over all
target states, with `h(0) = 1` and `h - s0 h_old - sum_i s_i wall_i` SOS so that C only grows. Built and solved
with `sosrl.sos.SosProgram`; the new h is certified by the next step 1, not here.
"""

from __future__ import annotations

import logging

import numpy as np
import pydrake.symbolic as sym
from scipy.spatial import cKDTree

from sosrl.barriers.synthesis.certify import Certificate, vertex_compositions
from sosrl.barriers.synthesis.conditions import conditions, even_floor
from sosrl.barriers.synthesis.config import FALLBACK_TIME_S
from sosrl.barriers.synthesis.problem import Barriers, Problem, barrier_values
from sosrl.polynomial import Polynomial, monomial_values
from sosrl.sos.program import SosProgram

log = logging.getLogger(__name__)

#: at most this many target states enter the hinge sum (a seeded subsample)
MAX_TARGETS = 600


def _vertex_compositions(prob: Problem, bar: Barriers, sp: SosProgram, c: np.ndarray):
    """Vertex form: `Hc(r, j, w)` with the free h's composition linear in its coefficients c, and the concavity
    of h along the directions, `D^T H D <= 0` (H: h's quadratic part, linear in c), added to the program."""
    nf = len(prob.fixed)

    def compose(j, y):
        if j < nf:
            return prob.poly(prob.compose_vertex(prob.fixed[j], y))
        out = sym.Polynomial()
        for k, e in enumerate(prob.E):
            out = out + prob.poly(prob.compose_vertex(Polynomial.monomial(e), y)) * c[k]
        return out

    Hq = np.full((prob.n, prob.n), sym.Expression(0.0), dtype=object)
    for k, e in enumerate(prob.E):
        if e.sum() != 2:
            continue
        idx = np.flatnonzero(e)
        if len(idx) == 1:
            Hq[idx[0], idx[0]] = Hq[idx[0], idx[0]] + c[k]
        else:
            Hq[idx[0], idx[1]] = Hq[idx[0], idx[1]] + 0.5 * c[k]
            Hq[idx[1], idx[0]] = Hq[idx[1], idx[0]] + 0.5 * c[k]
    D, n = prob.D, prob.n
    M = np.array(
        [
            [
                -sum(
                    D[a, i] * D[b, j] * Hq[a, b]
                    for a in range(n)
                    for b in range(n)
                    if D[a, i] != 0.0 and D[b, j] != 0.0
                )
                for j in range(prob.k)
            ]
            for i in range(prob.k)
        ],
        dtype=object,
    )
    if M.shape == (1, 1):
        sp.prog.AddLinearConstraint(M[0, 0] >= 0)
    else:
        sp.prog.AddPositiveSemidefiniteConstraint(M)
    return vertex_compositions(prob, bar, compose)


def _targets(prob: Problem, bar: Barriers) -> np.ndarray:
    """The target states outside C within `band` of it (at most MAX_TARGETS, a seeded subsample)."""
    pts = prob.area_points
    vals = barrier_values(prob, bar, pts)
    out = pts[vals < 0]
    if len(out):
        inside = pts[vals >= 0]
        if len(inside):
            dist, _ = cKDTree(inside).query(out)
            out = out[dist <= prob.cfg.band]
        if len(out) > MAX_TARGETS:
            out = out[np.random.default_rng(0).choice(len(out), MAX_TARGETS, replace=False)]
    return out


def h_step(prob: Problem, bar: Barriers, cert: Certificate) -> Polynomial | None:
    """Step 2: multipliers and the law fixed, the free h maximises its hinge sum over the targets, C only grows.

    Returns the new h in x, or None when the program fails or no target is left.
    """
    cfg = prob.cfg
    sp = SosProgram(prob.vars)
    c = sp.new_scalars(len(prob.E), "c")
    h = sym.Polynomial()
    for k in range(len(prob.E)):
        h = h + prob.mono[k] * c[k]
    H = [prob.poly(t) for t in prob.fixed] + [h]
    if prob.form == "vertices":
        Hc = _vertex_compositions(prob, bar, sp, c)
    else:
        hc = sym.Polynomial()
        for k in range(len(prob.E)):
            hc = hc + prob.succ[k] * c[k]
        Hc = [prob.compose(t) for t in prob.fixed] + [hc]
    for name, base, sets, _, _ in conditions(prob, H, Hc, bar.zs, prob.barrier_degrees):
        expr = base
        for (g, _), lm in zip(sets, cert.multipliers[name]):
            expr = expr - lm * g
        sp.add_sos_constraint(expr)
    # growth: h - s0 h_old - sum s_i wall_i SOS, so C_old is inside C_new
    grow = [(prob.poly(bar.h), sym.MonomialBasis(prob.xv, even_floor(cfg.degree - bar.h.degree) // 2))]
    grow += [(prob.poly(t), sym.MonomialBasis(prob.xv, even_floor(cfg.degree - t.degree) // 2)) for t in prob.fixed]
    sp.add_nonnegative_on(h, grow, basis=sym.MonomialBasis(prob.xv, cfg.degree // 2))
    # normalisation and objective: h(0) = 1; raise h towards 0 at target states just outside C (a hinge
    # sum min(h(p), 0), the area proxy), plus a small reward for the mean over the targets
    k0 = int(np.flatnonzero(prob.E.sum(axis=1) == 0)[0])
    sp.prog.AddLinearEqualityConstraint(c[k0] == 1.0)
    out = _targets(prob, bar)
    if len(out) == 0:
        log.debug("h-step: no target states left outside C")
        return None
    Phi = monomial_values(out, prob.E)
    u = sp.new_scalars(len(out), "u")
    sp.prog.AddBoundingBoxConstraint(-np.inf, 0.0, u)
    # u_p <= h(p)
    sp.prog.AddLinearConstraint(
        np.hstack([Phi, -np.eye(len(out))]), np.zeros(len(out)), np.full(len(out), np.inf), np.concatenate([c, u])
    )
    w = monomial_values(prob.area_points, prob.E).mean(axis=0)
    sp.maximize(np.concatenate([cfg.mean_weight * w, np.full(len(out), 1.0 / len(out))]), np.concatenate([c, u]))
    sol = sp.solve_with_fallback(cfg.solver, FALLBACK_TIME_S)
    if not sol.outcome.ok:
        log.debug("h-step failed (%s)", sol.outcome.status)
        return None
    return Polynomial(prob.E.copy(), np.asarray(sol.result.GetSolution(c), float))
