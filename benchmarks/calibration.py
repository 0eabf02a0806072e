"""Calibration of the learned model: coverage of the true unknown term by W, for any system.

    python benchmarks/calibration.py --system NAME [--seeds 20] [--episodes 1 5 50] [--states 1000]
        [--actions 5] [--policy uniform] [--k-deltas 1 2 3] [--run DIR] [--json FILE]
    python benchmarks/calibration.py --mode grid [--seeds 5] [--grid 41 81] [--actions 13]   (two states)

`--mode trajectories` (the default), for every data seed: `max(--episodes)` episodes of a ddpg-sosp run of the
system (its config through `runner.build`: the filter, the prior model, the online check), the agent replaced
by a proposal policy (`--policy`, default uniformly random actions), the model refitted after every episode as
the runner does; after each episode count of `--episodes` (the data regimes) the model is compared with the
true plant on three state sets times `--actions` actions per coordinate of the action box (its vertices
included):

- `visited`: states of the episodes so far (at most `--states`), the states the run visits (target >= 0.99);
- `perturbed`: the same states moved by a uniform draw within the system's `perturbation_scale` per coordinate
  (car-following: 1 m on every position, 3 m/s on every speed; target >= 0.95);
- `random`: `--states` of the system's `sample_valid_states` (target >= 0.95).

Coverage is the fraction of (state, action) points where every direction's true term lies in W(s) (the filter's
interval, valid for every action, margins included), reported per k_delta with the per-direction coverage,
median half-widths, the largest excess and the fraction of states whose interval is the prior's. The prior's own
coverage (`prior_coverage`, the parameter box without the model's floor; target 1.0 per direction) is measured
on the union of the three sets. `--run DIR` instead fits the model on the first E episodes of a recorded run
(its steps.csv, next states by the true plant), one line per regime.

Prints one JSON line per seed, regime and state set, then a summary line per regime and state set (the minimum
and mean coverage over seeds at k_delta 2 against its target). `--mode grid`: the former dense-grid regimes of a
two-state system (first episodes with constant or uniform proposals, random rollouts, the reference law) over
a grid of the model box. Not run in CI; reduced versions are in tests/models/test_honest_model.py.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from sosrl.experiments.config import make_config
from sosrl.experiments.model_audit import (
    action_grid,
    box_coverage,
    collect_episodes,
    first_episode,
    grid_states,
    prior_coverage,
    residual_coverage,
    sosp_config,
    state_sets,
)
from sosrl.experiments.runner import build
from sosrl.io import read_csv
from sosrl.models.factories import reference_model
from sosrl.systems.registry import system_spec

K_DELTAS = (1.0, 2.0, 3.0)
#: the coverage targets at k_delta 2 per state set
TARGETS = {"visited": 0.99, "perturbed": 0.95, "random": 0.95}


def _round(x):
    if isinstance(x, float):
        return round(x, 5)
    if isinstance(x, list):
        return [_round(v) for v in x]
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    return x


def run_config(env_id: str, seed: int, episodes: int):
    return make_config("ddpg-sosp", seed=seed, episodes=episodes, overrides={"env_id": env_id})


def recorded_data(run_dir: Path, system, episodes: int):
    """Per episode (S, A, S1) of the first `episodes` episodes of a run's steps.csv (next states by the true plant)."""
    rows = read_csv(run_dir / "steps.csv")
    names = [f"action_{j + 1}" for j in range(system.action_dim)] if system.action_dim > 1 else ["action"]
    out = []
    for e in range(1, episodes + 1):
        ep = [r for r in rows if int(r["episode"]) == e]
        if not ep:
            break
        S = np.array([[float(r[n]) for n in system.state_names] for r in ep])
        A = np.array([[float(r[n]) for n in names] for r in ep])
        out.append((S, A, system.true_step_batch(S, A)))
    return out


def models_by_regime(args, env_id: str, seed: int):
    """(episodes E, model after E episodes, visited states (first E episodes)) for every regime of one seed."""
    keep = tuple(sorted(set(args.episodes)))
    if args.run:
        _env, system, model, *_ = build(run_config(env_id, seed, 1))
        data = recorded_data(Path(args.run), system, max(keep))
        for e, (S, A, S1) in enumerate(data, start=1):
            model.add_episode(S, A, S1)
            model.refit()
            if e in keep:
                yield e, model, np.vstack([d[0] for d in data[:e]])
        return
    run = collect_episodes(run_config(env_id, seed, max(keep)), args.policy, max(keep), keep=keep, seed=seed)
    for e in keep:
        yield e, run.models[e], np.vstack([d.states for d in run.data[:e]])


def trajectories(args) -> list[dict]:
    env_id = system_spec(args.system).env_id
    lines, cov = [], {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for e, model, visited in models_by_regime(args, env_id, seed):
            t = time.perf_counter()
            system = model.system
            rng = np.random.default_rng(50_000 + seed)
            sets = state_sets(system, visited, args.states, rng)
            A = action_grid(system, args.actions)
            for name, S in sets.items():
                res = box_coverage(model, S, A, tuple(args.k_deltas))
                line = {
                    "system": system.name,
                    "regime": f"{e} episodes" + (" (recorded)" if args.run else f" ({args.policy})"),
                    "episodes": e,
                    "seed": seed,
                    "states": name,
                    "points": len(model.data),
                    "time_s": round(time.perf_counter() - t, 2),
                    **{k: _round(v) for k, v in res.items() if k.startswith("k=")},
                }
                print(json.dumps(line), flush=True)
                lines.append(line)
                cov.setdefault((e, name), []).append(res["k=2"]["coverage_W"] if "k=2" in res else np.nan)
            if seed == args.first_seed:
                pc = prior_coverage(system, np.vstack(list(sets.values())), A)
                line = {"system": system.name, "prior_coverage": _round(pc), "episodes": e, "seed": seed}
                print(json.dumps(line), flush=True)
                lines.append(line)
    for (e, name), vals in sorted(cov.items()):
        summary = {
            "summary": f"{e} episodes / {name}",
            "system": args.system,
            "seeds": len(vals),
            "min_coverage_W_k2": round(float(np.min(vals)), 5),
            "mean_coverage_W_k2": round(float(np.mean(vals)), 5),
            "target_k2": TARGETS[name],
            "meets_target": bool(np.min(vals) >= TARGETS[name]),
        }
        print(json.dumps(summary), flush=True)
        lines.append(summary)
    return lines


# -- the dense-grid regimes of a two-state system --------------------------------------------------------------
def fitted_model(cfg, S, A, S1):
    """A model built from a run config, fitted on the transitions as the runner fits it."""
    _env, _system, model, *_ = build(cfg)
    model.add_episode(S, A, S1)
    model.refit()
    return model


def random_rollouts(system, seed: int, n_episodes: int = 5):
    rng = np.random.default_rng(seed)
    S, A, S1 = [], [], []
    for _ in range(n_episodes):
        s = system.sample_start(rng)
        for _ in range(system.episode_steps):
            a = rng.uniform(system.action_low, system.action_high)
            s1 = system.true_step(s, a)
            S.append(s), A.append(a), S1.append(s1)
            s = s1 if not system.is_unsafe(s1) else system.sample_start(rng)
    return np.array(S), np.array(A), np.array(S1)


def grid_regimes(args, env_id: str, system):
    """(name, seed, model, data states) of the dense-grid regimes."""

    def cfg(seed, extra=None):
        return sosp_config(seed, {"env_id": env_id, **(extra or {})})

    for seed in range(args.first_seed, args.first_seed + args.seeds):
        data, model, *_ = first_episode("constant+", seed, cfg(seed))
        yield "first-constant", seed, model, data.states
        data, *_ = first_episode("constant+", seed, cfg(seed, {"model.prior_bound": 1.0}), fit=False)
        yield (
            "first-constant-oldprior",
            seed,
            fitted_model(cfg(seed), data.states, data.actions, data.next_states),
            data.states,
        )
        data, model, *_ = first_episode("uniform", seed, cfg(seed))
        yield "first-uniform", seed, model, data.states
        S, A, S1 = random_rollouts(system, seed)
        yield "random-rollouts", seed, fitted_model(cfg(seed), S, A, S1), S
        _, d = reference_model(system, n_episodes=5, seed=seed)
        yield "reference", seed, fitted_model(cfg(seed), d["states"], d["actions"], d["next_states"]), d["states"]


def dense_grid(args) -> list[dict]:
    from sosrl.barriers.viability import true_kernel

    env_id = system_spec(args.system).env_id
    _env, system, *_ = build(sosp_config(0, {"env_id": env_id}))
    if system.state_dim != len(args.grid):
        raise SystemExit(f"--mode grid needs --grid with {system.state_dim} node counts for {system.name!r}")
    lo, hi = system.model_box
    S = grid_states(lo, hi, args.grid)
    A = action_grid(system, args.actions)
    inside = true_kernel(system).contains(S)
    lines, worst = [], {}
    for name, seed, model, data_states in grid_regimes(args, env_id, system):
        t = time.perf_counter()
        cov = residual_coverage(model, S, A, tuple(args.k_deltas), inside)
        line = {
            "regime": name,
            "seed": seed,
            "points": len(model.data),
            "data_box": [np.round(data_states.min(0), 3).tolist(), np.round(data_states.max(0), 3).tolist()],
            "kernel": model.gp.kernel_description if model.has_data and model.k == 1 else model.source,
            "time_s": round(time.perf_counter() - t, 2),
            **{k: _round(c) for k, c in cov.items() if k.startswith("k=")},
        }
        print(json.dumps(line), flush=True)
        lines.append(line)
        w = worst.setdefault(name, {f"k={k:g}": 1.0 for k in args.k_deltas})
        for k in w:
            w[k] = min(w[k], line[k]["coverage_W"])
    for name, w in worst.items():
        ok = w.get("k=2", 0.0) >= 0.95
        summary = {"summary": name, "min_coverage_W_over_seeds": w, "target_k2": 0.95, "meets_target": ok}
        print(json.dumps(summary), flush=True)
        lines.append(summary)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="pendulum", help="registered system name or Gymnasium id")
    ap.add_argument("--mode", choices=("trajectories", "grid"), default="trajectories")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, nargs="+", default=[1, 5, 50], help="the data regimes")
    ap.add_argument("--states", type=int, default=1000, help="states per state set")
    ap.add_argument("--actions", type=int, default=5, help="actions per coordinate of the action box")
    ap.add_argument("--policy", default="uniform", help="the data episodes' proposal policy")
    ap.add_argument("--k-deltas", type=float, nargs="+", default=list(K_DELTAS))
    ap.add_argument("--run", default=None, help="a result folder whose steps.csv gives the training data")
    ap.add_argument("--grid", type=int, nargs="+", default=[41, 81], help="--mode grid: nodes per state")
    ap.add_argument("--json", default=None, help="also write all lines to this file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    lines = trajectories(args) if args.mode == "trajectories" else dense_grid(args)
    if args.json:
        Path(args.json).write_text("\n".join(json.dumps(x) for x in lines) + "\n")


if __name__ == "__main__":
    main()
