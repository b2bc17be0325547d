"""Learned triggers: a trained stable-baselines3 policy as a batched ebenv trigger.

A :class:`LearnedTrigger` has the same interface as :class:`ebenv.triggers.Threshold`: it maps
an :class:`~ebenv.core.observation.Observation` of ``N`` networks x ``M`` loops to ``(N, M)``
decisions, so it runs in the PettingZoo env, in the VecEnv and in :func:`ebenv.simulate`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ebenv.core.observation import Observation, ObservationSpec
from ebenv.triggers import Trigger

__all__ = ["LearnedTrigger", "ModelMismatchError", "read_metadata", "metadata_path"]

FORMAT = 1


class ModelMismatchError(ValueError):
    """A model is used with an environment whose observations it was not trained on."""


def metadata_path(model_path: str | Path) -> Path:
    """The JSON file saved next to a model: ``model.zip`` -> ``model.ebenv.json``."""
    p = Path(model_path)
    stem = p.name[: -len(".zip")] if p.name.endswith(".zip") else p.name
    return p.with_name(stem + ".ebenv.json")


def read_metadata(model_path: str | Path) -> dict[str, Any]:
    """The environment description saved with a model (network, observation layout, reward)."""
    meta = metadata_path(model_path)
    try:
        data = json.loads(meta.read_text())
    except FileNotFoundError:
        raise ValueError(f"no ebenv metadata next to the model: expected {str(meta)!r}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"model metadata {str(meta)!r} is not valid JSON: {exc}") from None
    if data.get("format") != FORMAT or "spec" not in data:
        raise ValueError(f"model metadata {str(meta)!r} has an unknown format")
    return data


class LearnedTrigger(Trigger):
    """A stable-baselines3 actor-critic policy used as a batched trigger.

    Args:
        policy: the SB3 policy (``model.policy``) with a ``Discrete(2)`` action.
        spec: the observation layout the policy was trained on.
        deterministic: take the most likely action (default); otherwise draw the event with
            the policy's probability from the run's generator (so runs stay reproducible).
        name: shown in tables.
    """

    def __init__(self, policy: Any, spec: ObservationSpec, *, deterministic: bool = True, name: str = "PPO") -> None:
        self.policy = policy
        self.spec = spec
        self.deterministic = deterministic
        self.name = name

    def check_spec(self, spec: ObservationSpec) -> None:
        """Raise :class:`ModelMismatchError` unless ``spec`` is the layout the model was trained on."""
        if spec.size != self.spec.size or spec.delay_cap != self.spec.delay_cap or spec.n != self.spec.n:
            raise ModelMismatchError(
                f"the model was trained on observations {self.spec.to_dict()} "
                f"but this environment produces {spec.to_dict()}"
            )

    def transmit_probability(self, array: np.ndarray) -> np.ndarray:
        """P(event) for observation vectors ``(..., d)``."""
        import torch

        arr = np.asarray(array, dtype=np.float32)
        if arr.shape[-1] != self.spec.size:
            raise ModelMismatchError(f"observations must have {self.spec.size} entries, got shape {arr.shape}")
        flat = torch.as_tensor(arr.reshape(-1, arr.shape[-1]))
        with torch.no_grad():
            dist = self.policy.get_distribution(flat.to(self.policy.device))
            probs = dist.distribution.probs[:, 1].cpu().numpy()
        return probs.reshape(arr.shape[:-1])

    def __call__(self, obs: Observation) -> np.ndarray:
        self.check_spec(obs.spec)
        p = self.transmit_probability(obs.array)
        if self.deterministic:
            return p > 0.5
        return obs.rng.random(p.shape) < p

    def to_dict(self) -> dict[str, Any]:
        return {"trigger": self.name, "deterministic": self.deterministic}

    def __repr__(self) -> str:
        return f"LearnedTrigger({self.name!r})"
