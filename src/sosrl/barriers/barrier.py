"""Polynomial control barrier functions: `C = {s : h_i(s) >= 0 for every i}` and their file format.

A barrier is one or more polynomials in the state (their intersection is the safe set), the decay
rate `gamma` of the discrete-time condition `h(s+) >= (1 - gamma) h(s)`, and a record of what it was
certified for (model, uncertainty bound, torque bound, solver). `barrier.json` holds exactly this.

## Walls: a certified step never leaves the constraint set
`with_walls(constraints)` adds the system's constraint polynomials `p_j` (the walls) that the barrier does not
already hold, each at decay rate 1: its condition is `p_j(s+) >= 0`, "the successor stays inside the
constraint set", whatever `p_j(s)` is. A wall is held when the barrier has it up to a positive factor, or, for
a slab wall `c - a x_k^2` (`|x_k| <= b`), both of its planes `1 - x_k / b`, `1 + x_k / b` (at rate 1 the same
condition). A barrier of planes (degree 1) gets a missing slab wall as its two planes, so that it stays a
polytope (the filters' exact, cheap path); any other barrier gets the wall polynomial itself.

A filter that enforces a barrier with its walls certifies only actions whose successor lies inside the
constraint set for every `w` in the model's interval, from any state. Where `C` lies inside the constraint set
(every synthesized barrier, the presets) the walls remove no action at a state of `C`: `C`'s own condition
there already keeps the successor in `C`. Where moreover every barrier polynomial lies below each wall it
lacks (the pendulum's default ellipse below `1 - theta^2`), the barrier value `min_i h_i` and the worst-case
margin at a state of `C` are the barrier's own.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sosrl.io import atomic_write_text
from sosrl.polynomial import Polynomial, coordinate_wall, plane_form, proportional, quadratic_form


@dataclass(frozen=True)
class PolynomialBarrier:
    polynomials: tuple[Polynomial, ...]
    gamma: float = 0.1
    name: str = "barrier"
    certified_for: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    gammas: tuple[float, ...] | None = None  # per-polynomial decay rates (None: gamma for every one)

    def __post_init__(self) -> None:
        if not self.polynomials:
            raise ValueError("a barrier needs at least one polynomial")
        n = {p.n_vars for p in self.polynomials}
        if len(n) != 1:
            raise ValueError(f"barrier polynomials disagree on the number of variables: {sorted(n)}")
        if not (0 < self.gamma <= 1):
            raise ValueError(f"barrier gamma must be in (0, 1], got {self.gamma}")
        object.__setattr__(self, "polynomials", tuple(self.polynomials))
        if self.gammas is not None:
            g = tuple(float(v) for v in self.gammas)
            if len(g) != len(self.polynomials):
                raise ValueError(f"barrier has {len(self.polynomials)} polynomials but {len(g)} decay rates")
            if not all(0 < v <= 1 for v in g):
                raise ValueError(f"barrier decay rates must be in (0, 1], got {g}")
            object.__setattr__(self, "gammas", g)

    @property
    def rates(self) -> np.ndarray:
        """Decay rate of each polynomial: `h_i(s+) >= (1 - rates[i]) h_i(s)`."""
        if self.gammas is None:
            return np.full(len(self.polynomials), float(self.gamma))
        return np.asarray(self.gammas, float)

    def with_gamma(self, gamma: float) -> PolynomialBarrier:
        """The same polynomials with one decay rate for all of them (an override; voids certificates)."""
        return PolynomialBarrier(self.polynomials, float(gamma), self.name, self.certified_for, self.metadata)

    @property
    def degree(self) -> int:
        """The largest degree of the barrier's polynomials (computed once: a polytope has thousands of them)."""
        cached = self.__dict__.get("_degree")
        if cached is None:
            cached = max(p.degree for p in self.polynomials)
            object.__setattr__(self, "_degree", cached)
        return cached

    def with_walls(self, constraints, rate: float = 1.0) -> PolynomialBarrier:
        """The barrier with every constraint polynomial it lacks added as a wall of decay rate `rate` (module
        docstring, 'Walls'); the same barrier when it holds them all (each, or a slab's two planes, up to a
        positive factor). `metadata["walls_added"]` counts the polynomials added."""
        if not 0 < rate <= 1:
            raise ValueError(f"wall decay rate must be in (0, 1], got {rate!r}")
        have = list(self.polynomials)
        added: list[Polynomial] = []

        def held(p: Polynomial) -> bool:
            return any(proportional(p, q) for q in have + added)

        for p in constraints:
            if p.n_vars != self.polynomials[0].n_vars:
                raise ValueError(
                    f"constraint polynomial in {p.n_vars} variables for a barrier in {self.polynomials[0].n_vars}"
                )
            wall = coordinate_wall(p)
            planes = []
            if wall is not None:
                k, b = wall
                names = p.variables or self.polynomials[0].variables
                unit = tuple(int(j == k) for j in range(p.n_vars))
                zero = tuple([0] * p.n_vars)
                planes = [Polynomial.from_terms({zero: 1.0, unit: sign / b}, names) for sign in (-1.0, 1.0)]
            if held(p) or (planes and all(held(q) for q in planes)):
                continue
            if planes and self.degree <= 1:
                added.extend(q for q in planes if not held(q))
            else:
                added.append(p)
        if not added:
            return self
        return PolynomialBarrier(
            (*self.polynomials, *added),
            self.gamma,
            self.name,
            self.certified_for,
            {**self.metadata, "walls_added": int(self.metadata.get("walls_added", 0)) + len(added)},
            (*self.rates.tolist(), *([float(rate)] * len(added))),
        )

    def values(self, x: np.ndarray) -> np.ndarray:
        """h_i(x) for each polynomial: (k,) for x (n,), (N, k) for x (N, n).

        Planes (every polynomial of degree <= 1) are evaluated at once, `h0 + x G^T`: a polytope of a hundred
        planes costs one matrix product instead of a hundred polynomial evaluations.
        """
        if self.degree <= 1:
            h0, G = self._planes()
            X = np.asarray(x, float)
            return h0 + X @ G.T
        v = np.stack([np.atleast_1d(p(x)) for p in self.polynomials], axis=-1)
        return v[0] if np.asarray(x).ndim == 1 else v

    def _planes(self) -> tuple[np.ndarray, np.ndarray]:
        """(h0 (k,), G (k, n)) of polynomials of degree <= 1, `h_i(x) = h0_i + G_i . x` (computed once)."""
        cached = self.__dict__.get("_plane_form")
        if cached is None:
            cached = plane_form(self.polynomials)
            object.__setattr__(self, "_plane_form", cached)
        return cached

    def value(self, x: np.ndarray) -> np.ndarray | float:
        """min_i h_i(x): >= 0 exactly on C."""
        v = self.values(x)
        return float(np.min(v)) if np.asarray(x).ndim == 1 else np.min(v, axis=-1)

    def contains(self, x: np.ndarray) -> np.ndarray | bool:
        return self.value(x) >= 0

    def to_json(self) -> dict:
        out = {
            "name": self.name,
            "gamma": self.gamma,
            "degree": self.degree,
            "polynomials": [p.to_json() for p in self.polynomials],
            "certified_for": self.certified_for,
            **self.metadata,
        }
        if self.gammas is not None:
            out["gammas"] = list(self.gammas)
        return out

    @classmethod
    def from_json(cls, data: dict) -> PolynomialBarrier:
        if "polynomials" not in data:
            raise ValueError("barrier file has no 'polynomials' entry")
        known = {"name", "gamma", "gammas", "degree", "polynomials", "certified_for"}
        gammas = data.get("gammas")
        return cls(
            tuple(Polynomial.from_json(p) for p in data["polynomials"]),
            float(data.get("gamma", 0.1)),
            data.get("name", "barrier"),
            dict(data.get("certified_for", {})),
            {k: v for k, v in data.items() if k not in known},
            None if gammas is None else tuple(float(v) for v in gammas),
        )

    def save(self, path: str | Path) -> None:
        atomic_write_text(Path(path), json.dumps(self.to_json(), indent=2))

    @classmethod
    def load(cls, path: str | Path) -> PolynomialBarrier:
        p = Path(path)
        try:
            return cls.from_json(json.loads(p.read_text()))
        except FileNotFoundError:
            raise ValueError(f"barrier file {p} does not exist") from None
        except json.JSONDecodeError as err:
            raise ValueError(f"barrier file {p} is not valid JSON: {err}") from None


def ellipse(P: np.ndarray, variables, gamma: float = 0.1, name: str = "ellipse", **certified_for) -> PolynomialBarrier:
    """The barrier `1 - s^T P s >= 0` in the named state variables."""
    return PolynomialBarrier((quadratic_form(P, tuple(variables)),), gamma, name, dict(certified_for))


def bound_json(v):
    """A model bound as barrier.json stores it (`certified_for`): a float for a scalar, a list for a box."""
    return float(v) if np.ndim(v) == 0 else [float(x) for x in np.ravel(np.asarray(v, float))]
