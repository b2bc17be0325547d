"""A stable-baselines3 ``VecEnv`` over N batched networks: one shared policy for all loops.

Every loop of every network is one SB3 environment, so ``num_envs = N * M`` and environment
``i`` is loop ``i % M`` of network ``i // M``. All networks share the horizon, so they are
truncated and auto-reset together; on truncation ``infos[i]["terminal_observation"]`` holds the
last observation and ``infos[i]["TimeLimit.truncated"]`` is True, so PPO bootstraps the value
of the truncated state (SuperSuit's wrapper does not).

Importing this module imports stable-baselines3 (the ``rl`` extra).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ebenv.config import NetworkConfig
from ebenv.core.engine import NetworkEngine
from ebenv.envs.parallel import observation_space, resolve_options, rewards_from

__all__ = ["NetworkVecEnv"]


class NetworkVecEnv(VecEnv):
    """``N`` networks x ``M`` loops as ``N * M`` SB3 environments over one batched engine.

    Args:
        config: a :class:`~ebenv.config.NetworkConfig` or preset name (default ``"paper_network"``).
        n_networks: ``N >= 1``.
        seed: seed of the engine's generator.
        reward: ``"individual"`` or ``"team"``; ``tx_cost >= 0`` per event.
        max_cycles: episode length overriding ``config.horizon``.
        info_keys: per-step info fields copied into every ``infos[i]`` (``event``, ``delivered``,
            ``cost``, ...). Empty by default: building N*M dictionaries of fields each step is
            the slowest part of a VecEnv; the batched arrays of the last step are always in
            :attr:`last_result`.
    """

    render_mode = None

    def __init__(
        self,
        config: NetworkConfig | str | None = None,
        n_networks: int = 16,
        seed: int | None = None,
        *,
        reward: str = "individual",
        tx_cost: float = 0.0,
        max_cycles: int | None = None,
        info_keys: Sequence[str] = (),
    ) -> None:
        self.config = resolve_options(config, reward, tx_cost, max_cycles)
        self.engine = NetworkEngine(self.config, n_networks, seed=seed)
        self.n_networks = self.engine.N
        self.M = self.config.M
        self.reward_mode = reward
        self.tx_cost = float(tx_cost)
        allowed = ("event", "delivered", "attempts", "collisions", "delivery_slot", "cost")
        for key in info_keys:
            if key not in allowed:
                raise ValueError(f"info_keys entries must be among {allowed}, got {key!r}")
        self.info_keys = tuple(info_keys)
        self.spec_obs = self.engine.spec
        super().__init__(self.n_networks * self.M, observation_space(self.engine.spec), spaces.Discrete(2))
        self._actions = np.zeros(self.num_envs, dtype=bool)
        self._t = 0
        self.last_result = None

    def _obs(self) -> np.ndarray:
        return self.engine.observation().array.reshape(self.num_envs, -1)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds[0] is not None else None
        self.engine.reset(seed=seed)
        self._reset_seeds()
        self._t = 0
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(bool)

    def step_wait(self) -> VecEnvStepReturn:
        res = self.engine.step(self._actions.reshape(self.n_networks, self.M))
        self.last_result = res
        self._t += 1
        rewards = rewards_from(res, self.reward_mode, self.tx_cost).reshape(-1).astype(np.float32)
        obs = self._obs()
        n = self.num_envs
        if self.info_keys:
            cols = [(key, getattr(res, key).reshape(-1).tolist()) for key in self.info_keys]
            infos = [dict(zip(self.info_keys, vals)) for vals in zip(*(c for _, c in cols))]
        else:
            infos = [{} for _ in range(n)]
        if self._t >= self.config.horizon:
            dones = np.ones(n, dtype=bool)
            for i in range(n):
                infos[i]["terminal_observation"] = obs[i]
                infos[i]["TimeLimit.truncated"] = True
            self.engine.reset()
            self._t = 0
            obs = self._obs()
        else:
            dones = np.zeros(n, dtype=bool)
        return obs, rewards, dones, infos

    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]
