"""Environments over the batched engine: PettingZoo (parallel and AEC), Gymnasium, SB3 VecEnv."""

from ebenv.envs.parallel import EventNetworkParallelEnv, env, parallel_env

__all__ = ["EventNetworkParallelEnv", "env", "parallel_env"]
