"""End-to-end PPO training throughput: ebenv's batched VecEnv against SuperSuit, same run.

Both train stable-baselines3 PPO with the same hyper-parameters (``agents.ppo.DEFAULT_PPO``)
on ``paper_network`` with N networks x M = 10 loops = ``num_envs``, updates included:

* ours: ``ebenv.envs.vec.NetworkVecEnv(config, N)``;
* SuperSuit: ``concat_vec_envs_v1(pettingzoo_env_to_vec_env_v1(ebenv.parallel_env()), N)``
  (the usual PettingZoo -> SB3 route), in-process.

Reports agent-steps per second (median of ``--repeats`` timed ``learn`` calls after a warm-up).

Usage::

    python scripts/bench_training.py [--networks 64] [--steps 200000] [--repeats 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

from ebenv.outputs import write_json

try:
    import supersuit  # noqa: F401 - the PettingZoo -> SB3 route measured against ours
    import torch
    from stable_baselines3 import PPO  # noqa: F401
except ImportError as _exc:
    raise SystemExit(
        f"bench_training: {_exc.name or _exc} is not installed; this benchmark needs the rl and bench extras: "
        'pip install -e ".[rl,bench]"'
    ) from None


def _ours(networks: int) -> Any:
    from ebenv.envs.vec import NetworkVecEnv

    return NetworkVecEnv("paper_network", n_networks=networks, seed=0, reward="team", max_cycles=500)


def _supersuit(networks: int) -> Any:
    import supersuit as ss

    import ebenv

    env = ss.pettingzoo_env_to_vec_env_v1(ebenv.parallel_env("paper_network", reward="team", max_cycles=500))
    return ss.concat_vec_envs_v1(env, networks, num_cpus=0, base_class="stable_baselines3")


def _rollout_timer() -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class RolloutTimer(BaseCallback):
        """Wall time spent collecting rollouts (environment + policy inference), the rest being updates."""

        def __init__(self) -> None:
            super().__init__()
            self.rollout_s = 0.0
            self._t0 = 0.0

        def _on_rollout_start(self) -> None:
            self._t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self._t0

        def _on_step(self) -> bool:
            return True

    return RolloutTimer()


def measure(make: Any, networks: int, steps: int, repeats: int) -> dict[str, Any]:
    from stable_baselines3 import PPO

    from agents.ppo import DEFAULT_PPO

    vec = make(networks)
    model = PPO("MlpPolicy", vec, device="cpu", verbose=0, **DEFAULT_PPO)  # SuperSuit envs cannot be seeded
    rollout = DEFAULT_PPO["n_steps"] * vec.num_envs
    model.learn(rollout)  # warm-up: one rollout and one update
    rates, rollout_rates = [], []
    for _ in range(repeats):
        timer = _rollout_timer()
        start = model.num_timesteps
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False, callback=timer)
        done = model.num_timesteps - start
        rates.append(done / (time.perf_counter() - t0))
        rollout_rates.append(done / timer.rollout_s)
    vec.close()
    return {
        "agent_steps_per_s": statistics.median(rates),
        "rollout_agent_steps_per_s": statistics.median(rollout_rates),
        "runs": rates,
        "num_envs": vec.num_envs,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--networks", type=int, default=64)
    p.add_argument("--steps", type=int, default=200_000, help="agent-steps per timed learn() call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--torch-threads", type=int, default=1, help="as agents.ppo.train uses (default 1)")
    p.add_argument("--out", help="JSON file for the results")
    args = p.parse_args(argv)
    torch.set_num_threads(args.torch_threads)
    results = {
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "networks": args.networks,
        "ours": measure(_ours, args.networks, args.steps, args.repeats),
        "supersuit": measure(_supersuit, args.networks, args.steps, args.repeats),
    }
    ours, theirs = results["ours"], results["supersuit"]
    results["ratio"] = ours["agent_steps_per_s"] / theirs["agent_steps_per_s"]
    results["rollout_ratio"] = ours["rollout_agent_steps_per_s"] / theirs["rollout_agent_steps_per_s"]
    print("| training route | num_envs | end-to-end agent-steps/s (updates included) | rollout collection only |")
    print("|---|---|---|---|")
    for key, label in (("ours", "ebenv NetworkVecEnv"), ("supersuit", "SuperSuit pettingzoo_env_to_vec_env_v1")):
        r = results[key]
        print(f"| {label} | {r['num_envs']} | {r['agent_steps_per_s']:,.0f} | {r['rollout_agent_steps_per_s']:,.0f} |")
    print(
        f"\nours / SuperSuit: {results['ratio']:.1f}x end to end, {results['rollout_ratio']:.1f}x in rollout "
        f"collection (torch threads {results['torch_threads']})"
    )
    if args.out:
        write_json(args.out, results)
    return results


if __name__ == "__main__":
    main()
