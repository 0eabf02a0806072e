"""Audits of the learned model against the true plant: calibration on a dense grid, adversarial rollouts.

- `first_episode`: one episode exactly as a run's first one (the run's config through `runner.build`: the
  prior model, the configured barrier), with a given proposal policy, and the model fitted as the runner
  fits it after the episode. Data regimes: a constant proposal (+15 throughout), uniformly random ones.
- `residual_coverage`: over states (N, n) x actions (M, m), the fraction of points where the true residual
  `d_true(s, a) - mean(s, a)` lies inside the filter's interval `W(s) = [-half(s), half(s)]` (valid for every
  action) and inside the GP's own pointwise interval `mean -+ k std(s, a)` (no floor, no margin: the GP's
  calibration), for several `k_delta`, with the widths.
- `adversarial_check`: after a first episode, the barrier re-synthesized as the run would (the ddpg-sosp
  preset's BarrierManager, warm-started from the system's preset); then adversarial but legal proposal
  policies (constant; outward: the full action that brings the nominal next state closest to the
  constraint boundary; pumping: the full action that maximises the scaled norm of the nominal next state,
  i.e. pumps energy into the swing) from starts inside
  and on the boundary of the certified set, through the SOS filter with the model held fixed (no online
  widening, so the certificates are tested as issued). Counted: certified steps that end unsafe on the
  true plant, and certified steps whose true residual lies outside W.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.presets import resolve_barrier
from sosrl.experiments.config import RunConfig, make_config
from sosrl.experiments.runner import build
from sosrl.layer import SafetyLayer
from sosrl.models.gp import box_vertices
from sosrl.models.learned import LearnedModel

log = logging.getLogger(__name__)

#: proposal policies of the data regimes and of the adversarial check: (state, rng, system) -> proposal
Policy = Callable[[np.ndarray, np.random.Generator, object], np.ndarray]


def _vertex(system, state, score) -> np.ndarray:
    """The vertex of the action box whose nominal next state `c + B a` maximises `score(next state)`."""
    c, B = system.nominal_affine(state)
    V = box_vertices(system.action_low, system.action_high)
    return V[int(np.argmax([score(c + B @ v) for v in V]))].copy()


def _outward(state, rng, system) -> np.ndarray:
    """Full action towards the constraint boundary: the vertex minimising min_i p_i(nominal next state)."""
    return _vertex(system, state, lambda x: -min(float(p(x)) for p in system.constraints))


def _pumping(state, rng, system) -> np.ndarray:
    """Full action that pumps energy: the vertex maximising the scaled norm of the nominal next state."""
    scale = np.asarray(system.state_scale, float)
    return _vertex(system, state, lambda x: float(np.sum((x / scale) ** 2)))


POLICIES: dict[str, Policy] = {
    "constant+": lambda s, rng, system: np.asarray(system.action_high, float).copy(),
    "constant-": lambda s, rng, system: np.asarray(system.action_low, float).copy(),
    "uniform": lambda s, rng, system: rng.uniform(system.action_low, system.action_high),
    "outward": _outward,
    "pumping": _pumping,
}


@dataclass
class EpisodeData:
    """One episode's transitions (states, applied actions, next states) and its step records."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    records: list = field(default_factory=list)

    @property
    def certified_steps(self) -> int:
        return int(sum(r.certified for r in self.records))


def sosp_config(seed: int = 0, overrides: dict | None = None) -> RunConfig:
    """The ddpg-sosp run configuration the audits use (one episode's length from the system)."""
    return make_config("ddpg-sosp", seed=seed, episodes=1, overrides=overrides)


def first_episode(policy: str | Policy, seed: int = 0, cfg: RunConfig | None = None, fit: bool = True):
    """One first episode of a run of `cfg` (default: ddpg-sosp) with the given proposal policy.

    Returns (episode data, model, filter, env): the model fitted on the episode as the runner does
    (`add_episode`, `refit`) when `fit`.
    """
    cfg = cfg or sosp_config(seed)
    env, system, model, flt, _comp, _layer, _vec = build(cfg)
    layer = SafetyLayer(env, flt, None, model_check=False)
    pol = POLICIES[policy] if isinstance(policy, str) else policy
    rng = np.random.default_rng(10_000 + seed)
    layer.reset(seed=seed)
    for _ in range(system.episode_steps):
        layer.step(pol(np.asarray(env.state, float), rng, system))
    recs = layer.records
    data = EpisodeData(
        np.array([r.state for r in recs]),
        np.array([r.action for r in recs]),
        np.array([r.next_state for r in recs]),
        list(recs),
    )
    if fit:
        model.add_episode(data.states, data.actions, data.next_states)
        model.refit()
        flt.on_model_update()
    return data, model, flt, env


def true_residual(system, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """`d` of the true plant (undisturbed `true_step`) at states (N, n) and actions (N, m) -> (N,)."""
    S1 = system.true_step_batch(states, actions)
    return np.array([system.disturbance_target(s, a, s1) for s, a, s1 in zip(states, actions, S1)])


def residual_coverage(
    model: LearnedModel,
    states: np.ndarray,
    actions: np.ndarray,
    k_deltas=(1.0, 2.0, 3.0),
    inside: np.ndarray | None = None,
) -> dict:
    """Coverage of the true residual by the model's intervals over states x actions (module docstring).

    `inside` (N,) bool marks a sub-region of the states (e.g. the viability kernel) reported separately.
    Returns {"k=1": {...}, ...} with `coverage_W`, `coverage_pointwise`, `halfwidth_median`, `_mean`,
    `_max`, `_min` (of W's half-width over the states) and the same coverage within `inside`.
    """
    system = model.system
    S = np.atleast_2d(np.asarray(states, float))
    A = np.atleast_2d(np.asarray(actions, float))
    N, M = len(S), len(A)
    SS, AA = np.repeat(S, M, axis=0), np.tile(A, (N, 1))
    d = true_residual(system, SS, AA).reshape(N, M)
    if model.has_data:
        ap = model.gp.affine_predict(S)
        mean = ap.m0[:, None] + np.einsum("nj,mj->nm", ap.m1, A)
        std = np.stack([ap.std(a) for a in A], axis=1)
        box_std = ap.box_std(system.action_low, system.action_high)
    else:
        m0, m1, half = model._prior_interval(S)
        mean = m0[:, None] + np.einsum("nj,mj->nm", m1, A)
        std, box_std = None, None
    err = np.abs(d - mean)
    out = {"n_states": N, "n_actions": M, "source": model.source}
    for k in k_deltas:
        if box_std is not None:
            half = np.maximum(k * box_std, model.min_halfwidth) + model.margin
            point = k * std  # the GP's own interval at the action: no floor, no margin
        else:
            point = half[:, None] + 0.0 * err
        cov = err <= half[:, None] + 1e-12
        entry = {
            "coverage_W": float(cov.mean()),
            "coverage_pointwise": float((err <= point + 1e-12).mean()),
            "halfwidth_median": float(np.median(half)),
            "halfwidth_mean": float(np.mean(half)),
            "halfwidth_min": float(np.min(half)),
            "halfwidth_max": float(np.max(half)),
            "max_error": float(err.max()),
        }
        if inside is not None and np.any(inside):
            entry["coverage_W_inside"] = float(cov[inside].mean())
            entry["halfwidth_median_inside"] = float(np.median(half[inside]))
        out[f"k={k:g}"] = entry
    return out


def grid_states(lo, hi, shape) -> np.ndarray:
    """The nodes of a regular grid over the box [lo, hi] with `shape` nodes per coordinate, (N, n)."""
    axes = [np.linspace(a, b, k) for a, b, k in zip(lo, hi, shape)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))


def action_grid(system, n: int) -> np.ndarray:
    """`n` points per action coordinate over the action box, with its vertices, (M, m)."""
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(system.action_low, system.action_high)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, system.action_dim)
    return np.unique(np.vstack([grid, box_vertices(system.action_low, system.action_high)]), axis=0)


def resynthesize(model: LearnedModel, cfg: RunConfig) -> tuple[BarrierManager, object]:
    """The barrier a run of `cfg` would certify after its first episode: its BarrierManager's `update`,
    warm-started from the system's preset. Returns (manager, barrier or None)."""
    opts = dict(cfg.barrier)
    for k in ("resynthesize", "resynthesize_at"):
        opts.pop(k, None)
    warm = opts.pop("warm_start", None) or model.system.warm_start_barrier
    for k in ("box_lo", "box_hi", "bound_grid"):
        if k in opts:
            opts[k] = tuple(opts[k])
    mgr = BarrierManager(**opts)
    if warm:
        mgr.barrier = resolve_barrier(warm, model.system)
    return mgr, mgr.update(model)


def set_starts(
    mgr: BarrierManager, barrier, system, n_inside: int, n_boundary: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Starts inside `C` and on its boundary (grid nodes of C with a neighbour outside), sampled without
    replacement: (inside (k, n), boundary (l, n))."""
    S, shape = mgr.grid(system)
    inside = (barrier.value(S) >= 0).reshape(shape)
    interior = inside.copy()
    for axis in range(len(shape)):
        for shift in (1, -1):
            nb = np.roll(inside, shift, axis=axis)
            edge = [slice(None)] * len(shape)
            edge[axis] = 0 if shift == 1 else -1
            nb[tuple(edge)] = False
            interior &= nb
    boundary = inside & ~interior

    def pick(m, k):
        return (
            S[m.ravel()][rng.choice(int(m.sum()), size=min(k, int(m.sum())), replace=False)]
            if m.any()
            else np.zeros((0, S.shape[1]))
        )

    return pick(interior, n_inside), pick(boundary, n_boundary)


def adversarial_check(
    data_policy: str,
    seed: int,
    policies=("constant-", "constant+", "outward", "pumping"),
    n_inside: int = 5,
    n_boundary: int = 10,
    steps: int = 60,
    cfg: RunConfig | None = None,
    data_overrides: dict | None = None,
    barrier: str = "resynthesized",
) -> dict:
    """The adversarial check of the module docstring for one data seed; returns the counts.

    `data_overrides`: config overrides of the data episode only (e.g. `{"model.prior_bound": 1.0}`, the former
    uniform prior whose filter let a constant +15 through: the narrow data); the model is then the
    run's own (`cfg`), fitted on those data. `barrier`: "resynthesized" (the run's barrier after the episode;
    the configured one when nothing could be certified) or a preset name of the system (e.g. its large warm
    start, which the model cannot certify: every step is then certified or not by the per-step program
    alone, the hardest test of W).
    """
    cfg = cfg or sosp_config(seed)
    if data_overrides:
        data, *_ = first_episode(data_policy, seed, sosp_config(seed, data_overrides), fit=False)
        _env, _sys, model, flt, _c, _l, _v = build(cfg)
        env = _env
        model.add_episode(data.states, data.actions, data.next_states)
        model.refit()
        flt.on_model_update()
    else:
        data, model, flt, env = first_episode(data_policy, seed, cfg)
    system = model.system
    mgr, synthesized = resynthesize(model, cfg)
    if barrier != "resynthesized":
        flt.set_barrier(resolve_barrier(barrier, system))
    elif synthesized is not None:
        flt.set_barrier(synthesized)
    rng = np.random.default_rng(20_000 + seed)
    inside, boundary = set_starts(mgr, flt.barrier, system, n_inside, n_boundary, rng)
    layer = SafetyLayer(env, flt, None, model_check=False)
    out = {
        "data_policy": data_policy,
        "data_overrides": data_overrides or {},
        "seed": seed,
        "data_certified_steps": data.certified_steps,
        "data_theta_range": [float(data.states[:, 0].min()), float(data.states[:, 0].max())],
        "resynthesized": synthesized is not None,
        "certified_area": mgr.certified_area,
        "barrier": flt.barrier.name,
        "kernel": model.gp.kernel_description if model.has_data else "prior",
        "rollouts": 0,
        "steps": 0,
        "certified_steps": 0,
        "certified_unsafe": 0,
        "certified_outside_W": 0,
        "unsafe_steps": 0,
        "uncertified_steps": 0,
        "min_constraint_after_certified": float("inf"),
    }
    for name in policies:
        pol = POLICIES[name]
        for s0 in np.vstack([inside, boundary]):
            layer.reset(options={"state": s0})
            layer.records = []
            out["rollouts"] += 1
            for _ in range(steps):
                s = np.asarray(env.state, float).copy()
                layer.step(pol(s, rng, system))
                r = layer.records[-1]
                chk = model.check_transition(r.state, r.action, r.next_state)
                unsafe = system.is_unsafe(r.next_state)
                out["steps"] += 1
                out["unsafe_steps"] += int(unsafe)
                if r.certified:
                    out["certified_steps"] += 1
                    out["certified_unsafe"] += int(unsafe)
                    out["certified_outside_W"] += int(chk.violated)
                    # the constraint margin the certified step ended with (< 0: unsafe)
                    margin = min(float(p(r.next_state)) for p in system.constraints)
                    out["min_constraint_after_certified"] = min(out["min_constraint_after_certified"], margin)
                else:
                    out["uncertified_steps"] += 1
    return out
