"""The SOS filter's general path: k uncertainty directions and m actions (docs/method.md, vector uncertainty).

At the known state the learned model gives `s+ = c + B a + E w`, `w` in the box `[w_lo, w_hi]` (k,). With
`w = w_mid + w_rad * u`, `u in [-1, 1]^k`, for every barrier polynomial `h_i`

    q_i(a, u) = h_i(c + B a + E (w_mid + w_rad * u)) - (1 - gamma_i) h_i(s_t).

The worst margin `min_i min_u q_i(a, u)` of an action is computed exactly for barriers of degree 1
(`q0 - sum_j |g_j|`) and otherwise *sampled* (`sosrl.filters.sampled`: the box's centre, vertices and a
seeded sample: an upper bound). It only chooses which action to certify; certificates decide.

1. Certify the proposal clipped to the action box, `a_p`: maximise `eps` s.t.

       q_i(a_p, u) - eps = s0_i(u) + sum_j lambda_ij(u) (1 - u_j^2),   s0_i, lambda_ij SOS,   for all i

   (Putinar, one multiplier per coordinate of the box). `eps* - err >= 0` (`err` the a-posteriori error
   bound) certifies `a_p` for every `u` in the box; it is applied unchanged. For a barrier of degree 1 this
   is exact (the minimum of an affine function over the box is `q0 - sum_j |g_j|`, reached with
   `lambda_ij = |g_j| / 2`), and `s0_i` is taken separable, `sum_j [1, u_j] Q_ij [1, u_j]^T` (k Gram
   matrices of size 2 instead of one of size k + 1: the same optimum, a much smaller program). The solve is
   skipped when the worst margin of `a_p` is negative: `eps*` never exceeds it.
2. Seed: the action `a_c` of largest worst margin on a grid of the action box, refined around its best point.
3. Nearest certified action on the segment from `a_c` to `a_p`: with `a = a_c + v (a_p - a_c)`, `v in [0, 1]`,
   maximise `tau` s.t.

       v - tau = sigma0 + sigma1 (-q_i) + sum_j sigma2_j (1 - u_j^2) + sigma3 v (1 - v)   for all i,
       sigma SOS in (v, u).

   Every unsafe `(v, u)` of the box then has `v >= tau - err`, so `a_c + (tau - err - margin) (a_p - a_c)`
   (`margin` = `action_margin` over the segment's length) is certified and applied (status "nearest"), and
   `tau - err > 0` certifies `a_c` itself; otherwise `a_c` needs its own step-1 certificate (status
   "seed"). For barriers of degree 1 a constant `sigma1` makes this exact (LP duality over the box, `sigma0`
   separable as in step 1); otherwise `sigma1` has half-degree `multiplier_degree`. With one action the
   segment is the interval between `a_c` and `a_p`, so the applied action is the certified action nearest to
   `a_p` there; with several it is the nearest certified action on the segment, not necessarily in the box.
4. If no grid action has a non-negative worst margin, or `a_c` cannot be certified, `a_c` is applied
   uncertified (status "infeasible").

Barriers of degree 1 (planes), `closed_form` and `nearest="exact"` (the defaults): step 1's optimum is built in
closed form (`_closed_certificate`: `eps* = min_i (q0_i - sum_j |g_ij|)` with its separable Gram matrices and
multipliers) and checked a posteriori like a solver's (the solver runs when the check fails); with one action,
between steps 1 and 2 the exact certified interval `{a : min_i (alpha_i + beta_i a) >= proposal_margin}` gives
the proposal nearest to `a_p` (`action_margin` inside), applied only with its own step-1 certificate (status
"nearest", `extra["path"]` "exact"); otherwise steps 2-3 run, and their program is built when first needed.

Solver faults (exception, time limit, NaN, non-success status, failed a-posteriori check) apply the
declared fallback, the seed, with `certified=False, fallback=True, solver_failure=True`. Both programs are
`SosTemplate`s built once per structure (barrier degrees, k); only their data change per step, divided by
their largest coefficient (a certificate of `q / scale` is one of `q`; the certified margin is scaled
back). `q_i`'s coefficients are exact for barriers of degree 1 and otherwise come from its values at a fixed
unisolvent point set (least squares, exact for a polynomial of that degree up to rounding).
"""

from __future__ import annotations

import numpy as np

from sosrl.filters.sampled import sampled_margins, unit_box_samples
from sosrl.filters.sos_planes import SUBSET_MIN_PLANES, PlaneSubset
from sosrl.polynomial import monomial_exponents, monomial_values, plane_form
from sosrl.sos import SosTemplate

#: grid of the seed search for one action (first level over the box, second level around the best point)
SEED_GRID_1D = (41, 21)
#: grid points per action coordinate of the seed search for several actions (m = 2, 3; beyond: random)
SEED_GRID_ND = {2: 11, 3: 7}
#: random actions of the seed search beyond three actions
SEED_RANDOM = 1000
#: interior samples of the w box in the seed's sampled margin (plus centre and vertices)
SEED_INTERIOR = 64


class MultiInterp:
    """Coefficients (graded order, `monomial_exponents(n_vars, degree)`) of a polynomial of total degree <= degree
    in n_vars variables from its values at a fixed point set of the box (seeded, 3x oversampled least squares).

    `linear_rows` / `linear_vars`: the positions of the degree-1 monomials and their variables."""

    def __init__(self, n_vars: int, degree: int, box, seed: int = 0):
        self.exponents = monomial_exponents(n_vars, degree)
        box = np.asarray(box, float).reshape(n_vars, 2)
        rng = np.random.default_rng(seed)
        K = len(self.exponents)
        self.nodes = rng.uniform(box[:, 0], box[:, 1], size=(3 * K, n_vars))
        self.pinv = np.linalg.pinv(monomial_values(self.nodes, self.exponents))  # (K, N)
        self.linear_rows = np.flatnonzero(self.exponents.sum(axis=1) == 1)
        self.linear_vars = np.argmax(self.exponents[self.linear_rows], axis=1)
        rows = self.linear_rows  # the rows as a slice when they are consecutive (graded order: they are)
        self.linear_slice = (
            slice(int(rows[0]), int(rows[-1]) + 1)
            if len(rows) and np.array_equal(rows, np.arange(rows[0], rows[-1] + 1))
            else None
        )


def _scale(C: np.ndarray) -> float:
    """The largest |coefficient| (at least 1e-9): the data of a program are divided by it."""
    return max(float(np.max(np.abs(C))), 1e-9)


def strided_layout(index: np.ndarray, size: int) -> tuple[int, tuple[int, ...], tuple[int, ...]] | None:
    """`(start, shape, strides)` when the integer array `index` is an affine grid of distinct positions in an array
    of `size` (one positive stride per axis, in elements), else None; `strided_view` makes the view it describes.

    >>> strided_layout(np.array([[1, 3], [4, 6]]), 7)
    (1, (2, 2), (3, 2))
    >>> strided_layout(np.array([0, 1, 3]), 7), strided_layout(np.array([[0, 1], [1, 2]]), 7)
    (None, None)
    """
    index = np.asarray(index)
    if index.size == 0:
        return None
    strides = []
    for axis, n in enumerate(index.shape):
        step = 0
        if n > 1:
            d = np.diff(index, axis=axis)
            step = int(d.flat[0])
            if step <= 0 or not np.all(d == step):
                return None
        strides.append(step)
    reach = 0  # distinct positions: each stride passes every position the smaller strides reach
    for step, n in sorted((step, n) for step, n in zip(strides, index.shape) if n > 1):
        if step <= reach:
            return None
        reach += step * (n - 1)
    start = int(index.flat[0])
    if start < 0 or int(index.flat[-1]) >= size:
        return None
    return start, tuple(index.shape), tuple(strides)


def strided_view(x: np.ndarray, layout: tuple[int, tuple[int, ...], tuple[int, ...]]) -> np.ndarray:
    """The writable view of the 1-D array `x` at the positions `strided_layout` found: writing it writes those
    entries of `x` without a scatter.

    >>> x = np.zeros(7)
    >>> strided_view(x, strided_layout(np.array([[1, 3], [4, 6]]), 7))[...] = 1.0
    >>> x.tolist()
    [0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0]
    """
    start, shape, strides = layout
    return np.lib.stride_tricks.as_strided(x[start:], shape=shape, strides=[s * x.itemsize for s in strides])


def _box_exponent(n_vars: int, j: int, power: int) -> tuple[int, ...]:
    e = [0] * n_vars
    e[j] = power
    return tuple(e)


class VectorSosPath:
    """The general path of a `CbfSosFilter` (module docstring) over the filter's `SosCore`; holds its
    interpolation data."""

    def __init__(self, flt):
        self.f = flt
        self.core = flt.core
        self.k = int(flt.system.uncertainty_dim)
        self.m = int(flt.system.action_dim)
        self._u = unit_box_samples(self.k, SEED_INTERIOR, seed=0)
        self._interp: dict[tuple, MultiInterp] = {}

    # -- templates ---------------------------------------------------------------------------------
    def build(self) -> None:
        """(Re)build for the filter's current barrier: step-1 and step-3 templates (cached per structure)."""
        f, core = self.f, self.core
        self.degs = core.degs
        self.d = max(self.degs)
        self.affine = self.d == 1
        self.md = 0 if self.affine else f.multiplier_degree
        core.certify_program = self._template_certify()
        # degree 1, one action, nearest "exact": the exact interval proposes and the search is the fallback, so
        # its program (the larger one) is built when first needed
        self._near_lazy = bool(self.affine and self.m == 1 and f.nearest == "exact")
        core.nearest_program = self._template_nearest() if f.nearest and not self._near_lazy else None
        self._ic = self._interp_for(self.k, [(-1.0, 1.0)] * self.k)
        self._in = self._interp_for(self.k + 1, [(0.0, 1.0)] + [(-1.0, 1.0)] * self.k)
        self._sizes_c = [len(monomial_exponents(self.k, d)) for d in self.degs]
        self._sizes_n = [len(monomial_exponents(self.k + 1, d)) for d in self.degs]
        # degree 1: h_i(s) = h0_i + g_i . s, evaluated and composed exactly (no interpolation, no sampling)
        self._lin = plane_form(core.polys) if self.affine else None
        # degree 1: the step-1 certificate in closed form (`_closed_certificate`), checked like a solver's
        self._closed = None
        self._subset = None
        if self.affine and f.closed_form:
            self._closed, self._closed_layouts = self.closed_data(core.certify_program, len(self.degs))
            # the targets' linear columns in the order of the variables (every variable has one at degree 1)
            self._lin_cols = np.empty(self.k, int)
            self._lin_cols[self._ic.linear_vars] = self._ic.linear_rows
            if f.plane_subset and len(self.degs) >= SUBSET_MIN_PLANES:
                self._subset = PlaneSubset(self)
        # targets as one array (a row per barrier polynomial) when every polynomial has the same degree
        self._stacked = len(set(self.degs)) == 1

    def closed_data(self, program: SosTemplate, n_planes: int) -> tuple[tuple, list]:
        """The columns of the closed-form step-1 certificate in `program` (a template of `n_planes` planes):
        the Gram entries (00, 01, 11) and multipliers (each (P, k)), the column of eps, and their strided layouts."""
        cols = program.gram_columns
        gram = np.array(
            [[cols[(f"q{i}", f"s0_{j}")] for j in range(self.k)] for i in range(n_planes)], int
        )  # (P, k, 2, 2)
        lam = np.array([[cols[(f"q{i}", f"lam{j}")][0, 0] for j in range(self.k)] for i in range(n_planes)], int)
        closed = (gram[:, :, 0, 0], gram[:, :, 0, 1], gram[:, :, 1, 1], lam, program.free_columns["eps"])
        return closed, [strided_layout(index, program.n_cols) for index in closed[:4]]

    def nearest_template(self) -> SosTemplate | None:
        """Step 3's program (built now if it was left for first need), or None when step 2 is off."""
        core = self.core
        if core.nearest_program is None and self._near_lazy:
            try:
                core.nearest_program = self._template_nearest()
            except ValueError:  # too many planes for its per-solve matrix: the seed's own certificate decides
                self._near_lazy = False
        return core.nearest_program

    def _interp_for(self, n_vars, box) -> MultiInterp:
        key = (n_vars, self.d, tuple(map(tuple, box)))
        if key not in self._interp:
            self._interp[key] = MultiInterp(n_vars, self.d, box)
        return self._interp[key]

    def _template_certify(self, degs: tuple[int, ...] | None = None) -> SosTemplate:
        """Step 1's program for barrier polynomials of degrees `degs` (the barrier's when None)."""
        k, degs = self.k, self.degs if degs is None else degs

        def make() -> SosTemplate:
            T = SosTemplate([(-1.0, 1.0)] * k)
            T.add_free("eps")
            zero = tuple([0] * k)
            affine = max(degs) == 1
            for i, d in enumerate(degs):
                half = (d + 1) // 2
                sup = [tuple(int(v) for v in e) for e in monomial_exponents(k, d)]
                ident = T.add_identity(f"q{i}", sup)
                ident.add_free_term("eps", {zero: 1.0})
                if affine:  # q_i affine in u: separable, s0 = sum_j [1, u_j] Q_j [1, u_j]^T is exact
                    for j in range(k):
                        ident.add_sos_term(f"s0_{j}", 1, basis=[zero, _box_exponent(k, j, 1)])
                else:
                    ident.add_sos_term("s0", half)
                for j in range(k):
                    ident.add_sos_term(f"lam{j}", half - 1, {zero: 1.0, _box_exponent(k, j, 2): -1.0})
            T.maximize({"eps": 1.0})
            return T

        return self.core.template(("vcertify", degs, k, max(degs) == 1), make)

    def _template_nearest(self) -> SosTemplate:
        k, md = self.k, self.md

        def make() -> SosTemplate:
            nv = k + 1  # (v, u_1..u_k)
            T = SosTemplate([(0.0, 1.0)] + [(-1.0, 1.0)] * k)
            T.add_free("tau", upper=1.0)
            zero = tuple([0] * nv)
            for i, d in enumerate(self.degs):
                h0 = (2 * md + d + 1) // 2
                qsup = [tuple(int(v) for v in e) for e in monomial_exponents(nv, d)]
                ident = T.add_identity(f"a{i}", [_box_exponent(nv, 0, 1)])
                ident.add_free_term("tau", {zero: 1.0})
                if self.affine:  # separable in (v, u_1..u_k) with a constant sigma1: one 2 x 2 Gram per variable
                    for j in range(nv):
                        ident.add_sos_term(f"s0_{j}", 1, basis=[zero, _box_exponent(nv, j, 1)])
                else:
                    ident.add_sos_term("s0", h0)
                ident.add_sos_term("s1", md, support=qsup)
                for j in range(k):
                    ident.add_sos_term(f"s2_{j}", h0 - 1, {zero: 1.0, _box_exponent(nv, 1 + j, 2): -1.0})
                ident.add_sos_term("s3", h0 - 1, {_box_exponent(nv, 0, 1): 1.0, _box_exponent(nv, 0, 2): -1.0})
            T.maximize({"tau": 1.0})
            return T

        return self.core.template(("vnearest", self.degs, k, md), make)

    # -- polynomial data ---------------------------------------------------------------------------
    def _coefficients(self, interp: MultiInterp, s0: np.ndarray, M: np.ndarray, hnow: np.ndarray) -> np.ndarray:
        """Coefficients (P, K) of q_i(z) = h_i(s0 + M z) - (1 - gamma_i) h_i(s_t), z on the interpolation box."""
        if self._lin is not None:  # exact: q_i(z) = h_i(s0) + (g_i M) z - (1 - gamma_i) h_i(s_t)
            h0, G = self._lin
            C = np.zeros((len(h0), len(interp.exponents)))
            C[:, 0] = h0 + G @ s0
            C[:, interp.linear_rows if interp.linear_slice is None else interp.linear_slice] = np.take(
                G @ M, interp.linear_vars, axis=1
            )
        else:
            S = s0[None, :] + interp.nodes @ M.T
            C = self.core.eval_h(S) @ interp.pinv.T
        C[:, 0] -= (1.0 - self.core.rates) * hnow
        return C

    def _certify_data(self, step, a, hnow):
        """Step-1 targets, scaled by the largest coefficient (a certificate of q / scale is one of q), and the scale."""
        wm, wr = 0.5 * (step.lo + step.hi), 0.5 * (step.hi - step.lo)
        s0 = step.c + np.asarray(step.B, float) @ a + step.E @ wm
        C = self._coefficients(self._ic, s0, step.E * wr[None, :], hnow)
        scale = _scale(C)
        if self._stacked:
            return C / scale, scale
        return {f"q{i}": C[i, :n] / scale for i, n in enumerate(self._sizes_c)}, scale

    def _closed_certificate(self, targets, closed=None, layouts=None, n_cols: int | None = None) -> np.ndarray:
        """The optimal step-1 solution of a barrier of degree 1 (binding order; checked by the caller).

        `q_i(u) = q0_i + g_i . u`: `eps* = min_i (q0_i - sum_j |g_ij|)` (the minimum over the box), and with the
        slack `c_i = q0_i - eps* - sum_j |g_ij| >= 0`, `q_i - eps* = sum_j [1, u_j] Q_ij [1, u_j]^T + sum_j
        lam_ij (1 - u_j^2)` for `lam_ij = |g_ij| / 2`, `Q_ij = [[|g_ij| / 2 + c_i / k, g_ij / 2], [g_ij / 2,
        |g_ij| / 2]]` (determinant `c_i |g_ij| / (2k) >= 0`). `closed`, `layouts`, `n_cols`: another template's
        (`closed_data`; the barrier's when None).
        """
        assert self._closed is not None  # the closed form is chosen only where it was built
        if closed is None or layouts is None or n_cols is None:
            program = self.core.certify_program
            assert program is not None  # built with the closed form
            closed, layouts, n_cols = self._closed, self._closed_layouts, program.n_cols
        i00, i01, i11, lams, eps_col = closed
        T = targets if isinstance(targets, np.ndarray) else np.array([targets[f"q{i}"] for i in range(len(self.degs))])
        Q0 = T[:, 0]
        Gs = np.take(T, self._lin_cols, axis=1)  # (P, k): g_ij in the order of the variables
        absG = np.abs(Gs)
        total = absG.sum(axis=1)
        eps = float(np.min(Q0 - total))
        slack = np.maximum(Q0 - eps - total, 0.0) / self.k
        x = np.zeros(n_cols)
        x[eps_col] = eps
        half = 0.5 * absG
        for index, layout, values in zip((i00, i01, i11, lams), layouts, (half + slack[:, None], 0.5 * Gs, half, half)):
            if layout is None:
                x[index] = values
            else:
                strided_view(x, layout)[...] = values
        return x

    def _solve_step1(self, targets):
        """Step 1 for `targets`: in closed form for a barrier of degree 1 (`closed_form`; checked like a solver's
        solution), otherwise, or when that check fails, by the solver."""
        if self._subset is not None and self.f.injector.rate == 0.0 and isinstance(targets, np.ndarray):
            sol = self._subset.solve(targets)
            if sol is not None:
                return sol
        closed = None if self._closed is None else (lambda: self._closed_certificate(targets))
        return self.core.solve_step1(targets, self.f.injector, closed)

    def certify_point(self, step, a, hnow):
        """Step 1 at action a (m,): (certified, eps* - err, solution), eps in barrier units."""
        targets, scale = self._certify_data(step, a, hnow)
        sol = self._solve_step1(targets)
        if not sol.ok:
            return False, float("nan"), sol
        val = self.core.bound(sol, "eps")
        return val >= 0.0, val * scale, sol

    def margins(self, step, actions, hnow) -> np.ndarray:
        """Worst margins (N,) of actions (N, m): exact for barriers of degree 1, else sampled (an upper bound)."""
        if self._lin is None:
            return sampled_margins(self.core.eval_h, hnow, self.core.rates, step, actions, self._u)
        h0, G = self._lin
        A = np.atleast_2d(np.asarray(actions, float))
        wm, wr = 0.5 * (step.lo + step.hi), 0.5 * (step.hi - step.lo)
        mid = step.c[None, :] + A @ np.asarray(step.B, float).T + (step.E @ wm)[None, :]  # (N, n)
        robust = np.abs(G @ step.E) @ wr  # (P,)
        q = h0[None, :] + mid @ G.T - robust[None, :] - ((1.0 - self.core.rates) * hnow)[None, :]
        return q.min(axis=1)

    def seed(self, step, hnow) -> tuple[np.ndarray, float]:
        """The action of largest sampled worst margin on a two-level grid of the action box."""
        lo, hi = self.f.low, self.f.high
        mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        m = self.m
        if m == 1:
            X = np.linspace(-1.0, 1.0, SEED_GRID_1D[0])[:, None]
            n_fine = SEED_GRID_1D[1]
        elif m in SEED_GRID_ND:
            g = np.linspace(-1.0, 1.0, SEED_GRID_ND[m])
            X = np.stack(np.meshgrid(*[g] * m, indexing="ij"), -1).reshape(-1, m)
            n_fine = 5
        else:
            rng = np.random.default_rng(0)
            X = np.vstack([np.zeros((1, m)), rng.uniform(-1.0, 1.0, size=(SEED_RANDOM, m))])
            n_fine = 0
        mar = self.margins(step, mid + rad * X, hnow)
        j = int(np.argmax(mar))
        best_x, best_m = X[j], float(mar[j])
        if n_fine:
            dx = 2.0 / (SEED_GRID_1D[0] - 1) if m == 1 else 2.0 / (SEED_GRID_ND[m] - 1)
            g = np.linspace(-dx, dx, n_fine)
            local = np.stack(np.meshgrid(*[g] * m, indexing="ij"), -1).reshape(-1, m)
            X2 = np.clip(best_x[None, :] + local, -1.0, 1.0)
            mar2 = self.margins(step, mid + rad * X2, hnow)
            j2 = int(np.argmax(mar2))
            if mar2[j2] >= best_m:
                best_x, best_m = X2[j2], float(mar2[j2])
        return mid + rad * best_x, best_m

    # -- the filter --------------------------------------------------------------------------------
    def certify_action(self, state, a, step=None):
        """Step 1 only: (certified, eps* - err, solution) for action a at the state (tests, dense checks)."""
        state = np.asarray(state, float).reshape(-1)
        a = np.asarray(a, float).reshape(-1)
        step = step or self.f.model.step_model(state, a)
        return self.certify_point(step, a, self.core.h_now(state))

    def certify(self, state, a_nom):
        """The filter's decision at the wrapped state (module docstring, steps 1-4)."""
        f, core = self.f, self.core
        a_prop = np.clip(np.asarray(a_nom, float).reshape(-1), f.low, f.high)
        hnow = core.h_now(state)
        hval = float(np.min(hnow))
        step = f.step_at(state, a_nom)
        lo, hi = step.lo, step.hi
        extra = {"w_lo": lo.tolist(), "w_hi": hi.tolist()}
        if not (
            np.all(np.isfinite(step.c))
            and np.all(np.isfinite(step.B))
            and np.all(np.isfinite(lo))
            and np.all(np.isfinite(hi))
            and np.all(lo <= hi)
        ):
            return core.nonfinite(self.m, a_nom, hval, extra)
        # 1. certify the (clipped) proposal; skipped when its worst margin (exact, or a sampled upper bound) is
        #    negative: eps* never exceeds the worst margin, so no certificate can exist
        m_prop = float(self.margins(step, a_prop[None, :], hnow)[0])
        extra["proposal_margin"] = m_prop
        if m_prop >= 0.0:
            ok, eps, sol = self.certify_point(step, a_prop, hnow)
            if not sol.ok:
                a_c, m_c = self.seed(step, hnow)
                extra.update(a_c=a_c.tolist(), seed_margin=m_c)
                return core.fault(a_c, m_c, sol, a_nom, hval, extra)
            extra["eps"] = eps
            if ok:
                return core.result(a_prop, a_nom, True, hval, eps, "certified", False, False, extra)
        # 2a. degree 1, one action, nearest "exact": the exact certified interval of the action gives the proposal,
        #     which is applied only with its own step-1 certificate (the search below otherwise)
        if self._lin is not None and self.m == 1 and f.nearest == "exact":
            a_x = self._exact_proposal(step, a_prop, hnow)
            if a_x is not None:
                ok_x, eps_x, sol_x = self.certify_point(step, a_x, hnow)
                if sol_x.ok and ok_x:
                    extra.update(a_proposal=a_x.tolist(), eps_proposal=eps_x, path="exact")
                    return core.result(a_x, a_nom, True, hval, eps_x, "nearest", False, False, extra)
                extra["exact_rejected"] = "certificate" if sol_x.ok else f"fault:{sol_x.status}"
            else:
                extra["exact_rejected"] = "empty"
        # 2. seed: the max-margin action
        a_c, m_c = self.seed(step, hnow)
        extra.update(a_c=a_c.tolist(), seed_margin=m_c)
        if m_c < 0.0:
            return core.result(a_c, a_nom, False, hval, m_c, "infeasible", True, False, extra)
        # 3. nearest certified action on the segment from a_c to a_prop; tau - err > 0 also certifies a_c
        d = a_prop - a_c
        length = float(np.max(np.abs(d)))
        if self.nearest_template() is None or length <= f.action_margin:
            return core.seed_decision(self.certify_point(step, a_c, hnow), a_c, m_c, a_nom, hval, extra)
        wm, wr = 0.5 * (lo + hi), 0.5 * (hi - lo)
        s0 = step.c + np.asarray(step.B, float) @ a_c + step.E @ wm
        M = np.hstack([(np.asarray(step.B, float) @ d)[:, None], step.E * wr[None, :]])
        C = self._coefficients(self._in, s0, M, hnow)
        scale = _scale(C)  # sigma1 absorbs the scale: the same certificate, better conditioned
        mult = {(f"a{i}", "s1"): -C[i, :n] / scale for i, n in enumerate(self._sizes_n)}
        sol_n = core.nearest_program.solve({f"a{i}": [1.0] for i in range(len(self.degs))}, mult, injector=f.injector)
        if not sol_n.ok:
            return core.fault(a_c, m_c, sol_n, a_nom, hval, extra)
        tau = core.bound(sol_n, "tau")
        extra["tau"] = tau
        if tau <= 0.0:
            return core.seed_decision(self.certify_point(step, a_c, hnow), a_c, m_c, a_nom, hval, extra)
        v = min(1.0, tau - f.action_margin / length)
        if v <= 0.0:  # a_c itself is certified by tau > 0
            return core.result(a_c, a_nom, True, hval, m_c, "seed", False, False, extra)
        a = a_c + v * d
        margin = float(self.margins(step, a[None, :], hnow)[0])
        return core.result(a, a_nom, True, hval, margin, "nearest", False, False, extra)

    def _exact_proposal(self, step, a_prop, hnow) -> np.ndarray | None:
        """Degree 1, one action: the point of the exact certified interval `{a : min_i (alpha_i + beta_i a) >=
        proposal_margin}` nearest to `a_prop`, kept `action_margin` inside it (its midpoint when narrower), or None
        when the interval is empty. Only a proposal: `certify` applies it with its own certificate."""
        f, core = self.f, self.core
        assert self._lin is not None  # the exact proposal is chosen only for a barrier of degree 1
        h0, G = self._lin
        wm, wr = 0.5 * (step.lo + step.hi), 0.5 * (step.hi - step.lo)
        alpha = (
            h0 + G @ (step.c + step.E @ wm) - np.abs(G @ step.E) @ wr - (1.0 - core.rates) * hnow - f.proposal_margin
        )
        beta = G @ np.asarray(step.B, float)[:, 0]
        lo, hi = float(f.low[0]), float(f.high[0])
        up, dn = beta > 0, beta < 0
        if np.any(~up & ~dn & (alpha < 0)):
            return None
        L = max([lo] + list(-alpha[up] / beta[up]))
        U = min([hi] + list(-alpha[dn] / beta[dn]))
        if L > U:
            return None
        inset = min(f.action_margin, 0.5 * (U - L))
        return np.array([min(max(float(a_prop[0]), L + inset), U - inset)])
