"""PPO training of adaptive triggers: one policy shared by every loop of N batched networks.

``train`` runs stable-baselines3 PPO on :class:`~ebenv.envs.vec.NetworkVecEnv`. It never loses
finished work: checkpoints every ``checkpoint_every`` agent-steps and on Ctrl-C (atomic
writes), ``resume=`` continues from a checkpoint, and every saved model has a JSON file next
to it (``model.ebenv.json``) recording the network, the observation layout and the reward it
was trained for. ``load_trigger`` turns a saved model into a batched trigger.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.policy import FORMAT, LearnedTrigger, ModelMismatchError, metadata_path, read_metadata
from ebenv.config import NetworkConfig, preset
from ebenv.core.observation import ObservationSpec
from ebenv.outputs import atomic_write, writable_dir

__all__ = ["DEFAULT_PPO", "TrainSettings", "load_trigger", "train"]

#: PPO hyper-parameters used unless overridden, tuned on ``paper_network`` with 640 parallel
#: loops: minibatches of 10240, three epochs and a 16-16 MLP learn as well per sample as
#: minibatches of 4096, four epochs and a 64-64 MLP (after 10M agent-steps the team trigger's
#: LQG cost is 2.539 +- 0.012 against 2.528 +- 0.011) with a third of the update work
#: (docs/learning.md, BENCHMARKS.md).
DEFAULT_PPO: dict[str, Any] = {
    "n_steps": 64,
    "batch_size": 10240,
    "n_epochs": 3,
    "learning_rate": 1e-3,
    "gamma": 0.95,
    "gae_lambda": 0.9,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "policy_kwargs": {"net_arch": [16, 16]},
}


@dataclass
class TrainSettings:
    """Everything ``train`` needs besides the network; loadable from a TOML table."""

    total_steps: int = 2_000_000
    reward: str = "team"
    tx_cost: float = 0.0
    n_networks: int = 64
    seed: int = 0
    max_cycles: int | None = 500
    checkpoint_every: int = 1_000_000
    ppo: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("total_steps", "n_networks", "checkpoint_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.reward not in ("team", "individual"):
            raise ValueError(f"reward must be 'team' or 'individual', got {self.reward!r}")
        if not isinstance(self.tx_cost, int | float) or not math.isfinite(self.tx_cost) or self.tx_cost < 0:
            raise ValueError(f"tx_cost must be a finite number >= 0, got {self.tx_cost!r}")
        unknown = set(self.ppo) - set(DEFAULT_PPO) - {"vf_coef", "max_grad_norm", "target_kl", "normalize_advantage"}
        if unknown:
            raise ValueError(f"unknown PPO setting(s) {sorted(unknown)}; allowed: {sorted(DEFAULT_PPO)}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> TrainSettings:
        allowed = set(cls.__dataclass_fields__)
        bad = set(data) - allowed
        if bad:
            raise ValueError(f"unknown training setting(s) {sorted(bad)}; allowed: {sorted(allowed)}")
        return cls(**dict(data))


def _save(model: Any, path: Path, meta: dict[str, Any]) -> Path:
    """Save ``model`` to ``path`` (.zip) and its metadata next to it, both atomically."""
    tmp = path.with_name(path.stem + ".partial.zip")
    model.save(tmp)
    os.replace(tmp, path)
    atomic_write(metadata_path(path), json.dumps(meta | {"num_timesteps": int(model.num_timesteps)}, indent=2))
    return path


def _make_callbacks(model_meta: dict[str, Any], out: Path, every: int, total: int, progress: bool) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Tracker(BaseCallback):
        """Progress bar with live reward, LQG cost and reliability; metrics to TensorBoard;
        a checkpoint every ``every`` agent-steps."""

        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.ema: dict[str, float] = {}
            self.next_checkpoint = every
            self.last_checkpoint: Path | None = None
            self.t0 = time.perf_counter()

        def _on_training_start(self) -> None:
            self.next_checkpoint = (self.num_timesteps // every + 1) * every
            if progress:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, initial=self.num_timesteps, unit="step", unit_scale=True, desc="PPO")

        def _on_step(self) -> bool:
            res = getattr(self.training_env, "last_result", None)
            if res is not None:
                values = {
                    "reward": float(np.mean(self.locals["rewards"])),
                    "lqg_cost": float(np.mean(res.cost)),
                    "reliability": float(np.mean(res.delivered)),
                    "event_rate": float(np.mean(res.event)),
                }
                for key, v in values.items():
                    self.ema[key] = v if key not in self.ema else 0.99 * self.ema[key] + 0.01 * v
            if self.bar is not None:
                self.bar.update(self.training_env.num_envs)
                if self.n_calls % 20 == 0:
                    self.bar.set_postfix(
                        reward=f"{self.ema.get('reward', 0):.3f}",
                        cost=f"{self.ema.get('lqg_cost', 0):.3f}",
                        rel=f"{self.ema.get('reliability', 0):.3f}",
                    )
            if self.num_timesteps >= self.next_checkpoint:
                self.last_checkpoint = _save(self.model, out / f"checkpoint_{self.num_timesteps}.zip", model_meta)
                self.next_checkpoint += every
            return True

        def _on_rollout_end(self) -> None:
            for key, v in self.ema.items():
                self.logger.record(f"ebenv/{key}", v)
            elapsed = time.perf_counter() - self.t0
            self.logger.record("ebenv/agent_steps_per_s", self.num_timesteps / max(elapsed, 1e-9))

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return Tracker()


def train(
    config: NetworkConfig | str | None,
    total_steps: int = 2_000_000,
    reward: str = "team",
    seed: int = 0,
    out_dir: str | Path = "runs/ppo",
    *,
    tx_cost: float = 0.0,
    n_networks: int = 64,
    max_cycles: int | None = 500,
    checkpoint_every: int = 1_000_000,
    ppo: Mapping[str, Any] | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    tensorboard: bool = True,
    device: str = "cpu",
    env: str = "vec",
    torch_threads: int | None = 1,
) -> Path:
    """Train a PPO trigger shared by all loops; return the path of the saved model (.zip).

    Args:
        config: the network (a :class:`NetworkConfig` or a preset name; default ``paper_network``).
        total_steps: agent-steps in total (one agent-step = one loop, one period); with
            ``resume`` the run continues until the checkpoint's count reaches this number.
        reward: ``"team"`` (every loop gets the network mean) or ``"individual"``.
        seed: seeds the networks and the policy initialisation.
        out_dir: where ``model.zip``, checkpoints and TensorBoard logs go (created).
        tx_cost: reward penalty per event (``>= 0``).
        n_networks: networks simulated in parallel (``num_envs = n_networks * M``).
        max_cycles: training episode length (``None``: the config's horizon).
        checkpoint_every: agent-steps between checkpoints.
        ppo: PPO hyper-parameters overriding :data:`DEFAULT_PPO`.
        resume: a checkpoint (.zip) to continue from.
        progress: show a progress bar with the live mean reward, LQG cost and reliability.
        tensorboard: write TensorBoard logs under ``out_dir/tb``.
        env: ``"vec"`` (all loops of ``n_networks`` networks learn, one shared policy) or
            ``"single"`` (``n_networks`` copies of the single-loop Gymnasium env: one loop
            learns while the others run ``Threshold(1.0)``).
        torch_threads: torch's intra-op threads (``None``: leave torch's default). One is
            fastest for this small network on 2 cores: the simulator runs on the same core
            and extra threads only contend (measured in ``BENCHMARKS.md``).
    """
    import torch
    from stable_baselines3 import PPO

    from ebenv.envs.vec import NetworkVecEnv

    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    if config is None or isinstance(config, str):
        config = preset(config or "paper_network")
    settings = TrainSettings(
        total_steps=total_steps,
        reward=reward,
        tx_cost=tx_cost,
        n_networks=n_networks,
        seed=seed,
        max_cycles=max_cycles,
        checkpoint_every=checkpoint_every,
        ppo=dict(ppo or {}),
    )
    out = writable_dir(out_dir)
    if env == "vec":
        vec = NetworkVecEnv(config, n_networks, seed=seed, reward=reward, tx_cost=tx_cost, max_cycles=max_cycles)
        spec = vec.engine.spec
    elif env == "single":
        from stable_baselines3.common.env_util import make_vec_env

        from ebenv.envs.single import SingleLoopEnv

        kwargs = {"config": config, "reward": reward, "tx_cost": tx_cost, "max_cycles": max_cycles}
        vec = make_vec_env(SingleLoopEnv, n_envs=n_networks, seed=seed, env_kwargs=kwargs)
        spec = SingleLoopEnv(config).engine.spec
    else:
        raise ValueError(f"env must be 'vec' or 'single', got {env!r}")
    meta = {
        "format": FORMAT,
        "config": config.to_dict(),
        "spec": spec.to_dict(),
        "settings": asdict(settings) | {"env": env},
    }
    hyper = {**DEFAULT_PPO, **settings.ppo}
    if resume is not None:
        old = read_metadata(resume)
        if old["spec"] != spec.to_dict():
            raise ModelMismatchError(
                f"checkpoint {str(resume)!r} was trained on observations {old['spec']}, "
                f"this network produces {spec.to_dict()}"
            )
        model = PPO.load(resume, env=vec, device=device, tensorboard_log=str(out / "tb") if tensorboard else None)
    else:
        model = PPO(
            "MlpPolicy",
            vec,
            seed=seed,
            device=device,
            verbose=0,
            tensorboard_log=str(out / "tb") if tensorboard else None,
            **hyper,
        )
    tracker = _make_callbacks(meta, out, checkpoint_every, total_steps, progress)
    remaining = total_steps - model.num_timesteps
    try:
        if remaining > 0:
            model.learn(
                remaining, callback=tracker, reset_num_timesteps=resume is None, tb_log_name="ppo", progress_bar=False
            )
    except KeyboardInterrupt:
        path = _save(model, out / "interrupted.zip", meta)
        if tracker.bar is not None:
            tracker.bar.close()
        print(f"interrupted: saved {path} at {model.num_timesteps} steps; continue with resume={str(path)!r}")
        return path
    return _save(model, out / "model.zip", meta)


def load_trigger(
    path: str | Path, config: NetworkConfig | None = None, *, deterministic: bool = True, device: str = "cpu"
) -> LearnedTrigger:
    """Load a model saved by :func:`train` as a batched trigger.

    Args:
        path: the ``.zip`` model.
        config: the network it will run on; checked against the observation layout the model
            was trained for (:class:`~agents.policy.ModelMismatchError` if they differ).
        deterministic: take the most likely action (default) or sample it.
    """
    from stable_baselines3 import PPO

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file {str(path)!r} does not exist")
    meta = read_metadata(path)
    s = meta["spec"]
    spec = ObservationSpec(n=s["n"], memory=s["memory"], R=s["R"])
    model = PPO.load(path, device=device)
    trigger = LearnedTrigger(model.policy, spec, deterministic=deterministic, name=f"PPO ({path.stem})")
    trigger.metadata = meta
    if config is not None:
        from ebenv.core.engine import NetworkEngine

        trigger.check_spec(NetworkEngine(config, 1).spec)
    return trigger
