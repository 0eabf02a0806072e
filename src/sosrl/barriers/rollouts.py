"""A rollout inner estimate of the viability kernel, where a grid DP does not fit (docs/method.md).

In four dimensions a grid coarse enough to fit in memory cannot resolve one control step (the cart-pole
moves a few percent of a cell per step, so nearest-node snapping would freeze it), so a system may declare
`kernel_grid["method"] = "rollouts"`: the *rollout reference set*, an inner estimate of the kernel. Every
node of a cell-centred grid of the constraint box is simulated on the true plant under a seeded family of
backup laws (saturated LQR laws of the true plant's linearisation with random weights, each also with a
constant full-force push for a few first steps) for `horizon` steps; a node belongs to the set when some law
keeps every step inside the constraint set and ends within `terminal_fraction` of the box around the origin.
Every such state is viable (the simulation is exact), so the set's volume is a lower bound of the kernel's.
`model_rollout_set` applies the same idea to a polynomial model (where a synthesis should grow C).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sosrl.barriers.kernel import GridSpec, ViabilityKernel, _cached
from sosrl.control import dlqr

log = logging.getLogger(__name__)

#: options of the rollout reference set (`kernel_grid` keys besides the grid's) and their defaults
ROLLOUT_DEFAULTS = {"horizon": 250, "n_laws": 48, "push_steps": (0, 3, 6), "terminal_fraction": 0.05, "seed": 0}


def lqr_family(
    A: np.ndarray, B: np.ndarray, bound: np.ndarray, a_max: float, n_laws: int, seed: int = 0
) -> list[np.ndarray]:
    """Gains K (n,) of LQR laws `a = -K s` of `s+ = A s + B a`: the first with `Q = diag(1 / bound_k^2)`,
    `R = 1 / a_max^2`, the others with each weight scaled by a seeded log-uniform factor in [0.1, 10] (R in
    [0.01, 100])."""
    bound = np.asarray(bound, float)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_laws):
        q = np.ones(len(bound)) if k == 0 else 10.0 ** rng.uniform(-1, 1, len(bound))
        r = 1.0 if k == 0 else 10.0 ** rng.uniform(-2, 2)
        K, _ = dlqr(A, B, np.diag(q / bound**2), np.array([[r / a_max**2]]))
        out.append(K[0])
    return out


def backup_laws(system, n_laws: int, seed: int = 0) -> list[np.ndarray]:
    """`lqr_family` of the true plant's linearisation (bounds: the model box)."""
    A, B = system.linearization()
    lo, hi = system.model_box
    bound = np.maximum(np.abs(np.asarray(lo, float)), np.abs(np.asarray(hi, float)))
    return lqr_family(A, B, bound, float(np.min(system.action_high)), n_laws, seed)


def rollout_viable(
    step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    S0: np.ndarray,
    gains,
    a_lo: float,
    a_hi: float,
    in_set: Callable[[np.ndarray], np.ndarray],
    horizon: int,
    push_steps,
    terminal: np.ndarray,
) -> np.ndarray:
    """(N,) bool: the states S0 (N, n) from which a rollout of `step(S, a (N, 1))` stays in `in_set` for `horizon`
    steps and ends with `|s_i| <= terminal_i`, under one of the saturated laws `a = clip(-K s)` (each also after a
    constant push a_hi / a_lo, alternating by law, held for p first steps, p in push_steps; 0: no push)."""
    viable = np.zeros(len(S0), bool)
    for k, K in enumerate(gains):
        for p in push_steps:
            idx = np.flatnonzero(~viable)
            S = S0[idx]
            push = a_hi if k % 2 == 0 else a_lo
            for t in range(horizon):
                if not len(idx):
                    break
                a = np.full(len(S), push) if t < p else np.clip(-S @ K, a_lo, a_hi)
                S = step(S, a[:, None])
                alive = in_set(S)  # a rollout that leaves the set is dropped
                S, idx = S[alive], idx[alive]
            ok = np.all(np.abs(S) <= terminal[None, :], axis=1)
            viable[idx[ok]] = True
        log.debug("rollouts: law %d of %d, %.4f of the states viable", k + 1, len(gains), viable.mean())
    return viable


def model_rollout_set(
    model,
    constraints,
    S0: np.ndarray,
    n_laws: int = 12,
    horizon: int = 150,
    terminal_fraction: float = 0.05,
    seed: int = 0,
) -> np.ndarray:
    """(N,) bool: states of S0 that one of the model's saturated LQR laws keeps inside the constraints and the box
    (the model's mean successor, w = 0) and brings near the origin: where a synthesis should grow C."""
    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)
    A, B = model.linearization()
    B = B[:, :1]
    bound = np.maximum(np.abs(lo), np.abs(hi))
    a_lo, a_hi = float(model.action_low[0]), float(model.action_high[0])

    def step(S, a):
        return model.next_state(S, a, 0.0)

    def in_set(S):
        ok = np.all((lo <= S) & (hi >= S), axis=1)
        for c in constraints:
            ok &= c(S) >= -1e-12
        return ok

    gains = lqr_family(A, B, bound, min(-a_lo, a_hi), n_laws, seed)
    return rollout_viable(
        step, np.asarray(S0, float), gains, a_lo, a_hi, in_set, horizon, (0,), terminal_fraction * bound
    )


def rollout_reference(
    system,
    grid: GridSpec,
    horizon: int = 250,
    n_laws: int = 48,
    push_steps=(0, 3, 6),
    terminal_fraction: float = 0.05,
    seed: int = 0,
    cache: str | Path | bool | None = None,
) -> ViabilityKernel:
    """The rollout reference set of the true plant on `grid` (an inner estimate of the viability kernel).

    Each node is simulated for `horizon` steps under every law of `backup_laws(system, n_laws, seed)`, and
    under each law after a constant push `a = +-a_max` held for `p` first steps (p in `push_steps`, 0: none; the
    push sign of law k alternates); the node is in the set when one of these rollouts stays in the constraint
    set at every step and ends with `|s_i| <= terminal_fraction * bound_i` (bounds: the model box).
    """
    if len(system.action_low) != 1:
        raise ValueError("the rollout reference set handles one input")
    if horizon < 1 or n_laws < 1 or not 0 < terminal_fraction < 1:
        raise ValueError(
            f"rollout reference: need horizon >= 1, n_laws >= 1, 0 < terminal_fraction < 1; got "
            f"{horizon}, {n_laws}, {terminal_fraction}"
        )
    params = dict(dataclasses.asdict(system.params).items())
    data = {
        "kind": "true-rollouts",
        "system": system.name,
        "params": params,
        "grid": dataclasses.asdict(grid),
        "horizon": int(horizon),
        "n_laws": int(n_laws),
        "push_steps": [int(p) for p in push_steps],
        "terminal_fraction": float(terminal_fraction),
        "seed": int(seed),
        "method": "rollouts",
        "v": 1,
    }

    def compute() -> ViabilityKernel:
        lo, hi = system.model_box
        bound = np.maximum(np.abs(np.asarray(lo, float)), np.abs(np.asarray(hi, float)))
        viable = rollout_viable(
            system.true_step_batch,
            grid.points(),
            backup_laws(system, n_laws, seed),
            float(system.action_low[0]),
            float(system.action_high[0]),
            system.in_constraints,
            horizon,
            push_steps,
            terminal_fraction * bound,
        )
        log.info("rollout reference: %.4f of the nodes viable", viable.mean())
        mask = viable.reshape(grid.shape)
        return ViabilityKernel(grid, mask, float(mask.sum() * grid.cell_volume), int(horizon), method="rollouts")

    return _cached(data, compute, grid, cache)
