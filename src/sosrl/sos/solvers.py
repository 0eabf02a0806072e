"""Solver choice, time limits and fault-tolerant solves of Drake `MathematicalProgram`s (docs/method.md).

Clarabel is the default; CSDP and SCS are cross-checks; MOSEK only when Drake reports it available and
enabled (licensed). `solve` never raises for a solver fault: a raising solver, a solve over its time
limit, a non-success status or a non-finite solution come back as a `SolveOutcome` with `ok=False` and
the fault named, so the caller can apply its declared fallback. A seeded `FaultInjector` produces each
of these faults on purpose (and a failed a-posteriori check, kind `"check"`) for the fallback tests.

`solve_with_fallback` is the solver fallback of programs solved once (barrier synthesis): the requested
solver first, then the others of `FALLBACK_ORDER` (Clarabel -> CSDP -> SCS) when it raises or fails
numerically (Clarabel's `NumericalError` or `InsufficientProgress` when a program gets tight); a proved
infeasibility is an answer and ends the search. With `fallback_time_s` the fallbacks run under that time
limit and a solver without one (CSDP: its elimination of free variables took 210 s on one h-step program
of a training run) is skipped, so that a numerical failure costs at most that long.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import (
    ClarabelSolver,
    CommonSolverOption,
    CsdpSolver,
    MathematicalProgram,
    MathematicalProgramResult,
    MosekSolver,
    ScsSolver,
    SolutionResult,
    SolverOptions,
)

log = logging.getLogger(__name__)

SOLVERS = {"clarabel": ClarabelSolver, "csdp": CsdpSolver, "scs": ScsSolver, "mosek": MosekSolver}
#: every kind of fault the injector can produce (and `solve` / the certificate check can detect)
FAULT_KINDS = ("raise", "timeout", "nan", "status", "check")
#: SCS's primal/dual accuracy target, tight enough for the certificate checks
SCS_EPS = 1e-9
#: the solvers `solve_with_fallback` tries after the requested one, in this order
FALLBACK_ORDER = ("clarabel", "csdp", "scs")


def make_solver(name: str):
    """A Drake solver instance by name; ValueError if unknown, not built in, or not licensed."""
    key = str(name).lower()
    if key not in SOLVERS:
        raise ValueError(f"unknown SOS solver {name!r}; choose one of {sorted(SOLVERS)}")
    solver = SOLVERS[key]()
    if not solver.available():
        raise ValueError(f"SOS solver {name!r} is not available in this Drake build")
    if not solver.enabled():
        raise ValueError(f"SOS solver {name!r} is not enabled (for MOSEK: set MOSEKLM_LICENSE_FILE)")
    return solver


def solver_options(name: str, time_limit_s: float | None = None, max_threads: int = 1) -> SolverOptions:
    """Drake `SolverOptions` with the solver's own time-limit option where it has one.

    CSDP has no time limit; for every solver `solve` also compares the measured wall time to the limit.
    """
    opts = SolverOptions()
    opts.SetOption(CommonSolverOption.kMaxThreads, int(max_threads))
    key = str(name).lower()
    if key == "scs":  # first-order: its default accuracy (1e-4) fails the a-posteriori Gram check
        opts.SetOption(ScsSolver.id(), "eps_abs", SCS_EPS)
        opts.SetOption(ScsSolver.id(), "eps_rel", SCS_EPS)
        opts.SetOption(ScsSolver.id(), "max_iters", 100_000)
    if time_limit_s is not None:
        if key == "clarabel":
            opts.SetOption(ClarabelSolver.id(), "time_limit", float(time_limit_s))
        elif key == "scs":
            opts.SetOption(ScsSolver.id(), "time_limit_secs", float(time_limit_s))
        elif key == "mosek":
            opts.SetOption(MosekSolver.id(), "MSK_DPAR_OPTIMIZER_MAX_TIME", float(time_limit_s))
    return opts


class FaultInjector:
    """Seeded fault injection: each solve draws a fault with probability `rate` from `kinds`.

    Kinds: "raise" (the solver raises), "timeout" (the solve exceeds its time limit), "nan" (non-finite
    solution), "status" (non-success status), "check" (the certificate fails its a-posteriori check).
    """

    def __init__(self, rate: float = 0.0, kinds=FAULT_KINDS, seed: int = 0):
        if not (np.isfinite(rate) and 0.0 <= rate <= 1.0):
            raise ValueError(f"filter.fault_rate must be in [0, 1], got {rate!r}")
        kinds = tuple(kinds)
        bad = [k for k in kinds if k not in FAULT_KINDS]
        if bad or not kinds:
            raise ValueError(f"filter.fault_kinds must be a non-empty subset of {FAULT_KINDS}, got {kinds!r}")
        self.rate, self.kinds = float(rate), kinds
        self._rng = np.random.default_rng(seed)
        self.n_injected = 0

    def draw(self) -> str | None:
        if self.rate <= 0.0 or self._rng.random() >= self.rate:
            return None
        self.n_injected += 1
        return self.kinds[int(self._rng.integers(len(self.kinds)))]


@dataclass(frozen=True)
class SolveOutcome:
    """One solve: `ok` only for a success status with a finite solution inside the time limit."""

    ok: bool
    status: str
    solver: str
    solve_time_s: float
    x: np.ndarray | None  # the decision variables' values (prog order), None on a fault
    fault: str | None = None  # "raise" | "timeout" | "nan" | "status" | None
    injected: str | None = None  # the injected fault kind, if any (including "check", detected later)
    result: MathematicalProgramResult | None = None  # Drake's result when the solve succeeded


def _status_string(result: MathematicalProgramResult) -> str:
    det = result.get_solver_details()
    for attr in ("status", "scs_status", "return_code"):
        if hasattr(det, attr):
            return f"{result.get_solution_result().name}:{getattr(det, attr)}"
    return result.get_solution_result().name


def solve(
    prog: MathematicalProgram,
    solver,
    solver_name: str,
    options: SolverOptions | None = None,
    time_limit_s: float | None = None,
    injector: FaultInjector | None = None,
) -> SolveOutcome:
    """Solve `prog`; every solver fault is returned as `ok=False` with its kind, never raised."""
    inject = injector.draw() if injector is not None else None
    t0 = time.perf_counter()
    try:
        if inject == "raise":
            raise RuntimeError("injected solver exception")
        result = solver.Solve(prog, None, options)
    except Exception as err:
        log.debug("SOS solver %s raised: %s", solver_name, err)
        return SolveOutcome(
            False, f"exception:{type(err).__name__}", solver_name, time.perf_counter() - t0, None, "raise", inject
        )
    dt = time.perf_counter() - t0
    if inject == "timeout" or (time_limit_s is not None and dt > time_limit_s):
        return SolveOutcome(False, "time_limit", solver_name, dt, None, "timeout", inject)
    if inject == "status" or not result.is_success():
        return SolveOutcome(
            False,
            _status_string(result) if inject != "status" else "injected_status",
            solver_name,
            dt,
            None,
            "status",
            inject,
        )
    # a success needs no solver details (reading them costs about as much as the Python around the solve)
    status = result.get_solution_result().name
    x = np.asarray(result.get_x_val(), float)
    if inject == "nan":
        x = np.full_like(x, np.nan)
    if not np.all(np.isfinite(x)):
        return SolveOutcome(False, "nonfinite_solution", solver_name, dt, None, "nan", inject)
    return SolveOutcome(True, status, solver_name, dt, x, None, inject, result)


#: statuses that prove the program infeasible (or unbounded): no other solver is tried
PROVED_STATUSES = (
    SolutionResult.kInfeasibleConstraints,
    SolutionResult.kDualInfeasible,
    SolutionResult.kInfeasibleOrUnbounded,
)


#: solvers whose time limit `solver_options` can set (the others cannot be stopped once started)
TIME_LIMITED = ("clarabel", "scs", "mosek")


def solve_with_fallback(
    prog: MathematicalProgram,
    solver: str = "clarabel",
    order=FALLBACK_ORDER,
    options: SolverOptions | None = None,
    fallback_time_s: float | None = None,
) -> tuple[MathematicalProgramResult | None, str]:
    """Solve with `solver`; on an exception or a non-success status try the next solver of `order`.

    Returns `(result, name)` of the first success, else of the last failure (`(None, "none")` when no
    solver ran). A proved infeasibility (`PROVED_STATUSES`) ends the search. Solvers not built into
    this Drake are skipped. `options` (default none: each solver's own settings) apply to every solver.
    `fallback_time_s`: the fallbacks (every solver after the first) run with `solver_options(name,
    fallback_time_s)` instead, and those without a time limit (not in `TIME_LIMITED`) are skipped.
    """
    if fallback_time_s is not None and not (np.isfinite(fallback_time_s) and fallback_time_s > 0):
        raise ValueError(f"fallback_time_s must be a positive number of seconds, got {fallback_time_s!r}")
    names = [solver] + [s for s in order if s != solver]
    last: tuple[MathematicalProgramResult | None, str] = (None, "none")
    for k, name in enumerate(names):
        opts = options
        if k and fallback_time_s is not None:
            if name not in TIME_LIMITED:
                log.debug("fallback solver %s skipped: it has no time limit", name)
                continue
            opts = solver_options(name, fallback_time_s)
        s = SOLVERS[name]()
        if not s.available():
            continue
        try:
            res = s.Solve(prog, None, opts)
        except RuntimeError as err:  # e.g. CSDP refusing a trivially infeasible constraint
            log.debug("solver %s raised: %s", name, err)
            continue
        if res.is_success():
            if k:
                log.info(
                    "solver %s failed (%s); %s solved the program",
                    names[0],
                    last[0].get_solution_result() if last[0] is not None else "raised",
                    name,
                )
            return res, name
        status = res.get_solution_result()
        log.debug("solver %s failed: %s", name, status)
        last = (res, name)
        if status in PROVED_STATUSES:
            break  # a proved infeasibility is an answer, not a numerical failure
    return last
