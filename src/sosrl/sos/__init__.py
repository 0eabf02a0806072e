"""Thin layer over pydrake's MathematicalProgram: SOS programs, templates updated per solve, checks."""
from sosrl.sos.certificate import GRAM_PSD_TOL, IDENTITY_TOL, CertificateCheck, check_certificate
from sosrl.sos.solvers import (
    FAULT_KINDS,
    SOLVERS,
    FaultInjector,
    SolveOutcome,
    make_solver,
    solve,
    solver_options,
)
from sosrl.sos.template import SosTemplate, TemplateSolution

__all__ = ["FAULT_KINDS", "GRAM_PSD_TOL", "IDENTITY_TOL", "SOLVERS", "CertificateCheck", "FaultInjector",
           "SolveOutcome", "SosTemplate", "TemplateSolution", "check_certificate", "make_solver",
           "solve", "solver_options"]
