"""Models: Chebyshev interpolant of the smooth part, GP of the unknown term, the learned interval model."""

from sosrl.chebyshev import ChebyshevModel
from sosrl.models.gp import GpResidualModel, Prediction
from sosrl.models.learned import LearnedModel, TransitionStore, k_delta_probability

__all__ = ["ChebyshevModel", "GpResidualModel", "LearnedModel", "Prediction", "TransitionStore", "k_delta_probability"]
