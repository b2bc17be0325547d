"""Monte-Carlo evaluation of a trigger policy on a network, with confidence intervals."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ebenv.config import NetworkConfig
from ebenv.core.engine import NetworkEngine
from ebenv.core.observation import Observation
from ebenv.core.stats import RunningStats
from ebenv.outputs import plain

__all__ = ["SimulationResult", "simulate"]

Trigger = Callable[[Observation], np.ndarray]


@dataclass
class SimulationResult:
    """Steady-state statistics of a simulated network; ``ci[name]`` is the 95% half-width.

    Attributes:
        reliability: ``P(delta_k = 1)`` over all loops; ``reliability_per_loop``: per loop.
        busy_prob: per stage ``r = 1..R``: the fraction of stage-r attempts that collided.
        event_prob: ``P(event)`` by ``m = min(d_{k-1}, memory_bins)``, ``m = 0..memory_bins``;
            with the default ``memory_bins = F`` these are the paper's
            ``p_gamma_1 .. p_gamma_F, p_gamma_f``.
        delay_pmf: ``P(d_k = z)`` for ``z = 0 .. max_delay`` (the last bin holds the tail),
            ``d_k`` the periods since the last delivery after period k's outcome.
        mean_delay: ``E[d_k]`` (exact, not from the truncated histogram).
        lqg_cost: mean stage cost ``x'Q1x + u'Q2u`` over loops; ``lqg_cost_per_loop``.
        event_rate: fraction of samples that were events; ``event_rate_per_loop``.
    """

    reliability: float
    reliability_per_loop: np.ndarray
    busy_prob: np.ndarray
    event_prob: np.ndarray
    delay_pmf: np.ndarray
    mean_delay: float
    lqg_cost: float
    lqg_cost_per_loop: np.ndarray
    event_rate: float
    event_rate_per_loop: np.ndarray
    ci: dict[str, Any] = field(default_factory=dict)
    n_networks: int = 0
    n_periods: int = 0
    burn_in: int = 0
    seed: int | None = None
    trigger: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary: every statistic, its ``ci`` half-width and the run settings."""
        return {k: plain(getattr(self, k)) for k in self.__dataclass_fields__}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), allow_nan=True)


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def simulate(
    config: NetworkConfig,
    trigger: Trigger,
    n_networks: int = 64,
    n_periods: int = 2000,
    seed: int | None = None,
    burn_in: int = 100,
    *,
    memory_bins: int | None = None,
    max_delay: int = 50,
    progress: bool = False,
) -> SimulationResult:
    """Simulate ``n_networks`` independent copies of ``config`` under ``trigger``.

    Args:
        config: the network.
        trigger: a batched trigger (``ebenv.triggers`` or a learned one).
        n_networks: independent networks simulated together (``>= 1``).
        n_periods: recorded sampling periods per network (``>= 1``), after ``burn_in``.
        seed: seed of the run's generator; the same seed gives the same result.
        burn_in: periods discarded at the start (``>= 0``).
        memory_bins: bin event probabilities by ``min(d_{k-1}, memory_bins)``; default the
            configured memory ``F`` (or 8 when memory is unlimited). ``memory_bins=1`` gives
            the two numbers of the paper's Table 1 for any ``F``.
        max_delay: last bin of the delay histogram (``>= 1``).
        progress: show a progress bar.
    """
    n_networks = _check_int("n_networks", n_networks, 1)
    n_periods = _check_int("n_periods", n_periods, 1)
    burn_in = _check_int("burn_in", burn_in, 0)
    max_delay = _check_int("max_delay", max_delay, 1)
    if memory_bins is None:
        memory_bins = config.memory if config.memory is not None else 8
    memory_bins = _check_int("memory_bins", memory_bins, 0)
    if not callable(trigger):
        raise ValueError(f"trigger must be callable (Observation -> decisions), got {type(trigger).__name__}")
    engine = NetworkEngine(config, n_networks, seed=seed)
    stats = RunningStats(config.M, n_networks, config.channel.R, n_periods, memory_bins, max_delay)
    steps = range(burn_in + n_periods)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="simulate", unit="period", leave=False)
    for k in steps:
        res = engine.step(trigger)
        if k >= burn_in:
            stats.add(res)
    s = stats.summary()
    ci = {name: (half.item() if half.ndim == 0 else half) for name, (_, half) in s.items()}
    val = {name: (value.item() if value.ndim == 0 else value) for name, (value, _) in s.items()}
    return SimulationResult(
        reliability=val["reliability"],
        reliability_per_loop=val["reliability_per_loop"],
        busy_prob=val["busy_prob"],
        event_prob=val["event_prob"],
        delay_pmf=val["delay_pmf"],
        mean_delay=val["mean_delay"],
        lqg_cost=val["lqg_cost"],
        lqg_cost_per_loop=val["lqg_cost_per_loop"],
        event_rate=val["event_rate"],
        event_rate_per_loop=val["event_rate_per_loop"],
        ci=ci,
        n_networks=n_networks,
        n_periods=n_periods,
        burn_in=burn_in,
        seed=seed,
        trigger=repr(trigger),
    )
