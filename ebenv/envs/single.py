"""Gymnasium environment: one learning loop in a network of baseline loops."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ebenv.config import NetworkConfig
from ebenv.core.engine import NetworkEngine
from ebenv.core.observation import Observation
from ebenv.envs.parallel import RENDER_MODES, observation_space, resolve_options, rewards_from
from ebenv.envs.render import SlotLog, ansi_line, timeline_image
from ebenv.triggers import Threshold

__all__ = ["ENV_ID", "SingleLoopEnv"]

ENV_ID = "ebenv/EventLoop-v0"


class SingleLoopEnv(gym.Env):
    """One loop of the network learns when to transmit; the other M-1 run a baseline trigger.

    Observation, action and reward are those of one agent of
    :class:`~ebenv.envs.parallel.EventNetworkParallelEnv` (same table). The episode is
    truncated after ``config.horizon`` periods (``max_cycles`` overrides it).

    Args:
        config: a :class:`~ebenv.config.NetworkConfig` or a preset name (default ``"paper_network"``).
        loop: index of the learning loop (default 0).
        others: the trigger of the other loops (default ``Threshold(1.0)``).
        reward: ``"individual"`` (the learning loop's reward) or ``"team"`` (the network mean).
        tx_cost: charged per event, ``>= 0``.
        max_cycles: episode length overriding ``config.horizon``.
        render_mode: ``"human"``, ``"ansi"`` or ``"rgb_array"``.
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
        self.engine = NetworkEngine(self.config, 1)
        self.engine.record_slots = render_mode is not None
        self.observation_space = observation_space(self.engine.spec)
        self.action_space = spaces.Discrete(2)
        self._log = SlotLog()
        self._line = ""
        self._t = 0
        self._action = False

    def _obs(self) -> np.ndarray:
        return self.engine.observation().array[0, self.loop].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.engine.reset(seed=seed, offsets=(options or {}).get("offsets"))
        self._t = 0
        self._log.clear()
        self._line = ""
        return self._obs(), {}

    def _decide(self, obs: Observation) -> np.ndarray:
        dec = np.array(self.others(obs), dtype=bool, copy=True)
        dec[:, self.loop] = self._action
        return dec

    def step(self, action: Any):
        if self._t >= self.config.horizon:
            raise RuntimeError("step() called after the episode was truncated; call reset() first")
        flat = np.asarray(action).reshape(-1)
        if flat.size != 1 or flat[0] not in (0, 1):
            raise ValueError(f"action must be 0 or 1, got {action!r}")
        self._action = bool(flat[0])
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
        if self.render_mode is not None:
            self._log.push(self.engine.slot_codes)
            self._line = ansi_line(self._t - 1, res.event[0], res.delivered[0], res.delivery_slot[0], res.cost[0])
            if self.render_mode == "human":
                print(self._line)
        truncated = self._t >= self.config.horizon
        return self._obs(), reward, False, truncated, info

    def render(self) -> str | np.ndarray | None:
        if self.render_mode == "ansi":
            return self._line
        if self.render_mode == "rgb_array":
            return timeline_image(self._log, self.config.M, self.engine.frame, self._log.frames.maxlen or 32)
        return None
