"""Where the synthesis measures C: the area grid (two states) or quasi-random states (more states)."""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc

from sosrl.barriers.synthesis.problem import Barriers, Problem, barrier_values
from sosrl.grids import grid_points

#: nodes of the area grid for two states (theta-like, rate-like)
AREA_GRID_2D = (201, 401)


def wall_box(prob: Problem) -> tuple[np.ndarray, np.ndarray]:
    """The model box narrowed to the walls' bounds (original coordinates)."""
    p = prob.p
    lo, hi = p.box_lo.astype(float).copy(), p.box_hi.astype(float).copy()
    for k, b in prob.wall_bounds.items():
        lo[k], hi[k] = max(lo[k], -b), min(hi[k], b)
    return lo, hi


class VolumeGrid:
    """States `S` (and scaled `X`) of the wall-bounded box with equal weights `cell`: sum of cells in C = its area.

    Two states: a regular grid of `AREA_GRID_2D` nodes (area = nodes in C x cell area). More states: a scrambled
    Sobol sample (seed 0) of `cfg.volume_samples` states (volume = box volume x fraction in C).
    """

    def __init__(self, prob: Problem, n=AREA_GRID_2D):
        lo, hi = wall_box(prob)
        if prob.n == 2:
            th = np.linspace(lo[0], hi[0], n[0])
            wd = np.linspace(lo[1], hi[1], n[1])
            S = grid_points([th, wd])
            self.cell = (th[1] - th[0]) * (wd[1] - wd[0])
            self.shape = n
        else:
            m = int(np.ceil(np.log2(prob.cfg.volume_samples)))
            U = qmc.Sobol(d=prob.n, scramble=True, seed=0).random_base2(m)
            S = lo + U * (hi - lo)
            self.cell = float(np.prod(hi - lo)) / len(S)
            self.shape = (len(S),)
        self.box_volume = float(np.prod(hi - lo))
        self.S = S
        self.X = S / prob.scale

    def area(self, prob: Problem, bar: Barriers) -> float:
        return float(np.sum(barrier_values(prob, bar, self.X) >= 0) * self.cell)
