"""Result files: atomic writes, the per-episode CSV, the per-step trace CSV, run metadata."""
from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path

EPISODE_COLUMNS = [
    "episode", "return", "max_abs_theta", "max_abs_thetadot", "unsafe_steps", "intervention_steps",
    "uncertified_steps", "filter_time_ms_mean", "wall_time_s",
    # extensions
    "filter_time_ms_p99", "fallback_steps", "solver_failures", "slack_steps", "faults_injected", "certified_area",
    "gp_points", "start_theta", "start_thetadot", "episode_time_s",
]
STEP_COLUMNS = ["episode", "step", "theta", "thetadot", "a_rl", "a_bar", "a_nom", "a_cbf", "action", "barrier",
                "margin", "intervened", "certified", "fallback", "unsafe", "filter_time_ms", "status"]


def atomic_write_text(path: Path, text: str) -> None:
    """Write via a temporary file in the same folder and rename: readers never see a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def rows_to_csv(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k, "")) for k in columns})
    return buf.getvalue()


def _fmt(v):
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, bool):
        return int(v)
    return v


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
