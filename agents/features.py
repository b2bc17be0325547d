"""Observation features a learned policy gets on top of the raw observation vector.

:class:`LogErrorFeatures` is a stable-baselines3 features extractor: it passes the observation
through and appends ``log(|e|^2 + floor)`` of the two error entries, the prediction error
``x_k - xhat_{F,k}`` and the estimation error ``x_k - xhat_{k|k-1}`` (squared norms over the
state). A priority is naturally a log of the error's cost (``ebenv.triggers.ErrorSplitting``
uses ``log(c / first) / log(ratio)``), while the raw errors span two orders of magnitude that a
small tanh network squashes: without these entries PPO on ``action_mode="priority"`` learned a
policy that lets a few networks run away (measured in ``docs/learning.md``). It is what
:func:`agents.ppo.train` uses in priority mode; the extractor is saved with the model (its class
and ``n``), so a loaded model computes the same features.
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from ebenv.errors import InvalidInputError

__all__ = ["LOG_FLOOR", "LogErrorFeatures"]

#: Added to the squared errors before the log: about the smallest error that matters (a
#: hundredth of the paper's unit noise variance), so an exact zero maps to a finite value.
LOG_FLOOR = 0.01


class LogErrorFeatures(BaseFeaturesExtractor):
    """The observation, then ``log(|pred_error|^2 + LOG_FLOOR)`` and ``log(|est_error|^2 + LOG_FLOOR)``.

    Args:
        observation_space: the per-agent observation space (see
            :func:`ebenv.envs.base.observation_space`): the vector ``[pred_error (n),
            est_error (n), delay, last_outcome, busy_fraction]``.
        n: the state dimension ``n`` of that layout (``ObservationSpec.n``).
    """

    def __init__(self, observation_space: spaces.Box, n: int = 1, **_: Any) -> None:
        size = int(observation_space.shape[0])
        if n < 1 or 2 * n + 3 != size:
            raise InvalidInputError(f"observation of size {size} does not hold two errors of dimension n = {n}")
        super().__init__(observation_space, size + 2)
        self.n = int(n)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        n = self.n
        pred = torch.log((observations[:, :n] ** 2).sum(dim=1, keepdim=True) + LOG_FLOOR)
        est = torch.log((observations[:, n : 2 * n] ** 2).sum(dim=1, keepdim=True) + LOG_FLOOR)
        return torch.cat([observations, pred, est], dim=1)
