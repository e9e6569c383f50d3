"""Online learners behind one interface: SOGP, ROGER (default), temporal ROGER and LWPR."""

from backend.learners.base import (
    Learner,
    LearnerConfig,
    LearnerFormatError,
    LearnerInputError,
    confidence_from_variance,
)
from backend.learners.registry import kinds, learner_class, load_learner

__all__ = [
    "Learner",
    "LearnerConfig",
    "LearnerFormatError",
    "LearnerInputError",
    "confidence_from_variance",
    "kinds",
    "learner_class",
    "load_learner",
]
