"""The learned model's online check and its response (sosrl.models.learned, module docstring): a transition's
residual against `W(s_t)` (`check_transition`), rule 1 (`widen`: the violated direction's margin grows at once) and
the refit with rules 2 and 4 (`refit`: the margin from the last episode's excess, forgetting the data from before a
change). A mixin of `LearnedModel`, which holds the data, the GPs, the margins and the interval."""

from __future__ import annotations

import copy
import logging
from typing import Any

import numpy as np

from sosrl.models.gp import GpResidualModel
from sosrl.models.intervals import CHECK_TOL, ModelCheck

log = logging.getLogger("sosrl.models.learned")  # the model's own logger: its messages keep their source


class ResponseRules:
    """`check_transition`, `widen` and `refit` of `LearnedModel` (the attributes below are the model's)."""

    system: Any
    data: Any
    gp: Any
    gps: Any
    inputs: Any
    k: int
    k_delta: float
    learn: bool
    min_points: int
    min_halfwidth: float
    margins: np.ndarray
    margin_factor: float
    forget_on_change: bool
    n_refits: int
    n_violations: int
    n_forgets: int
    _version: int
    _last_episode: slice
    _violation_start: int | None

    margin: Any  # a property of LearnedModel
    interval: Any
    interval_arrays: Any
    _actions_for: Any

    def refit(self) -> bool:
        """Refit the GP on all stored transitions, then rules 2 and 4 of the response (module docstring).

        Returns whether a fitted GP is in use.
        """
        if not self.learn or len(self.data) < self.min_points:
            return False
        if self.k > 1:
            return self._refit_box()
        self.gp.fit(self.data.s, self.data.a, self.data.d)
        self.n_refits += 1
        self._version += 1
        old = self.margin
        excess = self._last_episode_excess(self.gp)
        start = self._violation_start
        if (
            excess > CHECK_TOL
            and self.forget_on_change
            and start is not None
            and start > 0
            and len(self.data) - start >= self.min_points
        ):
            trial = copy.deepcopy(self.gp)
            trial.fit(self.data.s[start:], self.data.a[start:], self.data.d[start:], reoptimize=True)
            trial_excess = self._last_episode_excess(trial)
            if trial_excess <= CHECK_TOL:
                log.warning(
                    "model: the refit on all data does not explain the last episode (excess %.3g) but a "
                    "refit on the %d transitions since the first violation does: the plant changed; the %d "
                    "older transitions are dropped (rule 4)",
                    excess,
                    len(self.data) - start,
                    start,
                )
                self.data.keep_from(start)
                self._last_episode = slice(max(0, self._last_episode.start - start), self._last_episode.stop - start)
                self.gp, excess = trial, trial_excess
                self.n_forgets += 1
        self.margin = self.margin_factor * excess if excess > CHECK_TOL else 0.0
        if excess <= CHECK_TOL:
            self._violation_start = None  # explained: a later violation starts a new search for a change
        if old > 0 or self.margin > 0:
            log.info(
                "model refit: margin %.4g -> %.4g (rule 2: the refitted model against the last episode)",
                old,
                self.margin,
            )
        self._version += 1
        return True

    def _refit_box(self) -> bool:
        """k > 1: refit every direction's GP on its unambiguous transitions from states inside the model box
        (module docstring; a direction with fewer than `min_points` of them keeps its prior), then rule 2 (the
        margin from the last episode's excess).

        Transitions from outside the model box (a pole that fell, a car far behind) are stored but not fitted:
        their hyperparameters made the GP overconfident inside the box (the cart-pole's QP data episode reaching
        x = 21 m, theta = 3.6 rad: 25 certified steps of 3,001 with the true term outside W at k_delta 2 over 20
        data seeds, 0 when fitted on the box's transitions only; benchmarks/adversarial.py --system cartpole)."""
        lo, hi = self.system.model_box
        inside = np.all((self.data.s >= lo) & (self.data.s <= hi), axis=1)
        for j, gp in enumerate(self.gps):
            Z, amb = self.inputs[j].features(self.data.s)
            keep = ~amb & inside
            if int(keep.sum()) >= self.min_points:
                gp.fit(Z[keep], self._actions_for(j, self.data.a[keep]), self.data.direction(j)[keep])
        self.n_refits += 1
        old = self.margins.copy()
        self.margins = np.zeros(self.k)
        self._version += 1
        sl = self._last_episode
        excess = np.zeros(self.k)  # per direction: its own margin (a residual of one direction widens that one)
        if sl.stop > sl.start:
            S, A, D = self.data.s[sl], self.data.a[sl], self.data.d[sl]
            m0, m1, half, _ = self.interval_arrays(S, margin=False)
            a = np.clip(A, self.system.action_low, self.system.action_high)
            resid = D - (m0 + np.einsum("nkm,nm->nk", m1, a))
            excess = np.max(np.maximum(np.abs(resid) - half, 0.0), axis=0)
        self.margins = np.where(excess > CHECK_TOL, self.margin_factor * excess, 0.0)
        self._version += 1
        if old.max() > 0 or self.margins.max() > 0:
            log.info(
                "model refit: margins %s -> %s (rule 2: the refitted model against the last episode)",
                np.array2string(old, precision=4),
                np.array2string(self.margins, precision=4),
            )
        return True

    def _last_episode_excess(self, gp: GpResidualModel) -> float:
        """The largest distance of the last episode's residuals outside the margin-free W of `gp`."""
        sl = self._last_episode
        S, A, D = self.data.s[sl], self.data.a[sl], self.data.d[sl]
        if not len(D):
            return 0.0
        ap = gp.affine_predict(S)
        half = np.maximum(
            self.k_delta * ap.box_std(self.system.action_low, self.system.action_high), self.min_halfwidth
        )
        a = np.clip(A, self.system.action_low, self.system.action_high)
        r = D - (ap.m0 + np.sum(ap.m1 * a, axis=1))
        return float(np.max(np.maximum(np.abs(r) - half, 0.0)))

    def _box_check(self, state, action, d) -> ModelCheck:
        """k > 1: the margin-inclusive check of the observed targets d (k,) at (state, action)."""
        d = np.asarray(d, float).reshape(self.k)
        ivs = self.interval(state)
        a = np.atleast_1d(np.asarray(action, float))
        resid = np.array([d[j] - iv.mean(a) for j, iv in enumerate(ivs)])
        half = np.array([iv.halfwidth for iv in ivs])
        excess = np.maximum(np.abs(resid) - half, 0.0)
        j = int(np.argmax(excess))
        return ModelCheck(float(d[j]), float(resid[j]), float(-half[j]), float(half[j]), j, tuple(excess.tolist()))

    # -- the online model check --------------------------------------------------------------------
    def check_transition(self, state, action, next_state, k_delta: float | None = None) -> ModelCheck:
        """The observed residual of one transition against `W(state)` (the interval the step was filtered with);
        both states wrapped (`system.wrap_state`). `k_delta` (default the model's): W at that width instead
        (the interval a filter's certificate assumed, `SafetyFilter.certificate_k_delta`)."""
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        next_state = self.system.wrap_state(np.asarray(next_state, float).reshape(-1))
        a = np.clip(np.atleast_1d(np.asarray(action, float)), self.system.action_low, self.system.action_high)
        if k_delta is not None and float(k_delta) != self.k_delta:
            d = np.atleast_1d(self.system.disturbance_target(state, a, next_state)).astype(float)
            m0, m1, half, _ = self.interval_arrays(state[None, :], k_delta=k_delta)
            resid = d - (m0[0] + m1[0] @ a)
            excess = np.maximum(np.abs(resid) - half[0], 0.0)
            j = int(np.argmax(excess))
            return ModelCheck(
                float(d[j]), float(resid[j]), float(-half[0, j]), float(half[0, j]), j, tuple(excess.tolist())
            )
        if self.k > 1:
            d = self.system.disturbance_target(np.asarray(state, float), a, np.asarray(next_state, float))
            return self._box_check(state, a, d)
        d1 = float(self.system.disturbance_target(np.asarray(state, float), a, np.asarray(next_state, float)))
        iv = self.interval(state)
        return ModelCheck(d1, d1 - iv.mean(a), -iv.halfwidth, iv.halfwidth)

    def widen(self, check: ModelCheck) -> float:
        """Rule 1 of the response: `margin += margin_factor * excess`; returns the new margin.

        Several directions: each violated direction's own margin grows by its own excess (`check.excesses`;
        a check without them widens its `direction`); `margin` is then the largest.
        """
        if not check.violated:
            return self.margin
        self.n_violations += 1
        if self._violation_start is None:
            self._violation_start = len(self.data)  # the current episode's transitions are stored from here
        if self.k > 1 and check.excesses is not None:
            ex = np.asarray(check.excesses, float)
            self.margins = self.margins + np.where(ex > CHECK_TOL, self.margin_factor * ex, 0.0)
        else:
            self.margins[check.direction] += self.margin_factor * check.excess
        self._version += 1
        log.warning(
            "model violation: residual %.4g outside [%.4g, %.4g] (excess %.3g); the step's guarantee is "
            "void; W widened by margin %.4g",
            check.residual,
            check.w_lo,
            check.w_hi,
            check.excess,
            self.margin,
        )
        return self.margin
