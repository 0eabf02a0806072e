"""SOS programs built once in Drake's vocabulary, solved, and checked a posteriori (`SosSolution`).

`SosProgram` is the program builder of everything solved once (barrier synthesis, the default ellipse,
known-answer tests) over `pydrake.solvers.MathematicalProgram` (`prog`, for plain linear constraints and
costs): indeterminates vs decision variables, `new_sos_polynomial` returns the polynomial and its Gram matrix,
`add_sos_constraint(p)` returns the Gram matrix and monomial basis, and `add_nonnegative_on(p, sets)` is a
Putinar certificate of `p >= 0` on `{g_i >= 0}`,

    p - eps - sum_i lambda_i(x) g_i(x)  SOS,   lambda_i SOS on given monomial bases   (eps optional),

with `add_nonnegative_on_box` its box case (exact for univariate p on an interval, Lukacs / Markov). Two solves,
each returning an `SosSolution` (certified = solver success and a passed check), infeasibility never raised:

- `solve`: one solver, faults returned (`FaultInjector`); every SOS constraint's identity residual and Gram
  eigenvalues checked on the box (`check_from_eigenvalues`, the rule of the per-step templates).
- `solve_with_fallback`: Clarabel -> CSDP -> SCS (`sosrl.sos.solvers.solve_with_fallback`); with a box bound
  every Putinar certificate is checked in the clipped form (`sosrl.sos.certificate`: Gram matrices clipped to
  their PSD part, the identity recomputed, the remainder bounded on the box, `margin_check`).

For programs re-solved with new data at every step use `sosrl.sos.template.SosTemplate` instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym
from pydrake.solvers import MathematicalProgram

from sosrl.polynomial import Polynomial, gram_terms
from sosrl.sos.certificate import (
    GRAM_PSD_TOL,
    IDENTITY_TOL,
    box_margin,
    check_from_eigenvalues,
    clip_psd,
    margin_check,
    monomial_bounds,
)
from sosrl.sos.solution import SosSolution
from sosrl.sos.solvers import (
    FaultInjector,
    SolveOutcome,
    make_solver,
    solve,
    solver_options,
)
from sosrl.sos.solvers import (
    solve_with_fallback as _solve_with_fallback,
)

__all__ = ["SosProgram", "SosSolution", "expression", "gram_polynomial", "numeric_polynomial", "polynomial_terms"]


@dataclass(frozen=True)
class _Multiplier:
    """One multiplier lambda of a certificate: a nonnegative scalar (`gram` None) or `m^T Q m` on `basis`."""

    value: object  # the Drake variable (scalar) or polynomial
    gram: np.ndarray | None
    basis: np.ndarray | None


@dataclass(frozen=True)
class _Putinar:
    """`p - eps - sum_i lambda_i g_i = m^T Q m` as built by `add_nonnegative_on`."""

    p: sym.Polynomial
    sets: tuple
    multipliers: tuple[_Multiplier, ...]
    eps: object  # the margin variable, or None
    gram: np.ndarray
    basis: np.ndarray


class SosProgram:
    """Build an SOS program over polynomials in indeterminates (given ones, or made by `new_indeterminates`)."""

    def __init__(self, indeterminates=None):
        self.prog = MathematicalProgram()
        self._indeterminates = [] if indeterminates is None else list(indeterminates)
        if self._indeterminates:
            self.prog.AddIndeterminates(self._indeterminates)
        self._sos: list[tuple[sym.Polynomial, np.ndarray, np.ndarray]] = []  # (p, Gram, basis)
        self._grams: list[np.ndarray] = []
        self._putinar: list[_Putinar] = []
        self._objective = None

    # -- variables -------------------------------------------------------------------------------
    def new_indeterminates(self, n: int, name: str = "x") -> np.ndarray:
        x = self.prog.NewIndeterminates(n, name)
        self._indeterminates.extend(x)
        return x

    def new_scalar(self, name: str = "t", lower: float | None = None, upper: float | None = None):
        """A continuous decision variable, bounded to [lower, upper] when either is given."""
        v = self.prog.NewContinuousVariables(1, name)[0]
        if lower is not None or upper is not None:
            lo = -np.inf if lower is None else lower
            self.prog.AddBoundingBoxConstraint(lo, np.inf if upper is None else upper, v)
        return v

    def new_scalars(self, n: int, name: str = "t") -> np.ndarray:
        return self.prog.NewContinuousVariables(n, name)

    def new_sos_polynomial(self, x=None, degree: int | None = None, basis=None) -> tuple[sym.Polynomial, np.ndarray]:
        """An SOS polynomial and its Gram matrix: of even `degree` in x, or `m^T Q m` on the monomial `basis`."""
        if basis is None:
            if degree is None or degree < 0 or degree % 2:
                raise ValueError(f"an SOS polynomial needs an even degree >= 0, got {degree}")
            p, Q = self.prog.NewSosPolynomial(sym.Variables(x), degree)
        else:
            p, Q = self.prog.NewSosPolynomial(basis)
        self._grams.append(Q)
        return p, Q

    def new_multiplier(self, basis) -> _Multiplier:
        """A certificate's multiplier on a monomial basis: a nonnegative scalar for a one-monomial basis (the
        constant), else an SOS polynomial."""
        if len(basis) == 1:
            return _Multiplier(self.new_scalar("x", lower=0.0), None, None)
        p, Q = self.new_sos_polynomial(basis=basis)
        return _Multiplier(p, Q, basis)

    # -- constraints -----------------------------------------------------------------------------
    def add_sos_constraint(self, p, basis=None) -> tuple[np.ndarray, np.ndarray]:
        """Constrain `p` (Polynomial or Expression in the indeterminates) to be SOS, on the monomial `basis` if
        given; returns (Gram, basis)."""
        if not isinstance(p, sym.Polynomial):
            p = sym.Polynomial(p, sym.Variables(self.prog.indeterminates()))
        if basis is None:
            Q, basis = self.prog.AddSosConstraint(p)
        else:
            Q = self.prog.AddSosConstraint(p, basis)
        self._sos.append((p, Q, basis))
        self._grams.append(Q)
        return Q, basis

    def add_nonnegative_on(self, p, sets, margin: tuple[float, float] | None = None, basis=None) -> _Putinar:
        """Putinar certificate of `p >= 0` on `{g_i >= 0}`: `p - eps - sum_i lambda_i g_i` SOS (module docstring).

        sets: `[(g_i, monomial basis of lambda_i)]` (Drake polynomials, arrays of Drake monomials); margin: the
        bounds of a constant margin `eps` (a decision variable the caller may maximise), None for none; basis:
        the monomial basis of the SOS part (default Drake's). The multipliers are created in the order of the
        sets, then eps, then the SOS constraint."""
        expr, lams = p, []
        for g, b in sets:
            lam = self.new_multiplier(b)
            lams.append(lam)
            expr = expr - lam.value * g
        eps = None if margin is None else self.new_scalar("x", *margin)
        Q, mb = self.add_sos_constraint(expr if eps is None else expr - eps, basis)
        cert = _Putinar(p, tuple(sets), tuple(lams), eps, Q, mb)
        self._putinar.append(cert)
        return cert

    def add_nonnegative_on_box(self, p, x, lo, hi, multiplier_degree: int) -> list[sym.Polynomial]:
        """Putinar certificate of `p >= 0` on the box `lo <= x <= hi`; returns the multipliers lambda_i."""
        if not isinstance(p, sym.Polynomial):
            p = sym.Polynomial(p, sym.Variables(x))
        lo, hi = np.broadcast_to(np.asarray(lo, float), (len(x),)), np.broadcast_to(np.asarray(hi, float), (len(x),))
        basis = sym.MonomialBasis(sym.Variables(x), multiplier_degree // 2)
        sets = [(sym.Polynomial((xi - lo_) * (hi_ - xi), sym.Variables(x)), basis) for xi, lo_, hi_ in zip(x, lo, hi)]
        cert = self.add_nonnegative_on(p, sets)
        return [sym.Polynomial(m.value, sym.Variables(x)) if m.gram is None else m.value for m in cert.multipliers]

    def maximize(self, expr, variables=None) -> None:
        """Maximise a linear expression, or `weights . variables` (weights an array) when variables are given."""
        if variables is None:
            self._objective = expr
            self.prog.AddLinearCost(-expr)
        else:
            self.prog.AddLinearCost(-np.asarray(expr, float), np.asarray(variables))

    # -- solve -----------------------------------------------------------------------------------
    def solve(
        self,
        solver: str = "clarabel",
        box=None,
        time_limit_s: float | None = None,
        injector: FaultInjector | None = None,
        identity_tol: float = IDENTITY_TOL,
        gram_tol: float = GRAM_PSD_TOL,
    ) -> SosSolution:
        """Solve and check every SOS constraint's identity on `box` ((n, 2), default [-1, 1]^n)."""
        s = make_solver(solver)
        opts = solver_options(solver, time_limit_s)
        out = solve(self.prog, s, solver, opts, time_limit_s, injector)
        if not out.ok:
            return SosSolution(out, {}, {}, None)
        result = out.result
        indets = list(self.prog.indeterminates())
        box = np.tile([-1.0, 1.0], (len(indets), 1)) if box is None else np.asarray(box, float).reshape(-1, 2)
        coefs, bounds, basis_bound = [], [], {}
        for p, Q, basis in self._sos:
            Qv = np.asarray(result.GetSolution(Q), float)
            if out.injected == "check":
                Qv = Qv + np.eye(len(Qv))
            E = np.array([[m.degree(v) for v in indets] for m in basis], dtype=np.int64).reshape(-1, len(indets))
            r = Polynomial.from_drake(result.GetSolution(p) - gram_polynomial(Qv, basis), indets)
            coefs.append(r.coefficients)
            bounds.append(monomial_bounds(r.exponents, box))
            basis_bound[id(Q)] = float(np.sum(monomial_bounds(E, box) ** 2))
        eigs = []
        for Q in self._grams:
            Qv = np.atleast_2d(np.asarray(result.GetSolution(Q), float))
            if out.injected == "check":
                Qv = Qv - 2.0 * np.eye(len(Qv))
            eigs.append(float(np.linalg.eigvalsh(Qv)[0]))
        # an SOS constraint's Gram matrix enters the error bound with its basis' bound on the box; a multiplier's
        # is checked for its eigenvalue only (it enters through the residual of the constraint it multiplies)
        check = check_from_eigenvalues(
            np.concatenate(coefs) if coefs else np.zeros(0),
            np.concatenate(bounds) if bounds else np.zeros(0),
            np.array(eigs, float),
            np.array([basis_bound.get(id(Q), 0.0) for Q in self._grams], float),
            np.ones(len(eigs)),
            identity_tol,
            gram_tol,
        )
        return SosSolution(out, {}, dict(enumerate(self._grams)), check, self._objective_value(result))

    def _objective_value(self, result) -> float:
        if isinstance(self._objective, sym.Expression):
            return float(result.GetSolution(self._objective).Evaluate())
        return float(result.GetSolution(self._objective)) if self._objective is not None else 0.0

    def solve_with_fallback(
        self, solver: str = "clarabel", fallback_time_s: float | None = None, bound: np.ndarray | None = None
    ) -> SosSolution:
        """Solve with the solver fallback (module docstring); with `bound` (the box |x_k| <= bound_k of the
        indeterminates) every Putinar certificate is checked in the clipped form, the worst one reported (its
        margin, `values["eps"]` its eps). Without a bound the solution is returned unchecked."""
        t0 = time.perf_counter()
        res, name = _solve_with_fallback(self.prog, solver, fallback_time_s=fallback_time_s)
        ok = res is not None and res.is_success()
        out = SolveOutcome(
            ok,
            str(res.get_solution_result()) if res is not None else "no solver",
            name,
            time.perf_counter() - t0,
            np.asarray(res.get_x_val(), float) if ok else None,
            None if ok else "status",
            None,
            res,
        )
        if not ok or bound is None:
            return SosSolution(out, {}, {}, None)
        worst, multipliers, eps = None, [], float("nan")
        for cert in self._putinar:
            check, ms, ev = self._clipped_check(res, cert, bound)
            multipliers.append(ms)
            if worst is None or check.margin < worst.margin:
                worst, eps = check, ev
        return SosSolution(out, {"eps": eps}, {}, worst, eps, tuple(multipliers))

    def _clipped_check(self, res, cert: _Putinar, bound):
        """(check, clipped multipliers, eps) of one certificate: multipliers rebuilt from PSD-clipped Gram matrices,
        the identity's remainder `p - sum lambda_i g_i - m^T Q m` (= eps + residual) bounded on the box."""
        indets = self._indeterminates
        ms, val = [], cert.p
        for lam, (g, _) in zip(cert.multipliers, cert.sets):
            if lam.gram is None:
                lm = sym.Polynomial(sym.Expression(max(res.GetSolution(lam.value), 0.0)))
            else:
                lm = gram_polynomial(clip_psd(res.GetSolution(lam.gram)), lam.basis)
            ms.append(lm)
            val = val - lm * g
        ev = float(res.GetSolution(cert.eps)) if cert.eps is not None else 0.0
        gram = gram_polynomial(clip_psd(res.GetSolution(cert.gram)), cert.basis)
        r = Polynomial.from_drake(val - gram, indets)
        margin, const, resid = box_margin(r.exponents, r.coefficients, bound)
        return margin_check(margin, const, resid), ms, ev


def expression(poly: Polynomial, x) -> sym.Expression:
    """A `sosrl.polynomial.Polynomial` as a Drake symbolic expression in x (`Polynomial.to_expression`)."""
    return poly.to_expression(x)


def gram_polynomial(Q: np.ndarray, basis) -> sym.Polynomial:
    """`m^T Q m` as a numeric Drake polynomial on the Drake monomial basis m (`sosrl.polynomial.gram_terms`)."""
    terms = gram_terms(Q, basis, lambda a, b: a * b)
    if not terms:
        terms[sym.Monomial()] = 0.0
    return sym.Polynomial({m: sym.Expression(v) for m, v in terms.items()})


def polynomial_terms(p: sym.Polynomial, variables) -> tuple[np.ndarray, np.ndarray]:
    """A numeric Drake polynomial as (exponents (K, n), coefficients (K,)) (`Polynomial.from_drake`)."""
    q = Polynomial.from_drake(p, variables)
    return q.exponents, q.coefficients


def numeric_polynomial(exponents: np.ndarray, coefficients: np.ndarray, variables) -> sym.Polynomial:
    """`sum_k c_k z^E_k` as a Drake polynomial in the first `E.shape[1]` of `variables` (`Polynomial.to_drake`)."""
    return Polynomial(exponents, coefficients).to_drake(list(variables)[: np.shape(exponents)[1]])
