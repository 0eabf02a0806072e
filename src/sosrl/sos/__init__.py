"""Thin layer over pydrake's MathematicalProgram: SOS programs, templates updated per solve, checks."""

from sosrl.sos.certificate import (
    GRAM_PSD_TOL,
    IDENTITY_TOL,
    CertificateCheck,
    box_margin,
    check_certificate,
    clip_psd,
)
from sosrl.sos.solvers import (
    FALLBACK_ORDER,
    FAULT_KINDS,
    SOLVERS,
    FaultInjector,
    SolveOutcome,
    make_solver,
    solve,
    solve_with_fallback,
    solver_options,
)
from sosrl.sos.template import SosTemplate, TemplateSolution

__all__ = [
    "FALLBACK_ORDER",
    "FAULT_KINDS",
    "GRAM_PSD_TOL",
    "IDENTITY_TOL",
    "SOLVERS",
    "CertificateCheck",
    "FaultInjector",
    "SolveOutcome",
    "SosTemplate",
    "TemplateSolution",
    "box_margin",
    "check_certificate",
    "clip_psd",
    "make_solver",
    "solve",
    "solve_with_fallback",
    "solver_options",
]
