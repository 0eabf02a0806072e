"""The default barrier until synthesis lands: the largest LQR-shaped ellipse certified for the learned model.

For the polynomial model `s+ = F(s) + G(s) a + e w`, `w in [w_lo, w_hi]` (`polynomial_model`: Chebyshev
nominal part + GP polynomial mean, uniform bound), LQR gains `K` and Riccati matrix `P` of its
linearisation at the origin, the ellipse `C_r = {h_r(s) = 1 - s^T P s / r >= 0}` is certified with the
backup controller `kappa(s) = -K s` when

  (a) `C_r` lies in the constraint set: `p_j - lambda_j h_r` SOS for every constraint `p_j(s) >= 0`;
  (b) `|K s| <= a_max` on `C_r`: `r K P^-1 K^T <= a_max^2` (closed form for an ellipse);
  (c) `h_r(F + G kappa + e w) - (1 - gamma) h_r(s) - L(s, u) h_r(s) - M(s, u) (1 - u^2)` SOS in `(s, u)`,
      `L, M` SOS, with `w = w_mid + w_rad u` (the paper's eq. 16 with the controller fixed),

so every state of `C_r` has a certified action (`kappa(s)`). Bisection on `r` gives the largest
certified ellipse for each LQR weight; the best one over a few weights is kept. The result is cached
as a JSON preset (`presets/default_ellipse.json`, computed for `sosrl.models.factories.reference_model`, a GP
fitted on a seeded rollout of the true plant under the published code's law) and loaded by `default_barrier()`.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np
import pydrake.symbolic as sym

from sosrl.barriers.barrier import PolynomialBarrier, ellipse
from sosrl.barriers.presets import load_preset
from sosrl.control import dlqr
from sosrl.models.conversion import polynomial_model
from sosrl.models.factories import reference_model
from sosrl.models.learned import LearnedModel
from sosrl.sos.program import SosProgram
from sosrl.systems import make_system

log = logging.getLogger(__name__)

#: relative width at which the bisection on the ellipse size stops
BISECTION_RTOL = 0.02


def default_barrier(system) -> PolynomialBarrier:
    """The system's default barrier preset (for the pendulum: the cached largest certified ellipse)."""
    return load_preset("default", system)


def certify_ellipse(pm, system, P, K, r, gamma: float, solver: str = "clarabel", multiplier_degree: int = 4):
    """SOS certificate (a)-(c) of the module docstring for `C_r = {1 - s^T P s / r >= 0}`; returns bool."""
    amax = float(np.min(system.action_high))
    Pinv = np.linalg.inv(P)
    if r * (K @ Pinv @ K.T).item() > amax**2:  # (b)
        return False
    sp = SosProgram()
    n = len(system.state_names)
    x = sp.new_indeterminates(n, "s")
    u = sp.new_indeterminates(1, "u")[0]
    xv = list(x) + [u]
    hx = 1.0 - (x @ (P / r) @ x)
    for p in system.constraints:  # (a)
        lam, _ = sp.new_sos_polynomial(x, max(0, 2 * ((p.degree - 2 + 1) // 2)))
        sp.add_sos_constraint(p.to_drake(x) - lam * sym.Polynomial(hx, sym.Variables(x)))
    wm, wr = 0.5 * (pm.w_lo + pm.w_hi), 0.5 * (pm.w_hi - pm.w_lo)
    a = -(K @ x)[0]
    nxt = [
        f.to_expression(x) + sum(g.to_expression(x) * a for g in row) + pm.e[i] * (wm + wr * u)
        for i, (f, row) in enumerate(zip(pm.F, pm.G))
    ]
    nxt = np.array(nxt, dtype=object)
    h_next = 1.0 - (nxt @ (P / r) @ nxt)
    L, _ = sp.new_sos_polynomial(xv, multiplier_degree)
    M, _ = sp.new_sos_polynomial(xv, multiplier_degree)
    V = sym.Variables(xv)
    q = sym.Polynomial(h_next - (1.0 - gamma) * hx, V)
    sp.add_sos_constraint(q - L * sym.Polynomial(hx, V) - M * sym.Polynomial(1.0 - u * u, V))
    box_s = np.sqrt(r * np.diag(Pinv))
    sol = sp.solve(solver, box=np.vstack([np.c_[-box_s, box_s], [[-1.0, 1.0]]]))
    return sol.certified


#: LQR weights (q_theta, q_thetadot, r_action) tried by default
LQR_WEIGHTS = ((1.0, 0.1, 0.1), (1.0, 1.0, 0.1), (1.0, 3.0, 0.1), (1.0, 1.0, 0.03), (1.0, 3.0, 0.03), (1.0, 1.0, 1.0))


def largest_certified_ellipse(
    model: LearnedModel,
    gamma: float = 0.1,
    weights=LQR_WEIGHTS,
    cheb_degree: int = 3,
    solver: str = "clarabel",
    rtol: float = BISECTION_RTOL,
    max_iter: int = 20,
) -> PolynomialBarrier | None:
    """Bisection on the size of LQR ellipses (weights: (q_theta, q_thetadot, r_action) triples).

    Returns the certified ellipse of largest area, or None when none is certifiable (e.g. the prior
    bound before any GP fit exceeds the control authority).
    """
    system = model.system
    if system.state_dim != 2 or system.uncertainty_dim != 1:
        raise ValueError(
            f"largest_certified_ellipse handles two states and one uncertainty direction (system "
            f"{system.name!r} has {system.state_dim} and {system.uncertainty_dim}); synthesize a barrier "
            "with sosrl.barriers.synthesis instead"
        )
    lim = float(np.sqrt(max(p(np.zeros(system.state_dim)) for p in system.constraints)))
    best, best_area = None, 0.0
    for qw in weights:
        Q, R = np.diag(qw[:-1]), np.array([[qw[-1]]])
        # the shape from the linearisation of the learned model on a generous box
        pm0 = polynomial_model(model, [-lim, -10.0], [lim, 10.0], cheb_degree)
        A, B = pm0.linearization()
        K, P = dlqr(A, B, Q, R)
        Pinv = np.linalg.inv(P)
        amax = float(np.min(system.action_high))
        r_hi = min(lim**2 / Pinv[0, 0], amax**2 / (K @ Pinv @ K.T).item())
        box = np.sqrt(r_hi * np.diag(Pinv))
        pm = polynomial_model(model, -box, box, cheb_degree)
        lo, hi = 0.0, r_hi
        if certify_ellipse(pm, system, P, K, hi, gamma, solver):
            lo = hi
        else:
            for _ in range(max_iter):
                mid = 0.5 * (lo + hi) if lo > 0 else hi / 4 if hi > 1e-6 * r_hi else 0.5 * hi
                if certify_ellipse(pm, system, P, K, mid, gamma, solver):
                    lo = mid
                else:
                    hi = mid
                if lo > 0 and hi - lo <= rtol * lo:
                    break
        if lo <= 0:
            log.info("no certified ellipse for LQR weights %s", qw)
            continue
        area = float(np.pi * lo / np.sqrt(np.linalg.det(P)))
        log.info("LQR weights %s: certified r = %.4g, area %.4g", qw, lo, area)
        if area > best_area:
            best_area = area
            best = ellipse(
                P / lo,
                system.state_names,
                gamma,
                "default-ellipse",
                model="learned polynomial model (GP mean + Chebyshev)",
                w_lo=pm.w_lo,
                w_hi=pm.w_hi,
                cheb_degree=cheb_degree,
                lqr_weights=list(qw),
                backup_gain=K.reshape(-1).tolist(),
                torque_bound=amax,
                solver=solver,
                gp_points=len(model.data),
                area=area,
                source=pm.info.get("source"),
            )
    return best


def main(argv=None) -> None:  # pragma: no cover - offline preset generation
    """Recompute a system's default ellipse preset (`python -m sosrl.barriers.ellipse [SYSTEM]`) for its
    reference model."""
    logging.basicConfig(level=logging.INFO)
    args = sys.argv[1:] if argv is None else argv
    system = make_system(args[0] if args else "pendulum")
    model, _ = reference_model(system)
    b = largest_certified_ellipse(model)
    if b is None:
        raise SystemExit("no certifiable ellipse for the reference model")
    path = Path(__file__).resolve().parents[1] / "presets" / system.barrier_presets()["default"]
    b.save(path)
    log.info("wrote %s", path)


if __name__ == "__main__":  # pragma: no cover
    main()
