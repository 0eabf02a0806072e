"""`sosrl plot`: figures from result folders (episode curves side by side, step traces of two episodes)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sosrl.experiments.figure_data import run_figure_inputs

HELP = "draw the episode curves and step traces of one or more result folders"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="result folders written by `sosrl train`")
    p.add_argument("--out", required=True, help="folder for the PNG figures")
    p.add_argument("--episodes", default="2,last", help="two episodes to trace, e.g. 2,150 (default 2,last)")


def run(args) -> int:
    from sosrl.plots.runs import load_episodes, plot_curves, plot_traces  # matplotlib only where figures are drawn

    dirs = [Path(d) for d in args.runs]
    for d in dirs:
        load_episodes(d)  # fails with a clear message on a folder that is not a result folder
    n_last = min(len(load_episodes(d)["episode"]) for d in dirs)
    eps = []
    for tok in args.episodes.split(","):
        tok = tok.strip()
        if tok == "last":
            eps.append(n_last)
        elif tok.isdigit() and int(tok) >= 1:
            eps.append(int(tok))
        else:
            raise ValueError(f"--episodes takes episode numbers or 'last', got {tok!r}")
    out = Path(args.out)
    inputs = [run_figure_inputs(d) for d in dirs]
    paths = plot_curves(dirs, out, inputs) + plot_traces(dirs, eps, out, inputs)
    for p in paths:
        print(p)
    return 0
