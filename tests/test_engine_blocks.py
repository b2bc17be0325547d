"""The engine's fast paths give the same bits as the plain ones they replace.

* :meth:`Plant.close` on scalar loops has three ways of running (columns of constants, whole
  ``(M, N)`` constants with float factors, and row blocks for large batches); all give the same
  next state and cost bit for bit.
* :func:`blend_planes` is :func:`blend` of every plane under one mask.
* The asynchronous batched frame derives attempts, collisions, delivery slots and stage totals
  from its two-frame record; they match the slot-by-slot frame's counted registers, also when
  the two alternate (``scripts/compare_engines.py`` checks the same on every preset, at small N).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ebenv
from ebenv.core import plant as plant_module
from ebenv.core.blend import Mask, Planes, blend, blend_planes
from ebenv.core.engine import NetworkEngine
from ebenv.core.plant import Plant
from ebenv.triggers import Threshold

OUTPUTS = ("x", "eps", "s", "d", "outcome", "cost")


def _close_inputs(M: int, N: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    x, eps, s, w, w_old = (rng.standard_normal((M, N, 1)) for _ in range(5))
    x[0, :3, 0] = (-0.0, np.inf, np.nan)  # signed zero, overflow and NaN are carried through alike
    return {
        "x": x,
        "eps": eps,
        "s": s,
        "d": rng.integers(0, 6, size=(M, N)),
        "w": w,
        "w_old": w_old,
        "delivered": rng.random((M, N)) < 0.5,
        "event": rng.random((M, N)) < 0.7,
    }


def _buffers(M: int, N: int) -> dict[str, np.ndarray]:
    b = {k: np.empty((M, N, 1)) for k in ("x", "eps", "s", "post", "tmp")}
    b.update(
        d=np.empty((M, N), dtype=np.int64),
        outcome=np.empty((M, N), dtype=np.int8),
        cost=np.empty((M, N)),
        keep=np.empty((M, N), dtype=bool),
        full=np.empty((M, N), dtype=bool),
        keepi=np.empty((M, N), dtype=np.int64),
        keepf=np.empty((M, N)),
        fullf=np.empty((M, N)),
    )
    return b


@pytest.mark.parametrize("memory", [None, 1, 3])
@pytest.mark.parametrize("N", [7, 300, 4096])  # columns, whole constants, row blocks (M = 10)
def test_scalar_close_paths_agree_bit_for_bit(memory: int | None, N: int, monkeypatch: pytest.MonkeyPatch) -> None:
    config = dataclasses.replace(ebenv.preset("paper_network"), memory=memory)
    M = config.M
    args = _close_inputs(M, N, np.random.default_rng(N))
    fast = Plant(config)
    fast.bind(N)
    got = _buffers(M, N)
    with np.errstate(all="ignore"):
        fast.close(got, **args)
    # the reference: broadcast columns, boolean factors, one block
    monkeypatch.setattr(plant_module, "_WHOLE_CONSTANTS", 0)
    monkeypatch.setattr(plant_module, "_CHUNK", 1 << 40)
    plain = Plant(config)
    plain.bind(N)
    assert not plain._whole
    want = _buffers(M, N)
    with np.errstate(all="ignore"):
        plain.close(want, **args)
    for key in OUTPUTS:
        assert want[key].tobytes() == got[key].tobytes(), key


def test_blend_planes_is_blend_of_every_plane() -> None:
    rng = np.random.default_rng(3)
    M, N, n = 3, 11, 2
    specs = [
        ("block", np.float64, (3,), (n,)),
        ("d", np.int64, (), ()),
        ("busy", np.float32, (), ()),
        ("outcome", np.int8, (), ()),
    ]
    dst, src = Planes(M, N, specs), Planes(M, N, specs)
    for planes in (dst, src):
        planes.words[:] = rng.integers(0, 2**63, size=planes.words.shape, dtype=np.uint64)
    mask = Mask(rng.random((M, N)) < 0.5)
    want = {k: v.copy() for k, v in dst.arrays.items()}
    for key, value in want.items():
        blend(value, src.arrays[key], mask)
    blend_planes(dst, src, mask)
    for key, value in want.items():
        assert value.tobytes() == dst.arrays[key].tobytes(), key


@pytest.mark.parametrize("preset", ["async_five_loops", "paper_T8"])
def test_batched_counts_match_the_slot_by_slot_frame(preset: str) -> None:
    if preset == "paper_T8":
        paper = ebenv.preset("paper_network")
        config = dataclasses.replace(paper, channel=dataclasses.replace(paper.channel, T=8))
    else:
        config = ebenv.preset(preset)
    trigger = Threshold(0.5)
    batched, plain = NetworkEngine(config, 64, seed=5), NetworkEngine(config, 64, seed=5)
    for t in range(40):
        # the reference is always slot by slot (a callable that is not offset-batchable); the
        # other engine is batched except every fifth frame, so the two paths hand over
        a = batched.step(trigger if t % 5 else (lambda obs: trigger(obs)))
        b = plain.step(lambda obs: trigger(obs))
        for key in ("closed", "cost", "event", "delivered", "decision_delay", "delay", "attempts", "collisions"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), (t, key)
        assert np.array_equal(a.delivery_slot, b.delivery_slot)
        assert np.array_equal(a.stage_attempts, b.stage_attempts)
        assert np.array_equal(a.stage_collisions, b.stage_collisions)
        assert a.stage_attempts.dtype == np.int64 and a.attempts.dtype == np.uint8
