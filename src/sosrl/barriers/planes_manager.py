"""A polytope certified for the learned model, re-certified and grown between episodes (docs/method.md,
'Certified planes'): the counterpart, for a one-input system on a box (the cart-pole), of the pendulum's barrier
re-synthesis (`sosrl.barriers.manager`). Selected with `barrier.method` "planes".

## The set for one model
The learned model's linear abstraction (`sosrl.barriers.polytope.linear_abstraction`) writes every step of the
model as `s+ = A s + B a + E w`, `w` = the linearization's remainder plus the model's interval, bounded per node of
a `bound_grid` grid of the constraint box. For an LQR gain `K` of `(A, B)` (`Q = I`, `R = r`) the maximal robust
output-admissible set

    O(D) = robust_admissible_set(A - B K, [diag(1 / limits); K / u_max], E, w_bar(D))

(`sosrl.control`) is robustly invariant under the backup law `a = -K s` for every `|w_j| <= w_bar_j`, and every
state of it keeps `|K s| <= u_max` and the constraint box. `w_bar` bounds the disturbance over the set itself, by
a fixed point as the pendulum's bound over C: `D_0` = the bound over the current set's nodes (the start box's
before any), `O_j = O(D_j)`, `D_{j+1}` = the bound over the nodes in or next to `O_j` (one cell of dilation,
`sosrl.barriers.manager.dilate`); `O_j` is accepted when `D_{j+1}` lies in `D_j`, otherwise `D_j` grows to hold
both, for at most `fixed_point_iters` sets. Where the data are thin the bound over a set that fills the box is too
wide for any robust set, so the box rows may be scaled down (`box_scales`: the largest scale with a fixed point
is taken, searched from the current set's). The bound grid spans the box scaled by the same factor, so a small set
has cells of its own size and its dilation reaches one such cell beyond it, not a cell of the whole box. Each LQR weight of `lqr_r` gives a set; the largest (exact volume)
is kept.

## Between episodes
`update(model)` after each refit: a new fixed point for the refitted model, and the current set re-checked for it
(`still_certified`: the refitted model's remainder about the linear system the set was certified for, bounded
over the set's nodes, inside the box it was certified for). The larger of the certified ones is the filter's set.
So the set grows as the data narrow the interval, and a refit that widens it shrinks the set rather than leaving
an uncertified one in use. When nothing is certified the last set stays and `has_certified` is False (episodes.csv
`set_certified` 0).

## Tube
After the episodes of `tube_at` a third kind of candidate is tried: the tube polytope of
`sosrl.barriers.polytope.certified_polytope` for the refitted model (its inputs free for a horizon instead of one
linear law, the convex hull of `tube_directions` boundary points closed under the tube law, every vertex with an
exact certified action for its bound `[w_lo, w_hi]`; the largest LQR weight of `lqr_r`). It reaches the saturating
moves that no single linear law makes, so with data over the set (`barrier.excite_every`, sosrl.excitation) it is
larger than the LQR sets; it has thousands of planes and takes minutes, hence only on the listed episodes, and not
while a tube polytope in use still holds (unless `tube_regrow`: then again, and the larger certified set is kept).
It is certified for its fixed point's bound widened by `tube_headroom` of its half-width per side, and kept like
any other set: while `still_certified` holds for each refitted model, or until a larger set is certified. Its backup
law is the LQR action clipped to each state's certified interval. With `tube_keep` > 0 the `tube_keep` tubes taken
before the last one stay candidates after they are replaced or lost: at each update the largest of them that still
holds for the refitted model (the same check as `still_certified`, against its own bound) is taken when it is larger
than every other certified set, so a lost tube falls back to an earlier one that holds rather than to the LQR sets.

## What the certificate says
At every state of the set the backup action `-K s` is inside the action box and, under the linear abstraction,
keeps the successor in the set for every `w` in the bound, which holds at the grid's nodes in or next to the set:
the set is control invariant for the learned model and its interval, under the same grid convention as the
pendulum's certified barrier (docs/guarantees.md). The filter enforces the set's planes at rate 1 and certifies
each step exactly for the model's interval at the state.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.polytope import (
    LinearAbstraction,
    certified_polytope,
    constraint_box,
    linear_abstraction,
    polytope_volume,
)
from sosrl.control import dlqr, robust_admissible_set
from sosrl.polynomial import halfplanes

log = logging.getLogger(__name__)

#: nodes per coordinate of the bound grid when `bound_grid` is not given
DEFAULT_NODES = 9


@dataclass
class PlanesManager:
    """Keeps the largest polytope certified for the current learned model (module docstring).

    lqr_r: the LQR input weights tried (one set each). box_scales: the fractions of the constraint box a set may
    fill, largest first (a smaller box keeps the set nearer the data, where the interval is narrow). bound_grid: nodes per state coordinate of the grid of the
    model box on which the disturbance bound is computed (None: `DEFAULT_NODES` each). fixed_point_iters: sets tried
    per weight to reach a bound that holds on the result."""

    lqr_r: tuple[float, ...] = (0.3,)
    box_scales: tuple[float, ...] = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)
    bound_grid: tuple[int, ...] | None = None
    fixed_point_iters: int = 4
    #: episodes after whose refit the tube polytope is tried besides the LQR sets (module docstring, 'Tube')
    tube_at: tuple[int, ...] = ()
    #: boundary directions of the tube polytope's hull (more: a larger set with more planes)
    tube_directions: int = 1000
    #: the tube polytope is certified for its bound widened by this fraction of its half-width per side, so that
    #: the next refits, which move the bound a little, keep it
    tube_headroom: float = 0.1
    #: a tube polytope that still holds is tried again at the next episodes of `tube_at` (it took minutes), and
    #: replaced when the new one is larger
    tube_regrow: bool = False
    #: how many tubes taken before the last one stay candidates (the most recent): when the set in use is lost or
    #: smaller, the largest of them that still holds for the refitted model is one (0: none kept)
    tube_keep: int = 0
    barrier: PolynomialBarrier | None = None
    history: list = field(default_factory=list)
    last_reason: str = ""
    #: whether the set in use is certified for the model of the last `update`
    covers_model: bool = False

    def __post_init__(self) -> None:
        if not self.lqr_r or any(not r > 0 for r in self.lqr_r):
            raise ValueError(f"barrier.lqr_r must be positive LQR weights, got {self.lqr_r}")
        if (
            not self.box_scales
            or any(not 0 < v <= 1 for v in self.box_scales)
            or list(self.box_scales) != sorted(self.box_scales, reverse=True)
        ):
            raise ValueError(f"barrier.box_scales must be fractions in (0, 1], largest first, got {self.box_scales}")
        if self.fixed_point_iters < 1:
            raise ValueError(f"barrier.fixed_point_iters must be >= 1, got {self.fixed_point_iters}")
        if any(int(e) < 1 for e in self.tube_at):
            raise ValueError(f"barrier.tube_at must list episodes >= 1, got {list(self.tube_at)}")
        if self.tube_directions < 10:
            raise ValueError(f"barrier.tube_directions must be >= 10, got {self.tube_directions}")
        if not isinstance(self.tube_regrow, bool):
            raise ValueError(f"barrier.tube_regrow must be true or false, got {self.tube_regrow!r}")
        if isinstance(self.tube_keep, bool) or not isinstance(self.tube_keep, int) or self.tube_keep < 0:
            raise ValueError(f"barrier.tube_keep must be an integer >= 0, got {self.tube_keep!r}")
        if not 0 <= self.tube_headroom <= 10:
            raise ValueError(f"barrier.tube_headroom must be in [0, 10], got {self.tube_headroom}")
        self._accepted: PolynomialBarrier | None = None
        self._episode = 0
        self._tubes: list[PolynomialBarrier] = []  # the tubes taken, oldest first (`tube_keep`)

    # -- what the runner reads -------------------------------------------------------------------
    @property
    def has_certified(self) -> bool:
        """Whether the filter's set is one this manager certified for the model it last saw."""
        return self.barrier is not None and self.barrier is self._accepted and self.covers_model

    @property
    def certified_area(self) -> float:
        """Volume of the certified set in state units (0 when none is certified)."""
        return float(self.barrier.metadata["volume"]) if self.has_certified and self.barrier is not None else 0.0

    def due(self, episode: int) -> bool:
        """Every episode: the set follows every refit (the episode is kept: `tube_at` reads it)."""
        self._episode = int(episode)
        return True

    # -- certification ---------------------------------------------------------------------------
    def _grid(self, system) -> tuple[int, ...]:
        shape = tuple(int(k) for k in (self.bound_grid or (DEFAULT_NODES,) * system.state_dim))
        if len(shape) != system.state_dim:
            raise ValueError(f"barrier.bound_grid needs {system.state_dim} node counts, got {shape}")
        return shape

    def still_certified(self, learned_model) -> bool:
        """Whether the refitted model's remainder about the set's linear system, bounded over the set's nodes, lies
        inside the bound the set was certified for."""
        if self._accepted is None or self.barrier is not self._accepted:
            return False
        return self._holds(self.barrier, learned_model)

    def _holds(self, barrier: PolynomialBarrier, learned_model) -> bool:
        """`still_certified` for any set this manager certified (its metadata)."""
        meta = barrier.metadata
        lin = linear_abstraction(
            learned_model,
            self._grid(learned_model.system),
            linearization=(np.array(meta["A"]), np.array(meta["B"])),
            box_scale=float(meta["box_scale"]),
        )
        H, b = np.array(meta["H"]), np.array(meta["b"])
        lo, hi = lin.bound(np.all(lin.nodes @ H.T <= b[None, :] + 1e-12, axis=1))
        w_bar = np.array(meta["w_bar"])
        w_lo, w_hi = np.array(meta.get("w_lo", -w_bar)), np.array(meta.get("w_hi", w_bar))
        return bool(np.all(lo >= w_lo) and np.all(hi <= w_hi))

    def _earlier_tube(self, learned_model, floor: float) -> PolynomialBarrier | None:
        """The largest tube kept from earlier (`tube_keep`), other than the one in use, larger than `floor` and
        still holding for the model; None when there is none."""
        kept = [t for t in getattr(self, "_tubes", []) if t is not self.barrier and t.metadata["volume"] > floor]
        for tube in sorted(kept, key=lambda t: -t.metadata["volume"]):
            if self._holds(tube, learned_model):
                return tube
        return None

    def _keep_tube(self, tube: PolynomialBarrier) -> None:
        tubes = getattr(self, "_tubes", [])
        if self.tube_keep > 0 and tube.metadata.get("set_kind") == "tube" and all(t is not tube for t in tubes):
            self._tubes = (tubes + [tube])[-(self.tube_keep + 1) :]  # the one taken now and `tube_keep` before it

    def initial(self, learned_model) -> PolynomialBarrier | None:
        """The first set, for the prior model (often none: the prior's interval is wide)."""
        return self.update(learned_model)

    def update(self, learned_model, recertify: bool = False) -> PolynomialBarrier | None:
        """Certify for the refitted model (module docstring): the new set when one is certified and larger than
        the current one (or the current one no longer holds), None when the current set stays (`has_certified`
        says whether it is still certified)."""
        t0 = time.perf_counter()
        system = learned_model.system
        covers = self.still_certified(learned_model)
        if not covers and self.barrier is not None and self.barrier.metadata.get("set_kind") == "tube":
            log.info(
                "planes manager: the tube polytope in use does not hold for the refitted model (its bound left the box)"
            )
        lin = linear_abstraction(learned_model, (2,) * system.state_dim)  # the model's linearization at the origin
        grids: dict[float, LinearAbstraction] = {}

        def abstraction(scale: float) -> LinearAbstraction:
            if scale not in grids:
                grids[scale] = linear_abstraction(
                    learned_model, self._grid(system), linearization=(lin.A, lin.B), box_scale=scale
                )
            return grids[scale]

        best: PolynomialBarrier | None = None
        reasons: list[str] = []
        for r in self.lqr_r:
            cand = self._largest(abstraction, system, float(r), reasons)
            if cand is not None and (best is None or cand.metadata["volume"] > best.metadata["volume"]):
                best = cand
        held = covers and self.barrier is not None and self.barrier.metadata.get("set_kind") == "tube"
        # a tube that still holds is kept, and tried again only with `tube_regrow`
        if getattr(self, "_episode", 0) in set(self.tube_at) and (not held or self.tube_regrow):
            cand = self._tube(learned_model, reasons)
            if cand is not None:
                log.info(
                    "planes manager: tube polytope after episode %d: %.3f of the box, %d planes",
                    self._episode,
                    cand.metadata["volume_fraction"],
                    len(cand.metadata["b"]),
                )
            if cand is not None and (best is None or cand.metadata["volume"] > best.metadata["volume"]):
                best = cand
        current = self.barrier.metadata["volume"] if covers and self.barrier is not None else -1.0
        floor = max(current, best.metadata["volume"] if best is not None else -1.0)
        earlier = self._earlier_tube(learned_model, floor) if self.tube_keep > 0 else None
        if earlier is not None:
            log.info("planes manager: an earlier tube polytope holds for the refitted model and is the largest set")
            best = earlier
        if best is not None and best.metadata["volume"] > current:
            self.barrier = self._accepted = best
            self.covers_model = True
            self.last_reason = ""
            self._keep_tube(best)
            self._record("restored" if best is earlier else "certified", best, t0)
            return best
        self.covers_model = covers
        if covers and self.barrier is not None:
            self._record("kept", self.barrier, t0)
            return None
        self.last_reason = "no certified set for the refitted model: " + "; ".join(reasons)
        self.history.append({"kind": "failed", "reason": self.last_reason, "time_s": time.perf_counter() - t0})
        log.warning("planes manager: %s; the filter keeps its last set (not certified)", self.last_reason)
        return None

    def _region(self, lin: LinearAbstraction, system) -> np.ndarray:
        """The nodes the first bound is taken over: the current set's, or the start box's before any."""
        if self.barrier is not None and "H" in self.barrier.metadata:
            H, b = np.array(self.barrier.metadata["H"]), np.array(self.barrier.metadata["b"])
            inside = np.all(lin.nodes @ H.T <= b[None, :] + 1e-12, axis=1)
            if inside.any():
                return inside
        lo, hi = (np.asarray(v, float) for v in system.start_box)
        return np.all((lin.nodes >= lo) & (lin.nodes <= hi), axis=1)

    def _largest(self, abstraction, system, r: float, reasons: list):
        """The set of the largest box scale with a fixed point for one LQR weight, or None (reasons appended).

        With a current set: the next larger scale first (and on up while sets are certified), then the current
        scale, then the others largest first; before any set, every scale largest first. A scale can fail both
        ways (a large box reaches where the interval is wide, a small one cannot hold the disturbance), so the
        search scans rather than bisects; it stops at the first certified set below the current scale."""
        scales = list(self.box_scales)
        cur = self.barrier.metadata.get("box_scale") if self.barrier is not None else None
        order = list(range(len(scales)))
        if cur in scales:
            k = scales.index(cur)
            order = [i for i in (k - 1, k) if i >= 0] + [i for i in order if i not in (k - 1, k)]
        found = None
        for k in order:
            try:
                cand = self._fixed_point(abstraction(scales[k]), system, r, scales[k])
            except ValueError as err:
                reasons.append(f"R = {r:g}, box x {scales[k]:g}: {err}")
                if found is not None:
                    break  # the next larger box failed after a smaller one held
                continue
            found = cand
            if k == 0 or (k - 1) in set(order[: order.index(k)]):
                break  # nothing larger left to try
            nxt = k - 1  # certified: on up while sets are certified
            while nxt >= 0:
                try:
                    found = self._fixed_point(abstraction(scales[nxt]), system, r, scales[nxt])
                except ValueError as err:
                    reasons.append(f"R = {r:g}, box x {scales[nxt]:g}: {err}")
                    break
                nxt -= 1
            break
        return found

    def _fixed_point(self, lin: LinearAbstraction, system, r: float, scale: float = 1.0) -> PolynomialBarrier:
        """The set of one LQR weight inside the constraint box scaled by `scale` (module docstring), `lin` on a grid
        of that box; ValueError without a fixed point."""
        n = system.state_dim
        u_max = float(min(-system.action_low[0], system.action_high[0]))
        K, _ = dlqr(lin.A, lin.B.reshape(n, 1), np.eye(n), np.array([[r]]))
        C = np.vstack([constraint_box(system) / float(scale), K / u_max])
        A_cl = lin.A - np.outer(lin.B, K[0])
        w_lo, w_hi = lin.bound(self._region(lin, system))
        for it in range(1, self.fixed_point_iters + 1):
            w_bar = np.maximum(-w_lo, w_hi)
            try:
                H, b = robust_admissible_set(A_cl, C, lin.E, w_bar)
            except ValueError as err:
                raise ValueError(f"set {it}, bound {np.round(w_bar, 5).tolist()}: {err}") from None
            inside = np.all(lin.nodes @ H.T <= b[None, :] + 1e-12, axis=1)
            if not inside.any():
                raise ValueError(f"the set for the bound {w_bar.tolist()} holds no grid node")
            n_lo, n_hi = lin.bound(inside)
            if np.all(n_lo >= -w_bar) and np.all(n_hi <= w_bar):
                return self._barrier(system, H, b, (lin.A, lin.B), K, r, w_bar, it, scale)
            w_lo, w_hi = np.minimum(w_lo, n_lo), np.maximum(w_hi, n_hi)
        raise ValueError(f"no fixed point of the bound within {self.fixed_point_iters} sets")

    def _tube(self, learned_model, reasons: list) -> PolynomialBarrier | None:
        """The tube polytope for the model (module docstring, 'Tube'), or None (the reason appended)."""
        system = learned_model.system
        r = float(max(self.lqr_r))
        try:
            P = certified_polytope(
                learned_model,
                self._grid(system),
                r=r,
                n_directions=self.tube_directions,
                max_iters=self.fixed_point_iters,
                seed=self._episode,
                headroom=self.tube_headroom,
                progress=_log_tube_progress,
            )
        except ValueError as err:
            reasons.append(f"tube polytope: {err}")
            log.info("planes manager: no tube polytope after episode %d: %s", self._episode, err)
            return None
        out = self._barrier(system, P.H, P.b, (P.A, P.B), P.K, r, np.maximum(-P.w_lo, P.w_hi), len(P.history), 1.0)
        out.metadata.update(set_kind="tube", w_lo=P.w_lo.tolist(), w_hi=P.w_hi.tolist(), seconds=P.seconds)
        out.certified_for.update(
            note="robustly control invariant for the learned model's linear abstraction, w in [w_lo, w_hi] over "
            "the set, under the LQR action -K s clipped to each state's certified interval (a tube polytope, "
            "sosrl.barriers.polytope.certified_polytope)",
            w_lo=P.w_lo.tolist(),
            w_hi=P.w_hi.tolist(),
        )
        return out

    @staticmethod
    def _barrier(system, H, b, AB, K, r: float, w_bar, iters: int, scale: float) -> PolynomialBarrier:
        """The set `H s <= b` as a barrier of planes with the metadata `still_certified` reads (`AB`: the
        linearization `(A, B)` it was certified about)."""
        lo, hi = (np.asarray(v, float) for v in system.model_box)
        volume = polytope_volume(H, b)
        box_volume = float(np.prod(hi - lo))
        meta = {
            "H": H.tolist(),
            "b": b.tolist(),
            "A": np.asarray(AB[0]).tolist(),
            "B": np.asarray(AB[1]).tolist(),
            "K": K.tolist(),
            "lqr_r": r,
            "w_bar": w_bar.tolist(),
            "volume": volume,
            "volume_fraction": volume / box_volume,
            "area_certified": volume,
            "bound_sets": iters,
            "box_scale": scale,
        }
        certified_for = {
            "note": "robustly control invariant under the backup law -K s for the learned model's linear abstraction, "
            "its remainder plus interval bounded over the set's grid nodes (sosrl.barriers.planes_manager)",
            "w_lo": (-w_bar).tolist(),
            "w_hi": w_bar.tolist(),
        }
        return PolynomialBarrier(
            tuple(halfplanes(H, b, system.state_names)), 1.0, "certified-planes", certified_for, meta
        )

    def _record(self, kind: str, barrier: PolynomialBarrier, t0: float) -> None:
        meta = barrier.metadata
        self.history.append(
            {
                "kind": kind,
                "volume_fraction": meta["volume_fraction"],
                "planes": len(meta["b"]),
                "lqr_r": meta["lqr_r"],
                "box_scale": meta["box_scale"],
                "w_bar": meta["w_bar"],
                "time_s": time.perf_counter() - t0,
            }
        )
        log.info("planes manager: %s set, %.3f of the box, %d planes", kind, meta["volume_fraction"], len(meta["b"]))


def _log_tube_progress(step: dict) -> None:
    """A tube polytope takes minutes: each fixed-point iteration and hull round is logged (INFO)."""
    if "round" in step:
        log.info(
            "planes manager: tube hull round %d, %d vertices, %d facets, %d failing",
            *(step[k] for k in ("round", "vertices", "facets", "failing")),
        )
    else:
        log.info("planes manager: tube bound iteration %d, %d nodes inside", step["iteration"], step["nodes_in"])
