"""Polynomial barriers: the barrier object and presets, SOS synthesis, the viability-kernel reference."""
from sosrl.barriers.barrier import PRESETS, PolynomialBarrier, ellipse, load_barrier, paper_ellipse
from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.synthesis import SynthesisResult, pendulum_model, synthesize
from sosrl.barriers.viability import GridSpec, ViabilityKernel, model_kernel, true_plant_kernel

__all__ = ["PRESETS", "BarrierManager", "GridSpec", "PolynomialBarrier", "SynthesisResult", "ViabilityKernel",
           "ellipse", "load_barrier", "model_kernel", "paper_ellipse", "pendulum_model", "synthesize",
           "true_plant_kernel"]
