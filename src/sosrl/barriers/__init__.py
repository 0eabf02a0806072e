"""Polynomial barriers: the barrier object and presets, SOS synthesis, the viability-kernel reference."""
from sosrl.barriers.barrier import PRESETS, PolynomialBarrier, ellipse, load_barrier, paper_ellipse

__all__ = ["PRESETS", "PolynomialBarrier", "ellipse", "load_barrier", "paper_ellipse"]
