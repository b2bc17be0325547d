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
* :mod:`~ebenv.analysis.contention` -- exact resolution of one period's contention;
* :mod:`~ebenv.analysis.fixedpoint` -- the vectorised, safeguarded fixed-point solver;
* :mod:`~ebenv.analysis.network` -- the coupled network fixed point;
* :mod:`~ebenv.analysis.events` -- triggers to event probabilities and error moments, one
  module per event model;
* :mod:`~ebenv.analysis.solver` -- restarted GMRES for the grid model's window systems;
* :mod:`~ebenv.analysis.stability` -- mean-square stability and Stein-equation sums;
* :mod:`~ebenv.analysis.classes` -- loops into classes, offset configurations into problems;
* :mod:`~ebenv.analysis.perclass` -- delays, stability verdicts and LQG costs per class;
* :mod:`~ebenv.analysis.pooling` -- classes to loops and to the network;
* :mod:`~ebenv.analysis.api` -- :func:`analyze` (the steps in order) and :class:`AnalysisResult`;
* :mod:`~ebenv.analysis.optimize` -- inverse problems and threshold optimisation;
* :mod:`~ebenv.analysis.pricedloop` -- one loop with a price on transmitting (exact for scalar
  loops, a one-period bound for vector loops);
* :mod:`~ebenv.analysis.bound` -- :func:`lower_bound`, the average-rate relaxation: an LQG cost
  no policy with ``R`` attempts a period can beat.

See ``docs/analysis.md`` for the derivation and the corrections to the paper.
"""

from ebenv.analysis.api import LOCKSTEP_LIMIT, AnalysisResult, DecouplingWarning, analyze, lockstep_probability
from ebenv.analysis.bound import BOUND_NAME, BoundResult, lower_bound
from ebenv.analysis.chain import (
    attempt_probs,
    delay_pmf,
    delivery_prob,
    interdelivery_pmf,
    mean_delay,
    stationary,
)
from ebenv.analysis.events import (
    EventModel,
    GridModel,
    InterpolatedModel,
    MonteCarloModel,
    ProbabilityModel,
    event_models,
)
from ebenv.analysis.fixedpoint import FixedPointResult, solve_fixed_point
from ebenv.analysis.network import NetworkSolution, solve_network
from ebenv.analysis.optimize import optimize_threshold, thresholds_for_event_probs

__all__ = [
    "BOUND_NAME",
    "LOCKSTEP_LIMIT",
    "AnalysisResult",
    "BoundResult",
    "DecouplingWarning",
    "EventModel",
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
    "lower_bound",
    "lockstep_probability",
    "mean_delay",
    "optimize_threshold",
    "solve_fixed_point",
    "solve_network",
    "stationary",
    "thresholds_for_event_probs",
]
