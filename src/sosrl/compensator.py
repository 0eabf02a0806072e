"""The compensator `abar_phi(s)`: an MLP that learns the accumulated CBF corrections (Cheng et al. 2019).

Targets at the states where they were applied (`target`): "total", `abar_phi_old(s_t) + a_CBF(s_t)`,
the whole correction made on top of the RL action at that step (Cheng et al.'s accumulated
correction), or "correction", `a_CBF(s_t)` alone. Fit between episodes with scikit-learn's
`MLPRegressor` on a bounded, most-recent set; prediction is an exact numpy forward pass.

`opposing` decides what the layer adds where the compensator's output opposes the actor's action
(`abar_phi * a_RL < 0`, per component): "allow" the output as is, "zero" nothing, "clip" at most
`|a_RL|` (so `a_RL + abar_phi` keeps the actor's sign or is zero).
"""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPRegressor

TARGETS = ("total", "correction")
OPPOSING = ("allow", "zero", "clip")


def limit_opposing(a_bar: np.ndarray, a_rl: np.ndarray, mode: str) -> np.ndarray:
    """The compensator output the layer adds for `mode` (module docstring), per action component."""
    a_bar, a_rl = np.asarray(a_bar, float), np.asarray(a_rl, float)
    if mode == "allow":
        return a_bar
    opposed = a_bar * a_rl < 0
    if mode == "zero":
        return np.where(opposed, 0.0, a_bar)
    if mode == "clip":
        return np.where(opposed, np.sign(a_bar) * np.minimum(np.abs(a_bar), np.abs(a_rl)), a_bar)
    raise ValueError(f"compensator.opposing must be one of {', '.join(OPPOSING)}; got {mode!r}")


class Compensator:
    def __init__(
        self,
        state_dim: int,
        action_dim: int = 1,
        hidden_layers=(30, 20),
        max_points: int = 4000,
        max_iter: int = 200,
        learning_rate_init: float = 1e-3,
        max_output: float | np.ndarray = np.inf,
        seed: int = 0,
        state_scale=None,
        target: str = "total",
        opposing: str = "allow",
    ):
        if target not in TARGETS:
            raise ValueError(f"compensator.target must be one of {', '.join(TARGETS)}; got {target!r}")
        if opposing not in OPPOSING:
            raise ValueError(f"compensator.opposing must be one of {', '.join(OPPOSING)}; got {opposing!r}")
        self.target, self.opposing = target, opposing
        self.state_dim, self.action_dim = state_dim, action_dim
        self.hidden_layers = tuple(hidden_layers)
        self.max_points = int(max_points)
        self.max_iter = int(max_iter)
        self.lr = float(learning_rate_init)
        self.max_output = np.asarray(max_output, float) if np.ndim(max_output) else float(max_output)
        self.seed = int(seed)
        self.scale = np.ones(state_dim) if state_scale is None else np.asarray(state_scale, float)
        self.S = np.zeros((0, state_dim))
        self.Y = np.zeros((0, action_dim))
        self._weights: list[tuple[np.ndarray, np.ndarray]] | None = None
        self._net: MLPRegressor | None = None
        self.n_fits = 0

    @property
    def is_fitted(self) -> bool:
        return self._weights is not None

    def add(self, states, targets) -> None:
        self.S = np.vstack([self.S, np.atleast_2d(states)])[-self.max_points :]
        self.Y = np.vstack([self.Y, np.asarray(targets, float).reshape(-1, self.action_dim)])[-self.max_points :]

    def add_episode(self, states, a_bar, a_cbf) -> None:
        """Add one episode's targets (`target`) from the layer's records: states (T, n), a_bar, a_cbf (T, m)."""
        a_bar = np.asarray(a_bar, float).reshape(-1, self.action_dim)
        a_cbf = np.asarray(a_cbf, float).reshape(-1, self.action_dim)
        self.add(states, a_bar + a_cbf if self.target == "total" else a_cbf)

    def fit(self) -> bool:
        """Refit on the stored (state, target) pairs; whether the output changed.

        When every stored target is zero (no correction left in the window) the fit is the zero function: the
        output is zero until targets return, and the next fit starts from a new network (the last one's
        weights would carry the old corrections into it).
        """
        if len(self.S) < 10:
            return False
        if not np.any(np.abs(self.Y) > 1e-9):
            if self._weights is None:
                return False
            self._weights, self._net = None, None
            return True
        if self._net is None:
            net = MLPRegressor(
                hidden_layer_sizes=self.hidden_layers,
                activation="tanh",
                learning_rate_init=self.lr,
                max_iter=self.max_iter,
                random_state=self.seed,
                early_stopping=False,
                warm_start=True,
            )
        else:  # continue from the last weights: the targets change little between episodes
            net = self._net
            net.set_params(max_iter=max(1, self.max_iter // 4))
        self._net = net
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            net.fit(self.S / self.scale, self.Y if self.action_dim > 1 else self.Y[:, 0])
        self._weights = [(W.copy(), b.copy()) for W, b in zip(net.coefs_, net.intercepts_)]
        self.n_fits += 1
        return True

    def predict(self, state: np.ndarray) -> np.ndarray:
        """abar_phi(s) (m,), clipped to +-max_output (a number or one per component; a run gives the action box's
        half-width unless `compensator.max_output` says otherwise); zero before the first fit and while every target
        is zero."""
        if self._weights is None:
            return np.zeros(self.action_dim)
        x = np.asarray(state, float).reshape(1, -1) / self.scale
        for W, b in self._weights[:-1]:
            x = np.tanh(x @ W + b)
        W, b = self._weights[-1]
        y = (x @ W + b).reshape(-1)
        return np.clip(y, -self.max_output, self.max_output)

    def output(self, state: np.ndarray, a_rl: np.ndarray) -> np.ndarray:
        """What the layer adds to the actor's action `a_rl` at `state`: `predict` limited by `opposing`."""
        return limit_opposing(self.predict(state), a_rl, self.opposing)
