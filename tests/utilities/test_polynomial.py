"""Known answers of the polynomial type (sosrl.polynomial): arithmetic, composition, evaluation, Drake round trip,
and the layout rules (term order, zeros, accumulation order) its callers rely on."""

import numpy as np
import pydrake.symbolic as sym
import pytest

from sosrl.polynomial import Polynomial, monomial_exponents, quadratic_form

#: composition against evaluation at the composed points: a few rounding steps of O(1) coefficients and points
COMPOSE_RTOL = 1e-12
#: the two evaluation paths (monomial matrix, coordinate powers) sum in different orders
EVAL_RTOL = 1e-13

X = Polynomial.monomial((1, 0), 1.0, ("x", "y"))
Y = Polynomial.monomial((0, 1), 1.0, ("x", "y"))


def _random(rng, n: int, degree: int, k: int) -> Polynomial:
    E = monomial_exponents(n, degree)
    idx = np.sort(rng.choice(len(E), size=min(k, len(E)), replace=False))
    return Polynomial(E[idx], rng.normal(size=len(idx)))


def test_square_of_a_sum_has_the_binomial_terms():
    p = (X + Y) ** 2
    assert p.terms() == {(2, 0): 1.0, (1, 1): 2.0, (0, 2): 1.0}
    assert p.variables == ("x", "y") and p.degree == 2
    # graded order: degree, then lexicographic
    assert p.exponents.tolist() == [[0, 2], [1, 1], [2, 0]]
    q = (X - 2.0 * Y + 1.0) * (X + Y)
    assert q.terms() == {(0, 1): 1.0, (1, 0): 1.0, (0, 2): -2.0, (1, 1): -1.0, (2, 0): 1.0}


def test_sums_keep_the_order_of_first_appearance_and_their_zeros():
    p = Polynomial.from_terms({(0, 1): 2.0, (1, 0): 1.0}, ("x", "y"))
    q = Polynomial.from_terms({(1, 0): -1.0, (2, 0): 3.0}, ("x", "y"))
    s = p + q
    assert s.exponents.tolist() == [[0, 1], [1, 0], [2, 0]]
    assert s.coefficients.tolist() == [2.0, 0.0, 3.0]
    d = s.drop_zeros()
    assert d.exponents.tolist() == [[0, 1], [2, 0]]
    assert (p - p).drop_zeros().terms() == {(0, 0): 0.0}  # nothing left: the zero constant
    assert (p - 1.5).terms() == {(0, 1): 2.0, (1, 0): 1.0, (0, 0): -1.5}  # a constant term appended
    assert (1.5 - p).terms() == {(0, 1): -2.0, (1, 0): -1.0, (0, 0): 1.5}
    assert (p / 4.0).terms() == {(0, 1): 0.5, (1, 0): 0.25}


def test_products_accumulate_in_a_fixed_order():
    """`p * q` sums the products per exponent over p's terms (outer) and q's (inner), from 0.0: the same float
    as that loop written out, for every exponent."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        p, q = _random(rng, 3, 3, 7), _random(rng, 3, 2, 5)
        ref: dict = {}
        for e1, v1 in zip(p.exponents.tolist(), p.coefficients.tolist()):
            for e2, v2 in zip(q.exponents.tolist(), q.coefficients.tolist()):
                key = tuple(a + b for a, b in zip(e1, e2))
                ref[key] = ref.get(key, 0.0) + v1 * v2
        assert (p * q).terms() == ref  # exact
        keys = [tuple(e) for e in (p * q).exponents.tolist()]
        assert keys == sorted(ref, key=lambda k: (sum(k), k))


def test_composition_agrees_with_evaluation_at_the_composed_points(rng):
    for _ in range(10):
        p = _random(rng, 3, 4, 12)
        ys = [_random(rng, 2, 2, 4) for _ in range(3)]
        q = p.compose(ys)
        Z = rng.uniform(-1.5, 1.5, (200, 2))
        inner = np.stack([y(Z) for y in ys], axis=1)
        np.testing.assert_allclose(q(Z), p(inner), rtol=COMPOSE_RTOL, atol=COMPOSE_RTOL * np.abs(p(inner)).max())
    p = _random(rng, 3, 3, 10)
    A, b = rng.normal(size=(3, 2)), rng.normal(size=3)
    q = p.compose_affine(A, b, ("a", "w"))
    Z = rng.uniform(-1.0, 1.0, (200, 2))
    want = p(Z @ A.T + b)
    assert q.variables == ("a", "w") and q.degree <= p.degree
    np.testing.assert_allclose(q(Z), want, rtol=COMPOSE_RTOL, atol=COMPOSE_RTOL * np.abs(want).max())


def test_composition_needs_a_value_for_every_variable_used():
    p = X * Y + 1.0
    assert (X + 1.0).compose([p, None]).terms() == {(1, 1): 1.0, (0, 0): 2.0}
    with pytest.raises(ValueError, match=r"no value for variable\(s\) \[1\]"):
        p.compose([X, None])
    with pytest.raises(ValueError, match="2 values for a polynomial in 3 variables"):
        Polynomial.monomial((1, 1, 1)).compose([X, Y])


def test_the_two_evaluations_agree_and_scaling_inverts(rng):
    p = _random(rng, 3, 5, 20)
    Z = rng.uniform(-2.0, 2.0, (500, 3))
    np.testing.assert_allclose(p.evaluate(Z), p(Z), rtol=EVAL_RTOL, atol=EVAL_RTOL * np.abs(p(Z)).max())
    s = np.array([1.0, 10.0, 0.5])
    np.testing.assert_allclose(p.scaled(s)(Z / s), p(Z), rtol=EVAL_RTOL, atol=EVAL_RTOL * np.abs(p(Z)).max())
    np.testing.assert_allclose(p.unscaled(s)(Z * s), p(Z), rtol=EVAL_RTOL, atol=EVAL_RTOL * np.abs(p(Z)).max())


def test_drake_round_trip_is_exact(rng):
    x = [sym.Variable("x0"), sym.Variable("x1"), sym.Variable("x2")]
    for _ in range(10):
        p = _random(rng, 3, 4, 15)
        back = Polynomial.from_drake(p.to_drake(x), x)
        assert back.terms() == {k: v for k, v in p.terms().items() if v != 0.0}
    # to_expression expands to the same polynomial
    p = _random(rng, 3, 3, 8)
    assert p.to_drake(x).EqualTo(sym.Polynomial(p.to_expression(x), sym.Variables(x)))
    with pytest.raises(ValueError, match="2 indeterminates for 3 variables"):
        p.to_drake(x[:2])


def test_gram_form_and_quadratic_form_known_answers():
    # [1, x, y] Q [1, x, y]^T with Q = [[1, .5, 0], [.5, 2, -1], [0, -1, 3]]
    Q = np.array([[1.0, 0.5, 0.0], [0.5, 2.0, -1.0], [0.0, -1.0, 3.0]])
    g = Polynomial.from_gram(Q, np.array([[0, 0], [1, 0], [0, 1]]))
    assert g.terms() == {(0, 0): 1.0, (1, 0): 1.0, (2, 0): 2.0, (1, 1): -2.0, (0, 2): 3.0}
    q = quadratic_form(np.array([[2.0, 0.5], [0.5, 0.0]]), ("x", "y"), 3.0)  # 3 - 2x^2 - xy
    assert q.terms() == {(0, 0): 3.0, (2, 0): -2.0, (1, 1): -1.0}
    with pytest.raises(ValueError, match="P must be a symmetric square matrix"):
        quadratic_form(np.array([[1.0, 2.0], [0.0, 1.0]]), ("x", "y"))


def test_parts_and_splits():
    p = Polynomial.from_terms({(0, 0): 1.0, (1, 0): 2.0, (0, 1): -3.0, (1, 1): 0.5, (2, 0): 4.0, (3, 0): 1.0}, 2)
    p0, g = p.affine_part()
    assert p0 == 1.0 and g.tolist() == [2.0, -3.0]
    np.testing.assert_array_equal(p.quadratic_part(), [[4.0, 0.25], [0.25, 0.0]])
    low, high = p.split_degree(1)
    assert low.terms() == {(0, 0): 1.0, (1, 0): 2.0, (0, 1): -3.0}
    assert high.terms() == {(1, 1): 0.5, (2, 0): 4.0, (3, 0): 1.0}
    assert p.box_bound(np.array([2.0, 1.0])) == 1.0 + 4.0 + 3.0 + 1.0 + 16.0 + 8.0
    assert p.sorted().exponents.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1], [2, 0], [3, 0]]


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match="polynomials in 2 and 3 variables cannot be combined"):
        X + Polynomial.monomial((1, 0, 0))
    with pytest.raises(ValueError, match=r"variables \('x', 'y'\) and \('a', 'b'\)"):
        X * Polynomial.monomial((1, 0), 1.0, ("a", "b"))
    with pytest.raises(ValueError, match="integer exponent >= 0"):
        X**-1
    with pytest.raises(ValueError, match="coefficients must be finite"):
        Polynomial(np.zeros((1, 2), int), np.array([np.nan]))
