"""Result and reproduction folders: file names, the layout `runs/{algo}/seed_{k}/`, and readers of their files.

A result folder holds `run.json`, `episodes.csv` and `steps.csv` (columns: `sosrl.experiments.results`); a
reproduction folder keeps its runs as `runs/{algo}/seed_{k}/` beside the reference controller's returns
(`reference.csv`, `reference.json`) and the true plant's kernel (`kernel.json`, `kernel.npz`), all written by
`sosrl.experiments`. Every reader here returns an empty value for a missing or unreadable file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from sosrl.io import read_csv

#: files a reproduction keeps its reference controller's returns in (written by experiments.reference)
REFERENCE_CSV = "reference.csv"
REFERENCE_JSON = "reference.json"
#: the true plant's viability kernel (or reference set) of a reproduction: its summary and its mask
KERNEL_JSON = "kernel.json"
KERNEL_NPZ = "kernel.npz"
#: sample efficiency: the factor of the reference's return and the moving-mean window (summary.csv's
#: `episodes_to_2x_reference` and the sample-efficiency figure)
WITHIN_FACTOR = 2.0
WITHIN_WINDOW = 10


def csv_float(value) -> float:
    """A CSV cell as a float; empty or unparsable cells are NaN."""
    if value is None:
        return math.nan
    if isinstance(value, (int, float)):
        return float(value)
    text = str(value).strip()
    if text == "" or text.lower() in ("none", "nan"):
        return math.nan
    try:
        return float(text)
    except ValueError:
        return math.nan


def read_json(path: Path) -> dict | None:
    """A JSON file's content, or None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def read_run_json(run_dir: Path) -> dict:
    """`run.json` of a result folder, or {} when it is missing or unreadable."""
    path = Path(run_dir) / "run.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def run_dir_for(root: Path, algo: str, seed: int) -> Path:
    """Where a reproduction keeps one run: `root/runs/{algo}/seed_{seed}`."""
    return Path(root) / "runs" / algo / f"seed_{seed}"


def episode_rows(run_dir: Path) -> list[dict]:
    """The rows of `episodes.csv` with every cell as a float (NaN where empty), in episode order."""
    path = Path(run_dir) / "episodes.csv"
    if not path.exists():
        return []
    rows = [{k: csv_float(v) for k, v in r.items()} for r in read_csv(path)]
    return sorted(rows, key=lambda r: r.get("episode", 0.0))


def step_rows(run_dir: Path) -> dict[float, list[dict]]:
    """steps.csv rows grouped by episode (cells as floats), each episode in step order ({} without steps.csv)."""
    path = Path(run_dir) / "steps.csv"
    if not path.exists():
        return {}
    grouped: dict[float, list[dict]] = {}
    for r in read_csv(path):
        row = {k: csv_float(v) for k, v in r.items()}
        grouped.setdefault(row.get("episode", math.nan), []).append(row)
    for rows in grouped.values():
        rows.sort(key=lambda r: r.get("step", 0.0))
    return grouped


def moving_mean(values: list[float], window: int = WITHIN_WINDOW) -> list[float]:
    """Mean over the last min(window, j) values, for j = 1..n."""
    out, total = [], 0.0
    for j, v in enumerate(values):
        total += v
        if j >= window:
            total -= values[j - window]
        out.append(total / min(window, j + 1))
    return out


def load_reference_returns(root: Path) -> dict[int, dict[int, float]]:
    """seed -> episode -> the reference controller's return, from a reproduction's reference.csv ({} if none)."""
    path = Path(root) / REFERENCE_CSV
    if not path.exists():
        return {}
    out: dict[int, dict[int, float]] = {}
    for r in read_csv(path):
        out.setdefault(int(r["seed"]), {})[int(r["episode"])] = csv_float(r["return"])
    return out


def load_reference_summary(root: Path) -> dict | None:
    """`reference.json` of a reproduction folder as a dict, or None."""
    return read_json(Path(root) / REFERENCE_JSON)


def load_kernel_info(root: Path) -> dict | None:
    """`kernel.json` of a reproduction folder, or None."""
    return read_json(Path(root) / KERNEL_JSON)
