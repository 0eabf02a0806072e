"""Calibration of the learned model: coverage of the true residual by W over a dense grid of the constraint set.

    python benchmarks/calibration.py [--seeds 5] [--run DIR --run-episodes 1 10 150] [--json FILE]

For each data regime and seed, the model is fitted as a ddpg-sosp run fits it (its config through
`runner.build`), then compared with the true plant on a grid of the model box (the constraint set
|theta| <= 1 times |thetadot| <= 20 for the pendulum; 41 x 81 states) times 13 actions of the torque box:
the fraction of (state, action) points where `|d_true - mean| <= half(s)` for the filter's interval W
(one half-width valid for every action) and for the pointwise interval `mean -+ k std(s, a)`, at
k_delta 1, 2 and 3, with W's half-widths, overall and inside the true plant's viability kernel.

Data regimes:
- `first-constant`: one first episode with a constant proposal (+15 throughout), default model;
- `first-constant-oldprior`: the same proposal under the former uniform prior (model.prior_bound = 1.0),
  whose filter let the +15 through: data in a narrow strip (theta in [0.06, 0.22]);
- `first-uniform`: one first episode with uniformly random proposals;
- `random-rollouts`: 5 episodes of the true plant under uniformly random torques from the start
  distribution (an episode restarts when it leaves the constraint set);
- `reference`: the noisy linear law of `reference_model` (5 episodes);
- `training-E`: the first E episodes' transitions of a recorded run (`--run DIR`, its steps.csv).

Prints one JSON line per regime and seed, then a summary line per regime (the minimum coverage over
seeds). Not run in CI; a reduced version is in tests/test_honest_model.py (slow tier).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.viability import true_kernel
from sosrl.experiments.model_audit import (
    action_grid,
    first_episode,
    grid_states,
    residual_coverage,
    sosp_config,
)
from sosrl.experiments.runner import build
from sosrl.io import read_csv
from sosrl.models.learned import reference_model

K_DELTAS = (1.0, 2.0, 3.0)


def fitted_model(seed: int, S, A, S1):
    """A model built from the default ddpg-sosp config, fitted on the transitions as the runner fits it."""
    _env, _system, model, *_ = build(sosp_config(seed))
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


def training_data(run_dir: Path, episodes: int, system):
    """(S, A, S1) of the first `episodes` episodes of a run's steps.csv (next state by the true step)."""
    rows = [r for r in read_csv(run_dir / "steps.csv") if int(r["episode"]) <= episodes]
    S = np.array([[float(r[n]) for n in system.state_names] for r in rows])
    A = np.array([[float(r["action"])] for r in rows])
    return S, A, system.true_step_batch(S, A)


def regimes(args, system):
    """(name, seed) -> model, for every regime and seed."""
    for seed in range(args.seeds):
        data, model, *_ = first_episode("constant+", seed)
        yield "first-constant", seed, model, data.states
        data, _, *_ = first_episode("constant+", seed, sosp_config(seed, {"model.prior_bound": 1.0}), fit=False)
        yield (
            "first-constant-oldprior",
            seed,
            fitted_model(seed, data.states, data.actions, data.next_states),
            data.states,
        )
        data, model, *_ = first_episode("uniform", seed)
        yield "first-uniform", seed, model, data.states
        S, A, S1 = random_rollouts(system, seed)
        yield "random-rollouts", seed, fitted_model(seed, S, A, S1), S
        _, d = reference_model(system, n_episodes=5, seed=seed)
        yield "reference", seed, fitted_model(seed, d["states"], d["actions"], d["next_states"]), d["states"]
    if args.run:
        for e in args.run_episodes:
            S, A, S1 = training_data(Path(args.run), e, system)
            yield f"training-{e}", 0, fitted_model(0, S, A, S1), S


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--run", default=None, help="a ddpg-sosp result folder whose steps.csv gives training data")
    ap.add_argument("--run-episodes", type=int, nargs="+", default=[1, 10, 150])
    ap.add_argument("--grid", type=int, nargs=2, default=[41, 81])
    ap.add_argument("--actions", type=int, default=13)
    ap.add_argument("--json", default=None, help="also write all lines to this file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    _env, system, *_ = build(sosp_config(0))
    lo, hi = system.model_box
    S = grid_states(lo, hi, args.grid)
    A = action_grid(system, args.actions)
    inside = true_kernel(system).contains(S)
    lines, worst = [], {}
    for name, seed, model, data_states in regimes(args, system):
        t = time.perf_counter()
        cov = residual_coverage(model, S, A, K_DELTAS, inside)
        line = {
            "regime": name,
            "seed": seed,
            "points": len(model.data),
            "data_box": [np.round(data_states.min(0), 3).tolist(), np.round(data_states.max(0), 3).tolist()],
            "kernel": model.gp.kernel_description if model.has_data else "prior",
            "time_s": round(time.perf_counter() - t, 2),
            **{k: {kk: round(v, 4) for kk, v in c.items()} for k, c in cov.items() if k.startswith("k=")},
        }
        print(json.dumps(line), flush=True)
        lines.append(line)
        w = worst.setdefault(name, {f"k={k:g}": 1.0 for k in K_DELTAS})
        for k in w:
            w[k] = min(w[k], line[k]["coverage_W"])
    for name, w in worst.items():
        summary = {"summary": name, "min_coverage_W_over_seeds": w, "target_k2": 0.95, "meets_target": w["k=2"] >= 0.95}
        print(json.dumps(summary), flush=True)
        lines.append(summary)
    if args.json:
        Path(args.json).write_text("\n".join(json.dumps(x) for x in lines) + "\n")


if __name__ == "__main__":
    main()
