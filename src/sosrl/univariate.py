"""Exact routines for univariate polynomials: minimum on an interval (batched companion-matrix roots)."""

from __future__ import annotations

import numpy as np


def poly_min_on_interval(C: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact min over u in [lo, hi] of the univariate polynomials with ascending coefficients C (N, D+1).

    Returns (min values (N,), argmin (N,)). Candidates: the end points and the real roots of the
    derivative inside the interval (companion eigenvalues, batched).
    """
    C = np.atleast_2d(np.asarray(C, float))
    N, D1 = C.shape
    cands = [np.full(N, float(lo)), np.full(N, float(hi))]
    if D1 >= 3:
        dC = C[:, 1:] * np.arange(1, D1)[None, :]  # derivative, degree D1-2
        if D1 == 3:  # linear derivative: one root
            with np.errstate(divide="ignore", invalid="ignore"):
                r = -dC[:, 0] / dC[:, 1]
            cands.append(np.where(np.isfinite(r), r, lo))
        else:
            scale = np.max(np.abs(dC), axis=1, keepdims=True)
            scale[scale == 0] = 1.0
            lead = dC[:, -1] / scale[:, 0]
            good = np.abs(lead) > 1e-12
            deg = dC.shape[1] - 1
            roots = np.full((N, deg), np.nan, complex)
            if np.any(good):
                g = dC[good] / dC[good, -1:]
                comp = np.zeros((int(good.sum()), deg, deg))
                comp[:, 0, :] = -g[:, -2::-1]
                comp[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
                roots[good] = np.linalg.eigvals(comp)
            bad = np.flatnonzero(~good)
            if len(bad):  # negligible leading coefficients: the lower degree's roots, batched per degree
                nz = np.abs(dC[bad] / scale[bad]) > 1e-12
                eff = np.where(nz.any(axis=1), deg - np.argmax(nz[:, ::-1], axis=1), 0)
                for d in np.unique(eff[eff > 0]):
                    rows = bad[eff == d]
                    g = dC[rows, : d + 1] / dC[rows, d : d + 1]
                    comp = np.zeros((len(rows), d, d))
                    comp[:, 0, :] = -g[:, -2::-1]
                    comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
                    roots[rows, :d] = np.linalg.eigvals(comp)
            # real parts of every root: points of the interval, so extra candidates never raise the
            # minimum, and near-double roots (tiny imaginary parts) are never lost
            cands.extend(roots.real.T)
    U = np.stack(cands, axis=1)
    U = np.where(np.isfinite(U), np.clip(U, lo, hi), lo)
    V = np.zeros_like(U)
    for k in range(D1 - 1, -1, -1):  # Horner
        V = V * U + C[:, k : k + 1]
    j = np.argmin(V, axis=1)
    return V[np.arange(N), j], U[np.arange(N), j]
