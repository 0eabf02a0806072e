"""Known-answer tests of the SOS layer (textbook SOS polynomials, Motzkin, interval nonnegativity)."""

import numpy as np
import pytest

from sosrl.sos import FAULT_KINDS, FaultInjector, SosTemplate, make_solver
from sosrl.sos.program import SosProgram

#: agreement of an SDP optimum with its closed form (interior-point accuracy ~1e-8)
OPT_TOL = 1e-5
SOLVERS = ["clarabel", "csdp", "scs"]


def _grid_min(coefs, lo, hi, n=200001):
    u = np.linspace(lo, hi, n)
    return float(np.polyval(np.asarray(coefs)[::-1], u).min())


@pytest.mark.parametrize("solver", ["clarabel", "csdp"])
def test_textbook_sos_polynomial(solver):
    # Parrilo (2003), Example 3.5: 2x^4 + 2x^3 y - x^2 y^2 + 5y^4 is SOS
    sp = SosProgram()
    x = sp.new_indeterminates(2, "x")
    sp.add_sos_constraint(2 * x[0] ** 4 + 2 * x[0] ** 3 * x[1] - x[0] ** 2 * x[1] ** 2 + 5 * x[1] ** 4)
    sol = sp.solve(solver)
    assert sol.certified, sol.status


def test_six_hump_camel_lower_bound_is_tight():
    # Parrilo & Sturmfels (2003): the SOS bound of the six-hump camel function is its minimum -1.031628453
    sp = SosProgram()
    x, y = sp.new_indeterminates(2, "x")
    g = sp.new_scalar("g")
    f = 4 * x**2 - 2.1 * x**4 + x**6 / 3 + x * y - 4 * y**2 + 4 * y**4
    sp.add_sos_constraint(f - g)
    sp.maximize(g)
    sol = sp.solve("clarabel", box=[[-2.0, 2.0], [-1.5, 1.5]])
    assert sol.certified, sol.status
    assert sol.objective == pytest.approx(-1.0316284535, abs=1e-4)


def test_univariate_global_minimum_is_exact():
    # x^4 - 3x^2 + x + 1 - gamma SOS; univariate: SOS = nonnegative, so max gamma = global minimum
    coefs = [1.0, 1.0, -3.0, 0.0, 1.0]
    sp = SosProgram()
    x = sp.new_indeterminates(1, "x")
    g = sp.new_scalar("g")
    p = sum(c * x[0] ** k for k, c in enumerate(coefs))
    sp.add_sos_constraint(p - g)
    sp.maximize(g)
    sol = sp.solve("clarabel", box=[[-3.0, 3.0]])
    assert sol.certified, sol.status
    assert sol.objective == pytest.approx(_grid_min(coefs, -3, 3), abs=OPT_TOL)


@pytest.mark.parametrize("solver", SOLVERS)
def test_motzkin_is_not_sos(solver):
    # Motzkin: nonnegative but not SOS, and M - gamma is not SOS for any gamma (Reznick)
    sp = SosProgram()
    x = sp.new_indeterminates(2, "x")
    g = sp.new_scalar("g")
    m = x[0] ** 4 * x[1] ** 2 + x[0] ** 2 * x[1] ** 4 - 3 * x[0] ** 2 * x[1] ** 2 + 1
    sp.add_sos_constraint(m - g)
    sp.maximize(g)
    sol = sp.solve(solver)
    assert not sol.certified, f"spurious SOS certificate of the Motzkin polynomial: {sol.status}"


def test_motzkin_times_sum_of_squares_is_sos():
    # (x^2 + y^2 + 1) M is SOS (a classical certificate of M's nonnegativity)
    sp = SosProgram()
    x = sp.new_indeterminates(2, "x")
    m = x[0] ** 4 * x[1] ** 2 + x[0] ** 2 * x[1] ** 4 - 3 * x[0] ** 2 * x[1] ** 2 + 1
    sp.add_sos_constraint((x[0] ** 2 + x[1] ** 2 + 1) * m)
    sol = sp.solve("clarabel")
    assert sol.certified, sol.status


@pytest.mark.parametrize("solver", SOLVERS)
def test_nonnegative_on_interval_putinar(solver):
    # p = 1 - 2u^2 + 0.5 u (negative near u = +-1) shifted: max eps with p - eps >= 0 on [-1, 1]
    coefs = [1.0, 0.5, -2.0]
    sp = SosProgram()
    u = sp.new_indeterminates(1, "u")
    eps = sp.new_scalar("eps")
    p = sum(c * u[0] ** k for k, c in enumerate(coefs))
    sp.add_nonnegative_on_box(p - eps, u, -1.0, 1.0, multiplier_degree=0)
    sp.maximize(eps)
    sol = sp.solve(solver)
    assert sol.certified, sol.status
    tol = 1e-3 if solver == "scs" else OPT_TOL  # SCS is first-order: lower accuracy
    assert sol.objective == pytest.approx(_grid_min(coefs, -1, 1), abs=tol)


def _interval_template(degree, solver="clarabel"):
    T = SosTemplate([(-1.0, 1.0)])
    T.add_free("eps")
    ident = T.add_identity("q", [(k,) for k in range(degree + 1)])
    k = (degree + 1) // 2
    ident.add_free_term("eps", {(0,): 1.0}).add_sos_term("s0", k).add_sos_term("lam", k - 1, {(0,): 1.0, (2,): -1.0})
    T.maximize({"eps": 1.0})
    T.build(solver)
    return T


@pytest.mark.parametrize("degree", [2, 3, 4, 6])
def test_template_interval_minimum_known_answer(degree):
    # Lukacs: max eps s.t. p - eps = s0 + lam (1 - u^2) equals min_{[-1,1]} p exactly; data updated per solve
    T = _interval_template(degree)
    rng = np.random.default_rng(degree)
    for _ in range(20):
        c = rng.normal(size=degree + 1)
        sol = T.solve({"q": c})
        assert sol.ok, sol.status
        assert sol.values["eps"] == pytest.approx(_grid_min(c, -1, 1), abs=OPT_TOL)
        assert sol.check.error_bound < 1e-6


def test_template_parametric_multiplier():
    # v - tau = s0 + s1 g(v) + s2 v (1 - v), g = v - t* >= 0 the unsafe part of [0, 1]: tau* = t*
    T = _parametric_template()
    for t_star in (0.3, 0.7):
        sol = T.solve({"a": [1.0]}, {("a", "s1"): [-t_star, 1.0]})
        assert sol.ok, sol.status
        assert sol.values["tau"] == pytest.approx(t_star, abs=OPT_TOL)


def test_solver_choice_validated():
    with pytest.raises(ValueError, match="unknown SOS solver"):
        make_solver("gurobi-typo")
    with pytest.raises(ValueError, match="fault_rate"):
        FaultInjector(rate=2.0)
    with pytest.raises(ValueError, match="fault_kinds"):
        FaultInjector(rate=0.5, kinds=("explode",))


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_injected_fault_is_reported_not_raised(kind):
    T = _interval_template(2)
    inj = FaultInjector(rate=1.0, kinds=(kind,), seed=0)
    sol = T.solve({"q": [1.0, 0.0, -0.5]}, injector=inj)
    assert not sol.ok
    assert sol.fault == kind
    # the next solve without faults succeeds again (the template is not damaged)
    assert T.solve({"q": [1.0, 0.0, -0.5]}).ok


def test_program_fault_check_fails_certificate():
    sp = SosProgram()
    x = sp.new_indeterminates(1, "x")
    sp.add_sos_constraint(x[0] ** 2 + 1)
    assert sp.solve("clarabel").certified
    assert not sp.solve("clarabel", injector=FaultInjector(1.0, ("check",))).certified


class _RaisingSolver:
    """A solver that raises (CSDP does on trivially infeasible data)."""

    def available(self):
        return True

    def Solve(self, prog, guess=None, options=None):
        raise RuntimeError("trivially infeasible constraint")


def _box_lp():
    from pydrake.solvers import MathematicalProgram

    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(1)[0]
    prog.AddBoundingBoxConstraint(1.0, 2.0, x)
    prog.AddLinearCost(x)
    return prog, x


def test_fallback_skips_a_raising_solver(monkeypatch):
    """A solver that raises is skipped, not fatal: the next one of the fallback order answers."""
    from sosrl.sos import solvers

    monkeypatch.setitem(solvers.SOLVERS, "clarabel", _RaisingSolver)
    prog, x = _box_lp()
    res, name = solvers.solve_with_fallback(prog, "clarabel")
    assert name in ("csdp", "scs") and res.is_success()
    assert abs(res.GetSolution(x) - 1.0) < 1e-4


def test_time_limited_fallback_skips_a_solver_without_a_time_limit(monkeypatch):
    """With `fallback_time_s` the fallbacks run time-limited and CSDP (no time limit) is never started."""
    from sosrl.sos import solvers

    tried = []
    real = dict(solvers.SOLVERS)
    monkeypatch.setitem(solvers.SOLVERS, "clarabel", _RaisingSolver)
    for name in ("csdp", "scs"):

        def make(name=name):
            tried.append(name)
            return real[name]()

        monkeypatch.setitem(solvers.SOLVERS, name, make)
    prog, x = _box_lp()
    res, name = solvers.solve_with_fallback(prog, "clarabel", fallback_time_s=5.0)
    assert name == "scs" and res.is_success() and tried == ["scs"]
    assert abs(res.GetSolution(x) - 1.0) < 1e-6  # under the fallback's own (tight) SCS accuracy
    tried.clear()
    res, name = solvers.solve_with_fallback(prog, "clarabel")
    assert tried[0] == "csdp" and name == "csdp"  # without a limit the order is unchanged
    with pytest.raises(ValueError, match="fallback_time_s must be a positive"):
        solvers.solve_with_fallback(prog, "clarabel", fallback_time_s=0.0)


def test_fallback_stops_at_a_proved_infeasibility(monkeypatch):
    from pydrake.solvers import MathematicalProgram

    from sosrl.sos import solvers

    tried = []
    real = dict(solvers.SOLVERS)
    for name in ("csdp", "scs"):

        def make(name=name):
            tried.append(name)
            return real[name]()

        monkeypatch.setitem(solvers.SOLVERS, name, make)
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(1)[0]
    prog.AddLinearConstraint(x >= 1.0)
    prog.AddLinearConstraint(x <= 0.0)
    res, name = solvers.solve_with_fallback(prog, "clarabel")
    assert name == "clarabel" and not res.is_success()
    assert res.get_solution_result() in solvers.PROVED_STATUSES
    assert tried == []  # a proved infeasibility is an answer: no other solver is tried


def test_box_margin_and_clip_psd_known_answers():
    from sosrl.sos import box_margin, clip_psd

    # p = 0.5 + 0.1 x - 0.2 x y on |x| <= 2, |y| <= 3: min >= 0.5 - 0.2 - 1.2
    margin, const, resid = box_margin(
        np.array([[0, 0], [1, 0], [1, 1]]), np.array([0.5, 0.1, -0.2]), np.array([2.0, 3.0])
    )
    assert const == 0.5 and resid == pytest.approx(0.2 + 1.2) and margin == pytest.approx(0.5 - 1.4)
    Q = np.array([[2.0, 0.0], [0.0, -1.0]])
    np.testing.assert_allclose(clip_psd(Q), [[2.0, 0.0], [0.0, 0.0]], atol=1e-15)
    assert np.linalg.eigvalsh(clip_psd(np.array([[1.0, 3.0], [3.0, 1.0]])))[0] >= -1e-12


def _two_interval_template():
    """Two identities `q_i - eps = s0_i + lam_i (1 - u^2)` of degree 2 (2 x 2 and 1 x 1 Gram matrices)."""
    T = SosTemplate([(-1.0, 1.0)])
    T.add_free("eps")
    for name in ("q0", "q1"):
        T.add_identity(name, [(0,), (1,), (2,)]).add_free_term("eps", {(0,): 1.0}).add_sos_term("s0", 1).add_sos_term(
            "lam", 0, {(0,): 1.0, (2,): -1.0}
        )
    T.maximize({"eps": 1.0})
    T.build("clarabel")
    return T


def test_candidate_check_bounds_the_error_of_a_non_psd_gram_exactly():
    # q0 = 1 + u^2, q1 = 2 and eps = 0.5: q0 - eps = [1, u] diag(0.5, 1) [1, u]^T exactly; for q1 the candidate
    # diag(1.5, -1) (lam = 0) leaves the residual -u^2 (bound 1 on the box) and the eigenvalue -1, so the error
    # bound is 1 + |-1| * max ||[1, u]||^2 (= 2) * max |g| (= 1) = 3, and the check fails on both counts
    T = _two_interval_template()
    cols = T.gram_columns
    targets = np.array([[1.0, 0.0, 1.0], [2.0, 0.0, 0.0]])
    x = np.zeros(T.n_cols)
    x[T.free_columns["eps"]] = 0.5
    q = cols[("q0", "s0")]
    x[q[0, 0]], x[q[1, 1]] = 0.5, 1.0  # q0 - 0.5 = 0.5 + u^2: exact, PSD
    q = cols[("q1", "s0")]
    x[q[0, 0]], x[q[0, 1]], x[q[1, 1]] = 1.5, 0.0, -1.0
    assert T.check_candidate(x, targets) is None
    A, b = T.data(targets)
    _, grams, check = T.check_solution(x, A, b)
    assert check.identity_residual == pytest.approx(1.0, abs=1e-12)
    assert check.min_gram_eigenvalue == pytest.approx(-1.0, abs=1e-12)
    assert check.error_bound == pytest.approx(1.0 + 1.0 * 2.0 * 1.0, abs=1e-12)
    assert np.array_equal(grams[("q1", "s0")], np.array([[1.5, 0.0], [0.0, -1.0]]))
    assert "Gram eigenvalue" in check.reason and "identity residual" in check.reason


def test_targets_as_one_array_solve_like_the_dict():
    T = _two_interval_template()
    rng = np.random.default_rng(3)
    for _ in range(5):
        C = rng.normal(size=(2, 3))
        a = T.solve(C)
        d = T.solve({"q0": C[0], "q1": C[1]})
        assert a.ok and d.ok
        assert a.values["eps"] == d.values["eps"]
        assert a.values["eps"] == pytest.approx(min(_grid_min(c, -1, 1) for c in C), abs=OPT_TOL)
    with pytest.raises(ValueError, match=r"targets array of shape \(3, 3\)"):
        T.solve(np.zeros((3, 3)))


def test_vectorized_check_equals_the_per_matrix_check():
    # a template with Gram matrices of sizes 1, 2, 3 and 6 and a per-solve multiplier; random (non-solution)
    # vectors x: the template's check gives the same numbers as `check_certificate` matrix by matrix
    from sosrl.sos.certificate import check_certificate

    T = SosTemplate([(-1.0, 1.0), (0.0, 1.0)])
    T.add_free("eps")
    ident = T.add_identity("q", [(i, j) for i in range(5) for j in range(5) if i + j <= 4])
    ident.add_free_term("eps", {(0, 0): 1.0}).add_sos_term("s0", 2)
    ident.add_sos_term("lam", 1, {(0, 0): 1.0, (2, 0): -1.0}).add_sos_term("mu", 0, {(0, 1): 1.0, (0, 2): -1.0})
    ident.add_sos_term("g", 0, support=[(0, 0), (1, 0)]).add_sos_term("t", 1, basis=[(0, 0), (0, 1)])
    T.build("clarabel")
    sizes = sorted(len(idx) for idx in T.gram_columns.values())
    assert sizes == [1, 1, 2, 3, 6]
    rng = np.random.default_rng(7)
    targets = {"q": rng.normal(size=15)}
    mult = {("q", "g"): [0.5, -2.0]}
    A, b = T.data(targets, mult)
    for _ in range(20):
        x = rng.normal(size=T.n_cols)
        _, grams, check = T.check_solution(x, A, b, mult)
        keys = list(T.gram_columns)
        mbounds = [T._mult_bound_fixed.get(k, 2.5) for k in keys]  # |0.5 - 2 z1| <= 2.5 on the box
        ref = check_certificate(A @ x - b, T._row_bounds, [grams[k] for k in keys], T._basis_bounds_list, mbounds)
        assert check == ref


def _parametric_template():
    T = SosTemplate([(0.0, 1.0)])
    T.add_free("tau", upper=1.0)
    ident = T.add_identity("a", [(1,)])
    ident.add_free_term("tau", {(0,): 1.0}).add_sos_term("s0", 1)
    ident.add_sos_term("s1", 0, support=[(0,), (1,)]).add_sos_term("s2", 0, {(1,): 1.0, (2,): -1.0})
    T.maximize({"tau": 1.0})
    T.build("clarabel")
    return T


def test_a_program_whose_matrix_changes_per_solve_is_refused_by_name_when_too_large(monkeypatch):
    import sosrl.sos.template as template

    monkeypatch.setattr(template, "MAX_DENSE_BYTES", 64)  # this template's matrix takes more
    with pytest.raises(ValueError, match=r"1 identities need a dense constraint matrix of \d+ x \d+"):
        _parametric_template()


def test_a_large_fixed_program_is_built_sparse_with_the_same_solutions_and_checks(monkeypatch):
    import scipy.sparse

    import sosrl.sos.template as template

    dense = _two_interval_template()
    monkeypatch.setattr(template, "SPARSE_BUILD_BYTES", 64)
    sparse = _two_interval_template()
    assert scipy.sparse.issparse(sparse._A0) and not scipy.sparse.issparse(dense._A0)
    assert np.array_equal(sparse._A0.toarray(), dense._A0)
    assert dense.prog is None and sparse.prog is None  # the Drake program waits for the first solve
    rng = np.random.default_rng(3)
    for _ in range(5):
        C = rng.normal(size=(2, 3))
        a, b = dense.solve(C), sparse.solve(C)
        assert a.ok and b.ok, (a.status, b.status)
        assert b.values["eps"] == pytest.approx(a.values["eps"], abs=OPT_TOL)
        assert b.values["eps"] == pytest.approx(min(_grid_min(c, -1, 1) for c in C), abs=OPT_TOL)
        x = rng.normal(size=dense.n_cols)
        A, bb = dense.data(C)
        As, bs = sparse.data(C)
        cs, cd = sparse.check_solution(x, As, bs)[2], dense.check_solution(x, A, bb)[2]
        assert cs.passed == cd.passed and cs.min_gram_eigenvalue == cd.min_gram_eigenvalue
        assert cs.error_bound == pytest.approx(cd.error_bound, rel=1e-12)  # the residual summed in another order
