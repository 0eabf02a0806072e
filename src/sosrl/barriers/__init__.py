"""Polynomial barriers: the barrier object and presets, the exact safe-action oracle, SOS synthesis,
the viability-kernel reference."""

from sosrl.barriers.barrier import PolynomialBarrier, ellipse
from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.presets import load_preset, preset_names, resolve_barrier
from sosrl.barriers.synthesis import SynthesisResult, synthesize
from sosrl.barriers.viability import GridSpec, ViabilityKernel, model_kernel, true_kernel

__all__ = [
    "BarrierManager",
    "GridSpec",
    "PolynomialBarrier",
    "SynthesisResult",
    "ViabilityKernel",
    "ellipse",
    "load_preset",
    "model_kernel",
    "preset_names",
    "resolve_barrier",
    "synthesize",
    "true_kernel",
]
