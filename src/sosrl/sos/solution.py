"""The outcome of every SOS solve (programs and templates): the solver's outcome, the values, the a-posteriori check.

A solution is *certified* exactly when the solver succeeded and its certificate passed the a-posteriori check
(`sosrl.sos.certificate`); a failed check is a fault like any other (kind `"check"`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from sosrl.sos.certificate import CertificateCheck
from sosrl.sos.solvers import SolveOutcome


@dataclass(frozen=True)
class SosSolution:
    """One solve: solver outcome, named scalar values, Gram matrices, the certificate check (None when unchecked).

    `objective`: the maximised value (nan without an objective or on a fault); `multipliers`: the multiplier
    polynomials a program's clipped check certified (`SosProgram.add_nonnegative_on`), per certificate."""

    outcome: SolveOutcome
    values: dict  # free scalar name -> value (empty on a fault)
    grams: Mapping  # Gram matrices by key: (identity, term) for a template, an index for a program
    check: CertificateCheck | None
    objective: float = float("nan")
    multipliers: tuple = field(default=())

    @property
    def certified(self) -> bool:
        """Solver success and a passed a-posteriori check."""
        return self.outcome.ok and self.check is not None and self.check.passed

    @property
    def ok(self) -> bool:
        """The per-step templates' name of `certified`."""
        return self.certified

    @property
    def status(self) -> str:
        if not self.outcome.ok:
            return self.outcome.status
        if self.check is None:
            return "unchecked"
        if not self.check.passed:
            return f"check_failed: {self.check.reason}"
        return self.outcome.status

    @property
    def fault(self) -> str | None:
        if not self.outcome.ok:
            return self.outcome.fault
        return None if self.certified else "check"

    @property
    def result(self):
        """Drake's MathematicalProgramResult (None when the solver raised or none ran)."""
        return self.outcome.result
