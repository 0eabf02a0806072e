"""The yardsticks of a reproduction, computed from its result folders: reference controller and viability kernel.

Reference controller: the system's own `reference_controller()` (the pendulum and the cart-pole: the
saturated LQR law of the true plant; car-following: a plan over the rest of the episode on the true plant,
`sosrl.systems.car_following_reference`) rolled out on the true plant from every initial state a run saw (`episodes.csv`
columns `start_{state name}`), for the run's episode length, summing the environment's unshaped
reward. Per seed every algorithm starts from the same states, so one reference episode per (seed,
episode) serves all of them; `reference.csv` holds them (with the system's episode metrics of each
rollout, e.g. car-following's `min_gap`), `reference.json` their summary (the metrics reduced over every
rollout as over a run, and the controller's `method`).

Viability kernel: the largest set of the true plant that can be kept safe forever (grid dynamic
programming, `sosrl.barriers.viability`), written once per reproduction as `kernel.json` (area, grid)
and `kernel.npz` (mask), so that the report and the figures read it instead of recomputing it.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from sosrl.barriers import viability
from sosrl.experiments.config import ALGOS, DEFAULT_ENV_ID
from sosrl.experiments.summary import discover_runs
from sosrl.formats.folders import (  # noqa: F401 - the readers are part of this module's interface
    KERNEL_JSON,
    KERNEL_NPZ,
    REFERENCE_CSV,
    REFERENCE_JSON,
    episode_rows,
    load_kernel_info,
    load_reference_summary,
)
from sosrl.io import atomic_write_text, rows_to_csv
from sosrl.systems import make_system

log = logging.getLogger(__name__)

#: two runs of one seed share a start when they agree to this (they are drawn from the same seeded stream)
START_TOL = 1e-9


def system_from_config(cfg: dict):
    """The system of a run from its resolved config (`config.yaml` as a dict): `env_id` and `env` keys."""
    return make_system(cfg.get("env_id", DEFAULT_ENV_ID), cfg.get("env") or None)


def read_config(run_dir: Path) -> dict:
    """`config.yaml` of a result folder as a dict ({} when it is missing or unreadable)."""
    try:
        return yaml.safe_load((Path(run_dir) / "config.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return {}


def rollout(system, policy, start, steps: int) -> tuple[float, int, np.ndarray]:
    """(return, unsafe steps, post-step states (steps, n)) of `policy` on the true plant from `start`.

    The reward is the system's (on the pre-step state and the applied action, as the env computes it);
    an unsafe step is a post-step state that violates the constraint set, as in episodes.csv.
    """
    s = np.asarray(start, float).copy()
    total, unsafe = 0.0, 0
    states = np.empty((steps, len(s)))
    for t in range(steps):
        a = policy(s)
        total += float(system.reward(s, a))
        s = system.true_step(s, a)
        states[t] = s
        unsafe += int(system.is_unsafe(s))
    return total, unsafe, states


def rollout_return(system, policy, start, steps: int) -> tuple[float, int]:
    """(return, unsafe steps) of `policy` on the true plant from `start` over `steps` steps (`rollout`)."""
    total, unsafe, _ = rollout(system, policy, start, steps)
    return total, unsafe


@dataclass(frozen=True)
class ReferenceSummary:
    """What `reference.json` holds."""

    controller: str
    gain: list
    episode_steps: int
    seeds: dict  # seed -> {"episodes", "mean_return", "mean_return_last10", "unsafe_steps", "metrics"}
    mean_return: float  # over every (seed, episode)
    mean_return_last10: float  # mean over seeds of the mean over each seed's last 10 episodes
    unsafe_steps: int
    starts_agree: bool  # every algorithm of a seed started its episodes from the same states
    definition: str
    #: the system's episode metrics over every rollout, each reduced as over a run (the smallest min_gap, ...)
    metrics: dict = field(default_factory=dict)
    #: how the controller is computed (its `method`, or its name)
    method: str = ""

    def to_json(self) -> dict:
        return asdict(self)


def start_states(rows: list[dict], state_names) -> dict[int, np.ndarray]:
    """Episode number -> initial state, from episodes.csv rows (cells as floats) with `start_{name}` columns."""
    out = {}
    for r in rows:
        vals = [r.get(f"start_{n}", math.nan) for n in state_names]
        if not any(math.isnan(v) for v in vals):
            out[int(r["episode"])] = np.array(vals, float)
    return out


def _runs_by_seed(root: Path, algos: list[str] | None, seeds: list[int] | None) -> dict[int, list[tuple[str, Path]]]:
    """seed -> (algo, folder) of the runs with a config.yaml, the algorithms in their order."""
    order = {a: i for i, a in enumerate(ALGOS)}
    by_seed: dict[int, list[tuple[str, Path]]] = {}
    for a, s, d in discover_runs(root):
        if (algos is None or a in algos) and (seeds is None or s in seeds):
            by_seed.setdefault(s, []).append((a, d))
    return {
        seed: [(a, d) for a, d in sorted(runs, key=lambda t: order.get(t[0], len(order))) if read_config(d)]
        for seed, runs in sorted(by_seed.items())
    }


def _seed_starts(seed: int, runs: list[tuple[str, Path]], names) -> tuple[dict[int, np.ndarray], bool]:
    """Episode -> initial state of one seed's runs (the first algorithm's), and whether all runs agree."""
    starts: dict[int, np.ndarray] = {}
    agree = True
    for algo, d in runs:
        for ep, x in start_states(episode_rows(d), names).items():
            if ep not in starts:
                starts[ep] = x
            elif np.max(np.abs(starts[ep] - x)) > START_TOL:
                agree = False
                log.warning(
                    "reference: %s seed %d episode %d started from %s, another algorithm from %s",
                    algo,
                    seed,
                    ep,
                    x.tolist(),
                    starts[ep].tolist(),
                )
    return starts, agree


def _reduce_metrics(system, rows: list[dict]) -> dict[str, float]:
    """The system's episode metrics over rollout rows, each reduced as its `EpisodeMetric` says."""
    out = {}
    for m in system.episode_metrics:
        vals = [r[m.name] for r in rows if m.name in r]
        if vals:
            out[m.name] = float(min(vals) if m.reduce == "min" else max(vals))
    return out


def _seed_rollouts(system, policy, seed: int, starts: dict[int, np.ndarray]) -> tuple[list[dict], dict]:
    """reference.csv's rows of one seed (one rollout per start) and the seed's entry of reference.json."""
    rows, rets, unsafe_total = [], [], 0
    for ep in sorted(starts):
        ret, unsafe, states = rollout(system, policy, starts[ep], int(system.episode_steps))
        rets.append(ret)
        unsafe_total += unsafe
        rows.append(
            {
                "seed": seed,
                "episode": ep,
                **{f"start_{n}": float(v) for n, v in zip(system.state_names, starts[ep])},
                "return": ret,
                "unsafe_steps": unsafe,
                **system.episode_metric_values(states),
            }
        )
    summary = {
        "episodes": len(rets),
        "mean_return": float(np.mean(rets)),
        "mean_return_last10": float(np.mean(rets[-10:])),
        "unsafe_steps": unsafe_total,
        "metrics": _reduce_metrics(system, rows),
    }
    return rows, summary


def evaluate_reference(
    root: Path,
    algos: list[str] | None = None,
    seeds: list[int] | None = None,
) -> ReferenceSummary | None:
    """Roll out the reference controller from every run's starts and write `reference.csv` / `reference.json`.

    Returns None (and writes nothing) when no run has a finished episode with its start recorded.
    """
    root = Path(root)
    by_seed = _runs_by_seed(root, algos, seeds)
    first = next((d for runs in by_seed.values() for _, d in runs), None)
    if first is None:
        return None
    system = system_from_config(read_config(first))
    try:
        policy = system.reference_controller()
    except ValueError as err:
        log.warning("reference: no reference returns for the system %s (%s)", system.name, err)
        return None
    rows, summary_seeds, agree = [], {}, True
    for seed, runs in by_seed.items():
        starts, seed_agrees = _seed_starts(seed, runs, system.state_names)
        agree = agree and seed_agrees
        if starts:
            seed_rows, summary_seeds[str(seed)] = _seed_rollouts(system, policy, seed, starts)
            rows += seed_rows
    if not rows:
        return None
    metric_names = [m.name for m in system.episode_metrics]
    columns = ["seed", "episode", *[f"start_{n}" for n in system.state_names], "return", "unsafe_steps", *metric_names]
    atomic_write_text(root / REFERENCE_CSV, rows_to_csv(rows, columns))
    summary = ReferenceSummary(
        controller=getattr(policy, "name", type(policy).__name__),
        gain=np.asarray(getattr(policy, "K", []), float).tolist(),
        episode_steps=int(system.episode_steps),
        seeds=summary_seeds,
        mean_return=float(np.mean([r["return"] for r in rows])),
        mean_return_last10=float(np.mean([v["mean_return_last10"] for v in summary_seeds.values()])),
        unsafe_steps=int(sum(r["unsafe_steps"] for r in rows)),
        starts_agree=agree,
        definition=(
            "the system's reference controller on the true plant from each (seed, episode)'s initial "
            "state, over the episode length, unshaped reward"
        ),
        metrics=_reduce_metrics(system, rows),
        method=str(getattr(policy, "method", "") or getattr(policy, "name", "")),
    )
    atomic_write_text(root / REFERENCE_JSON, json.dumps(summary.to_json(), indent=2))
    return summary


# -- viability kernel --------------------------------------------------------------------------------
def write_kernel(root: Path, cfg: dict | None = None) -> dict | None:
    """Compute (or read from the cache) the true plant's viability kernel and write kernel.json / kernel.npz.

    `cfg`: a run's resolved config (its env section); default: the first run found under `root`.
    Returns the kernel.json content, or None when no run config exists or the system has no grid kernel
    (more than one input, or no `kernel_grid`).
    """
    root = Path(root)
    if cfg is None:
        for _a, _s, d in discover_runs(root):
            cfg = read_config(d)
            if cfg:
                break
    if not cfg:
        return None
    system = system_from_config(cfg)
    try:
        kern = viability.true_kernel(system)
    except (ValueError, NotImplementedError) as err:  # several inputs, or no kernel grid declared
        log.info("no viability kernel for %s: %s", system.name, err)
        return None
    info = {
        "area": float(kern.area),
        "iterations": int(kern.iterations),
        "system": system.name,
        "env_id": cfg.get("env_id", DEFAULT_ENV_ID),
        "state_names": list(system.state_names),
        "grid": {
            "lo": list(kern.grid.lo),
            "hi": list(kern.grid.hi),
            "shape": list(kern.grid.shape),
            "n_actions": kern.grid.n_actions,
        },
        "method": kern.method,
        "definition": (
            "largest subset of the constraint set the true plant can be kept in forever with "
            "inputs in the action box (grid dynamic programming; volume in the state units)"
            if kern.method == "grid viability"
            else f"states of the grid from which a backup law keeps the true plant in the constraint set "
            f"(method {kern.method}: an inner estimate of the viability kernel; volume in the "
            "state units)"
        ),
    }
    kern.save(root / KERNEL_NPZ)
    atomic_write_text(root / KERNEL_JSON, json.dumps(info, indent=2))
    return info


def load_kernel(root: Path):
    """The kernel written by `write_kernel` (a `sosrl.barriers.viability.ViabilityKernel`), or None when the
    files are missing or unreadable."""
    if load_kernel_info(root) is None:
        return None
    try:
        return viability.ViabilityKernel.load(Path(root) / KERNEL_NPZ)
    except ValueError:
        return None
