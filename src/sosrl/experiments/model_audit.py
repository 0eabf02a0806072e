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

For every system (several uncertainty directions, fixed barriers; docs/benchmarks.md):

- `collect_episodes`: E episodes of a run's layer (its config: filter, prior model, online check) with a proposal
  policy, the model refitted after each episode as the runner does; copies of the model after the episodes asked
  for (the data regimes, e.g. 1, 5, 50 episodes).
- `box_coverage`: per (state, action), whether every direction's true residual lies in `W(s)` (jointly and per
  direction), the half-widths and the largest excess; `prior_coverage`: the same for the system's parameter-box
  prior (`residual_prior`, no floor).
- `state_sets`: the visited states, the same moved by the system's `perturbation_scale`, random valid states.
- `fixed_barrier_check`: adversarial proposals (full throttle, full brake, bang-bang with 4- and 20-step periods,
  outward, pumping) from starts of the start distribution and starts near the barrier's planes, through a filter
  (SOS or QP) with the model held fixed; certified steps whose true residual lies outside W, certified steps
  from inside the constraint set that end unsafe.
"""

from __future__ import annotations

import copy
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


class BangBang:
    """Full action up for `period` steps, then full action down for `period` steps, and so on (`reset` at a start)."""

    def __init__(self, period: int):
        if period < 1:
            raise ValueError(f"bang-bang period must be >= 1, got {period}")
        self.period = int(period)
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def __call__(self, state, rng, system) -> np.ndarray:
        up = (self.k // self.period) % 2 == 0
        self.k += 1
        return np.asarray(system.action_high if up else system.action_low, float).copy()


POLICIES: dict[str, Policy] = {
    "constant+": lambda s, rng, system: np.asarray(system.action_high, float).copy(),
    "constant-": lambda s, rng, system: np.asarray(system.action_low, float).copy(),
    "uniform": lambda s, rng, system: rng.uniform(system.action_low, system.action_high),
    "outward": _outward,
    "pumping": _pumping,
    "bang-bang-4": BangBang(4),
    "bang-bang-20": BangBang(20),
}


def _reset_policy(pol) -> None:
    if hasattr(pol, "reset"):
        pol.reset()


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
    _reset_policy(pol)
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
    if model.k > 1:
        return box_coverage(model, states, actions, k_deltas, inside)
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


#: a true residual counts as inside W up to this (the rounding of the plant and model evaluation; the online check's
#: CHECK_TOL)
COVERAGE_TOL = 1e-9


def box_coverage(
    model: LearnedModel,
    states: np.ndarray,
    actions: np.ndarray,
    k_deltas=(2.0,),
    inside: np.ndarray | None = None,
) -> dict:
    """Coverage of the true residual by the model's interval box W(s) over states (N, n) x actions (M, m), any k.

    Returns {"n_states", "n_actions", "source", "k=<k>": {...}} with, per k_delta: `coverage_W` (fraction of
    (state, action) points where every direction's residual lies in its interval), `coverage_W_direction` (k,),
    `halfwidth_median` (k,), `max_excess` (k,; how far the worst residual lies outside, <= 0 inside),
    `prior_fraction` (k,; the fraction of states whose interval is the prior's), `coverage_W_inside` within
    `inside` (N,) when given.
    """
    system = model.system
    S = np.atleast_2d(np.asarray(states, float))
    A = np.atleast_2d(np.asarray(actions, float))
    N, M, k = len(S), len(A), model.k
    SS, AA = np.repeat(S, M, axis=0), np.tile(A, (N, 1))
    d = true_residual(system, SS, AA).reshape(N, M, k)
    Ac = np.clip(A, system.action_low, system.action_high)
    out = {"n_states": N, "n_actions": M, "source": model.source}
    for kd in k_deltas:
        m0, m1, half, prior = model.interval_arrays(S, k_delta=kd)
        mean = m0[:, None, :] + np.einsum("nkm,am->nak", m1, Ac)
        excess = np.abs(d - mean) - half[:, None, :]
        cov = excess <= COVERAGE_TOL
        entry = {
            "coverage_W": float(cov.all(axis=2).mean()),
            "coverage_W_direction": cov.mean(axis=(0, 1)).tolist(),
            "halfwidth_median": np.median(half, axis=0).tolist(),
            "max_excess": excess.max(axis=(0, 1)).tolist(),
            "prior_fraction": prior.mean(axis=0).tolist(),
        }
        if inside is not None and np.any(inside):
            entry["coverage_W_inside"] = float(cov[inside].all(axis=2).mean())
        out[f"k={kd:g}"] = entry
    return out


def prior_coverage(system, states: np.ndarray, actions: np.ndarray) -> dict:
    """Coverage of the true residual by the system's parameter-box prior (`residual_prior`, without the model's
    floor) over states (N, n) x actions (M, m): `coverage_direction` (k,), `max_excess` (k,), `max_abs_residual`
    (k,). None when the system states no parameter box."""
    S = np.atleast_2d(np.asarray(states, float))
    A = np.atleast_2d(np.asarray(actions, float))
    pr = system.residual_prior(S)
    if pr is None:
        return None
    N, M, k = len(S), len(A), system.uncertainty_dim
    SS, AA = np.repeat(S, M, axis=0), np.tile(A, (N, 1))
    d = true_residual(system, SS, AA).reshape(N, M, k)
    Ac = np.clip(A, system.action_low, system.action_high)
    m0 = np.asarray(pr.mean0, float).reshape(N, 1, k)
    m1 = np.asarray(pr.mean1, float).reshape(N, k, -1)
    r0 = np.asarray(pr.radius0, float).reshape(N, 1, k)
    r1 = np.asarray(pr.radius1, float).reshape(N, k, -1)
    centre = m0 + np.einsum("nkm,am->nak", m1, Ac)
    radius = r0 + np.einsum("nkm,am->nak", r1, np.abs(Ac))
    excess = np.abs(d - centre) - radius
    return {
        "n_states": N,
        "n_actions": M,
        "coverage_direction": (excess <= COVERAGE_TOL).mean(axis=(0, 1)).tolist(),
        "max_excess": excess.max(axis=(0, 1)).tolist(),
        "max_abs_residual": np.abs(d).max(axis=(0, 1)).tolist(),
    }


@dataclass
class CollectedRun:
    """What `collect_episodes` returns: copies of the model after the episodes asked for (`models`, by episode),
    every episode's data, and the run's live environment, filter and model after the last episode."""

    models: dict
    data: list
    env: object
    filter: object
    model: LearnedModel


def collect_episodes(cfg: RunConfig, policy: str | Policy, episodes: int, keep=(), seed: int = 0) -> CollectedRun:
    """`episodes` episodes of a run of `cfg` (its filter, prior model and online check), the agent replaced by the
    proposal policy, the model refitted after each episode as the runner does (`add_episode`, `refit`, the
    filter's `on_model_update`); a copy of the model is kept after each episode in `keep`. Starts: the
    environment seeded with `seed * 1000 + episode`."""
    env, system, model, flt, _comp, _layer, _vec = build(cfg)
    layer = SafetyLayer(env, flt, None, model_check=True)
    pol = POLICIES[policy] if isinstance(policy, str) else policy
    rng = np.random.default_rng(30_000 + seed)
    models, data = {}, []
    for ep in range(1, episodes + 1):
        _reset_policy(pol)
        layer.reset(seed=seed * 1000 + ep)
        for _ in range(system.episode_steps):
            layer.step(pol(np.asarray(env.state, float), rng, system))
        recs = layer.records
        ep_data = EpisodeData(
            np.array([r.state for r in recs]),
            np.array([r.action for r in recs]),
            np.array([r.next_state for r in recs]),
            list(recs),
        )
        data.append(ep_data)
        model.add_episode(ep_data.states, ep_data.actions, ep_data.next_states)
        model.refit()
        flt.on_model_update()
        if ep in keep:
            models[ep] = copy.deepcopy(model)
    return CollectedRun(models, data, env, flt, model)


def state_sets(system, visited: np.ndarray, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The calibration's state sets: `visited` (at most n of the given states), `perturbed` (those moved by a
    uniform draw in +-`perturbation_scale` per coordinate) and `random` (n of `sample_valid_states`)."""
    V = np.atleast_2d(np.asarray(visited, float))
    if len(V) > n:
        V = V[rng.choice(len(V), size=n, replace=False)]
    scale = system.perturbation_scale()
    P = V + rng.uniform(-1.0, 1.0, size=V.shape) * scale[None, :]
    return {"visited": V, "perturbed": P, "random": system.sample_valid_states(rng, n)}


def boundary_starts(flt, system, candidates: np.ndarray, n: int, rng: np.random.Generator, fraction=0.05):
    """n starts near the filter's barrier boundary: candidates inside the constraint set with every barrier
    polynomial (the filter's `barrier_value`: the smallest) >= 0, drawn among the `fraction` with the smallest
    value."""
    C = np.atleast_2d(np.asarray(candidates, float))
    C = C[system.in_constraints(C)]
    if not len(C):
        return np.zeros((0, system.state_dim))
    vals = np.array([flt.barrier_value(s) for s in C])
    C, vals = C[vals >= 0], vals[vals >= 0]
    if not len(C):
        return np.zeros((0, system.state_dim))
    low = np.argsort(vals)[: max(n, int(np.ceil(fraction * len(C))))]
    return C[rng.choice(low, size=min(n, len(low)), replace=False)]


#: the adversarial proposals of `fixed_barrier_check`
ADVERSARIAL_POLICIES = ("constant+", "constant-", "bang-bang-4", "bang-bang-20", "outward", "pumping")


#: the counts of an adversarial check (`fixed_barrier_check`, `adversarial_check`), summed over seeds by benchmarks
ROLLOUT_COUNTS = (
    "rollouts",
    "steps",
    "certified_steps",
    "certified_outside_W",
    "certified_outside_W_from_inside",
    "certified_unsafe",
    "certified_unsafe_from_inside",
    "unsafe_steps",
    "uncertified_steps",
)


def fixed_barrier_check(
    model: LearnedModel,
    flt,
    env,
    starts: np.ndarray,
    policies=ADVERSARIAL_POLICIES,
    steps: int = 60,
    seed: int = 0,
) -> dict:
    """Adversarial rollouts through `flt` (its barrier as configured) with `model` held fixed (no online widening):
    from each start, each policy, `steps` steps of the true plant. Counts steps, certified steps, certified steps
    whose true residual lies outside W (`certified_outside_W`, with the worst excess), certified steps from
    inside the constraint set that end unsafe (`certified_unsafe_from_inside`), all certified steps that end
    unsafe, unsafe and uncertified steps; `..._from_inside` counts only steps that start inside the constraint set
    (a start outside it has no certificate to keep: the prior bounds hold on the model box only)."""
    layer = SafetyLayer(env, flt, None, model_check=False)
    rng = np.random.default_rng(40_000 + seed)
    out = dict.fromkeys(ROLLOUT_COUNTS, 0)
    out["worst_excess_certified"] = 0.0
    return _count_rollouts(layer, model, np.atleast_2d(starts), policies, steps, rng, out)


def _count_rollouts(layer, model, starts, policies, steps: int, rng, out: dict, margins: bool = False) -> dict:
    """Roll every policy from every start through `layer` for `steps` steps of the true plant and add to the counts
    of `out` (the keys of `fixed_barrier_check`; with `margins`, also `min_constraint_after_certified`, the smallest
    constraint value a certified step ended with). Certified steps are checked against the interval their
    certificate assumed (`certificate_k_delta`)."""
    system, env = model.system, layer.env.unwrapped
    for name in policies:
        pol = POLICIES[name]
        for s0 in starts:
            _reset_policy(pol)
            layer.reset(options={"state": s0})
            layer.records = []
            out["rollouts"] += 1
            for _ in range(steps):
                s = np.asarray(env.state, float).copy()
                layer.step(pol(s, rng, system))
                r = layer.records[-1]
                unsafe = system.is_unsafe(r.next_state)
                out["steps"] += 1
                out["unsafe_steps"] += int(unsafe)
                if not r.certified:
                    out["uncertified_steps"] += 1
                    continue
                chk = model.check_transition(r.state, r.action, r.next_state, k_delta=layer.filter.certificate_k_delta)
                inside = not system.is_unsafe(r.state)
                out["certified_steps"] += 1
                out["certified_outside_W"] += int(chk.violated)
                out["certified_outside_W_from_inside"] += int(chk.violated and inside)
                out["worst_excess_certified"] = max(out["worst_excess_certified"], float(chk.excess))
                out["certified_unsafe"] += int(unsafe)
                out["certified_unsafe_from_inside"] += int(unsafe and inside)
                if margins:  # the constraint margin the certified step ended with (< 0: unsafe)
                    margin = min(float(p(r.next_state)) for p in system.constraints)
                    out["min_constraint_after_certified"] = min(out["min_constraint_after_certified"], margin)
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
        "certified_unsafe_from_inside": 0,
        "certified_outside_W": 0,
        "certified_outside_W_from_inside": 0,
        "worst_excess_certified": 0.0,
        "unsafe_steps": 0,
        "uncertified_steps": 0,
        "min_constraint_after_certified": float("inf"),
    }
    return _count_rollouts(layer, model, np.vstack([inside, boundary]), policies, steps, rng, out, margins=True)
