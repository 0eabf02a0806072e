"""The car-following benchmark's barrier sets: Cheng et al.'s eight half-planes (the QP filter's barriers), the
headway and anticipation half-planes, and the SOS filter's presets built from them (sosrl.systems.car_following)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sosrl.polynomial import halfplanes
from sosrl.systems.car_following_params import P2, P3, P4, P5

if TYPE_CHECKING:
    from sosrl.systems.car_following import CarFollowingSystem


def cheng_halfplanes(system: CarFollowingSystem) -> np.ndarray:
    """Cheng et al.'s eight half-planes as `h_i(s) = b_i - H_i s` (`b_i = -2`, see `default_qp_offsets`)."""
    w = system.params.halfplane_speed_weight
    rows = []
    for front, back in ((P3, P4), (P4, P5)):
        vf, vb = front + 1, back + 1
        for sf in (1.0, -1.0):
            for sb in (1.0, -1.0):
                h = np.zeros(system.state_dim)  # Cheng's H: h = H s - 2 >= 0
                h[front], h[back], h[vf], h[vb] = 1.0, -1.0, sf * w, sb * w
                rows.append(-h)
    return np.array(rows)


def affine_polys(system: CarFollowingSystem, H, b) -> list[dict]:
    """The half-planes `b_i - H_i s >= 0` as barrier-file JSON."""
    return [p.to_json() for p in halfplanes(H, b, system.state_names)]


def headway_halfplanes(system: CarFollowingSystem) -> tuple[np.ndarray, np.ndarray]:
    """`(H, b)` of the two headway half-planes `gap - min_gap - headway_s * closing speed >= 0`:
    `p3 - p4 - 2 - tau (v4 - v3)` and `p4 - p5 - 2 - tau (v5 - v4)`."""
    p = system.params
    H = np.zeros((2, system.state_dim))
    for row, (front, back) in enumerate(((P3, P4), (P4, P5))):
        # h = (p_f - p_b) - 2 - tau (v_b - v_f) = b - H s
        H[row, front], H[row, back] = -1.0, 1.0
        H[row, back + 1], H[row, front + 1] = p.headway_s, -p.headway_s
    return H, np.full(2, -p.min_gap)


def anticipation_halfplane(system: CarFollowingSystem) -> tuple[np.ndarray, np.ndarray]:
    """`(H, b)` of the plane that keeps car 4 back while car 3 may brake:
    `p3 - p4 - 2 - mu (G - (p2 - p3)) >= 0` (`mu` = `anticipation_gain`, `G` = `anticipation_gap`).

    Car 3 brakes at about 20 x its gap in one step once its gap to car 2 falls below 6 m, harder than car 4
    can, and the headway plane loses `headway_s` x the excess in that step. While car 3's gap is below `G`
    this plane keeps car 4's gap `mu (G - gap23)` above 2 m, so the headway plane has that slack when the
    brake comes; the plane itsystem has no speed term, so the brake's excess barely moves it (car 3 drops
    back from car 2 as it brakes: the plane gains). Above `G` it is looser than the gap plane. It reads car
    2's next position (uncertainty direction 6).
    """
    p = system.params
    mu = p.anticipation_gain
    H = np.zeros((1, system.state_dim))
    H[0, P2], H[0, P3], H[0, P4] = -mu, -(1.0 - mu), 1.0
    return H, np.array([-p.min_gap - mu * p.anticipation_gap])


def barrier_presets(system: CarFollowingSystem) -> dict:
    """The SOS filter's presets: "default" and "halfplanes-headway" (Cheng et al.'s eight half-planes, the two
    headway half-planes and, with `anticipation_gain` > 0, the anticipation plane; rate `HEADWAY_GAMMA`) and
    "cheng-halfplanes" (the eight alone, rate 0.4)."""
    note = "fixed preset: the filter certifies each step; no backup law is certified for it"
    p = system.params
    H, b = system.default_qp_halfplanes(), system.default_qp_offsets()
    Hh, bh = system.headway_halfplanes()
    cheng = {
        "name": "cheng-halfplanes",
        "gamma": 0.4,
        "polynomials": affine_polys(system, H, b),
        "certified_for": {"note": "Cheng et al.'s eight half-planes; " + note},
    }
    if p.anticipation_gain > 0:
        Ha, ba = system.anticipation_halfplane()
        Hh, bh = np.vstack([Hh, Ha]), np.r_[bh, ba]
    headway = {
        "name": "halfplanes-headway",
        "gamma": system.HEADWAY_GAMMA,
        "polynomials": affine_polys(system, np.vstack([H, Hh]), np.r_[b, bh]),
        "certified_for": {"note": "Cheng et al.'s eight half-planes and two headway half-planes; " + note},
    }
    return {"default": headway, "halfplanes-headway": headway, "cheng-halfplanes": cheng}
