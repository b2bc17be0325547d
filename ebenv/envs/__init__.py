"""Environments over the batched engine: PettingZoo (parallel and AEC), Gymnasium, SB3 VecEnv.

* :mod:`ebenv.envs.base`: what every face shares (options, spaces, rewards, infos, rendering);
* :mod:`ebenv.envs.parallel`: the PettingZoo ``ParallelEnv`` (``parallel_env``) and AEC (``env``);
* :mod:`ebenv.envs.single`: the Gymnasium ``SingleLoopEnv`` (``"ebenv/EventLoop-v0"``);
* :mod:`ebenv.envs.vector`: its Gymnasium ``VectorEnv`` (``gymnasium.make_vec``);
* :mod:`ebenv.envs.vec`: the stable-baselines3 ``NetworkVecEnv`` (imports stable-baselines3).
"""

from ebenv.envs.parallel import EventNetworkParallelEnv, env, parallel_env

__all__ = ["EventNetworkParallelEnv", "env", "parallel_env"]
