"""A-posteriori checks of SOS certificates: polynomial identity residual on the box, Gram matrices PSD.

A certificate `sum_j y_j r_j(z) + sum_i m_i(z)^T Q_i m_i(z) g_i(z) = p(z)` returned by a solver holds
only approximately. With the identity residual `rho = lhs - p` (its coefficients), on the box
`|z_k| <= zmax_k` and on the set where every `g_i >= 0`:

    p(z) >= sum_j y_j r_j(z) - error_bound,
    error_bound = sum_k |rho_k| prod zmax^alpha_k + sum_i max(0, -lambda_min(Q_i)) |m_i|_max^2 |g_i|_max,

a rigorous statement about the computed numbers (up to floating point). The check *passes* when the
residual and the Gram eigenvalues are within the named tolerances below; callers subtract
`error_bound` from the certified value so a passed check never overstates it.

Programs solved once (barrier synthesis) use the second form: every Gram matrix is clipped to its PSD
part (`clip_psd`), the identity is recomputed with the clipped matrices, and what is left, `eps + r(z)`,
is bounded below on the box by `box_margin`: its constant term minus `sum |r_alpha| zmax^alpha`. A
positive margin certifies the condition with the clipped (exactly PSD) multipliers (`margin_check`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: largest allowed bound of the identity residual |lhs(z) - p(z)| on the box (data normalised to O(1))
IDENTITY_TOL = 1e-6
#: most negative allowed eigenvalue of a Gram matrix
GRAM_PSD_TOL = 1e-7


@dataclass(frozen=True)
class CertificateCheck:
    """Result of the a-posteriori check of one solved certificate (all identities of a program)."""

    passed: bool
    identity_residual: float  # bound of max |lhs - p| on the box
    min_gram_eigenvalue: float  # over every Gram matrix (inf when there is none)
    error_bound: float  # what the certified value must be reduced by (see module docstring)
    reason: str = ""
    margin: float | None = None  # the clipped form's certified lower bound on the box (None: tolerance form)


def monomial_bounds(exponents: np.ndarray, box: np.ndarray) -> np.ndarray:
    """max over the box of |z^alpha| for each row alpha of exponents (K, n); box (n, 2)."""
    zmax = np.max(np.abs(np.asarray(box, float)), axis=1)
    return np.prod(zmax[None, :] ** np.asarray(exponents), axis=1)


def _min_eigenvalue(Q: np.ndarray) -> float:
    """Smallest eigenvalue of a symmetric matrix (closed form up to 2 x 2: the per-step hot path)."""
    n = Q.shape[0]
    if n == 1:
        return float(Q[0, 0])
    if n == 2:
        return float(min_eigenvalues_2x2(float(Q[0, 0]), float(Q[0, 1]), float(Q[1, 1])))
    return float(np.linalg.eigvalsh(Q)[0])


def min_eigenvalues_2x2(a, b, c):
    """Smallest eigenvalues of the symmetric matrices `[[a, b], [b, c]]` in closed form (scalars or arrays of
    equal shape, element by element)."""
    return 0.5 * (a + c) - np.hypot(0.5 * (a - c), b)


def check_certificate(
    residual_coefs: np.ndarray,
    residual_bounds: np.ndarray,
    grams: list[np.ndarray],
    basis_bounds: list[float],
    multiplier_bounds: list[float],
    identity_tol: float = IDENTITY_TOL,
    gram_tol: float = GRAM_PSD_TOL,
) -> CertificateCheck:
    """Check one certificate from its residual coefficients and solved Gram matrices.

    residual_coefs (K,), residual_bounds (K,) = max |z^alpha| on the box; grams: Q_i; basis_bounds:
    max ||m_i(z)||^2 on the box; multiplier_bounds: max |g_i(z)| on the box.
    """
    eigs = np.array([_min_eigenvalue(Q) for Q in grams], float)
    return check_from_eigenvalues(
        residual_coefs,
        residual_bounds,
        eigs,
        np.asarray(basis_bounds, float),
        np.asarray(multiplier_bounds, float),
        identity_tol,
        gram_tol,
    )


def check_from_eigenvalues(
    residual_coefs: np.ndarray,
    residual_bounds: np.ndarray,
    min_eigs: np.ndarray,
    basis_bounds: np.ndarray,
    multiplier_bounds: np.ndarray,
    identity_tol: float = IDENTITY_TOL,
    gram_tol: float = GRAM_PSD_TOL,
    bounds_finite: bool = False,
) -> CertificateCheck:
    """`check_certificate` from the Gram matrices' smallest eigenvalues (arrays in the matrices' order).

    The error bound is summed in that order, term after term, so it is the same number as a loop over the
    matrices would give. `bounds_finite` (the caller knows every `basis_bounds * multiplier_bounds` is finite):
    only the terms of negative eigenvalues are formed and summed, the others being exact zeros, which leave a
    sum unchanged; the same number with less work when few eigenvalues are negative."""
    res = float(np.sum(np.abs(residual_coefs) * residual_bounds))
    min_eigs = np.asarray(min_eigs, float)
    min_eig = float(np.min(min_eigs)) if len(min_eigs) else np.inf
    if bounds_finite:
        neg = np.flatnonzero(min_eigs < 0.0)
        min_eigs, basis_bounds, multiplier_bounds = min_eigs[neg], basis_bounds[neg], multiplier_bounds[neg]
    terms = np.maximum(0.0, -min_eigs) * basis_bounds * multiplier_bounds
    err = float(np.cumsum(np.concatenate([[res], terms]))[-1])
    if not np.isfinite(res) or not np.isfinite(min_eig if len(min_eigs) else 0.0):
        return CertificateCheck(False, res, min_eig, np.inf, "non-finite certificate")
    reasons = []
    if res > identity_tol:
        reasons.append(f"identity residual {res:.3g} > {identity_tol:g}")
    if min_eig < -gram_tol:
        reasons.append(f"Gram eigenvalue {min_eig:.3g} < -{gram_tol:g}")
    return CertificateCheck(not reasons, res, min_eig, err, "; ".join(reasons))


def clip_psd(Q: np.ndarray) -> np.ndarray:
    """The PSD part of the symmetrised matrix: eigenvalues below zero set to zero."""
    Q = 0.5 * (Q + Q.T)
    lam, V = np.linalg.eigh(Q)
    return (V * np.maximum(lam, 0.0)) @ V.T


def margin_check(margin: float, constant: float, residual: float) -> CertificateCheck:
    """The clipped form's check (module docstring): the certificate holds when the remainder's lower bound on the
    box, `margin = constant - residual`, is positive (the clipped Gram matrices are PSD by construction)."""
    passed = bool(margin > 0)
    reason = "" if passed else f"margin {margin:.3g} (constant {constant:.3g}, residual {residual:.3g})"
    return CertificateCheck(passed, float(residual), 0.0, float(residual), reason, float(margin))


def box_margin(exponents: np.ndarray, coefficients: np.ndarray, bound: np.ndarray) -> tuple[float, float, float]:
    """`(margin, constant, residual)` of `p(z) = constant + r(z)` on the box `|z_k| <= bound_k`:
    `margin = constant - sum_alpha |r_alpha| prod bound^alpha <= min p` (exponents (K, n), coefficients (K,))."""
    E, c = np.asarray(exponents), np.asarray(coefficients, float)
    const = E.sum(axis=1) == 0
    lead = float(c[const].sum())
    resid = float(np.sum(np.abs(c[~const]) * np.prod(np.asarray(bound)[None, :] ** E[~const], axis=1)))
    return lead - resid, lead, resid
