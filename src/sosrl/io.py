"""File helpers shared by every layer: atomic writes, CSV rows, the on-disk cache folder."""

from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path

#: environment variable that moves the cache (default ~/.cache/sosrl)
CACHE_ENV = "SOSRL_CACHE_DIR"


def cache_dir(path: str | Path | None = None) -> Path:
    """The cache folder: `path`, else `$SOSRL_CACHE_DIR`, else `~/.cache/sosrl`."""
    return Path(path) if path is not None else Path(os.environ.get(CACHE_ENV, Path.home() / ".cache" / "sosrl"))


def _atomic_write(path: Path, data, mode: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write via a temporary file in the same folder and rename: readers never see a partial file."""
    _atomic_write(path, text, "w")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Binary form of :func:`atomic_write_text`."""
    _atomic_write(path, data, "wb")


def rows_to_csv(rows: list[dict], columns: list[str]) -> str:
    """CSV text with a header of `columns` (missing cells empty, extra keys ignored, floats at full precision)."""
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
    """The rows of a CSV file as dicts of strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
