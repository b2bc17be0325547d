"""The batched engine: plant, dual predictor, CSMA contention, observer, controller, statistics."""

from ebenv.core.engine import NetworkEngine, StepResult
from ebenv.core.observation import Observation, ObservationSpec

__all__ = ["NetworkEngine", "Observation", "ObservationSpec", "StepResult"]
