"""SOS synthesis of a certified polynomial barrier and backup controller (Huang, Li, Han 2022, eqs. 15-16).

Model (a :class:`~sosrl.models.polynomial_model.PolynomialModel` with one action, its nonlinear part and
actuation along the uncertainty directions `E` (n, k); `plant.py`):

    s+ = A s + b + E (N(s) + Gd(s) a + w),   w in the box [w_lo, w_hi],   |a| <= a_max,

`A s + b` the affine part of `F`. The backup law enters through its closed-loop increments along the
directions, `z_d(s) = N_d(s) + Gd_d(s) kappa(s)` (the successor is then polynomial in `s`), and
the successor is lifted to one indeterminate per direction, `s+ = A s + b + E t`, with `t` on the box
`T(s) = {t : rho_d(s, t) = (t_d - z_d(s) - w_lo_d)(z_d(s) + w_hi_d - t_d) >= 0}`, so every decrease condition
has the degree of `h` instead of `deg(h) deg(z)` (`problem.py`). With one direction (the pendulum) the
increment `z(s)` itself is the synthesized polynomial (`kappa = (z - n) / g`); with several, the action
`kappa(s)` is, and the terms of each `z_d` above `lift_degree` are bounded on the box and widen its interval.
With `C = {h_i >= 0 for all i}` (the system's constraint polynomials, the "walls", and one free polynomial `h`),
the certificate is, for every barrier `j`:

    h_j(A s + b + E t) - (1 - gamma) h_j(s) - sum_i L_ji h_i - sum_d M_jd rho_d   SOS in (s, t)   (decrease, eq. 16)
    a_max -+ kappa - sum_i N_i h_i  (increment form: a_max g -+ (z - n))     SOS in s     (|kappa| <= a_max)
    (s_k - lo_k)(hi_k - s_k) - sum_i P_ki h_i                              SOS in s     (C in the model's box)
    c(s) - sum_i R_i h_i  (only without walls)                           SOS in s     (C in the constraint set)

with `L, M, N, P, R` SOS. Two options change the conditions (docs/method.md):

- `wall_gamma`: the walls' own decay rate. With rate 1 their condition is `wall(s+) >= 0`, "the successor
  stays inside the walls": still a valid certificate of forward invariance for the intersection (each
  `h_i(s+) >= (1 - gamma_i) h_i(s) >= 0`), and it removes the walls' demand that the distance to a wall
  shrink by at most `gamma` per step, which excludes every fast approach the plant could still brake
  (the walls at rate 0.1 cap `C` near 60% of the pendulum's viability kernel). The barrier records the rates
  (`PolynomialBarrier.gammas`) and every filter enforces each polynomial at its own rate.
- `regions=3`: a switched backup law. The state space is covered by three overlapping regions of the
  saturated LQR law `l(s) = kappa_lqr(s) / a_max`: `{l >= lo}`, `{hi^2 - l^2 >= 0}`, `{-l >= lo}`; each region
  `r` has its own law, and the decrease and input conditions are required on `C` intersected with region `r`
  (one more multiplier on the region polynomial). A single polynomial law must stay within `|kappa| <= a_max`
  on all of `C`, which keeps its gains low and its braking weak near the boundary; the switched law can brake
  at full force in the saturated regions. Each region's law is refit on the states of its region.

This implies, for every s in C, every w in the bound, `h_j(s+) >= (1 - gamma) h_j(s)` under an admissible
action: the discrete-time robust CBF condition. The program is bilinear; it is solved by alternation started
from a certified LQR ellipse of the model's linearisation (`controller.py`): (1) `h` and the law fixed,
maximise the Gram margin over the multipliers (`certify.py`; this is also the certificate of the round,
checked a posteriori with `sosrl.sos`: Gram matrices clipped PSD, identity residual bounded on the box);
(2) multipliers fixed, maximise a hinge sum of `h` over target states (two states: the model's viability
kernel on a coarse grid; more: quasi-random states of the box) with `h(0) = 1` and `h - s0 h_old - sum s_i c_i`
SOS, so `C` only grows (`hstep.py`); every few rounds the law is refit to the middle of the safe actions on
states of `C` and accepted through a blend line search (`driver.py`). Every program is solved through
`sosrl.sos.solve_with_fallback` (Clarabel, then CSDP and SCS when it fails numerically); from-scratch results
are cached by the model's hash (`cache.py`). `recertify` runs step 1 alone for an existing barrier and a new
model: the cheap path of a re-synthesis when only the model's bound moved.
"""

from sosrl.barriers.synthesis.cache import model_hash
from sosrl.barriers.synthesis.config import RoundRecord, SynthesisConfig, SynthesisResult
from sosrl.barriers.synthesis.driver import recertify, synthesize

__all__ = ["RoundRecord", "SynthesisConfig", "SynthesisResult", "model_hash", "recertify", "synthesize"]
