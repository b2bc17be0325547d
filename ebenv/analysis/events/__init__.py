"""Event models: a loop's trigger as event probabilities and error moments, given ``c``.

Under Bianchi's assumption every event of a loop is delivered independently with the same
probability ``c = P(delivery | event)``. Given ``c``, a trigger turns into the event
probabilities ``g[m] = P(event | m)``, ``m = 0..F`` (the paper's ``p_gamma,1..F, p_gamma,f``)
and into the second moment ``E[xtilde' M xtilde]`` of the estimation error, which the LQG
cost needs. One module per model (all take ``c`` as an array and return arrays with ``c``'s
shape in front):

* :mod:`~ebenv.analysis.events.base` -- :class:`EventModel`, :func:`error_weight`;
* :mod:`~ebenv.analysis.events.probability` -- :class:`ProbabilityModel`: events as coin
  flips (``EventProbability``, ``Always``, ``Never``), closed-form error moment;
* :mod:`~ebenv.analysis.events.grid` -- :class:`GridModel`: a ``Threshold`` on a scalar
  plant with memory ``F <= 3``, by grid integration;
* :mod:`~ebenv.analysis.events.montecarlo` -- :class:`MonteCarloModel`: a ``Threshold`` on
  any plant and memory, by reweighted single-loop paths (with standard errors);
* :mod:`~ebenv.analysis.events.interpolated` -- :class:`InterpolatedModel`: a Chebyshev
  interpolant in ``c`` of another model's event probabilities;
* :mod:`~ebenv.analysis.events.factory` -- :func:`event_models`: one model per loop from
  the triggers' :meth:`~ebenv.triggers.Trigger.analysis_model`.

The derivation is in ``docs/analysis.md``.
"""

from ebenv.analysis.events.base import EventModel, error_weight
from ebenv.analysis.events.factory import event_models, probability_models
from ebenv.analysis.events.grid import GridModel
from ebenv.analysis.events.interpolated import InterpolatedModel
from ebenv.analysis.events.montecarlo import MonteCarloModel
from ebenv.analysis.events.probability import ProbabilityModel

__all__ = [
    "EventModel",
    "GridModel",
    "InterpolatedModel",
    "MonteCarloModel",
    "ProbabilityModel",
    "error_weight",
    "event_models",
    "probability_models",
]
