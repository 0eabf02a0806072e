"""The SOS conditions of the synthesis certificate (Huang, Li, Han 2022, eqs. 15-16; docs/method.md).

`conditions(prob, H, Hc, zs, degs)` lists every condition as `(name, base, sets, n_vars, bound)`: `base - sum_i
lambda_i set_i` must be SOS with `lambda_i` SOS on the given monomial bases, in the first `n_vars` indeterminates,
its residual bounded on the box `bound`. Per region r of the backup law: the decrease condition of every barrier
(in (x, tau) for the lifted form, at every vertex of the directions in the vertex form), the input bound; then
the box conditions (coordinates no wall bounds) and, without walls, the containment in the constraint set.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pydrake.symbolic as sym

from sosrl.polynomial import monomial_exponents

if TYPE_CHECKING:
    from sosrl.barriers.synthesis.problem import Problem


def basis(vars_, max_total: int, max_x: int | None = None, max_t: int | None = None, n_x: int = 2):
    """Monomials in vars_ (the n_x state variables, then the lifting ones) with total degree <= max_total,
    state degree <= max_x, lifting degree <= max_t."""
    nv = len(vars_)
    out = []
    for e in monomial_exponents(nv, max(0, max_total)):
        if max_x is not None and sum(e[:n_x]) > max_x:
            continue
        if nv > n_x and max_t is not None and sum(e[n_x:]) > max_t:
            continue
        out.append(sym.Monomial({v: int(k) for v, k in zip(vars_, e) if k > 0}))
    return np.array(out, dtype=object)


def even_floor(d: int) -> int:
    return max(0, d - d % 2)


def conditions(prob: Problem, H: list, Hc, zs, degs: list[int]) -> list:
    """The SOS conditions as (name, base, [(set poly, multiplier Gram basis)], n_vars, residual box bound).

    H: barrier polynomials in x (drake); Hc: their successor compositions (a list, or in the vertex form a
    function `Hc(r, j, w)`); degs: their degrees (`Problem.barrier_degrees`). The rho multipliers need tau-degree
    deg(h_j) - 2 to cancel the leading -tau^deg(h_j) of h_j(s+)."""
    n = prob.n
    x = prob.vars[:n]
    Du = prob.Du
    out = []
    xsets = [(H[i], basis(x, even_floor(Du - degs[i]) // 2, n_x=n)) for i in range(len(H))]
    for r, z in enumerate(zs):
        tag = f".{r}" if prob.region_terms else ""
        if prob.form == "vertices":
            out += _vertex_decrease(prob, H, Hc, r, z, degs, tag)
        else:
            out += _lifted_decrease(prob, H, Hc, r, z, degs, tag)
        rxsets = _region_sets(prob, r, x, Du)
        for k, up in enumerate(prob.input_polys(z)):
            out.append((f"input{k}{tag}", up, xsets + rxsets, n, prob.bound_x))
    for k, bp in enumerate(prob.box):
        if k in prob.wall_bounds:
            continue  # the walls bound this coordinate inside the box
        out.append((f"box{k}", bp, xsets, n, prob.bound_x))
    for k, cp in enumerate(prob.contain):
        out.append((f"contain{k}", cp, xsets, n, prob.bound_x))
    return out


def _region_sets(prob: Problem, r: int, vars_, D: int) -> list:
    if not prob.region_terms:
        return []
    region = prob.region_terms[r]
    return [(prob.poly(region), basis(vars_, even_floor(D - region.degree) // 2, n_x=prob.n))]


def _lifted_decrease(prob: Problem, H: list, Hc: list, r: int, z, degs: list[int], tag: str) -> list:
    """Decrease conditions of the lifted form for region r, in (x, tau): one per barrier."""
    cfg, n = prob.cfg, prob.n
    xt = prob.vars
    Dl = cfg.degree + cfg.multiplier_degree
    rhos = prob.rhos(z)
    bound_xt = prob.bound_xt_for(z)
    rsets = _region_sets(prob, r, xt, Dl)
    out = []
    for j in range(len(H)):
        sets = [(H[i], basis(xt, even_floor(Dl - degs[i]) // 2, n_x=n)) for i in range(len(H))] + rsets
        rho_basis = basis(
            xt,
            cfg.multiplier_degree // 2 + max(0, degs[j] - 2) // 2,
            cfg.multiplier_degree // 2,
            max(0, degs[j] - 2) // 2,
            n_x=n,
        )
        sets += [(rho, rho_basis) for rho in rhos]
        out.append((f"decrease{j}{tag}", Hc[j] - (1.0 - prob.rate(j)) * H[j], sets, n + prob.k, bound_xt))
    return out


def _vertex_decrease(prob: Problem, H: list, Hc, r: int, z, degs: list[int], tag: str) -> list:
    """Decrease conditions of the vertex form for region r: one per barrier and vertex of its directions.

    `Hc(r, j, w)` returns barrier j composed with region r's successor at the directions' values w."""
    cfg, n = prob.cfg, prob.n
    x = prob.vars[:n]
    Dl = max(cfg.degree + cfg.multiplier_degree, cfg.degree * prob.successor_degree(z))
    Dl += Dl % 2
    rsets = _region_sets(prob, r, x, Dl)
    sets = [(H[i], basis(x, even_floor(Dl - degs[i]) // 2, n_x=n)) for i in range(len(H))] + rsets
    out = []
    for j in range(len(H)):
        for v, w in enumerate(prob.vertices(prob.barrier_dirs[j])):
            out.append((f"decrease{j}{tag}.v{v}", Hc(r, j, w) - (1.0 - prob.rate(j)) * H[j], sets, n, prob.bound_x))
    return out
