"""General SOS programs in Drake's symbolic vocabulary, with an a-posteriori check of every certificate.

`SosProgram` is a thin wrapper over `pydrake.solvers.MathematicalProgram` for programs built once
(barrier certification, known-answer tests): indeterminates vs decision variables,
`new_sos_polynomial` returns the polynomial and its Gram matrix, `add_sos_constraint(p)` returns the
Gram matrix and monomial basis, `add_nonnegative_on_box` is a Putinar certificate on a box

    p(x) - sum_i lambda_i(x) (x_i - lo_i)(hi_i - x_i)  SOS,   lambda_i SOS

(exact for univariate p on an interval, Lukacs / Markov). `solve` reports infeasibility as an
unsuccessful `SosSolution`, never as an exception, and checks every certificate on the given box.
For programs re-solved with new data at every step use `sosrl.sos.template.SosTemplate` instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym
from pydrake.solvers import MathematicalProgram

from sosrl.sos.certificate import GRAM_PSD_TOL, IDENTITY_TOL, CertificateCheck
from sosrl.sos.solvers import FaultInjector, SolveOutcome, make_solver, solve, solver_options


@dataclass(frozen=True)
class SosSolution:
    """Outcome of `SosProgram.solve`: `certified` = solver success and every certificate checked."""

    outcome: SolveOutcome
    objective: float  # the maximised value (nan on failure)
    check: CertificateCheck | None
    result: object  # the Drake MathematicalProgramResult (None on a fault before solving)

    @property
    def certified(self) -> bool:
        return self.outcome.ok and self.check is not None and self.check.passed

    @property
    def status(self) -> str:
        if not self.outcome.ok:
            return self.outcome.status
        return self.outcome.status if self.check.passed else f"check_failed: {self.check.reason}"


class SosProgram:
    """Build an SOS program over polynomials in indeterminates; `box` bounds them for the checks."""

    def __init__(self):
        self.prog = MathematicalProgram()
        self._sos: list[tuple[sym.Polynomial, np.ndarray, np.ndarray]] = []  # (p, Gram, basis)
        self._grams: list[np.ndarray] = []
        self._objective = None

    # -- variables -------------------------------------------------------------------------------
    def new_indeterminates(self, n: int, name: str = "x") -> np.ndarray:
        return self.prog.NewIndeterminates(n, name)

    def new_scalar(self, name: str = "t"):
        return self.prog.NewContinuousVariables(1, name)[0]

    def new_sos_polynomial(self, x, degree: int) -> tuple[sym.Polynomial, np.ndarray]:
        """An SOS polynomial of even `degree` in x and its Gram matrix."""
        if degree < 0 or degree % 2:
            raise ValueError(f"an SOS polynomial needs an even degree >= 0, got {degree}")
        if degree == 0:
            c = self.prog.NewContinuousVariables(1, 1, "s")
            self.prog.AddBoundingBoxConstraint(0.0, np.inf, c[0, 0])
            self._grams.append(c)
            return sym.Polynomial(sym.Expression(c[0, 0]), sym.Variables(x)), c
        p, Q = self.prog.NewSosPolynomial(sym.Variables(x), degree)
        self._grams.append(Q)
        return p, Q

    def new_free_polynomial(self, x, degree: int) -> sym.Polynomial:
        return self.prog.NewFreePolynomial(sym.Variables(x), degree)

    # -- constraints -----------------------------------------------------------------------------
    def add_sos_constraint(self, p) -> tuple[np.ndarray, np.ndarray]:
        """Constrain `p` (Polynomial or Expression in the indeterminates) to be SOS; returns (Gram, basis)."""
        if not isinstance(p, sym.Polynomial):
            p = sym.Polynomial(p, sym.Variables(self.prog.indeterminates()))
        Q, basis = self.prog.AddSosConstraint(p)
        self._sos.append((p, Q, basis))
        self._grams.append(Q)
        return Q, basis

    def add_nonnegative_on_box(self, p, x, lo, hi, multiplier_degree: int) -> list[sym.Polynomial]:
        """Putinar certificate of `p >= 0` on the box `lo <= x <= hi`; returns the multipliers lambda_i."""
        if not isinstance(p, sym.Polynomial):
            p = sym.Polynomial(p, sym.Variables(x))
        lo, hi = np.broadcast_to(np.asarray(lo, float), (len(x),)), np.broadcast_to(np.asarray(hi, float), (len(x),))
        lams, rest = [], p
        for xi, l, h in zip(x, lo, hi):
            lam, _ = self.new_sos_polynomial(x, multiplier_degree)
            lams.append(lam)
            rest = rest - lam * sym.Polynomial((xi - l) * (h - xi), sym.Variables(x))
        self.add_sos_constraint(rest)
        return lams

    def maximize(self, expr) -> None:
        self._objective = expr
        self.prog.AddLinearCost(-expr)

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
            return SosSolution(out, float("nan"), None, None)
        result = out.result
        indets = list(self.prog.indeterminates())
        box = np.tile([-1.0, 1.0], (len(indets), 1)) if box is None else np.asarray(box, float).reshape(-1, 2)
        zmax = np.max(np.abs(box), axis=1)
        res_bound, min_eig = 0.0, np.inf
        for p, Q, basis in self._sos:
            p_sol = result.GetSolution(p)
            Qv = np.asarray(result.GetSolution(Q), float)
            if out.injected == "check":
                Qv = Qv + np.eye(len(Qv))
            m = [sym.Polynomial(b.ToExpression(), sym.Variables(indets)) for b in basis]
            gram_poly = sym.Polynomial()
            for i in range(len(m)):
                for j in range(len(m)):
                    if Qv[i, j] != 0.0:
                        gram_poly += Qv[i, j] * m[i] * m[j]
            r = p_sol - gram_poly
            for mono, coef in r.monomial_to_coefficient_map().items():
                c = float(coef.Evaluate())
                bound = np.prod([zmax[k] ** mono.degree(v) for k, v in enumerate(indets)])
                res_bound += abs(c) * bound
        for Q in self._grams:
            Qv = np.atleast_2d(np.asarray(result.GetSolution(Q), float))
            if out.injected == "check":
                Qv = Qv - 2.0 * np.eye(len(Qv))
            min_eig = min(min_eig, float(np.linalg.eigvalsh(Qv)[0]))
        reasons = []
        if not np.isfinite(res_bound) or res_bound > identity_tol:
            reasons.append(f"identity residual {res_bound:.3g} > {identity_tol:g}")
        if min_eig < -gram_tol:
            reasons.append(f"Gram eigenvalue {min_eig:.3g} < -{gram_tol:g}")
        check = CertificateCheck(not reasons, res_bound, min_eig, res_bound, "; ".join(reasons))
        obj = (
            float(result.GetSolution(self._objective).Evaluate())
            if isinstance(self._objective, sym.Expression)
            else (float(result.GetSolution(self._objective)) if self._objective is not None else 0.0)
        )
        return SosSolution(out, obj, check, result)


def expression(poly, x) -> sym.Expression:
    """A `sosrl.polynomial.Polynomial` as a Drake symbolic expression in the indeterminates x."""
    out = sym.Expression(0.0)
    for ex, c in zip(poly.exponents, poly.coefficients):
        if c == 0.0:
            continue
        term = sym.Expression(float(c))
        for xi, k in zip(x, ex):
            if k:
                term = term * xi ** int(k)
        out = out + term
    return out


def gram_polynomial(Q: np.ndarray, basis) -> sym.Polynomial:
    """`m^T Q m` as a numeric Drake polynomial (basis: the monomials m)."""
    terms = {}
    n = len(basis)
    for a in range(n):
        for b in range(a, n):
            v = Q[a, b] * (1.0 if a == b else 2.0)
            if v != 0.0:
                m = basis[a] * basis[b]
                terms[m] = terms.get(m, 0.0) + float(v)
    if not terms:
        terms[sym.Monomial()] = 0.0
    return sym.Polynomial({m: sym.Expression(v) for m, v in terms.items()})


def polynomial_terms(p: sym.Polynomial, variables) -> tuple[np.ndarray, np.ndarray]:
    """A numeric Drake polynomial as (exponents (K, n), coefficients (K,)) in the given variables' order."""
    E, c = [], []
    for m, coef in p.monomial_to_coefficient_map().items():
        E.append([m.degree(v) for v in variables])
        c.append(coef.Evaluate())
    n = len(variables)
    return np.array(E, dtype=np.int64).reshape(-1, n), np.array(c, float)


def numeric_polynomial(exponents: np.ndarray, coefficients: np.ndarray, variables) -> sym.Polynomial:
    """`sum_k c_k z^E_k` as a Drake polynomial in the first `E.shape[1]` of `variables` (zero terms dropped)."""
    vars_ = variables[: exponents.shape[1]]
    terms = {}
    for e, v in zip(exponents, coefficients):
        if v == 0.0:
            continue
        m = sym.Monomial({var: int(k) for var, k in zip(vars_, e) if k > 0})
        terms[m] = terms.get(m, 0.0) + float(v)
    if not terms:
        terms[sym.Monomial()] = 0.0
    return sym.Polynomial({m: sym.Expression(v) for m, v in terms.items()})
