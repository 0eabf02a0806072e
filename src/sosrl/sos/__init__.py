"""Thin layer over pydrake's MathematicalProgram: the program builder (`SosProgram`), templates updated per solve
(`SosTemplate`), the one solution type (`SosSolution`) and the a-posteriori certificate checks."""

from sosrl.sos.certificate import (
    GRAM_PSD_TOL,
    IDENTITY_TOL,
    CertificateCheck,
    box_margin,
    check_certificate,
    clip_psd,
)
from sosrl.sos.program import SosProgram
from sosrl.sos.solution import SosSolution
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
    "SosProgram",
    "SosSolution",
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
