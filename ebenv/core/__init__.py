"""The batched engine and its parts.

* :mod:`ebenv.core.engine`: :class:`NetworkEngine`, the public entry point (plant, dual
  predictor, observer, controller, divergence, and the two frame loops);
* :mod:`ebenv.core.timeline`: where each loop's attempts fall in an asynchronous frame;
* :mod:`ebenv.core.slots`: :class:`SlotCode` and the slot recorder used for rendering;
* :mod:`ebenv.core.blend`: exact masked copies at memory speed;
* :mod:`ebenv.core.observation`: the observation layout and views;
* :mod:`ebenv.core.stats`: statistics accumulators with confidence intervals.
"""

from ebenv.core.engine import NetworkEngine, StepResult, offset_batchable
from ebenv.core.observation import Observation, ObservationSpec
from ebenv.core.slots import SlotCode, SlotRecorder

__all__ = [
    "NetworkEngine",
    "Observation",
    "ObservationSpec",
    "SlotCode",
    "SlotRecorder",
    "StepResult",
    "offset_batchable",
]
