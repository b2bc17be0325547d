"""Steady-state analysis of a network of event-triggered loops (the paper's Sections IV-V).

Each loop is a Markov chain over memory index, event and CSMA stage; Bianchi's assumption
couples the chains through one busy probability per stage, found as a fixed point. A
threshold trigger becomes event probabilities through a single-loop model of the scheduler
input, solved jointly with the fixed point. Nothing here runs the network simulator.

Modules, one job each:

* :mod:`~ebenv.analysis.chain` -- the per-loop chain: stationary distribution, reliability,
  delay distributions;
* :mod:`~ebenv.analysis.coupling` -- busy probabilities from transmission probabilities
  (synchronous, asynchronous with given offsets, averaged over offsets);
* :mod:`~ebenv.analysis.fixedpoint` -- the vectorised, safeguarded fixed-point solver;
* :mod:`~ebenv.analysis.network` -- the coupled network fixed point;
* :mod:`~ebenv.analysis.events` -- triggers to event probabilities and error moments;
* :mod:`~ebenv.analysis.api` -- :func:`analyze` and :class:`AnalysisResult`;
* :mod:`~ebenv.analysis.optimize` -- inverse problems and threshold optimisation.

See ``docs/analysis.md`` for the derivation and the corrections to the paper.
"""

from ebenv.analysis.api import AnalysisResult, analyze, event_models
from ebenv.analysis.chain import (
    attempt_probs,
    delay_pmf,
    delivery_prob,
    interdelivery_pmf,
    mean_delay,
    stationary,
)
from ebenv.analysis.events import GridModel, InterpolatedModel, MonteCarloModel, ProbabilityModel
from ebenv.analysis.fixedpoint import FixedPointResult, solve_fixed_point
from ebenv.analysis.network import NetworkSolution, solve_network
from ebenv.analysis.optimize import optimize_threshold, reliability_curve, thresholds_for_event_probs

__all__ = [
    "AnalysisResult",
    "FixedPointResult",
    "GridModel",
    "InterpolatedModel",
    "MonteCarloModel",
    "NetworkSolution",
    "ProbabilityModel",
    "analyze",
    "attempt_probs",
    "delay_pmf",
    "delivery_prob",
    "event_models",
    "interdelivery_pmf",
    "mean_delay",
    "optimize_threshold",
    "reliability_curve",
    "solve_fixed_point",
    "solve_network",
    "stationary",
    "thresholds_for_event_probs",
]
