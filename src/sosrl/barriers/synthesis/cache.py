"""The synthesis cache: from-scratch results stored by the hash of the model and the configuration."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Sequence
from pathlib import Path

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.synthesis.config import RoundRecord, SynthesisConfig, SynthesisResult
from sosrl.barriers.viability import model_fingerprint
from sosrl.io import atomic_write_text, cache_dir
from sosrl.polynomial import Polynomial

log = logging.getLogger(__name__)

#: options added after the first cached results: dropped from the key at their default so earlier keys stay valid
_KEY_DEFAULTS = {
    "wall_gamma": None,
    "regions": 1,
    "region_split": (0.8, 1.2),
    "backup_law": "auto",
    "lift_degree": 1,
    "lqr_weights": None,
    "volume_samples": 32768,
    "uncertainty": "auto",
}


def model_hash(model, constraints: Sequence[Polynomial] = ()) -> str:
    """A stable hash of a PolynomialModel and the constraint polynomials."""
    extra = json.dumps([p.to_json() for p in constraints], sort_keys=True)
    return hashlib.sha256((model_fingerprint(model) + extra).encode()).hexdigest()[:20]


def cache_key(model, constraints, cfg: SynthesisConfig, scale) -> str:
    """The key of a from-scratch synthesis; `scale` is the resolved coordinate scale (part of the key)."""
    d = dataclasses.asdict(cfg)
    d.pop("budget_s")
    d.pop("max_rounds")
    d["coordinate_scale"] = tuple(float(v) for v in scale)
    for k, default in _KEY_DEFAULTS.items():  # options added later: keys of earlier results stay valid
        if d.get(k) == default:
            d.pop(k)
    return hashlib.sha256(
        (model_hash(model, constraints) + json.dumps(d, sort_keys=True, default=str) + "v1").encode()
    ).hexdigest()[:20]


def _cache_path(key: str, cache) -> Path | None:
    if cache is False:
        return None
    return cache_dir(None if cache is True else cache) / "barriers" / f"{key}.json"


def cache_load(key: str, cache) -> SynthesisResult | None:
    path = _cache_path(key, cache)
    if path is None or not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        barrier = PolynomialBarrier.from_json(data["barrier"])
        ctrl = barrier.metadata["backup_controller"]
        if "pieces" in ctrl:
            controller = (
                Polynomial.from_json(ctrl["pieces"][0]["numerator"]),
                Polynomial.from_json(ctrl["denominator"]),
            )
        else:
            controller = (Polynomial.from_json(ctrl["numerator"]), Polynomial.from_json(ctrl["denominator"]))
        hist = tuple(RoundRecord(**r) for r in data["history"])
        return SynthesisResult(
            barrier, float(data["area"]), int(data["rounds"]), hist, controller, float(data["time_s"]), True, "cached"
        )
    except (OSError, KeyError, ValueError, TypeError) as err:
        log.warning("ignoring unreadable synthesis cache %s: %s", path, err)
        return None


def cache_store(key: str, result: SynthesisResult, cache) -> None:
    path = _cache_path(key, cache)
    if path is None or result.barrier is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "barrier": result.barrier.to_json(),
        "area": result.area,
        "rounds": result.rounds,
        "time_s": result.time_s,
        "history": [dataclasses.asdict(r) for r in result.history],
    }
    atomic_write_text(path, json.dumps(data))
