"""File helpers shared by every layer: atomic writes, CSV rows, the on-disk cache folder and its keys and arrays."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

log = logging.getLogger(__name__)

#: environment variable that moves the cache (default ~/.cache/sosrl)
CACHE_ENV = "SOSRL_CACHE_DIR"


def cache_dir(path: str | Path | None = None) -> Path:
    """The cache folder: `path`, else `$SOSRL_CACHE_DIR`, else `~/.cache/sosrl`."""
    return Path(path) if path is not None else Path(os.environ.get(CACHE_ENV, Path.home() / ".cache" / "sosrl"))


def cache_key(data) -> str:
    """A stable 20-hex-digit key of JSON-able `data` (keys sorted; other objects by `str`), for cache file names.

    >>> cache_key({"b": 1, "a": [0.5]}) == cache_key({"a": [0.5], "b": 1})
    True
    """
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:20]


def cached_arrays(
    path: Path | None,
    compute: Callable[[], dict[str, np.ndarray]],
    what: str,
    valid: Callable[[dict[str, np.ndarray]], bool] | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of the .npz file at `path`, or `compute()`'s, written there (atomically: processes sharing the
    cache never read a partial file). A file that cannot be read, or that `valid` rejects, is logged (as a `what`
    cache) and replaced; one that cannot be written is logged. `path` None: no cache, `compute()` only."""
    if path is not None and path.exists():
        try:
            with np.load(path) as z:
                arrays = {k: np.array(z[k]) for k in z.files}
            if valid is None or valid(arrays):
                return arrays
            log.warning("ignoring a %s cache that does not fit: %s", what, path)
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
            log.warning("ignoring unreadable %s cache %s: %s", what, path, err)
    arrays = compute()
    if path is not None:
        buf = io.BytesIO()
        np.savez_compressed(buf, **cast(dict[str, Any], arrays))
        try:
            atomic_write_bytes(path, buf.getvalue())
        except OSError as err:  # a read-only cache folder costs the next process the computation, nothing else
            log.warning("could not write the %s cache %s: %s", what, path, err)
    return arrays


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
