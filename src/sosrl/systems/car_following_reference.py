"""The car-following reference controller: a plan over the rest of the episode on the true plant (docs/systems/car-following.md).

The other cars never see car 4: cars 2 and 3 brake on the gap to the car in front, car 5 on its distance to car 3.
From a state, the true plant's trajectories of cars 3 and 5 over the rest of the episode are therefore known
whatever car 4 does, and car 4's own dynamics are linear in its action:

    v' = (1 - kd dt) v + dt u,      p' = p + (dt (1 - kd dt) - kd dt^2 / 2) v + 1.5 dt^2 u.

The plan chooses `u_0 .. u_{N-1}` in the action box that minimise the reward's cost `sum_t v4_{t+1} max(u_t, 0)`
(the thrust, paid at the post-step speed) subject to both of car 4's post-step gaps at least `min_gap` on every
step, and at least `reward_gap` (where the reward's `500 / gap` penalty starts) softly: a gap below it costs
`GAP_SLACK_WEIGHT` x `reward_gap_penalty / min_gap` per metre. The thrust cost is bilinear in the actions
(speed x thrust); it is written as a difference of convex quadratics, `w y = (w + y)^2 / 4 - (w - y)^2 / 4`, and
minimised by the convex-concave procedure: each iteration solves the QP whose concave part is linearised at the
previous plan (a convex majorant, so the true cost never rises), until the cost changes by less than
`PLAN_RTOL`. Every QP is a Drake `MathematicalProgram` solved by Clarabel. The plan is then rolled out on
the true plant (`true_step_batch`) and checked: every post-step gap >= `min_gap` (the hard constraint carries
`SAFETY_MARGIN` metres against rounding; a plan that fails the check is re-solved with a 10x larger margin).

As a policy (`CarFollowingPlanner`, state -> action) it plans from the state it is called with and remembers the
plan's states: a later call at one of them (the deterministic true plant reaches exactly the predicted state)
returns the planned action, and any other state is re-planned from. When no plan keeps the gaps >= `min_gap`
(a start from which car 4 cannot stay safe), the fallback is the plan that maximises the smallest gap margin,
with a warning; `plan` reports which of the two it returned.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import ClarabelSolver, CommonSolverOption, MathematicalProgram, SolverOptions

from sosrl.polynomial import plane_form

log = logging.getLogger(__name__)

#: metres added to the hard gap constraint against the rounding between the QP's prediction and the true plant
SAFETY_MARGIN = 1e-6
#: the slack of a gap below the reward's penalty threshold costs this x (reward_gap_penalty / min_gap) per metre
GAP_SLACK_WEIGHT = 10.0
#: the convex-concave iterations stop when the plan's cost changes by less than this (relative) or after
#: PLAN_MAX_ITERATIONS
PLAN_RTOL = 1e-5
PLAN_MAX_ITERATIONS = 40
#: states remembered with their planned action (oldest dropped first)
CACHE_SIZE = 100_000


@dataclass(frozen=True)
class Plan:
    """A plan from one state: actions (N,), the true plant's post-step states (N, n), its reward-cost (the negated
    return over the plan), the smallest post-step gap of car 4, whether it keeps every gap >= min_gap
    (`safe`), the convex-concave iterations and `method` ("cost" or, without a safe plan, "max-margin")."""

    actions: np.ndarray
    states: np.ndarray
    cost: float
    min_gap: float
    safe: bool
    iterations: int
    method: str


class CarFollowingPlanner:
    """The reference policy of `CarFollowingSystem` (module docstring): `policy(state) -> action (1,)`."""

    name = "true-plant plan over the rest of the episode (convex-concave QP)"
    method = (
        "from each state, car 4's actions over the rest of the episode minimising the reward's thrust cost on the "
        "true plant with both gaps >= min_gap on every step (hard) and >= the reward's penalty threshold "
        "(soft), by the convex-concave procedure over QPs (Clarabel); re-planned whenever the state leaves "
        "the plan"
    )

    def __init__(self, system, barrier=None):
        """`barrier` (optional, a PolynomialBarrier of degree 1, e.g. the SOS filter's set): the plan also keeps its
        one-step conditions `h_i(s+) >= (1 - rate_i) h_i(s)` on the true plant at every step (what a filtered
        controller's certified steps satisfy: `sosrl.filters`), for the best plan inside that set."""
        self.system = system
        self.planes = None
        if barrier is not None:
            if barrier.degree > 1:
                raise ValueError(
                    f"the planner keeps the conditions of planes only, got a barrier of degree {barrier.degree}"
                )
            h0, G = plane_form(barrier.polynomials)
            self.planes = (h0, G, 1.0 - np.asarray(barrier.rates, float))
        p = system.params
        self.dt, self.kd = float(p.dt), float(p.damping)
        self.umax = float(p.max_accel)
        self.min_gap, self.reward_gap = float(p.min_gap), float(p.reward_gap)
        self.slack_weight = GAP_SLACK_WEIGHT * float(p.reward_gap_penalty) / self.min_gap
        self._cache: OrderedDict[bytes, float] = OrderedDict()
        self.plans = 0  # plans computed (the cache's misses)

    # -- policy --------------------------------------------------------------------------------------
    def __call__(self, state) -> np.ndarray:
        s = np.asarray(state, float).reshape(-1)
        key = s.tobytes()
        if key not in self._cache:
            self._remember(s, self.plan(s))
            self.plans += 1
        self._cache.move_to_end(key)
        return np.array([self._cache[key]])

    def _remember(self, s: np.ndarray, plan: Plan) -> None:
        pre = np.vstack([s[None, :], plan.states[:-1]])
        for x, u in zip(pre, plan.actions):
            self._cache[x.tobytes()] = float(u)
        while len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)

    def horizon(self, state) -> int:
        """Steps left in the episode at `state` (its time over dt, rounded); at least 1."""
        p = self.system.params
        k = round(float(state[self.system.state_names.index("t")]) / p.dt)
        return max(int(p.episode_steps) - k, 1)

    # -- the plan ------------------------------------------------------------------------------------
    def _linear_response(self, s: np.ndarray, N: int):
        """Car 4's post-step position and speed, `free + G u` (G (N, N) lower triangular), its pre-step speed
        `y0 + Gy u`, cars 3 and 5's post-step positions (N,) and every post-step state (N, n), from the true plant
        with car 4 at u = 0."""
        sysm = self.system
        X = np.empty((N, len(s)))
        x = s[None, :]
        for t in range(N):
            x = sysm.true_step_batch(x, np.zeros((1, 1)))
            X[t] = x[0]
        idx = {n: i for i, n in enumerate(sysm.state_names)}
        dt, kd = self.dt, self.kd
        alpha, cv, cu = 1.0 - kd * dt, dt * (1.0 - kd * dt) - 0.5 * kd * dt * dt, 1.5 * dt * dt
        Gv, Gp = np.zeros((N, N)), np.zeros((N, N))
        for j in range(N):  # response to a unit action at step j
            v, pos = 0.0, 0.0
            for t in range(j, N):
                u = 1.0 if t == j else 0.0
                pos, v = pos + cv * v + cu * u, alpha * v + dt * u
                Gv[t, j], Gp[t, j] = v, pos
        y0 = np.r_[s[idx["v4"]], X[:-1, idx["v4"]]]
        Gy = np.vstack([np.zeros((1, N)), Gv[:-1]])
        return X[:, idx["p4"]], Gp, X[:, idx["v4"]], Gv, y0, Gy, X[:, idx["p3"]], X[:, idx["p5"]], X

    def plan(self, state) -> Plan:
        """The plan from `state` over the rest of the episode (module docstring)."""
        s = np.asarray(state, float).reshape(-1)
        if s.shape != (self.system.state_dim,) or not np.all(np.isfinite(s)):
            raise ValueError(f"state must be {self.system.state_dim} finite values, got {np.asarray(state).tolist()}")
        N = self.horizon(s)
        lin = self._linear_response(s, N)
        rows = None if self.planes is None else self._set_rows(s, lin, N)
        margin = SAFETY_MARGIN
        for _ in range(4):
            u, iterations = self._minimise_cost(lin, N, margin, rows)
            if u is None:
                break
            plan = self._check(s, u, iterations, "cost")
            if plan.safe:
                return plan
            margin *= 10.0
        u = self._max_margin(lin, N)
        plan = self._check(s, u, 0, "max-margin")
        log.warning(
            "car-following reference: no plan from t = %.3g s keeps car 4's gaps >= %g m%s; the max-margin plan "
            "(gaps only) reaches %.4g m",
            s[self.system.state_names.index("t")],
            self.min_gap,
            "" if self.planes is None else " and the barrier's conditions",
            plan.min_gap,
        )
        return plan

    def _check(self, s: np.ndarray, u: np.ndarray, iterations: int, method: str) -> Plan:
        """Roll the actions out on the true plant: states, reward cost, smallest gap."""
        sysm = self.system
        u = np.clip(u, -self.umax, self.umax)
        X, x, cost = np.empty((len(u), len(s))), s, 0.0
        for t, a in enumerate(u):
            cost -= sysm.reward(x, [a])
            x = sysm.true_step_batch(x[None, :], np.array([[a]]))[0]
            X[t] = x
        g = float(sysm.gaps(X).min())
        return Plan(u, X, float(cost), g, bool(g >= self.min_gap), iterations, method)

    def _program(self, N: int):
        prog = MathematicalProgram()
        u = prog.NewContinuousVariables(N, "u")
        w = prog.NewContinuousVariables(N, "w")  # w >= max(u, 0): the thrust
        sig = prog.NewContinuousVariables(2 * N, "sigma")  # gap slack below the reward's threshold
        prog.AddBoundingBoxConstraint(-self.umax, self.umax, u)
        prog.AddBoundingBoxConstraint(0.0, self.umax, w)
        prog.AddBoundingBoxConstraint(0.0, np.inf, sig)
        eye = np.eye(N)
        prog.AddLinearConstraint(np.hstack([eye, -eye]), np.full(N, -np.inf), np.zeros(N), np.r_[u, w])
        return prog, u, w, sig

    def _gap_rows(self, lin, N: int):
        """The front and back gaps as `c + D u` (2N rows)."""
        p4, Gp, _, _, _, _, p3, p5, _ = lin
        return np.r_[p3 - p4, p4 - p5], np.vstack([-Gp, Gp])

    def _set_rows(self, s: np.ndarray, lin, N: int) -> tuple[np.ndarray, np.ndarray]:
        """The barrier's one-step conditions along the plan as `A u >= lb` (P N rows): `h(s_{t+1}) - k h(s_t) >= 0`
        with `h(x) = h0 + G x`, `k = 1 - rate`, car 4's post-step position and speed linear in u."""
        assert self.planes is not None
        h0, G, k = self.planes
        _, Gp, _, Gv, _, _, _, _, X = lin
        idx = {n: i for i, n in enumerate(self.system.state_names)}
        gp, gv = G[:, idx["p4"]], G[:, idx["v4"]]  # (P,)
        h_free = h0[None, :] + X @ G.T  # (N, P): h of the post-step states with car 4 at u = 0
        J = gp[None, :, None] * Gp[:, None, :] + gv[None, :, None] * Gv[:, None, :]  # (N, P, N): d h_t / d u
        before_free = np.vstack([(h0 + G @ s)[None, :], h_free[:-1]])
        before_J = np.concatenate([np.zeros((1, *J.shape[1:])), J[:-1]], axis=0)
        A = J - k[None, :, None] * before_J
        lb = -(h_free - k[None, :] * before_free)
        return A.reshape(-1, N), lb.reshape(-1)

    def _minimise_cost(self, lin, N: int, margin: float, rows=None):
        """The convex-concave procedure (module docstring), with the barrier's conditions `rows` (`_set_rows`) when
        given; (actions, iterations), or (None, 0) when the hard constraints are infeasible."""
        _, _, _, _, y0, Gy, _, _, _ = lin
        c, D = self._gap_rows(lin, N)
        alpha, dt = 1.0 - self.kd * self.dt, self.dt
        solver, options = ClarabelSolver(), SolverOptions()
        options.SetOption(CommonSolverOption.kMaxThreads, 1)
        prog, u, w, sig = self._program(N)
        prog.AddLinearConstraint(D, self.min_gap + margin - c, np.full(2 * N, np.inf), u)
        prog.AddLinearConstraint(
            np.hstack([D, np.eye(2 * N)]), self.reward_gap + margin - c, np.full(2 * N, np.inf), np.r_[u, sig]
        )
        prog.AddLinearCost(np.full(2 * N, self.slack_weight), 0.0, sig)
        if rows is not None:
            prog.AddLinearConstraint(rows[0], rows[1] + margin, np.full(len(rows[1]), np.inf), u)
        # alpha w_t y_t with y = y0 + Gy u: alpha/4 (w + y)^2 - alpha/4 (w - y)^2, the concave part linearised at
        # the previous plan (only the linear term changes between iterations)
        M = np.hstack([Gy, np.eye(N)])  # w + y = M [u; w] + y0
        L = np.hstack([-Gy, np.eye(N)])  # w - y = L [u; w] - y0
        Q = 0.5 * alpha * M.T @ M + 2.0 * dt * np.diag(np.r_[np.zeros(N), np.ones(N)])
        quad = prog.AddQuadraticCost(Q, np.zeros(2 * N), np.r_[u, w], is_convex=True)
        u_bar, w_bar = np.zeros(N), np.zeros(N)
        prev = np.inf
        for it in range(1, PLAN_MAX_ITERATIONS + 1):
            d_bar = w_bar - (y0 + Gy @ u_bar)
            quad.evaluator().UpdateCoefficients(Q, 0.5 * alpha * M.T @ y0 - 0.5 * alpha * L.T @ d_bar)
            res = solver.Solve(prog, None, options)
            if not res.is_success():
                if it == 1:
                    return None, 0
                log.warning(
                    "car-following reference: QP %d failed (%s); keeping the previous plan",
                    it,
                    res.get_solution_result().name,
                )
                return u_bar, it - 1
            u_bar = np.asarray(res.GetSolution(u), float)
            w_bar = np.maximum(u_bar, 0.0)
            y = y0 + Gy @ u_bar
            cost = float(np.sum(w_bar * (alpha * y + dt * w_bar))) + self.slack_weight * float(
                np.sum(np.maximum(self.reward_gap - c - D @ u_bar, 0.0))
            )
            log.debug("ccp %d %.9g", it, cost)
            if abs(prev - cost) <= PLAN_RTOL * max(abs(cost), 1.0):
                return u_bar, it
            prev = cost
        return u_bar, PLAN_MAX_ITERATIONS

    def _max_margin(self, lin, N: int) -> np.ndarray:
        """The actions that maximise the smallest gap margin over the plan (the fallback)."""
        c, D = self._gap_rows(lin, N)
        prog = MathematicalProgram()
        u = prog.NewContinuousVariables(N, "u")
        tau = prog.NewContinuousVariables(1, "tau")
        prog.AddBoundingBoxConstraint(-self.umax, self.umax, u)
        prog.AddLinearConstraint(np.hstack([D, -np.ones((2 * N, 1))]), -c, np.full(2 * N, np.inf), np.r_[u, tau])
        prog.AddLinearCost(np.r_[np.zeros(N), -1.0], 0.0, np.r_[u, tau])
        res = ClarabelSolver().Solve(prog)
        if not res.is_success():
            raise RuntimeError(f"car-following reference: the max-margin LP failed ({res.get_solution_result().name})")
        return np.asarray(res.GetSolution(u), float)
