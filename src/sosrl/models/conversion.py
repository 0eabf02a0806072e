"""The learned model as polynomials on a box (`polynomial_model`): the nominal model plus the GPs' polynomial means,
with the bound of the rest (barrier synthesis)."""

from __future__ import annotations

import numpy as np

from sosrl.models.bounds import lifted_exponents, residual_bound
from sosrl.models.learned import LearnedModel
from sosrl.models.polynomial_model import PolynomialModel
from sosrl.models.priors import box_points
from sosrl.polynomial import Polynomial


def polynomial_model(
    model: LearnedModel, box_lo, box_hi, cheb_degree: int = 7, n_grid: int = 41, states: np.ndarray | None = None
) -> PolynomialModel:
    """The learned model as a :class:`PolynomialModel` whose bound holds on `states` (default: the whole box).

    `F = F_nom + e m_s(s)`, `G = G_nom + e g_a(s)` (the posterior-mean polynomial of the GP's basis; the
    nominal model before data), and `[w_lo, w_hi]` = the Chebyshev remainder plus `residual_bound` over
    `states` (the set being certified, e.g. a dense grid of C) or over an `n_grid`-point grid of the box.
    The bound is only claimed where it was computed: `info["bound_over"]` says where.
    """
    system = model.system
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    nominal = system.polynomial_nominal(cheb_degree, box_lo, box_hi)
    over = "box grid" if states is None else f"{len(np.atleast_2d(states))} given states"
    S = box_points(box_lo, box_hi, n_grid) if states is None else np.atleast_2d(np.asarray(states, float))
    if model.k > 1:
        return _polynomial_model_box(model, nominal, box_lo, box_hi, cheb_degree, S, over)
    F, G, xi = nominal.F, nominal.G, float(nominal.remainder[0])
    e = model.e
    lo, hi = residual_bound(model, S)
    info = {
        "cheb_degree": cheb_degree,
        "cheb_remainder_along_e": xi,
        "k_delta": model.k_delta,
        "confidence": model.confidence,
        "bound_over": over,
        "margin": model.margin,
    }
    if not model.has_data:
        return _polynomial_of(model, F, G, e, lo - xi, hi + xi, box_lo, box_hi, {**info, "source": model.source})
    gp = model.gp
    ws, wa = gp.mean_split()
    ms = Polynomial(gp.state_exponents, ws, system.state_names)
    mas = [Polynomial(gp.action_exponents, wa[j], system.state_names) for j in range(len(wa))]
    F, G = _with_mean(F, G, e, ms, mas)
    return _polynomial_of(model, F, G, e, lo - xi, hi + xi, box_lo, box_hi, _fitted(model, info))


def _with_mean(F, G, column, ms: Polynomial, mas: list[Polynomial]):
    """`F + column ms` and `G + column mas` row by row: a GP's polynomial mean (state part `ms`, action gains `mas`)
    added along one uncertainty direction (`column`, (n,))."""
    F = tuple(_add(f, ms, column[i]) for i, f in enumerate(F))
    G = tuple(tuple(_add(g, mas[j], column[i]) for j, g in enumerate(row)) for i, row in enumerate(G))
    return F, G


def _fitted(model: LearnedModel, info: dict) -> dict:
    """The polynomial model's info for a fitted learned model."""
    return {**info, "source": "gp", "gp_points": len(model.data)}


def _polynomial_of(model: LearnedModel, F, G, E, w_lo, w_hi, box_lo, box_hi, info: dict) -> PolynomialModel:
    """The polynomial model of `model` from its mean polynomials and the bound `[w_lo, w_hi]` of the rest."""
    system = model.system
    return PolynomialModel(
        F,
        G,
        E,
        w_lo,
        w_hi,
        box_lo,
        box_hi,
        system.action_low,
        system.action_high,
        info,
        tuple(system.constraints),
    )


def _polynomial_model_box(
    model: LearnedModel, nominal, box_lo, box_hi, cheb_degree: int, S: np.ndarray, over: str
) -> PolynomialModel:
    """`polynomial_model` for k > 1 directions: one mean and one interval per direction."""
    system, E, k = model.system, model.E, model.k
    F, G = nominal.F, nominal.G
    xi = np.broadcast_to(np.asarray(nominal.remainder, float), (k,)).copy()
    info = {
        "cheb_degree": cheb_degree,
        "remainder": xi.tolist(),
        "k_delta": model.k_delta,
        "confidence": model.confidence,
        "bound_over": over,
        "margin": model.margin,
    }
    for j, inp in enumerate(model.inputs):
        if model.learn and model.gps[j].is_fitted and (inp.switches or inp.selected is None):
            raise ValueError(
                f"direction {j} of {system.name!r} reads {', '.join(inp.names)}"
                + (" and switches" if inp.switches else "")
                + ": its learned mean is not a polynomial in the state coordinates"
            )
    lo, hi = residual_bound(model, S)
    if not model.has_data:
        return _polynomial_of(model, F, G, E, lo - xi, hi + xi, box_lo, box_hi, {**info, "source": "prior"})
    n = system.state_dim
    for j, gp in enumerate(model.gps):
        if not (model.learn and gp.is_fitted):
            continue
        sel = model.inputs[j].selected
        ws, wa = gp.mean_split()
        if j in model.action_free:
            wa = np.zeros_like(wa)
        ms = Polynomial(lifted_exponents(gp.state_exponents, sel, n), ws, system.state_names)
        mas = [
            Polynomial(lifted_exponents(gp.action_exponents, sel, n), wa[jj], system.state_names)
            for jj in range(len(wa))
        ]
        F, G = _with_mean(F, G, E[:, j], ms, mas)
    return _polynomial_of(model, F, G, E, lo - xi, hi + xi, box_lo, box_hi, _fitted(model, info))


def _add(p, q, scale):
    """p + scale * q (same variables)."""
    terms = p.terms()
    for k, v in q.terms().items():
        terms[k] = terms.get(k, 0.0) + scale * v
    return Polynomial.from_terms(terms, p.variables)
