"""What the learned model's GPs start from: the prior's scale per uncertainty direction, the directions' inputs and
the default GP of a system (sosrl.models.learned)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sosrl.grids import box_vertices
from sosrl.models.gp import GpResidualModel
from sosrl.systems.base import ControlAffineSystem, DirectionInputs

#: states of `sample_valid_states` over which `prior_scale` takes the prior's largest value (several directions)
PRIOR_SCALE_STATES = 20_000


def prior_scale(
    system: ControlAffineSystem, prior_bound: float | None = None, n_grid: int = 41, direction: int | None = None
) -> float:
    """The stated magnitude of the unknown term: half the largest `|d|` the prior allows.

    From the system's parameter box (`residual_prior`): the largest `|mean0 + mean1 a| + radius` over a grid
    of the model box (one direction) or over `PRIOR_SCALE_STATES` seeded `sample_valid_states` (several:
    direction `direction`, or all of them for None) and the action box's vertices; for a system without one,
    a positive `prior_bound`. Halved, it is a two-sigma statement: the GP's weight prior std and the scale of
    its signal-std bounds.
    """
    if system.uncertainty_dim > 1:
        return _prior_scale_box(system, prior_bound, direction)
    lo, hi = system.model_box
    S = box_points(lo, hi, n_grid)
    pr = system.residual_prior(S)
    if pr is None:
        if prior_bound is not None and prior_bound > 0:
            return 0.5 * float(prior_bound)
        raise ValueError(
            f"system {system.name!r} states no parameter box for its prior: set a positive "
            "model.prior_bound or model.prior_scale"
        )
    big = 0.0
    for a in box_vertices(system.action_low, system.action_high):
        big = max(big, float(np.max(np.abs(pr.mean0 + pr.mean1 @ a) + pr.radius0 + pr.radius1 @ np.abs(a))))
    return 0.5 * big


def _prior_scale_box(system: ControlAffineSystem, prior_bound: float | None, direction: int | None) -> float:
    """`prior_scale` of a system with several directions."""
    if prior_bound is not None and prior_bound > 0:
        return 0.5 * float(prior_bound)
    big = prior_magnitudes(system, None)
    return 0.5 * float(big.max() if direction is None else big[int(direction)])


#: several directions: the floor of a direction's half-width is at most this fraction of its largest `|d_j|`
FLOOR_FRACTION = 0.01


def prior_magnitudes(system: ControlAffineSystem, prior_bound: float | None = None) -> np.ndarray:
    """Per uncertainty direction (k,), the largest `|d_j|` the prior allows: `prior_bound`, or the largest
    `|mean0 + mean1 a| + radius` of the parameter-box prior over `PRIOR_SCALE_STATES` seeded
    `sample_valid_states` and the action box's vertices."""
    k = system.uncertainty_dim
    if prior_bound is not None:
        return np.full(k, float(prior_bound))
    S = system.sample_valid_states(np.random.default_rng(0), PRIOR_SCALE_STATES)
    pr = system.residual_prior(S)
    if pr is None:
        raise ValueError(
            f"system {system.name!r} states no parameter box for its prior: set a positive "
            "model.prior_bound or model.prior_scale"
        )
    big = np.zeros(k)
    for a in box_vertices(system.action_low, system.action_high):
        val = np.abs(pr.mean0 + pr.mean1 @ a) + pr.radius0 + pr.radius1 @ np.abs(a)
        big = np.maximum(big, np.asarray(val, float).reshape(len(S), k).max(axis=0))
    return big


def direction_inputs(system: ControlAffineSystem) -> list[DirectionInputs]:
    """The system's `direction_inputs` with every None replaced by all coordinates (scaled by `state_scale`)."""
    declared = tuple(system.direction_inputs)
    if len(declared) != system.uncertainty_dim:
        raise ValueError(
            f"system {system.name!r} declares direction inputs for {len(declared)} of its "
            f"{system.uncertainty_dim} uncertainty directions"
        )
    out = []
    for inp in declared:
        if inp is None:
            inp = DirectionInputs.select(system, range(system.state_dim))
        if inp.matrix.shape[1] != system.state_dim:
            raise ValueError(f"system {system.name!r}: direction inputs read {inp.matrix.shape[1]} state coordinates")
        out.append(inp)
    return out


def default_gp(
    system: ControlAffineSystem,
    prior_bound: float | None = None,
    seed: int = 0,
    mean_degree: int | None = None,
    prior_scale_value: float | None = None,
    direction: int | None = None,
    **gp_options,
) -> GpResidualModel:
    """The residual GP of one uncertainty direction with the model's defaults: inputs scaled by the state and
    action ranges, weight prior std `prior_scale(system, prior_bound)` (or `prior_scale_value`), signal std in
    [0.02, 10] times it. `direction` (a system with several directions): the GP of that direction, reading its
    declared inputs (`system.direction_inputs`) with that direction's prior scale. `gp_options` go to
    GpResidualModel (they override these)."""
    action_scale = np.asarray(system.action_high, float)
    if direction is not None and system.uncertainty_dim > 1:
        inp = direction_inputs(system)[int(direction)]
        state_dim, scale = inp.n_inputs, np.concatenate([inp.input_scale, action_scale])
    else:
        state_dim, scale = system.state_dim, np.concatenate([np.asarray(system.state_scale, float), action_scale])
    if prior_scale_value is None:
        ps = prior_scale(system, prior_bound, direction=direction if system.uncertainty_dim > 1 else None)
    else:
        ps = float(prior_scale_value)
    opts: dict[str, Any] = {
        "input_scale": scale,
        "weight_std": ps,
        "min_signal_std": 0.02 * ps,
        "max_signal_std": 10.0 * ps,
        "seed": seed,
    }
    if mean_degree is not None:
        opts["mean_degree"] = mean_degree
    opts.update(gp_options)
    return GpResidualModel(state_dim, system.action_dim, **opts)


#: most box points at which `polynomial_model` evaluates the GPs (a full grid when n_grid^n is smaller)
MAX_BOX_POINTS = 200_000


def box_points(box_lo, box_hi, n_grid: int = 41, max_points: int = MAX_BOX_POINTS, seed: int = 0) -> np.ndarray:
    """Dense points of a box (N, n): the full grid of `n_grid` nodes per axis when it has at most `max_points`
    points, else the box's corners (up to `max_points // 2` of them) and a seeded uniform sample."""
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    n = len(box_lo)
    if float(n_grid) ** n <= max_points:
        axes = [np.linspace(lo, hi, n_grid) for lo, hi in zip(box_lo, box_hi)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
    rng = np.random.default_rng(seed)
    n_corners = min(2**n, max_points // 2)
    bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1 if n <= 20 else rng.integers(0, 2, (n_corners, n))
    bits = bits[rng.permutation(len(bits))[:n_corners]]
    corners = np.where(bits == 1, box_hi, box_lo)
    return np.vstack([corners, rng.uniform(box_lo, box_hi, size=(max_points - n_corners, n))])
