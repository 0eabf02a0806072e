"""benchmarks/invariant_ellipsoid.py's program on systems whose largest robustly invariant ellipsoid is known."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cvxpy")
pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate")

#: SCS's accuracy on these small programs (volume fractions)
SDP_TOL = 2e-3
LAMBDAS = (0.1, 0.3, 0.5, 0.7, 0.9)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    path = Path(__file__).parents[2] / "benchmarks" / "invariant_ellipsoid.py"
    spec = importlib.util.spec_from_file_location("invariant_ellipsoid", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("invariant_ellipsoid", module)
    spec.loader.exec_module(module)
    return module


def _best(bench, A, B, E, w, saturated=False):
    out = [bench.largest_ellipsoid(A, B, E, np.eye(len(A)), 1.0, -w, w, lam, saturated) for lam in LAMBDAS]
    fractions = [r[2] for r in out if r is not None]
    return max(fractions) if fractions else None


def test_a_contracting_plane_system_keeps_the_disc_inscribed_in_its_box(bench):
    """x+ = 0.5 x, no input, no disturbance: every ellipsoid is invariant, the largest in [-1, 1]^2 is the unit
    disc, pi / 4 of the box."""
    frac = _best(bench, 0.5 * np.eye(2), np.zeros((2, 1)), np.eye(2), np.zeros(2))
    assert frac == pytest.approx(np.pi / 4, abs=SDP_TOL)


def test_a_scalar_system_holds_its_box_until_the_disturbance_exceeds_the_contraction(bench):
    """x+ = 0.5 x + w, |w| <= wbar, |x| <= 1: the whole box is invariant for wbar <= 0.5, nothing beyond; with an
    input (x+ = 0.5 x + a + w, |a| <= 1) the law a = -0.5 x holds the whole box up to wbar = 1."""
    one = np.ones((1, 1))
    assert _best(bench, 0.5 * one, np.zeros((1, 1)), one, np.array([0.45])) == pytest.approx(1.0, abs=SDP_TOL)
    assert _best(bench, 0.5 * one, np.zeros((1, 1)), one, np.array([0.55])) is None
    assert _best(bench, 0.5 * one, one, one, np.array([0.9])) == pytest.approx(1.0, abs=SDP_TOL)
