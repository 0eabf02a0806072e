"""Adversarial rollouts of the model audits (sosrl.experiments.model_audit): certified steps checked against the
true plant with the model held fixed.

- `fixed_barrier_check`: adversarial proposals (full throttle, full brake, bang-bang with 4- and 20-step periods,
  outward, pumping) from given starts (of the start distribution, near the barrier's planes: `boundary_starts`),
  through a filter (SOS or QP) with the model held fixed; certified steps whose true residual lies outside W,
  certified steps from inside the constraint set that end unsafe.
- `adversarial_check`: after a first episode, the barrier re-synthesized as the run would (the ddpg-sosp preset's
  BarrierManager, warm-started from the system's preset: `resynthesize`); then adversarial but legal proposal
  policies from starts inside and on the boundary of the certified set (`set_starts`), through the SOS filter with
  the model held fixed (no online widening, so the certificates are tested as issued). Counted: certified steps
  that end unsafe on the true plant, and certified steps whose true residual lies outside W.
"""

from __future__ import annotations

import numpy as np

from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.presets import resolve_barrier
from sosrl.experiments.audit_episodes import first_episode, refit_on, sosp_config
from sosrl.experiments.audit_policies import POLICIES, reset_policy
from sosrl.experiments.config import RunConfig
from sosrl.experiments.runner import build
from sosrl.layer import SafetyLayer
from sosrl.models.learned import LearnedModel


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
    out: dict[str, float] = dict.fromkeys(ROLLOUT_COUNTS, 0)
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
            reset_policy(pol)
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
            edge: list[slice | int] = [slice(None)] * len(shape)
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
        env, _sys, model, flt, _c, _l, _v = build(cfg)
        refit_on(model, flt, data)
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
