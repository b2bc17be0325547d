"""Gymnasium environment: one learning loop in a network of baseline loops."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ebenv.config import NetworkConfig
from ebenv.core.engine import DIVERGENCE_BOUND, NetworkEngine
from ebenv.core.observation import Observation
from ebenv.envs.checks import binary_action, neutral_info, reset_offsets
from ebenv.envs.parallel import RENDER_MODES, observation_space, resolve_options, rewards_from
from ebenv.envs.render import SlotLog, ansi_line, timeline_image
from ebenv.triggers import Threshold

__all__ = ["ENV_ID", "SingleLoopEnv"]

ENV_ID = "ebenv/EventLoop-v0"


class SingleLoopEnv(gym.Env):
    """One loop of the network learns when to transmit; the other M-1 run a baseline trigger.

    Observation, action and reward are those of one agent of
    :class:`~ebenv.envs.parallel.EventNetworkParallelEnv` (same table). The episode is
    truncated after ``config.horizon`` periods (``max_cycles`` overrides it), and terminated
    (``terminated=True``, ``info["diverged"] = True``; ``info["loop_diverged"]``: the learning
    loop itself) when any loop of the network diverges (``docs/model.md``); the observation and
    reward of that step are finite. ``step`` raises after either until ``reset``.

    ``np_random`` is the engine's generator (one object, reseeded by ``reset(seed=...)``): the
    other loops' trigger draws from it, and so should anything that decides the learner's
    action from a trigger (``trigger.decide_array(obs, env.spec, rng=env.np_random,
    step=env.period)``). ``reset`` returns the same info keys as ``step`` (neutral values); the
    step that terminates by divergence adds ``diverged`` and ``loop_diverged``.

    Args:
        config: a :class:`~ebenv.config.NetworkConfig` or a preset name (default ``"paper_network"``).
        loop: index of the learning loop (default 0).
        others: the trigger of the other loops (default ``Threshold(1.0)``).
        reward: ``"individual"`` (the learning loop's reward) or ``"team"`` (the network mean).
        tx_cost: charged per event, ``>= 0``.
        max_cycles: episode length overriding ``config.horizon``.
        render_mode: ``"human"``, ``"ansi"`` or ``"rgb_array"``.
        divergence_bound: squared-norm bound of the divergence check (default 1e10).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        config: NetworkConfig | str | None = None,
        *,
        loop: int = 0,
        others: Any = None,
        reward: str = "individual",
        tx_cost: float = 0.0,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> None:
        self.config = resolve_options(config, reward, tx_cost, max_cycles)
        if isinstance(loop, bool) or not isinstance(loop, int | np.integer) or not 0 <= loop < self.config.M:
            raise ValueError(f"loop must be an integer in [0, M = {self.config.M}), got {loop!r}")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}")
        self.loop = int(loop)
        self.others = others if others is not None else Threshold(1.0)
        if not callable(self.others):
            raise ValueError(f"others must be a trigger (callable on observations), got {type(self.others).__name__}")
        self.reward_mode = reward
        self.tx_cost = float(tx_cost)
        self.render_mode = render_mode
        self.engine = NetworkEngine(self.config, 1, divergence_bound=divergence_bound)
        self.engine.record_slots = render_mode is not None
        self.spec = self.engine.spec
        self.observation_space = observation_space(self.engine.spec)
        self.action_space = spaces.Discrete(2)
        self._log = SlotLog()
        self._line = ""
        self._t = 0
        self._action = False
        self._state = "new"  # "new" (never reset), "running", "ended"

    # the Gymnasium generator is the engine's: ``_np_random`` is what gymnasium reads and writes
    @property
    def _np_random(self) -> np.random.Generator:  # type: ignore[override]
        return self.engine.rng

    @_np_random.setter
    def _np_random(self, value: np.random.Generator | None) -> None:
        if value is not None:
            self.engine.rng = value

    @property
    def period(self) -> int:
        """Index ``k`` of the sampling period the next action decides (steps since reset)."""
        return self.engine.k

    def _obs(self) -> np.ndarray:
        return self.engine.observation().array[0, self.loop].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        offsets = reset_offsets(options, self.config)
        super().reset(seed=seed)
        self.engine.reset(seed=seed, offsets=offsets)
        self._t = 0
        self._state = "running"
        self._log.clear()
        self._line = ""
        return self._obs(), neutral_info()

    def _decide(self, obs: Observation) -> np.ndarray:
        dec = np.array(self.others(obs), dtype=bool, copy=True)
        dec[:, self.loop] = self._action
        return dec

    def step(self, action: Any):
        if self._state == "new":
            raise RuntimeError("step() called before reset(); call reset() first")
        if self._state == "ended":
            raise RuntimeError("step() called after the episode ended (truncated or terminated); call reset() first")
        self._action = binary_action(action, "action")
        res = self.engine.step(self._decide)
        self._t += 1
        j = self.loop
        reward = float(rewards_from(res, self.reward_mode, self.tx_cost)[0, j])
        info = {
            "closed": True if res.closed is None else bool(res.closed[0, j]),
            "event": bool(res.event[0, j]),
            "delivered": bool(res.delivered[0, j]),
            "attempts": int(res.attempts[0, j]),
            "delivery_slot": int(res.delivery_slot[0, j]),
            "collisions": int(res.collisions[0, j]),
            "cost": float(res.cost[0, j]),
        }
        terminated = res.diverged is not None and bool(res.diverged[0].any())
        if terminated:
            info["diverged"] = True
            info["loop_diverged"] = bool(res.diverged[0, j])
        if self.render_mode is not None:
            self._log.push(self.engine.slot_codes)
            self._line = ansi_line(self._t - 1, res.event[0], res.delivered[0], res.delivery_slot[0], res.cost[0])
            if self.render_mode == "human":
                print(self._line)
        truncated = self._t >= self.config.horizon and not terminated
        if terminated or truncated:
            self._state = "ended"
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> str | np.ndarray | None:
        if self.render_mode == "ansi":
            return self._line
        if self.render_mode == "rgb_array":
            return timeline_image(self._log, self.config.M, self.engine.frame, self._log.frames.maxlen or 32)
        return None
