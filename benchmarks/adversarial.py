"""Adversarial check of the certificates on the true plant, for any system and for the SOS and the QP filter.

    python benchmarks/adversarial.py --system NAME [--seeds 20] [--filters sos qp] [--episodes 1]
        [--data uniform] [--policies ...] [--steps 60] [--inside 5] [--boundary 10] [--json FILE]

For every data seed and filter: `--episodes` episodes of a run of the filter's algorithm (ddpg-sosp for `sos`,
ddpg-qp for `qp`: its config, prior model and online check) whose agent is replaced by a data policy (`--data`:
uniformly random actions, or a constant one), the model refitted after each as the runner does. Then, with
the model held fixed (no online widening, so the certificates are tested as issued), adversarial but legal
proposal policies (`--policies`: full action up and down, bang-bang with 4- and 20-step periods, outward,
pumping; sosrl.experiments.model_audit) from `--inside` starts of the system's start distribution and
`--boundary` starts near the filter's barrier (states of the data trajectories moved by the system's
perturbation scale, and random valid states, inside the barrier with the smallest barrier values), `--steps`
steps each, on the true plant. Counted: certified steps whose true unknown term lies outside W
(`certified_outside_W`, target 0; `certified_outside_W_from_inside` those that start inside the constraint set),
certified steps from inside the constraint set that end unsafe (`certified_unsafe_from_inside`, target 0), all
certified steps that end unsafe, unsafe and uncertified steps.

A filter whose run re-synthesizes its barrier after the data (the pendulum's ddpg-sosp) is checked as that run
would be: the barrier re-synthesized for the fitted model (BarrierManager.update warm-started from the system's
preset), starts inside and on the boundary of the certified set (`adversarial_check`; `--data` then also takes
`constant+`, and `--data-prior-bound` / `--barrier` as before). The former pendulum audit is
`--system pendulum --filters sos --data constant+ uniform --policies constant- constant+ outward pumping`.

Prints one JSON line per seed, filter and data policy, and a total line per filter and data policy. Not run in
CI; a reduced version is in tests/models/test_model_check.py.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
from json_lines import add_output_options, line_writer

from sosrl.config.text import parse_overrides
from sosrl.experiments.config import make_config
from sosrl.experiments.model_audit import (
    ADVERSARIAL_POLICIES,
    ROLLOUT_COUNTS,
    adversarial_check,
    boundary_starts,
    collect_episodes,
    fixed_barrier_check,
)
from sosrl.systems.registry import system_spec

ALGOS = {"sos": "ddpg-sosp", "qp": "ddpg-qp"}
TOTALS = ROLLOUT_COUNTS


def fixed_check(args, env_id: str, flt_name: str, data_policy: str, seed: int) -> dict:
    """One seed of the fixed-barrier check (module docstring)."""
    cfg = make_config(
        ALGOS[flt_name], seed=seed, episodes=args.episodes, overrides={"env_id": env_id, **parse_overrides(args.set)}
    )
    run = collect_episodes(cfg, data_policy, args.episodes, seed=seed)
    system, model, flt = run.model.system, run.model, run.filter
    rng = np.random.default_rng(20_000 + seed)
    inside = np.array([system.sample_start(rng) for _ in range(args.inside)]).reshape(-1, system.state_dim)
    visited = np.vstack([d.states for d in run.data])
    scale = system.perturbation_scale()
    moved = visited + rng.uniform(-1.0, 1.0, visited.shape) * scale[None, :]
    candidates = np.vstack([moved, system.sample_valid_states(rng, 4 * len(visited))])
    boundary = boundary_starts(flt, system, candidates, args.boundary, rng)
    res = fixed_barrier_check(
        model, flt, run.env, np.vstack([inside, boundary]), tuple(args.policies), steps=args.steps, seed=seed
    )
    return {
        "mode": "fixed barrier",
        "barrier": getattr(getattr(flt, "barrier", None), "name", flt.name),
        "data_certified_steps": int(sum(d.certified_steps for d in run.data)),
        "data_steps": int(sum(len(d.states) for d in run.data)),
        "starts_inside": len(inside),
        "starts_boundary": len(boundary),
        "k_delta": model.k_delta,
        **res,
    }


def resynthesis_check(args, env_id: str, data_policy: str, seed: int) -> dict:
    """One seed of the re-synthesis check (module docstring: the pendulum's ddpg-sosp)."""
    over = None if args.data_prior_bound is None else {"model.prior_bound": args.data_prior_bound}
    cfg = make_config("ddpg-sosp", seed=seed, episodes=1, overrides={"env_id": env_id})
    res = adversarial_check(
        data_policy,
        seed,
        policies=tuple(args.policies),
        n_inside=args.inside,
        n_boundary=args.boundary,
        steps=args.steps,
        cfg=cfg,
        data_overrides=None if over is None else {"env_id": env_id, **over},
        barrier=args.barrier,
    )
    return {"mode": "re-synthesized barrier", **res}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="pendulum", help="registered system name or Gymnasium id")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--filters", nargs="+", choices=sorted(ALGOS), default=["sos", "qp"])
    ap.add_argument("--episodes", type=int, default=1, help="data episodes before the check (fixed barriers)")
    ap.add_argument("--data", nargs="+", default=["uniform"], help="the data episodes' proposal policies")
    ap.add_argument("--policies", nargs="+", default=list(ADVERSARIAL_POLICIES))
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--inside", type=int, default=5)
    ap.add_argument("--boundary", type=int, default=10)
    ap.add_argument(
        "--data-prior-bound",
        type=float,
        default=None,
        help="re-synthesis check: the data episode under a uniform prior (e.g. 1.0: the pendulum's narrow data)",
    )
    ap.add_argument(
        "--barrier",
        default="resynthesized",
        help="re-synthesis check: 'resynthesized' (as the run) or a preset name of the system",
    )
    add_output_options(ap, "config override of the checked runs (repeatable), e.g. filter.certify_k_delta=3")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    env_id = system_spec(args.system).env_id
    emit = line_writer(args.json)
    totals: dict[tuple, dict] = {}

    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for flt_name in args.filters:
            cfg = make_config(ALGOS[flt_name], overrides={"env_id": env_id, **parse_overrides(args.set)})
            resynth = flt_name == "sos" and bool(cfg.barrier.get("resynthesize"))
            for d in args.data:
                t = time.perf_counter()
                if resynth:
                    res = resynthesis_check(args, env_id, d, seed)
                else:
                    res = fixed_check(args, env_id, flt_name, d, seed)
                res = {"system": args.system, "filter": flt_name, "data_policy": d, "seed": seed, **res}
                res["time_s"] = round(time.perf_counter() - t, 1)
                emit(res)
                tot = totals.setdefault((flt_name, d), {**dict.fromkeys(TOTALS, 0), "seeds": 0, "worst_excess": 0.0})
                tot["seeds"] += 1
                for k in TOTALS:
                    tot[k] += int(res.get(k, 0))
                tot["worst_excess"] = max(tot["worst_excess"], float(res.get("worst_excess_certified", 0.0)))
    for (flt_name, d), tot in totals.items():
        emit(
            {
                "total": f"{args.system} / {flt_name} / data {d}",
                "episodes": args.episodes,
                "policies": args.policies,
                **tot,
                "meets_target": tot["certified_outside_W"] == 0 and tot["certified_unsafe_from_inside"] == 0,
            }
        )


if __name__ == "__main__":
    main()
