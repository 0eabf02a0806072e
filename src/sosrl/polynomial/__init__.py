"""Sparse multivariate polynomials: the one polynomial type of the package (`Polynomial`, with exact arithmetic,
composition, batched evaluation, Drake conversion and the barrier file's JSON form) and polynomials of common
shapes built with it (quadratic forms, half-planes, coordinate bounds of constraints)."""

from sosrl.polynomial.forms import (
    coordinate_bounds,
    coordinate_wall,
    halfplanes,
    plane_form,
    proportional,
    quadratic_form,
)
from sosrl.polynomial.sparse import Polynomial, evaluate_terms, gram_terms, monomial_exponents, monomial_values

__all__ = [
    "Polynomial",
    "coordinate_bounds",
    "coordinate_wall",
    "evaluate_terms",
    "gram_terms",
    "halfplanes",
    "monomial_exponents",
    "monomial_values",
    "plane_form",
    "proportional",
    "quadratic_form",
]
