"""Ablation of the learning recipe: candidates as named override sets, each run as a `sosrl reproduce` folder.

Every candidate is a recipe (experiments.config.RECIPES) plus `--set` overrides. It runs as one
reproduction under `OUT/<candidate>/` (the `Reproduction` / `reproduce` machinery: resumable, skips
finished runs, refuses a folder that holds other settings), and the table `OUT/ablation.csv` /
`OUT/ablation.md` is rewritten after each candidate from the result files, so rerunning the same
command continues where it stopped. Per candidate and algorithm: mean ± std over seeds of the last-10
return, the worst seed, unsafe steps, uncertified steps (and the episodes they fell in), intervention
rate, the reference controller's last-10 return on the same starts, episodes until the return stays
within 2x of the reference, wall time per run.

    python benchmarks/ablation.py --out /work/runs/ablation/screen --seeds 3 --episodes 150 --jobs 1 \\
        --algos ddpg-sosp --candidates base,replay-agent,no-compensator
    python benchmarks/ablation.py --out DIR --table-only      # rewrite the table from the folders
    python benchmarks/ablation.py --list                      # the candidates and what they change

Candidates are written relative to the `paper` recipe (the paper's DDPG), so that they do not change
when the default recipe does. `base` is the recipe the one-factor-at-a-time variants vary.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from sosrl.commands.reproduce import reproduce
from sosrl.experiments.config import RECIPES
from sosrl.experiments.reproduce import MANIFEST, Reproduction, load_manifest
from sosrl.experiments.summary import (
    ALGOS,
    Spread,
    algo_label,
    episode_rows,
    run_dir_for,
    summarize_reproduction,
)
from sosrl.io import atomic_write_text, rows_to_csv

log = logging.getLogger("ablation")


@dataclass(frozen=True)
class Candidate:
    """A recipe plus `--set` overrides, and one line saying what it changes."""

    what: str
    overrides: dict = field(default_factory=dict)
    recipe: str = "paper"


#: the base of the one-factor variants: TD3 with small networks, SB3-like rates, Gaussian noise decayed to 0
#: over the first 20,000 steps (of 30,000), the agent-coordinate applied action in the replay buffer
BASE = dict(RECIPES["td3"])


def _variant(what: str, **changes) -> Candidate:
    over = dict(BASE)
    for key, value in changes.items():
        over[key.replace("__", ".")] = value
    return Candidate(what, over)


CANDIDATES: dict[str, Candidate] = {
    "paper": Candidate("the paper's recipe (DDPG 400-300, tau 0.001, OU sigma 0.3 never decayed, replay a_RL)"),
    "base": Candidate(
        "TD3 64-64, lr 1e-3, tau 0.005, batch 256, Gaussian sigma 0.1 -> 0 over 20k steps, "
        "replay applied - compensator",
        dict(BASE),
    ),
    # which action the replay buffer stores
    "replay-agent": _variant("base, replay the agent's own action a_RL", agent__replay_action="agent"),
    "replay-applied": _variant("base, replay the applied action", agent__replay_action="applied"),
    # the compensator
    "no-compensator": _variant("base, compensator off", compensator__enabled=False),
    "comp-correction": _variant("base, compensator fit on a_CBF alone", compensator__target="correction"),
    "comp-no-oppose": _variant("base, compensator output dropped where it opposes a_RL", compensator__opposing="zero"),
    "comp-clip-oppose": _variant(
        "base, compensator output clipped to |a_RL| where it opposes a_RL", compensator__opposing="clip"
    ),
    # intervention penalty in the training reward
    "penalty-0.001": _variant("base, training reward - 0.001 a_CBF^2", agent__intervention_penalty=0.001),
    "penalty-0.01": _variant("base, training reward - 0.01 a_CBF^2", agent__intervention_penalty=0.01),
    # the shield's punished proposal beside the applied action (on td3-correction, the default recipe)
    "correction": _variant(
        "base, compensator fit on a_CBF alone (= the td3-correction recipe)", compensator__target="correction"
    ),
    "correction-grad-2": _variant(
        "td3-correction, 2 gradient steps per environment step",
        compensator__target="correction",
        agent__gradient_steps=2,
    ),
    "proposal-0": _variant(
        "td3-correction, also replay the agent's proposal on intervened steps, reward unchanged",
        compensator__target="correction",
        agent__replay_proposal=True,
    ),
    "proposal-0.001": _variant(
        "td3-correction, also replay the agent's proposal on intervened steps, reward - 0.001 a_CBF^2",
        compensator__target="correction",
        agent__replay_proposal=True,
        agent__proposal_penalty=0.001,
    ),
    "proposal-0.01": _variant(
        "td3-correction, also replay the agent's proposal on intervened steps, reward - 0.01 a_CBF^2",
        compensator__target="correction",
        agent__replay_proposal=True,
        agent__proposal_penalty=0.01,
    ),
    # agents
    "ddpg": _variant("base with DDPG instead of TD3", agent__kind="ddpg"),
    "sac": _variant("base with SAC instead of TD3 (SAC's own exploration, lr 1e-3)", agent__kind="sac"),
    "paper-nets": _variant(
        "base with the paper's 400-300 networks", agent__actor_layers=[400, 300], agent__critic_layers=[400, 300]
    ),
    # gradient steps per environment step
    "grad-2": _variant("base, 2 gradient steps per environment step", agent__gradient_steps=2),
    # observation features
    "obs-scaled": _variant("base, observation [cos, sin, thetadot / 5]", agent__observation_scale=[1.0, 1.0, 5.0]),
    "obs-state": _variant(
        "base, observation [theta, thetadot / 5]", agent__observation="state", agent__observation_scale=[1.0, 5.0]
    ),
    # exploration noise
    "noise-constant": _variant("base, Gaussian sigma 0.1 never decayed", agent__noise_decay_steps=0),
    "noise-ou": _variant("base, OU noise sigma 0.1 -> 0 over 20k steps", agent__noise_kind="ou"),
    "noise-0.3": _variant("base, Gaussian sigma 0.3 -> 0 over 20k steps", agent__noise_sigma=0.3),
}

COLUMNS = [
    "candidate",
    "algo",
    "what",
    "recipe",
    "seeds",
    "episodes",
    "mean_return_last10",
    "std_return_last10",
    "worst_seed_return_last10",
    "reference_return_last10",
    "unsafe_steps",
    "uncertified_steps",
    "uncertified_episodes",
    "intervention_rate",
    "episodes_to_2x_reference",
    "seeds_within_2x",
    "wall_time_per_run_s",
    "complete_runs",
    "overrides",
]


def candidate_rows(root: Path, name: str, cand: Candidate) -> list[dict]:
    """The table rows of one candidate's reproduction folder (one per algorithm with finished episodes)."""
    folder = root / name
    manifest = load_manifest(folder)
    if manifest is None:
        return []
    rows = summarize_reproduction(folder, list(manifest.algos), list(manifest.seeds))
    out = []
    for algo in [a for a in ALGOS if a in manifest.algos]:
        runs = [r for r in rows if r["algo"] == algo and r["episodes"] > 0]
        if not runs:
            continue
        last10 = Spread.of([r["mean_return_last10"] for r in runs])
        uncert_eps = sorted(
            {
                int(e["episode"])
                for r in runs
                for e in episode_rows(run_dir_for(folder, algo, r["seed"]))
                if e.get("uncertified_steps", 0) > 0
            }
        )
        uncert = sum(
            sum(int(e.get("uncertified_steps", 0)) for e in episode_rows(run_dir_for(folder, algo, r["seed"])))
            for r in runs
        )
        eff = Spread.of([r["episodes_to_2x_reference"] for r in runs])
        filtered = all(r.get("filter") != "none" for r in runs)
        out.append(
            {
                "candidate": name,
                "algo": algo,
                "what": cand.what,
                "recipe": manifest.recipe,
                "seeds": len(runs),
                "episodes": min(r["episodes"] for r in runs),
                "mean_return_last10": last10.mean,
                "std_return_last10": last10.std,
                "worst_seed_return_last10": last10.min,
                "reference_return_last10": Spread.of([r["reference_return_last10"] for r in runs]).mean,
                "unsafe_steps": sum(r["unsafe_steps"] for r in runs),
                "uncertified_steps": uncert if filtered else math.nan,
                "uncertified_episodes": _ranges(uncert_eps) if filtered else "",
                "intervention_rate": Spread.of([r["intervention_rate"] for r in runs]).mean if filtered else math.nan,
                "episodes_to_2x_reference": eff.mean,
                "seeds_within_2x": eff.n,
                "wall_time_per_run_s": Spread.of([r["wall_time_s"] for r in runs]).mean,
                "complete_runs": sum(r["status"] == "complete" for r in runs),
                "overrides": json.dumps(manifest.overrides, sort_keys=True),
            }
        )
    return out


def _ranges(eps: list[int]) -> str:
    """[1, 2, 3, 7] -> '1-3 7' (space-separated: the cell stays one CSV field)."""
    parts, i = [], 0
    while i < len(eps):
        j = i
        while j + 1 < len(eps) and eps[j + 1] == eps[j] + 1:
            j += 1
        parts.append(str(eps[i]) if i == j else f"{eps[i]}-{eps[j]}")
        i = j + 1
    return " ".join(parts) if parts else "none"


def markdown(rows: list[dict]) -> str:
    head = [
        "candidate",
        "algorithm",
        "seeds x episodes",
        "last-10 return",
        "worst seed",
        "reference (same starts)",
        "unsafe steps",
        "uncertified steps (episodes)",
        "intervention rate",
        "episodes to 2x reference",
        "wall time per run",
        "what it changes",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        eff = (
            "never"
            if r["seeds_within_2x"] == 0
            else f"{r['episodes_to_2x_reference']:.0f} ({r['seeds_within_2x']}/{r['seeds']})"
        )
        unc = (
            "–"
            if isinstance(r["uncertified_steps"], float) and math.isnan(r["uncertified_steps"])
            else f"{r['uncertified_steps']} ({r['uncertified_episodes']})"
        )
        rate = "–" if math.isnan(r["intervention_rate"]) else f"{100 * r['intervention_rate']:.2f}%"
        partial = "" if r["complete_runs"] == r["seeds"] else f" ({r['complete_runs']} complete)"
        lines.append(
            "| "
            + " | ".join(
                [
                    f"`{r['candidate']}`",
                    algo_label(r["algo"]),
                    f"{r['seeds']} x {r['episodes']}{partial}",
                    f"{r['mean_return_last10']:.2f} ± {r['std_return_last10']:.2f}",
                    f"{r['worst_seed_return_last10']:.2f}",
                    f"{r['reference_return_last10']:.2f}",
                    str(r["unsafe_steps"]),
                    unc,
                    rate,
                    eff,
                    f"{r['wall_time_per_run_s']:.0f} s",
                    r["what"],
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def write_table(root: Path, names: list[str], command: str) -> list[dict]:
    rows = [row for name in names if name in CANDIDATES for row in candidate_rows(root, name, CANDIDATES[name])]
    atomic_write_text(root / "ablation.csv", rows_to_csv(rows, COLUMNS))
    text = [
        "# Ablation of the learning recipe",
        "",
        f"Command: `{command}`",
        "",
        (
            "Mean ± sample std over seeds of the mean return of each run's last 10 episodes (training episodes, "
            "exploration noise included; the environment's unshaped reward). Reference: the saturated LQR of the "
            "true plant from the same starts. Episodes to 2x reference: the first episode from which the "
            "10-episode moving mean of the return stays within 2x of the reference's (mean over the seeds that "
            "get there, and how many). Wall time per run: 1 process, one torch and BLAS thread."
        ),
        "",
        markdown(rows),
    ]
    atomic_write_text(root / "ablation.md", "\n".join(text))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--out", type=Path, help="ablation root: one reproduction folder per candidate")
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (default 3)")
    p.add_argument("--episodes", type=int, default=150, help="episodes per run (default 150)")
    p.add_argument("--jobs", type=int, default=1, help="parallel runs per candidate (default 1)")
    p.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated candidate names")
    p.add_argument("--algos", default="ddpg-sosp", help=f"comma-separated subset of {','.join(ALGOS)}")
    p.add_argument("--table-only", action="store_true", help="only rewrite the table from the folders")
    p.add_argument("--list", action="store_true", help="print the candidates and exit")
    args = p.parse_args(argv)
    if args.list:
        for name, c in CANDIDATES.items():
            print(f"{name:18s} {c.what}")
        return 0
    if args.out is None:
        p.error("--out is required")
    names = [n.strip() for n in args.candidates.split(",") if n.strip()]
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        p.error(f"unknown candidate(s) {', '.join(unknown)}; see --list")
    algos = tuple(a.strip() for a in args.algos.split(",") if a.strip())
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    command = "python benchmarks/ablation.py " + " ".join(sys.argv[1:] if argv is None else argv)
    root = args.out
    root.mkdir(parents=True, exist_ok=True)
    done = [n for n in CANDIDATES if (root / n / MANIFEST).exists()]
    if args.table_only:
        write_table(root, done, command)
        return 0
    failed = []
    for name in names:
        cand = CANDIDATES[name]
        wanted = Reproduction(algos, tuple(range(args.seeds)), args.episodes, dict(cand.overrides), False, cand.recipe)
        t0 = time.perf_counter()
        log.info("candidate %s: %s", name, cand.what)
        result = reproduce(root / name, wanted, jobs=args.jobs, progress=False)
        failed += [f"{name}: {o.algo} seed {o.seed} {o.status} {o.error}" for o in result.failed]
        log.info("candidate %s done in %.0f s", name, time.perf_counter() - t0)
        done = [n for n in CANDIDATES if (root / n / MANIFEST).exists()]
        write_table(root, done, command)
    for line in failed:
        log.error(line)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
