"""PettingZoo environment: every control loop of the network is an agent."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec

from ebenv.config import NetworkConfig, preset
from ebenv.core.engine import DIVERGENCE_BOUND, NetworkEngine, StepResult
from ebenv.core.observation import ObservationSpec
from ebenv.envs.checks import binary_action, neutral_info, reset_offsets
from ebenv.envs.render import SlotLog, ansi_line, timeline_image

__all__ = ["EventNetworkParallelEnv", "env", "observation_space", "parallel_env", "resolve_options"]

REWARD_MODES = ("individual", "team")
RENDER_MODES = ("human", "ansi", "rgb_array")


def observation_space(spec: ObservationSpec) -> spaces.Box:
    """The float32 Box of one agent's observation (see :mod:`ebenv.core.observation`)."""
    low = np.full(spec.size, -np.inf, dtype=np.float32)
    high = np.full(spec.size, np.inf, dtype=np.float32)
    low[spec.delay], high[spec.delay] = 0.0, 1.0
    low[spec.outcome], high[spec.outcome] = -1.0, 1.0
    low[spec.busy], high[spec.busy] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float32)


def resolve_options(
    config: NetworkConfig | str | None, reward: str, tx_cost: float, max_cycles: int | None
) -> NetworkConfig:
    """Validate the options shared by all environments and return the network to run."""
    if config is None:
        config = preset("paper_network")
    elif isinstance(config, str):
        config = preset(config)
    elif not isinstance(config, NetworkConfig):
        raise ValueError(f"config must be a NetworkConfig, a preset name or None, got {type(config).__name__}")
    if reward not in REWARD_MODES:
        raise ValueError(f"reward must be one of {REWARD_MODES}, got {reward!r}")
    if not isinstance(tx_cost, int | float) or not np.isfinite(tx_cost) or tx_cost < 0:
        raise ValueError(f"tx_cost must be a finite number >= 0, got {tx_cost!r}")
    if max_cycles is not None:
        config = config.replace(horizon=max_cycles)
    return config


def rewards_from(result: StepResult, reward: str, tx_cost: float) -> np.ndarray:
    """``(N, M)`` rewards: minus the stage cost, minus ``tx_cost`` per event; team: the loop mean."""
    r = -result.cost
    if tx_cost:
        r = r - tx_cost * result.event
    if reward == "team":
        r = np.broadcast_to(r.mean(axis=1, keepdims=True), r.shape)
    return r


class EventNetworkParallelEnv(ParallelEnv):
    """A network of M event-triggered control loops sharing one CSMA channel.

    Each loop ``loop_j`` is an agent whose sensor decides, every sampling period, whether its
    sample is an *event* to transmit. Contention is p-persistent CSMA over ``R`` slots (see
    :mod:`ebenv.core.engine` and ``docs/model.md``).

    ## Observation (per agent, float32 Box of size ``2n + 3``)

    | index      | meaning                                                                  |
    |------------|--------------------------------------------------------------------------|
    | 0 .. n-1   | prediction error the scheduler sees, ``x_k - xhat_{F,k}``                 |
    | n .. 2n-1  | estimation error known through ACKs, ``x_k - xhat_{k|k-1}``               |
    | 2n         | delay since the last delivery, ``min(d, cap) / cap``, cap = max(16, F)    |
    | 2n + 1     | last outcome: 1 delivered, -1 event not delivered, 0 no event             |
    | 2n + 2     | fraction of the last period's R slots in which another loop transmitted   |

    ## Action
    ``Discrete(2)``: 1 = this sample is an event (contend for the channel), 0 = stay silent.
    An integer or bool equal to 0 or 1 (floats, strings, ... raise ``ValueError``); an agent
    missing from the dict (or ``None``) stays silent.

    ## Reward
    ``-(x'Q1x + u'Q2u) - tx_cost * event`` of the agent's loop (``reward="individual"``), or
    the network mean of that for every agent (``reward="team"``).

    ## Episode end
    Truncation after ``config.horizon`` periods (``max_cycles`` overrides it). Termination when
    a loop *diverges* (``|x|^2``, ``|eps|^2`` or ``|s|^2`` reaches ``divergence_bound``, default
    1e10, or is not finite; see ``docs/model.md``): every agent is terminated in that step, with
    ``info["diverged"] = True`` and ``info["loop_diverged"]`` True for the diverged loop(s).
    Observations and rewards of that step are finite (the loop's last in-bound state). Either
    way every agent is removed from ``agents`` and ``step`` raises until ``reset``.

    ## Info (per agent)
    ``closed`` (a period of this loop ended in this step: always in synchronous mode; in
    asynchronous mode not in the first frame of a loop whose attempts spill over), and for that
    period ``event``, ``delivered``, ``attempts`` (transmissions made), ``delivery_slot`` (1..R,
    0 if none), ``collisions`` (own attempts that collided), ``cost`` (stage cost). ``reset``
    returns the same keys with neutral values (False / 0 / 0.0), so that wrappers that build
    their info spec from ``reset`` (TorchRL, BenchMARL) keep every field. Only the step that
    terminates the episode by divergence adds ``diverged`` (True) and ``loop_diverged`` (this
    agent's loop diverged).

    ## Randomness
    ``np_random`` *is* the engine's generator (one object, reseeded in place by
    ``reset(seed=...)``). Triggers that draw random numbers must draw from it:
    ``trigger.decide_array(batch, env.spec, rng=env.np_random, step=env.period)``.

    ## Arguments
    * ``config``: a :class:`~ebenv.config.NetworkConfig` or a preset name (default
      ``"paper_network"``);
    * ``reward``: ``"individual"`` or ``"team"``; ``tx_cost >= 0``;
    * ``max_cycles``: episode length overriding ``config.horizon``;
    * ``divergence_bound``: squared-norm bound of the divergence check (default 1e10);
    * ``render_mode``: ``"human"`` (prints), ``"ansi"`` (one line per period), ``"rgb_array"``
      (slot timeline image, one row per loop).

    ## Reset options
    ``options={"offsets": [...]}`` (asynchronous networks only): ``M`` integer sampling offsets
    in ``[0, T)``; non-integral or out-of-range values raise ``ValueError``. Other option names
    are ignored with a ``UserWarning`` (PettingZoo's API test passes ``{"options": 1}``).

    In asynchronous mode a step is one frame of ``T`` slots; a loop whose attempts are still
    in flight at the frame end observes the outcome of the attempts made so far, as if the
    remaining ones fail (it decides its next sample before it learns their outcome). Rewards
    and infos describe the periods that closed in the step.

    ## Version history
    * v0: initial release.
    """

    metadata = {
        "name": "event_network_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        config: NetworkConfig | str | None = None,
        *,
        reward: str = "individual",
        tx_cost: float = 0.0,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> None:
        self.config = resolve_options(config, reward, tx_cost, max_cycles)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}")
        self.reward_mode = reward
        self.tx_cost = float(tx_cost)
        self.render_mode = render_mode
        self.horizon = self.config.horizon
        self.possible_agents = [f"loop_{j}" for j in range(self.config.M)]
        self.agent_name_mapping = {a: j for j, a in enumerate(self.possible_agents)}
        self.engine = NetworkEngine(self.config, 1, divergence_bound=divergence_bound)
        self.engine.record_slots = render_mode is not None
        self.spec = self.engine.spec
        self._obs_space = observation_space(self.spec)
        self._act_space = spaces.Discrete(2)
        self._log = SlotLog()
        self._last_line = ""
        self.agents: list[str] = []
        self._t = 0
        self._started = False

    @property
    def np_random(self) -> np.random.Generator:
        """The engine's generator (the same object); seeded by ``reset(seed=...)``."""
        return self.engine.rng

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        if not isinstance(value, np.random.Generator):
            raise ValueError(f"np_random must be a numpy.random.Generator, got {type(value).__name__}")
        self.engine.rng = value

    @property
    def period(self) -> int:
        """Index ``k`` of the sampling period the next actions decide (steps since reset)."""
        return self.engine.k

    @functools.cache  # noqa: B019 - one space object per agent, as PettingZoo expects
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    def _observations(self) -> dict[str, np.ndarray]:
        arr = self.engine.observation().array[0]
        return {a: arr[j] for j, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``seed`` reseeds :attr:`np_random`; ``options``: see the class docstring."""
        offsets = reset_offsets(options, self.config, unknown="warn")
        self.engine.reset(seed=seed, offsets=offsets)
        self.agents = self.possible_agents[:]
        self._t = 0
        self._started = True
        self._log.clear()
        self._last_line = ""
        return self._observations(), {a: neutral_info() for a in self.agents}

    def _decisions(self, actions: dict[str, Any]) -> np.ndarray:
        """The ``(1, M)`` decisions of an action dict (missing agents and ``None``: 0)."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict from agent name to 0 or 1, got {type(actions).__name__}")
        dec = np.zeros((1, self.config.M), dtype=bool)
        row = dec[0]
        mapping = self.agent_name_mapping
        for a, act in actions.items():
            j = mapping.get(a)
            if j is None:
                raise ValueError(
                    f"unknown agent {a!r}; agents are {self.possible_agents[0]} .. {self.possible_agents[-1]}"
                )
            if act is not None:
                row[j] = binary_action(act, f"action of {a}")
        return dec

    def step(self, actions: dict[str, Any]):
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset() first")
        dec = self._decisions(actions)
        res = self.engine.step(dec)
        self._t += 1
        agents = self.possible_agents
        rewards = dict(zip(agents, rewards_from(res, self.reward_mode, self.tx_cost)[0].tolist()))
        obs = self._observations()
        loop_div = [False] * len(agents) if res.diverged is None else res.diverged[0].tolist()
        diverged = any(loop_div)
        done = self._t >= self.horizon or diverged
        terminations = dict.fromkeys(agents, diverged)
        truncations = dict.fromkeys(agents, done and not diverged)
        closed = [True] * len(agents) if res.closed is None else res.closed[0].tolist()
        ev, de, cost = res.event[0], res.delivered[0], res.cost[0]
        at, co, sl = res.attempts[0], res.collisions[0], res.delivery_slot[0]
        infos = {
            a: {"closed": c, "event": e, "delivered": d, "attempts": n, "delivery_slot": s, "collisions": k, "cost": x}
            for a, c, e, d, n, s, k, x in zip(
                agents, closed, ev.tolist(), de.tolist(), at.tolist(), sl.tolist(), co.tolist(), cost.tolist()
            )
        }
        if diverged:
            for a, v in zip(agents, loop_div):
                infos[a]["diverged"] = True
                infos[a]["loop_diverged"] = v
        if self.render_mode is not None:
            self._log.push(self.engine.slot_codes)
            self._last_line = ansi_line(self._t - 1, ev, de, sl, cost)
            if self.render_mode == "human":
                print(self._last_line)
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() called without a render_mode; pass render_mode= at construction")
            return None
        if self.render_mode == "ansi":
            return self._last_line or f"k={self._t:6d} | (no period yet)"
        if self.render_mode == "rgb_array":
            return timeline_image(self._log, self.config.M, self.engine.frame, self._log.frames.maxlen or 32)
        return None

    def state(self) -> np.ndarray:
        """Global state: every loop's plant state, estimation error and delay, flattened."""
        v = self.engine.state_views()
        return np.concatenate([v["x"][0].ravel(), v["est_error"][0].ravel(), v["delay"][0].ravel()]).astype(np.float32)

    def close(self) -> None:
        pass


def parallel_env(config: NetworkConfig | str | None = None, **options: Any) -> EventNetworkParallelEnv:
    """The PettingZoo ``ParallelEnv`` (see :class:`EventNetworkParallelEnv` for the options)."""
    return EventNetworkParallelEnv(config, **options)


def env(config: NetworkConfig | str | None = None, **options: Any):
    """The same environment in PettingZoo's AEC form (agents act in turn; a cycle is a period)."""
    return parallel_to_aec(parallel_env(config, **options))
