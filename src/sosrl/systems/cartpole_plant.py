"""The cart-pole's true plant: Barto's equations with the force held over a control step, integrated in `substeps`
sub-steps of dt / substeps (40: safe-control-gym's 1 kHz simulation at 25 Hz control), each a semi-implicit Euler
or a classical Runge-Kutta step (the equations and the nominal model: sosrl.systems.cartpole)."""

from __future__ import annotations

import numpy as np

from sosrl.systems.cartpole_params import CartPoleParams


def acceleration_terms(theta, pole_mass: float, pole_length: float, cart_mass: float, gravity: float):
    """`(A1, B1, g1), (A2, B2, g2)` at theta (array): `x_ddot = A1 + B1 theta_dot^2 + g1 F`, likewise theta_ddot."""
    th = np.asarray(theta, float)
    total, ml = cart_mass + pole_mass, pole_mass * pole_length
    c, s = np.cos(th), np.sin(th)
    denom = pole_length * (4.0 / 3.0 - pole_mass * c * c / total)
    a2 = gravity * s / denom
    b2 = -ml * s * c / (total * denom)
    g2 = -c / (total * denom)
    k = ml * c / total
    return (-k * a2, ml * s / total - k * b2, 1.0 / total - k * g2), (a2, b2, g2)


def accelerations(p: CartPoleParams, th, thd, F, pole_mass: float, pole_length: float):
    """Barto's `(x_ddot, theta_ddot)` at pole angles th, rates thd and forces F (arrays) for the pole `pole_mass`,
    `pole_length` and the cart and gravity of `p`."""
    total, ml = p.cart_mass + pole_mass, pole_mass * pole_length
    c, s = np.cos(th), np.sin(th)
    temp = (F + ml * thd * thd * s) / total
    thdd = (p.gravity * s - c * temp) / (pole_length * (4.0 / 3.0 - pole_mass * c * c / total))
    return temp - ml * thdd * c / total, thdd


def step_batch(
    p: CartPoleParams,
    S: np.ndarray,
    F: np.ndarray,
    pole_mass: float,
    pole_length: float,
    substeps: int = 1,
    rk4: bool = False,
) -> np.ndarray:
    """Barto's equations over one control step of `p.dt` for states (N, 4) and forces (N,) held over the step:
    `substeps` semi-implicit Euler steps of dt / substeps (velocities first, positions with the new velocities), or
    `substeps` classical Runge-Kutta steps (`rk4`)."""
    h = p.dt / substeps
    x, xd, th, thd = (S[:, i].copy() for i in range(4))
    for _ in range(substeps):
        if rk4:
            x, xd, th, thd = rk4_step(p, x, xd, th, thd, F, h, pole_mass, pole_length)
            continue
        xdd, thdd = accelerations(p, th, thd, F, pole_mass, pole_length)
        xd = xd + h * xdd
        thd = thd + h * thdd
        x = x + h * xd
        th = th + h * thd
    return np.stack([x, xd, th, thd], axis=1)


def rk4_step(p: CartPoleParams, x, xd, th, thd, F, h: float, pole_mass: float, pole_length: float):
    """One classical Runge-Kutta step of length h of `(x, x_dot, theta, theta_dot)' = (x_dot, x_ddot, theta_dot,
    theta_ddot)`."""

    def f(y):
        xdd, thdd = accelerations(p, y[2], y[3], F, pole_mass, pole_length)
        return (y[1], xdd, y[3], thdd)

    y = (x, xd, th, thd)
    k1 = f(y)
    k2 = f(tuple(a + 0.5 * h * b for a, b in zip(y, k1)))
    k3 = f(tuple(a + 0.5 * h * b for a, b in zip(y, k2)))
    k4 = f(tuple(a + h * b for a, b in zip(y, k3)))
    return tuple(a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4))


def true_step_batch(p: CartPoleParams, S: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The true plant of `p` (its pole, `substeps` and `integrator`) for states (N, 4) and clipped forces (N,)."""
    return step_batch(p, S, F, p.pole_mass, p.pole_length, int(p.substeps), p.integrator == "rk4")
