"""The certificate core of the SOS filter: what its scalar path and its general path share.

`CbfSosFilter` (sosrl.filters.cbf_sos) is one filter over one `SosCore`; the path that decides a step is
the scalar one (one uncertainty direction, one action; `sosrl.filters.cbf_sos`) or the general one (several
directions or actions; `sosrl.filters.cbf_sos_vector`). The core holds

- the enforced barrier's polynomial data (`load`): its polynomials `h_i`, their degrees and rates, `h_i(s)` at
  a state (`h_now`, exact on plain floats for barriers of degree 2) and at many (`eval_h`);
- the programs: the `SosTemplate`s of this process per (solver, time limit) and structure (`template`), the
  step-1 program of the current barrier (`certify_program`) and step 3's (`nearest_program`, None when step 2
  is off or not built yet), and the step-1 certificate check (`solve_step1`: a closed-form candidate checked
  a posteriori like a solver's, the solver otherwise);
- the status bookkeeping every path applies in the same way (`result`, `nonfinite`, `fault`, `seed_decision`):
  the filter contract's `FilterResult` of each outcome (docs/method.md, 'SOS filter').

Programs are shared by every filter of this process with the same solver and time limit: a template holds no
state between solves (each solve sets all of its data), and a large one takes a minute to build.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse

from sosrl.filters.base import FilterResult, SafetyFilter
from sosrl.sos import SosTemplate

#: the SOS templates of this process per (solver, time limit), then per structure (`SosCore.template`)
_TEMPLATES: dict[tuple, dict[tuple, SosTemplate]] = {}


#: the largest dense coefficient matrix of a `PolyBank` (bytes); a larger bank is sparse
DENSE_BANK_BYTES = 32 * 2**20


def cheb_nodes(n: int) -> np.ndarray:
    """The n Chebyshev nodes of [-1, 1]."""
    return np.cos(np.pi * (2 * np.arange(n) + 1) / (2 * n))


class PolyBank:
    """All barrier polynomials evaluated at once: h_i(S) for states S (N, n) -> (k, N).

    A bank whose dense coefficient matrix would pass `DENSE_BANK_BYTES` (a polytope of thousands of planes) keeps one
    column per distinct monomial and a sparse matrix instead."""

    def __init__(self, polys):
        self.n = polys[0].n_vars
        self.deg = max(1, max(int(p.exponents.max()) if p.exponents.size else 0 for p in polys))
        E = np.vstack([p.exponents for p in polys])  # (K, n)
        self.sparse = len(polys) * len(E) * 8 > DENSE_BANK_BYTES
        if self.sparse:
            self.E, col = np.unique(E, axis=0, return_inverse=True)
            rows = np.repeat(np.arange(len(polys)), [len(p.exponents) for p in polys])
            coefs = np.concatenate([p.coefficients for p in polys])
            self.W = scipy.sparse.csr_matrix((coefs, (rows, col.reshape(-1))), shape=(len(polys), len(self.E)))
            return
        self.E = E
        self.W = np.zeros((len(polys), len(self.E)))
        row = 0
        for i, p in enumerate(polys):
            self.W[i, row : row + len(p.exponents)] = p.coefficients
            row += len(p.exponents)

    def __call__(self, S):
        S = np.atleast_2d(S)
        pw = S[:, :, None] ** np.arange(self.deg + 1)[None, None, :]  # (N, n, deg+1)
        M = pw[:, 0, self.E[:, 0]]
        for j in range(1, self.n):
            M = M * pw[:, j, self.E[:, j]]
        return np.asarray(self.W @ M.T)


class QuadraticBank:
    """Barrier polynomials of degree <= 2, `h_i(s) = c_i + g_i . s + s^T A_i s`, with q_i's coefficients in closed form.

    For `s = s0 + p x + r u`: `h_i(s) = h_i(s0) + (grad_i . p) x + (grad_i . r) u + p^T A_i p x^2
    + 2 p^T A_i r x u + r^T A_i r u^2`, `grad_i = g_i + 2 A_i s0`: exact, no interpolation (the per-step path).
    The one-state routines (`at`, `univariate`) run on plain floats: for a handful of polynomials in a few
    variables, numpy's per-call cost would dominate.
    """

    def __init__(self, polys):
        n, k = polys[0].n_vars, len(polys)
        self.A, self.g, self.c = np.zeros((k, n, n)), np.zeros((k, n)), np.zeros(k)
        for i, poly in enumerate(polys):
            for e, coef in zip(poly.exponents, poly.coefficients):
                nz = np.flatnonzero(e)
                if e.sum() == 0:
                    self.c[i] += coef
                elif e.sum() == 1:
                    self.g[i, nz[0]] += coef
                elif len(nz) == 1:
                    self.A[i, nz[0], nz[0]] += coef
                else:
                    self.A[i, nz[0], nz[1]] += 0.5 * coef
                    self.A[i, nz[1], nz[0]] += 0.5 * coef
        self._rows = [(float(c), g.tolist(), A.tolist()) for c, g, A in zip(self.c, self.g, self.A)]

    def at(self, s):
        """h_i(s) (k,) at one state."""
        s = s.tolist()
        n = range(len(s))
        out = []
        for c, g, A in self._rows:
            v = c
            for j in n:
                Aj, As = A[j], 0.0
                for m in n:
                    As += Aj[m] * s[m]
                v += (g[j] + As) * s[j]
            out.append(v)
        return np.array(out)

    def bivariate(self, s0: list[float], p: list[float], r: list[float]) -> list[list[list[float]]]:
        """Coefficients `C[i][j][l]` of `x^j u^l` in `h_i(s0 + p x + r u)` (plain floats in and out)."""
        n = range(len(s0))
        out = []
        for c, g, A in self._rows:
            h0, cx, cu, cxx, cxu, cuu = c, 0.0, 0.0, 0.0, 0.0, 0.0
            for j in n:
                Aj, As0, Ap, Ar = A[j], 0.0, 0.0, 0.0
                for m in n:
                    As0 += Aj[m] * s0[m]
                    Ap += Aj[m] * p[m]
                    Ar += Aj[m] * r[m]
                grad = g[j] + 2.0 * As0
                h0 += (g[j] + As0) * s0[j]
                cx += grad * p[j]
                cu += grad * r[j]
                cxx += Ap * p[j]
                cxu += 2.0 * Ap * r[j]
                cuu += Ar * r[j]
            out.append([[h0, cu, cuu], [cx, cxu, 0.0], [cxx, 0.0, 0.0]])
        return out

    def univariate(self, s0: list[float], r: list[float]) -> list[list[float]]:
        """Coefficients [[c0, c1, c2], ...] of h_i(s0 + r u) in u (plain floats in and out)."""
        n = range(len(s0))
        out = []
        for c, g, A in self._rows:
            h0, c1, c2 = c, 0.0, 0.0
            for j in n:
                Aj, As0, Ar = A[j], 0.0, 0.0
                for m in n:
                    As0 += Aj[m] * s0[m]
                    Ar += Aj[m] * r[m]
                h0 += (g[j] + As0) * s0[j]
                c1 += (g[j] + 2.0 * As0) * r[j]
                c2 += Ar * r[j]
            out.append([h0, c1, c2])
        return out


class SosCore:
    """The barrier data, programs, certificate check and status bookkeeping of one SOS filter (module docstring).

    `owner` is the filter whose results the core builds (its `clip` and `make_result`); `solver` and
    `time_limit_s` select the shared templates."""

    def __init__(self, owner: SafetyFilter, solver: str, time_limit_s: float):
        self.owner = owner
        self.solver = solver
        self.time_limit_s = time_limit_s
        #: the programs of this process for this solver and time limit, per structure
        self.templates = _TEMPLATES.setdefault((solver, time_limit_s), {})
        #: the step-1 program of the current barrier (set by the path's `build`)
        self.certify_program: SosTemplate | None = None
        #: step 3's program (None when step 2 is off, or left for first need)
        self.nearest_program: SosTemplate | None = None

    # -- the barrier's polynomial data -------------------------------------------------------------
    def load(self, barrier) -> None:
        """Take the polynomial data of the (wall-completed) barrier the filter enforces."""
        self.barrier = barrier
        self.rates = barrier.rates
        self.keep = (1.0 - self.rates).tolist()  # q_i's constant term subtracts keep_i h_i(s)
        self.degree = max(1, barrier.degree)
        self.polys = barrier.polynomials
        self.n_polys = len(self.polys)
        # each polynomial keeps its own degree: a low-degree wall next to a sextic costs little
        self.degs = tuple(max(1, p.degree) for p in self.polys)
        self.bank = PolyBank(self.polys)
        self.quad = QuadraticBank(self.polys) if barrier.degree == 2 else None

    def h_now(self, state) -> np.ndarray:
        """h_i at one (wrapped) state (k,)."""
        if self.quad is not None:
            return self.quad.at(state)
        return self.bank(state)[:, 0]

    def eval_h(self, S) -> np.ndarray:
        """h_i at states S (N, n) -> (k, N)."""
        return self.bank(S)

    # -- the programs ------------------------------------------------------------------------------
    def template(self, key: tuple, make: Callable[[], SosTemplate]) -> SosTemplate:
        """The program of structure `key`: `make()`'s template, built for the solver on first need."""
        if key not in self.templates:
            T = make()
            T.build(self.solver, self.time_limit_s)
            self.templates[key] = T
        return self.templates[key]

    def solve_step1(self, targets, injector, candidate: Callable[[], np.ndarray | None] | None = None):
        """Step 1 for `targets`: `candidate()` (a closed-form solution vector, or None) checked a posteriori like a
        solver's when there is one and no fault is injected; otherwise, or when that check fails, the solver."""
        program = self.certify_program
        assert program is not None, "the path's build sets the step-1 program"
        if candidate is not None and injector.rate == 0.0:
            x = candidate()
            if x is not None:
                sol = program.check_candidate(x, targets)
                if sol is not None:
                    return sol
        return program.solve(targets, injector=injector)

    @staticmethod
    def bound(sol, name: str) -> float:
        """The certified value of a solved program's free variable `name` (its optimum less the a-posteriori error
        bound)."""
        return sol.values[name] - sol.check.error_bound

    # -- status bookkeeping ------------------------------------------------------------------------
    def result(self, action, a_nom, certified, hval, margin, status, fallback, failure, extra) -> FilterResult:
        """The filter's result for `action` (clipped to the action box)."""
        action = self.owner.clip(np.asarray(action, float).reshape(-1))
        return self.owner.make_result(
            action,
            a_nom,
            hval,
            float(margin),
            status,
            certified=bool(certified),
            fallback=bool(fallback),
            solver_failure=bool(failure),
            extra=extra,
        )

    def nonfinite(self, m: int, a_nom, hval: float, extra: dict) -> FilterResult:
        """The model's step is not finite: the zero action, uncertified, a declared failure."""
        return self.result(np.zeros(m), a_nom, False, hval, float("nan"), "nonfinite_model", True, True, extra)

    def fault(self, a_c, m_c: float, sol, a_nom, hval: float, extra: dict) -> FilterResult:
        """The declared fallback after the solver fault of `sol`: the max-margin action `a_c`, uncertified."""
        extra["fault"] = sol.fault
        return self.result(a_c, a_nom, False, hval, m_c, f"fault:{sol.status}", True, True, extra)

    def seed_decision(self, check, a_c, m_c: float, a_nom, hval: float, extra: dict) -> FilterResult:
        """Apply the max-margin action `a_c` given its own step-1 `check` (certified, eps* - err, solution):
        status "seed" when certified, "infeasible" when not, the fallback after a fault."""
        ok_c, eps_c, sol_c = check
        if not sol_c.ok:
            return self.fault(a_c, m_c, sol_c, a_nom, hval, extra)
        extra["eps_seed"] = eps_c
        if not ok_c:
            return self.result(a_c, a_nom, False, hval, m_c, "infeasible", True, False, extra)
        return self.result(a_c, a_nom, True, hval, m_c, "seed", False, False, extra)
