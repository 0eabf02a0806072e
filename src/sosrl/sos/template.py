"""SOS programs built once as templates whose data are updated per solve (docs/method.md, 'SOS filter').

A template is a family of polynomial identities in indeterminates `z` on a fixed box, each of the form

    sum_j y_j r_j(z) + sum_i m_i(z)^T Q_i m_i(z) g_i(z) = p(z),    Q_i PSD,  y free scalars,

with a linear objective in `y`. Coefficient matching turns each identity into linear equalities
`A x = b` over `x = (y, Q_1, Q_2, ...)`; the target `p` enters `b`, a multiplier `g_i` given per solve
(e.g. `-q(a, w)`) enters `A`. The Drake `MathematicalProgram` (PSD constraints, one
`LinearEqualityConstraint` binding, cost) is built once; `solve` only recomputes `A`, `b` in numpy,
calls `UpdateCoefficients` on the binding and solves. Every solution is checked a posteriori
(`sosrl.sos.certificate`), and a failed check is a solver fault like any other.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse
from pydrake.solvers import MathematicalProgram

from sosrl.polynomial import Polynomial, monomial_exponents
from sosrl.sos.certificate import check_from_eigenvalues, min_eigenvalues_2x2, monomial_bounds
from sosrl.sos.solution import SosSolution
from sosrl.sos.solvers import FaultInjector, SolveOutcome, make_solver, solve, solver_options

#: entries of a fixed equality matrix from which the a-posteriori check multiplies it in sparse form
SPARSE_CHECK_SIZE = 100_000
#: the largest dense constraint matrix a template builds (bytes); a larger program whose matrix changes per solve
#: is refused by name
MAX_DENSE_BYTES = 4 * 2**30
#: a fixed equality matrix larger than this (bytes, if dense) is built sparse from the start (a barrier of
#: thousands of planes: its step-1 program has one identity per plane and touches a few columns each)
SPARSE_BUILD_BYTES = 64 * 2**20


@dataclass
class _SosTerm:
    name: str
    basis: list[tuple[int, ...]]
    multiplier: dict | None  # fixed multiplier {exponent: coef}; None when given per solve
    support: list[tuple[int, ...]]  # support of the multiplier (fixed or per solve)


@dataclass
class _Identity:
    name: str
    target_support: list[tuple[int, ...]]
    free_terms: list[tuple[str, dict]]
    sos_terms: list[_SosTerm]


class _Grams(Mapping):
    """The Gram matrices of a solution x, read from x when asked for ((identity, term) -> Q)."""

    def __init__(self, x: np.ndarray, columns: dict):
        self._x, self._cols = x, columns

    def __getitem__(self, key):
        return self._x[self._cols[key]]

    def __iter__(self):
        return iter(self._cols)

    def __len__(self):
        return len(self._cols)


class _Triplets:
    """A sparse matrix under construction: entries as (flat index, value), duplicates summed by `csr`."""

    def __init__(self, rows: int, cols: int):
        self.shape = (rows, cols)
        self._flat: list[np.ndarray] = []
        self._vals: list[np.ndarray] = []

    def add(self, flat: np.ndarray, values: np.ndarray) -> None:
        self._flat.append(np.asarray(flat, np.int64))
        self._vals.append(np.asarray(values, float))

    def csr(self) -> scipy.sparse.csr_matrix:
        flat = np.concatenate(self._flat) if self._flat else np.zeros(0, np.int64)
        vals = np.concatenate(self._vals) if self._vals else np.zeros(0)
        M = scipy.sparse.coo_matrix((vals, (flat // self.shape[1], flat % self.shape[1])), shape=self.shape).tocsr()
        M.sum_duplicates()
        M.eliminate_zeros()
        M.sort_indices()
        return M


#: a template solve's outcome: the one solution type of the SOS layer (`ok` is its `certified`)
TemplateSolution = SosSolution


class SosTemplate:
    """Build once with `add_free` / `add_identity` / `maximize`, `build`, then `solve` with new data.

    `box` (n, 2): the bounded box of the indeterminates on which the identity residual is checked.
    """

    def __init__(self, box):
        self.box = np.asarray(box, float).reshape(-1, 2)
        self.n_vars = len(self.box)
        self._free: dict[str, tuple[float, float]] = {}
        self._identities: dict[str, _Identity] = {}
        self._objective: dict[str, float] = {}
        self._built = False

    # -- declaration -----------------------------------------------------------------------------
    def add_free(self, name: str, lower: float = -np.inf, upper: float = np.inf) -> None:
        self._free[name] = (float(lower), float(upper))

    def add_identity(self, name: str, target_support) -> _IdentityBuilder:
        ident = _Identity(name, [tuple(e) for e in target_support], [], [])
        self._identities[name] = ident
        return _IdentityBuilder(self, ident)

    def maximize(self, weights: dict[str, float]) -> None:
        self._objective = dict(weights)

    # -- build -----------------------------------------------------------------------------------
    def build(self, solver: str = "clarabel", time_limit_s: float | None = None, max_threads: int = 1) -> None:
        """Lay out the columns and rows and build the fixed data; the Drake program (PSD constraints, one
        linear-equality binding, the cost) is made at the first `solve`, so a template whose certificates are built
        in closed form and only checked (`check_candidate`) never pays for it."""
        self.solver_name = solver
        self.solver = make_solver(solver)
        self.options = solver_options(solver, time_limit_s, max_threads)
        self.time_limit_s = time_limit_s
        self._layout_columns()
        rows = self._declare_rows()
        self._fixed_matrix(rows)
        self._index_check()
        self.prog: MathematicalProgram | None = None
        self._built = True

    def _layout_columns(self) -> None:
        """The columns of x: the free scalars y, then the upper triangle of every Gram matrix. Sets `_free_index`,
        `_gram_cols`, `n_cols`."""
        self._free_index = {name: k for k, name in enumerate(self._free)}
        cols = len(self._free)
        self._gram_cols: dict[tuple[str, str], np.ndarray] = {}
        for ident in self._identities.values():
            for term in ident.sos_terms:
                n = len(term.basis)
                idx = np.full((n, n), -1)
                for a, b in zip(*np.triu_indices(n)):
                    idx[a, b] = idx[b, a] = cols
                    cols += 1
                self._gram_cols[(ident.name, term.name)] = idx
        self.n_cols = cols

    def _make_program(self) -> None:
        """The Drake program over the columns of `_layout_columns`, in the same order: the free scalars (bounded where
        asked), every Gram matrix (PSD; a 1 x 1 one nonnegative), the equality binding and the cost."""
        prog = MathematicalProgram()
        free_names = list(self._free)
        y = prog.NewContinuousVariables(len(free_names), "y") if free_names else np.zeros(0, object)
        for k, name in enumerate(free_names):
            lo, hi = self._free[name]
            if np.isfinite(lo) or np.isfinite(hi):
                prog.AddBoundingBoxConstraint(lo, hi, y[k])
        all_vars = list(y)
        for ident in self._identities.values():
            for term in ident.sos_terms:
                n = len(term.basis)
                if n == 1:
                    Q = prog.NewContinuousVariables(1, 1, f"{ident.name}_{term.name}")
                    prog.AddBoundingBoxConstraint(0.0, np.inf, Q[0, 0])
                else:
                    Q = prog.NewSymmetricContinuousVariables(n, f"{ident.name}_{term.name}")
                    prog.AddPositiveSemidefiniteConstraint(Q)
                all_vars.extend(Q[a, b] for a, b in zip(*np.triu_indices(n)))
        prog_vars = np.array(all_vars, dtype=object)
        A0 = self._A0.tocsc() if scipy.sparse.issparse(self._A0) else self._A0
        self._eq = prog.AddLinearEqualityConstraint(A0, np.zeros(self.n_rows), prog_vars)
        # map the binding's variable order to the program's decision-variable order
        self._x_index = np.array([prog.FindDecisionVariableIndex(v) for v in prog_vars], int)
        c = np.zeros(len(self._free))
        for name, wgt in self._objective.items():
            c[self._free_index[name]] = -wgt
        if len(self._free):
            prog.AddLinearCost(c, 0.0, y)
        self.prog = prog

    def _declare_rows(self) -> int:
        """The rows: per identity, the union of every monomial that can appear (graded order). Sets `_row_of`,
        `row_exponents`, `_row_bounds`; refuses a dense matrix over `MAX_DENSE_BYTES` by name."""
        self._row_of: dict[str, dict[tuple[int, ...], int]] = {}
        rows = 0
        for ident in self._identities.values():
            mons = set(ident.target_support)
            for _, poly in ident.free_terms:
                mons.update(poly)
            for term in ident.sos_terms:
                for a, b in itertools.combinations_with_replacement(term.basis, 2):
                    for g in term.support:
                        mons.add(tuple(np.add(np.add(a, b), g)))
            order = sorted(mons, key=lambda e: (sum(e), e))
            self._row_of[ident.name] = {m: rows + k for k, m in enumerate(order)}
            rows += len(order)
        self.n_rows = rows
        self.row_exponents = np.zeros((rows, self.n_vars), int)
        for ident in self._identities.values():
            for m, r in self._row_of[ident.name].items():
                self.row_exponents[r] = m
        self._row_bounds = monomial_bounds(self.row_exponents, self.box)
        per_solve = any(t.multiplier is None for ident in self._identities.values() for t in ident.sos_terms)
        dense_bytes = rows * self.n_cols * 8
        self._sparse = not per_solve and dense_bytes > SPARSE_BUILD_BYTES
        if per_solve and dense_bytes > MAX_DENSE_BYTES:
            raise ValueError(
                f"SosTemplate.build: {len(self._identities)} identities need a dense constraint matrix of "
                f"{rows} x {self.n_cols} ({rows * self.n_cols * 8 / 2**30:.1f} GiB, more than MAX_DENSE_BYTES "
                f"{MAX_DENSE_BYTES / 2**30:.0f} GiB): too many barrier polynomials for one program"
            )
        return rows

    def _fixed_matrix(self, rows: int) -> None:
        """The fixed part `_A0` of A and the scatter pattern `_param` of every per-solve multiplier, with the bounds
        the a-posteriori check needs (`_target_rows`, `_basis_bounds`, `_mult_bound_fixed`, `_support_bounds`)."""
        cols = self.n_cols
        # sparse: (flat index, value) pairs summed into a CSR matrix at the end; dense: added in place
        A0: np.ndarray | _Triplets = _Triplets(rows, cols) if self._sparse else np.zeros((rows, cols))
        self._param: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._target_rows: dict[str, np.ndarray] = {}
        self._basis_bounds, self._mult_bound_fixed = {}, {}
        for ident in self._identities.values():
            row_of = self._row_of[ident.name]
            self._target_rows[ident.name] = np.array([row_of[m] for m in ident.target_support], int)
            for fname, poly in ident.free_terms:
                for m, v in poly.items():
                    if isinstance(A0, _Triplets):
                        A0.add(np.array([row_of[m] * cols + self._free_index[fname]]), np.array([v]))
                    else:
                        A0[row_of[m], self._free_index[fname]] += v
            for term in ident.sos_terms:
                self._scatter_term(A0, ident.name, term, row_of)
        if isinstance(A0, _Triplets):
            self._A0 = self._A0_sparse = A0.csr()
        else:
            self._A0 = A0
            # large fixed matrices: the check's residual A x - b as a sparse product (the per-step cost of a
            # many-plane barrier); small ones stay dense
            self._A0_sparse = scipy.sparse.csr_matrix(A0) if not self._param and A0.size >= SPARSE_CHECK_SIZE else None
        self._basis_bounds_list = [self._basis_bounds[key] for key in self._gram_cols]
        self._support_bounds = {
            key: monomial_bounds(np.array(t.support), self.box)
            for ident in self._identities.values()
            for t in ident.sos_terms
            for key in [(ident.name, t.name)]
        }

    def _scatter_term(self, A0, name: str, term: _SosTerm, row_of: dict) -> None:
        """Where `m^T Q m g` of one term puts each Gram entry times each multiplier coefficient: added into A0 for a
        fixed multiplier, kept as a pattern (`_param`) for a per-solve one."""
        cols = self.n_cols
        key = (name, term.name)
        idx = self._gram_cols[key]
        flat, w, gi = [], [], []
        n = len(term.basis)
        for a in range(n):
            for b in range(a, n):
                weight = 1.0 if a == b else 2.0
                for k, g in enumerate(term.support):
                    m = tuple(np.add(np.add(term.basis[a], term.basis[b]), g))
                    flat.append(row_of[m] * cols + idx[a, b])
                    w.append(weight)
                    gi.append(k)
        flat, w, gi = np.array(flat, int), np.array(w), np.array(gi, int)
        self._basis_bounds[key] = float(np.sum(monomial_bounds(np.array(term.basis), self.box) ** 2))
        if term.multiplier is None:
            # the entries this term touches (unique) and where each contribution goes among them
            touched, where = np.unique(flat, return_inverse=True)
            self._param[key] = (touched, where.reshape(-1), w, gi)
        else:
            g = np.array([term.multiplier.get(m, 0.0) for m in term.support])
            if isinstance(A0, _Triplets):
                A0.add(flat, w * g[gi])
            else:
                # per touched entry, the contributions summed in order (the numbers of a bincount over all of A0,
                # without one pass over the whole matrix per term)
                touched, where = np.unique(flat, return_inverse=True)
                A0.flat[touched] += np.bincount(where.reshape(-1), weights=w * g[gi], minlength=len(touched))
            self._mult_bound_fixed[key] = float(np.sum(np.abs(g) * monomial_bounds(np.array(term.support), self.box)))

    def _index_check(self) -> None:
        """Index arrays of the a-posteriori check: the Gram matrices grouped by size (1, 2, larger), the targets'
        rows as one array when every identity's target has the same support size."""
        self._gram_keys = keys = list(self._gram_cols)
        sizes = np.array([len(self._gram_cols[key]) for key in keys])
        self._g1 = np.flatnonzero(sizes == 1)
        self._g2 = np.flatnonzero(sizes == 2)
        self._gn = np.flatnonzero(sizes > 2)
        self._g1_cols = np.array([self._gram_cols[keys[i]][0, 0] for i in self._g1], int)
        self._g2_cols = np.array(
            [
                [self._gram_cols[keys[i]][0, 0], self._gram_cols[keys[i]][0, 1], self._gram_cols[keys[i]][1, 1]]
                for i in self._g2
            ],
            int,
        ).reshape(-1, 3)
        self._basis_bounds_arr = np.array(self._basis_bounds_list, float)
        self._mult_fixed_arr = np.array([self._mult_bound_fixed.get(key, np.nan) for key in keys], float)
        self._mult_param = [(i, key) for i, key in enumerate(keys) if key not in self._mult_bound_fixed]
        # every term's bound finite and fixed: the check adds only the terms of negative eigenvalues
        self._bounds_finite = not self._mult_param and bool(
            np.all(np.isfinite(self._basis_bounds_arr * self._mult_fixed_arr))
        )
        lengths = {len(r) for r in self._target_rows.values()}
        self._target_rows_2d = np.stack(list(self._target_rows.values())) if len(lengths) == 1 else None

    # -- solve -----------------------------------------------------------------------------------
    def data(self, targets: dict[str, np.ndarray], multipliers: dict[tuple[str, str], np.ndarray] | None = None):
        """(A, b) for the given target coefficients and per-solve multipliers (on their supports)."""
        multipliers = multipliers or {}
        A = self._A0.copy() if self._param else self._A0
        for key, (touched, where, w, gi) in self._param.items():
            g = np.asarray(multipliers[key], float)
            # sums per touched entry in the contributions' order: the same numbers as a bincount over all of A
            A.flat[touched] += np.bincount(where, weights=w * g[gi], minlength=len(touched))
        b = np.zeros(self.n_rows)
        if isinstance(targets, np.ndarray):
            if self._target_rows_2d is None or targets.shape != self._target_rows_2d.shape:
                raise ValueError(
                    f"targets array of shape {targets.shape}; this template takes one row per identity "
                    f"of equal support size ({None if self._target_rows_2d is None else self._target_rows_2d.shape})"
                )
            b[self._target_rows_2d] = targets
            return A, b
        for name, rows in self._target_rows.items():
            b[rows] = np.asarray(targets[name], float)
        return A, b

    def solve(
        self,
        targets: dict[str, np.ndarray],
        multipliers: dict[tuple[str, str], np.ndarray] | None = None,
        injector: FaultInjector | None = None,
    ) -> TemplateSolution:
        """Update the data, solve, read the solution and check the certificate a posteriori.

        `targets`: {identity: coefficients on its target support}, or, when every identity's target support has
        the same size, one array with a row per identity in declaration order."""
        if not self._built:
            raise RuntimeError("SosTemplate.build() must be called before solve()")
        A, b = self.data(targets, multipliers)
        if self.prog is None:
            self._make_program()
        if self._param:
            self._eq.evaluator().UpdateCoefficients(A, b)
        else:  # only the right-hand side changes
            self._eq.evaluator().set_bounds(b, b)
        out = solve(self.prog, self.solver, self.solver_name, self.options, self.time_limit_s, injector)
        if not out.ok:
            return TemplateSolution(out, {}, {}, None)
        x = out.x[self._x_index]
        if out.injected == "check":
            x = x.copy()
            x[len(self._free_index) :] += 1.0  # corrupt the Gram part: the identity no longer holds
        values, grams, check = self.check_solution(x, A, b, multipliers)
        return TemplateSolution(out, values, grams, check)

    def check_candidate(
        self,
        x: np.ndarray,
        targets: dict[str, np.ndarray],
        multipliers: dict[tuple[str, str], np.ndarray] | None = None,
    ) -> TemplateSolution | None:
        """A solution constructed without the solver (e.g. in closed form; `x` in the binding order of
        `gram_columns` / `free_columns`), checked a posteriori exactly like a solver's: the solution (status
        "closed_form") when the check passes, None otherwise (the caller then solves)."""
        if not self._built:
            raise RuntimeError("SosTemplate.build() must be called before check_candidate()")
        t0 = time.perf_counter()
        x = np.array(x, float)  # a copy: the solution's Gram matrices are read from it later
        if x.shape != (self.n_cols,) or not np.all(np.isfinite(x)):
            return None
        A, b = self.data(targets, multipliers)
        values, grams, check = self.check_solution(x, A, b, multipliers)
        if not check.passed:
            return None
        out = SolveOutcome(True, "closed_form", "closed-form", time.perf_counter() - t0, x)
        return TemplateSolution(out, values, grams, check)

    def check_solution(self, x: np.ndarray, A: np.ndarray, b: np.ndarray, multipliers=None):
        """(free values, Gram matrices, CertificateCheck) of a solution x (binding order) of `A x = b`."""
        values = {name: float(x[k]) for name, k in self._free_index.items()}
        eigs = np.empty(len(self._gram_cols))
        eigs[self._g1] = np.take(x, self._g1_cols)
        c2 = np.take(x, self._g2_cols)
        eigs[self._g2] = min_eigenvalues_2x2(c2[:, 0], c2[:, 1], c2[:, 2])
        for i in self._gn:
            eigs[i] = float(np.linalg.eigvalsh(x[self._gram_cols[self._gram_keys[i]]])[0])
        mult_bounds = self._mult_fixed_arr
        if self._mult_param:
            mult_bounds = mult_bounds.copy()
            for i, key in self._mult_param:
                mult_bounds[i] = float(np.sum(np.abs(np.asarray(multipliers[key], float)) * self._support_bounds[key]))
        Ax = self._A0_sparse @ x if self._A0_sparse is not None and A is self._A0 else A @ x
        check = check_from_eigenvalues(
            Ax - b, self._row_bounds, eigs, self._basis_bounds_arr, mult_bounds, bounds_finite=self._bounds_finite
        )
        return values, _Grams(x, self._gram_cols), check

    @property
    def gram_columns(self) -> dict:
        """(identity, term) -> (n, n) array of column indices of x (symmetric)."""
        return self._gram_cols

    @property
    def free_columns(self) -> dict:
        return dict(self._free_index)

    @property
    def free_bounds(self) -> dict:
        return dict(self._free)

    @property
    def objective(self) -> dict:
        return dict(self._objective)


class _IdentityBuilder:
    """Adds the terms of one identity (returned by `SosTemplate.add_identity`)."""

    def __init__(self, template: SosTemplate, ident: _Identity):
        self._t, self._ident = template, ident

    def add_free_term(self, free: str, poly: Polynomial | dict) -> _IdentityBuilder:
        """`y_free * r(z)` with r fixed (a Polynomial in z, or {exponent: coefficient})."""
        if free not in self._t._free:
            raise ValueError(f"unknown free scalar {free!r}")
        terms = poly.terms() if isinstance(poly, Polynomial) else poly
        self._ident.free_terms.append((free, {tuple(k): float(v) for k, v in terms.items()}))
        return self

    def add_sos_term(
        self, name: str, half_degree: int, multiplier: Polynomial | dict | None = None, support=None, basis=None
    ) -> _IdentityBuilder:
        """`m(z)^T Q m(z) g(z)`: m all monomials of degree <= half_degree (or the exponents `basis`, e.g. a sparse
        basis of a separable certificate); g fixed (a Polynomial in z, or {exponent: coefficient}), or per solve
        on `support`."""
        if isinstance(multiplier, Polynomial):
            multiplier = multiplier.terms()
        if basis is None:
            basis = monomial_exponents(self._t.n_vars, half_degree)
        basis = [tuple(int(v) for v in e) for e in basis]
        if multiplier is None and support is None:
            multiplier = {tuple([0] * self._t.n_vars): 1.0}
        if multiplier is not None:
            multiplier = {tuple(k): float(v) for k, v in multiplier.items()}
            sup = list(multiplier)
        else:
            sup = [tuple(e) for e in support]
        self._ident.sos_terms.append(_SosTerm(name, basis, multiplier, sup))
        return self
