"""Step 2 of the alternation (Huang, Li, Han 2022, eq. 15 with the multipliers fixed): enlarge C.

With the multipliers of the last certificate and the backup law fixed, every condition is linear in the
coefficients of the free h. The program maximises a hinge sum `sum_p min(h(p), 0)` over target states just
outside C (within `band`, scaled units: the area proxy) plus a small reward for the mean of h over all
target states, with `h(0) = 1` and `h - s0 h_old - sum_i s_i wall_i` SOS so that C only grows.
"""

from __future__ import annotations

import logging

import numpy as np
from pydrake.solvers import MathematicalProgram
from scipy.spatial import cKDTree

from sosrl.barriers.synthesis.certify import Certificate, vertex_compositions
from sosrl.barriers.synthesis.config import FALLBACK_TIME_S
from sosrl.barriers.synthesis.problem import Barriers, Problem, barrier_values, conditions, even_floor
from sosrl.polynomial import monomial_values
from sosrl.sos.solvers import solve_with_fallback

log = logging.getLogger(__name__)

#: at most this many target states enter the hinge sum (a seeded subsample)
MAX_TARGETS = 600


def h_step(prob: Problem, bar: Barriers, cert: Certificate) -> tuple[np.ndarray, np.ndarray] | None:
    """Step 2: multipliers and the law fixed, the free h maximises its hinge sum over the targets, C only grows.

    Returns the new h's (exponents, coefficients) in x, or None when the program fails or no target is left.
    """
    sym, cfg = prob.sym, prob.cfg
    prog = MathematicalProgram()
    prog.AddIndeterminates(prob.vars)
    c = prog.NewContinuousVariables(len(prob.E), "c")
    h = sym.Polynomial()
    for k in range(len(prob.E)):
        h = h + prob.mono[k] * c[k]
    H = [prob.poly(*t) for t in prob.fixed] + [h]
    if prob.form == "vertices":
        nf = len(prob.fixed)

        def compose(j, y):
            if j < nf:
                return prob.poly(*prob.compose_vertex(prob.fixed[j], y))
            out = sym.Polynomial()
            for k, e in enumerate(prob.E):
                out = out + prob.poly(*prob.compose_vertex((e[None], np.ones(1)), y)) * c[k]
            return out

        Hc = vertex_compositions(prob, bar, compose)
        # the vertices suffice for h concave along the directions: D^T H D <= 0 (H: h's quadratic part)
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
        D = prob.D
        M = np.array(
            [
                [
                    -sum(
                        D[a, i] * D[b, j] * Hq[a, b]
                        for a in range(prob.n)
                        for b in range(prob.n)
                        if D[a, i] != 0.0 and D[b, j] != 0.0
                    )
                    for j in range(prob.k)
                ]
                for i in range(prob.k)
            ],
            dtype=object,
        )
        if M.shape == (1, 1):
            prog.AddLinearConstraint(M[0, 0] >= 0)
        else:
            prog.AddPositiveSemidefiniteConstraint(M)
    else:
        hc = sym.Polynomial()
        for k in range(len(prob.E)):
            hc = hc + prob.succ[k] * c[k]
        Hc = [prob.compose(*t) for t in prob.fixed] + [hc]
    degs = [int(t[0][t[1] != 0].sum(axis=1).max()) for t in prob.fixed] + [cfg.degree]
    for name, base, sets, _, _ in conditions(prob, H, Hc, bar.zs, degs):
        expr = base
        for (sp, _), lm in zip(sets, cert.multipliers[name]):
            expr = expr - lm * sp
        prog.AddSosConstraint(expr)
    # growth: h - s0 h_old - sum s_i wall_i SOS, so C_old is inside C_new
    old = prob.poly(*bar.h)
    dold = int(bar.h[0][bar.h[1] != 0].sum(axis=1).max())
    grow = h
    s0deg = even_floor(cfg.degree - dold)
    if s0deg == 0:
        s0 = prog.NewContinuousVariables(1)[0]
        prog.AddBoundingBoxConstraint(0.0, np.inf, s0)
        grow = grow - s0 * old
    else:
        s0, _ = prog.NewSosPolynomial(prob.xv, s0deg)
        grow = grow - s0 * old
    for t in prob.fixed:
        dw = int(t[0][t[1] != 0].sum(axis=1).max())
        si, _ = prog.NewSosPolynomial(prob.xv, even_floor(cfg.degree - dw))
        grow = grow - si * prob.poly(*t)
    prog.AddSosConstraint(grow, sym.MonomialBasis(prob.xv, cfg.degree // 2))
    # normalisation and objective: h(0) = 1; raise h towards 0 at target states just outside C (a hinge
    # sum min(h(p), 0), the area proxy), plus a small reward for the mean over the targets
    k0 = int(np.flatnonzero(prob.E.sum(axis=1) == 0)[0])
    prog.AddLinearEqualityConstraint(c[k0] == 1.0)
    pts = prob.area_points
    vals = barrier_values(prob, bar, pts)
    out = pts[vals < 0]
    if len(out):
        inside = pts[vals >= 0]
        if len(inside):
            dist, _ = cKDTree(inside).query(out)
            out = out[dist <= cfg.band]
        if len(out) > MAX_TARGETS:
            out = out[np.random.default_rng(0).choice(len(out), MAX_TARGETS, replace=False)]
    if len(out) == 0:
        log.debug("h-step: no target states left outside C")
        return None
    Phi = monomial_values(out, prob.E)
    u = prog.NewContinuousVariables(len(out), "u")
    prog.AddBoundingBoxConstraint(-np.inf, 0.0, u)
    # u_p <= h(p)
    prog.AddLinearConstraint(
        np.hstack([Phi, -np.eye(len(out))]), np.zeros(len(out)), np.full(len(out), np.inf), np.concatenate([c, u])
    )
    w = monomial_values(pts, prob.E).mean(axis=0)
    prog.AddLinearCost(
        -np.concatenate([cfg.mean_weight * w, np.full(len(out), 1.0 / len(out))]), np.concatenate([c, u])
    )
    res, _ = solve_with_fallback(prog, cfg.solver, fallback_time_s=FALLBACK_TIME_S)
    if res is None or not res.is_success():
        log.debug("h-step failed (%s)", res.get_solution_result() if res else "no solver")
        return None
    return prob.E.copy(), np.asarray(res.GetSolution(c), float)
