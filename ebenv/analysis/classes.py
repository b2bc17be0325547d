"""Loops grouped into classes, and the batch of fixed-point problems to solve.

Loops that share an event model (same plant, same trigger) are one *group*. A *class* is
what one fixed-point unknown stands for: a group (synchronous networks, or asynchronous
ones averaged over offsets in the mean field), a group at one given offset, or a group at
each offset ``t = 0..T-1`` in a batch of offset configurations (random offsets, averaged
over their draws). :func:`layout` builds the counts ``(B, K)`` of loops per class in each
of the ``B`` problems, their weights, and how loops map onto classes.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ebenv.analysis.events import EventModel
from ebenv.config import NetworkConfig
from ebenv.errors import InvalidInputError

__all__ = ["ASYNC_METHODS", "CONTENTIONS", "Classes", "Groups", "group_models", "layout", "offset_problems"]

ASYNC_METHODS = ("offsets", "mean_field")
CONTENTIONS = ("auto", "bianchi", "exact")


@dataclass(frozen=True)
class Groups:
    """Distinct event models and the loops that use them.

    Attributes:
        models: the distinct models (by identity), ``U`` of them.
        model_index: ``(M,)``, the group of each loop.
        sizes: loops per group.
        F: the common memory of the models.
    """

    models: list[EventModel]
    model_index: np.ndarray
    sizes: list[int]
    F: int


@dataclass(frozen=True)
class Classes:
    """The fixed-point problems of a network.

    Attributes:
        mode: ``"sync"``, ``"async_average"``, ``"async_offsets"`` or ``"async_offset_average"``.
        class_model: ``(K,)``, the group of each class.
        counts: ``(B, K)``, loops of each class in each problem.
        weights: ``(B,)``, the problems' weights (sum 1).
        offsets: ``(1, K)`` offset of each class, or ``None`` (synchronous / mean field).
        loop_class: ``(M,)``, each loop's class when there is one problem, else ``None``.
        contention: ``"bianchi"`` or ``"exact"`` (``"auto"`` resolved).
    """

    mode: str
    class_model: np.ndarray
    counts: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray | None
    loop_class: np.ndarray | None
    contention: str


def group_models(models: list[EventModel]) -> Groups:
    """Group loops by model identity (shared objects are one group).

    Raises:
        ValueError: the models have different memories.
    """
    Fs = {m.F for m in models}
    if len(Fs) != 1:
        raise InvalidInputError(f"all loops need the same memory F, got {sorted(Fs)}")
    unique: list[EventModel] = []
    model_index = np.empty(len(models), dtype=np.int64)
    for j, m in enumerate(models):
        for u, um in enumerate(unique):
            if um is m:
                model_index[j] = u
                break
        else:
            unique.append(m)
            model_index[j] = len(unique) - 1
    sizes = [int(np.sum(model_index == u)) for u in range(len(unique))]
    return Groups(unique, model_index, sizes, Fs.pop())


def _compositions(n: int, parts: int) -> list[tuple[int, ...]]:
    """All ways to put ``n`` identical loops into ``parts`` offsets."""
    out = []
    for bars in itertools.combinations(range(n + parts - 1), parts - 1):
        prev, comp = -1, []
        for b in bars:
            comp.append(b - prev - 1)
            prev = b
        comp.append(n + parts - 1 - prev - 1)
        out.append(tuple(comp))
    return out


def offset_problems(
    group_sizes: list[int], T: int, max_combinations: int, samples: int, seed: int | None
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Counts ``(B, U*T)`` of loops of group ``u`` at offset ``t`` and weights ``(B,)``.

    Exact enumeration (multinomial weights) when there are at most ``max_combinations``
    configurations, else ``samples`` configurations drawn uniformly (equal weights). The
    third value says whether the enumeration was exact.
    """
    per_group = [math.comb(n + T - 1, T - 1) for n in group_sizes]
    total = math.prod(per_group)
    if total <= max_combinations:
        comps = [_compositions(n, T) for n in group_sizes]
        counts, weights = [], []
        log_T = math.log(T)
        for combo in itertools.product(*comps):
            row = np.concatenate([np.asarray(c, dtype=np.float64) for c in combo])
            logw = 0.0
            for n, comp in zip(group_sizes, combo, strict=True):
                logw += math.lgamma(n + 1) - sum(math.lgamma(k + 1) for k in comp) - n * log_T
            counts.append(row)
            weights.append(math.exp(logw))
        w = np.asarray(weights)
        return np.asarray(counts), w / w.sum(), True
    rng = np.random.default_rng(seed)
    counts = np.zeros((samples, len(group_sizes) * T))
    for u, n in enumerate(group_sizes):
        draws = rng.integers(0, T, size=(samples, n))
        for t in range(T):
            counts[:, u * T + t] = np.sum(draws == t, axis=1)
    return counts, np.full(samples, 1.0 / samples), False


def layout(
    config: NetworkConfig,
    groups: Groups,
    *,
    async_method: str,
    contention: str,
    max_offset_combinations: int,
    offset_samples: int,
    seed: int | None,
) -> Classes:
    """The classes and problems of ``config`` for the chosen asynchronous treatment.

    Raises:
        ValueError: an unknown ``contention``, or ``"exact"`` on an asynchronous network.
    """
    ch = config.channel
    M = config.M
    U = len(groups.models)
    model_index = groups.model_index
    weights = np.ones(1)
    offsets: np.ndarray | None
    loop_class: np.ndarray | None
    if ch.synchronous or (ch.offsets is None and async_method == "mean_field"):
        mode = "sync" if ch.synchronous else "async_average"
        class_model = np.arange(U)
        counts = np.asarray(groups.sizes, dtype=np.float64)[None, :]
        offsets = None
        loop_class = model_index.copy()
    elif ch.offsets is not None:
        mode = "async_offsets"
        pairs = sorted({(int(model_index[j]), int(ch.offsets[j])) for j in range(M)})
        class_model = np.array([p[0] for p in pairs])
        offs = np.array([p[1] for p in pairs])
        loop_class = np.array([pairs.index((int(model_index[j]), int(ch.offsets[j]))) for j in range(M)])
        counts = np.bincount(loop_class, minlength=len(pairs)).astype(np.float64)[None, :]
        offsets = offs[None, :]
    else:
        mode = "async_offset_average"
        counts, weights, _exact = offset_problems(groups.sizes, ch.T, max_offset_combinations, offset_samples, seed)
        class_model = np.repeat(np.arange(U), ch.T)
        offsets = np.tile(np.arange(ch.T), U)[None, :]
        loop_class = None
    if contention not in CONTENTIONS:
        raise InvalidInputError(f"contention must be 'auto', 'bianchi' or 'exact', got {contention!r}")
    if contention == "auto":
        contention = "exact" if mode == "sync" and counts.shape[1] <= 64 else "bianchi"
    if contention == "exact" and mode != "sync":
        raise InvalidInputError("contention='exact' needs a synchronous network (ChannelConfig.T = None)")
    return Classes(mode, class_model, counts, weights, offsets, loop_class, contention)
