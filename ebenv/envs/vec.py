"""A stable-baselines3 ``VecEnv`` over N batched networks: one shared policy for all loops.

Every loop of every network is one SB3 environment, so ``num_envs = N * M`` and environment
``i`` is loop ``i % M`` of network ``i // M``. All networks share the horizon, so they are
truncated and auto-reset together; on truncation ``infos[i]["terminal_observation"]`` holds the
last observation and ``infos[i]["TimeLimit.truncated"]`` is True, so PPO bootstraps the value
of the truncated state (SuperSuit's wrapper does not).

Divergence. When a loop of network ``n`` diverges (``docs/model.md``), the ``M`` environments
of that network are done in that step (terminated, not truncated): their infos carry a finite
``terminal_observation``, ``"TimeLimit.truncated": False``, ``"diverged": True`` and
``"loop_diverged"`` (that loop itself diverged), and network ``n`` alone is reset (fresh
``x_0`` from the engine's generator) and starts a new episode of ``horizon`` steps; the other
networks go on. Each network counts its own episode length.

Actions must be integers 0/1 (or bools) of shape ``(num_envs,)``; anything else raises
``ValueError`` (the same rule as the PettingZoo env, :mod:`ebenv.envs.checks`).

Importing this module imports stable-baselines3 (the ``rl`` extra).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ebenv.config import NetworkConfig
from ebenv.core.engine import DIVERGENCE_BOUND, NetworkEngine
from ebenv.envs.checks import binary_actions, reset_offsets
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
        divergence_bound: squared-norm bound of the divergence check (default 1e10).

    ``np_random`` is the engine's generator; ``spec_obs`` the observation layout; ``period``
    the engine's frame counter (for ``Periodic`` triggers: ``trigger.decide_array(obs.reshape(N,
    M, -1), vec.spec_obs, rng=vec.np_random, step=vec.period)``). ``set_options({"offsets":
    ...})`` before ``reset()`` fixes the asynchronous offsets (``(M,)`` or ``(N, M)``).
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
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> None:
        self.config = resolve_options(config, reward, tx_cost, max_cycles)
        self.engine = NetworkEngine(self.config, n_networks, seed=seed, divergence_bound=divergence_bound)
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
        self._k = 0  # steps since the last full reset
        self._start = np.zeros(self.n_networks, dtype=np.int64)  # step at which each network's episode began
        self._oldest = 0  # min(self._start): the horizon is checked on it (a python int: cheap)
        self._started = False
        self.last_result = None

    @property
    def np_random(self) -> np.random.Generator:
        """The engine's generator (the same object)."""
        return self.engine.rng

    @property
    def period(self) -> int:
        """The engine's frame counter ``k`` (``Observation.step``), shared by the networks."""
        return self.engine.k

    def _obs(self) -> np.ndarray:
        return self.engine.observation().array.reshape(self.num_envs, -1)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds[0] is not None else None
        offsets = reset_offsets(self._options[0] or None, self.config, self.n_networks)
        self.engine.reset(seed=seed, offsets=offsets)
        self._reset_seeds()
        self._reset_options()
        self._k, self._oldest = 0, 0
        self._start[:] = 0
        self._started = True
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        self._actions = binary_actions(actions, (self.num_envs,))

    def _infos(self, res: Any) -> list[dict[str, Any]]:
        if not self.info_keys:
            return [{} for _ in range(self.num_envs)]
        cols = [getattr(res, key).reshape(-1).tolist() for key in self.info_keys]
        return [dict(zip(self.info_keys, vals)) for vals in zip(*cols)]

    def step_wait(self) -> VecEnvStepReturn:
        res = self.engine.step(self._actions.reshape(self.n_networks, self.M))
        self.last_result = res
        self._k += 1
        rewards = rewards_from(res, self.reward_mode, self.tx_cost).reshape(-1).astype(np.float32)
        obs = self._obs()
        n, M = self.num_envs, self.M
        infos = self._infos(res)
        if res.diverged is None and self._k - self._oldest < self.config.horizon:
            return obs, rewards, np.zeros(n, dtype=bool), infos
        truncated = self._k - self._start >= self.config.horizon
        diverged = np.zeros(self.n_networks, dtype=bool) if res.diverged is None else res.diverged.any(axis=1)
        done_net = truncated | diverged
        if not done_net.any():
            return obs, rewards, np.zeros(n, dtype=bool), infos
        loop_div = None if res.diverged is None else res.diverged.reshape(-1).tolist()
        for i in np.flatnonzero(np.repeat(done_net, M)).tolist():
            net = i // M
            infos[i]["terminal_observation"] = obs[i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[net] and not diverged[net])
            if diverged[net]:
                infos[i]["diverged"] = True
                infos[i]["loop_diverged"] = bool(loop_div[i]) if loop_div is not None else False
        if done_net.all():
            self.engine.reset()  # all networks together: as they always truncate at the horizon
            self._k = 0
            self._start[:] = 0
        else:
            self.engine.reset_networks(done_net)
            self._start[done_net] = self._k
        self._oldest = int(self._start.min())
        return self._obs(), rewards, np.repeat(done_net, M), infos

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
