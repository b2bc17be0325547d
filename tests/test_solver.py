"""The restarted GMRES of ebenv.analysis.solver: correctness against scipy, and thread safety."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

import ebenv
from ebenv.analysis.events import GridModel
from ebenv.analysis.solver import gmres


def _random_system(N: int, seed: int) -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
    """A sparse, well-conditioned nonsymmetric matrix (identity plus a small random part)."""
    rng = np.random.default_rng(seed)
    R = scipy.sparse.random(N, N, density=8.0 / N, random_state=rng, format="csr")
    A = (scipy.sparse.identity(N, format="csr") + 0.5 * R / np.sqrt(8.0)).tocsr()
    return A, rng.standard_normal(N)


def _batched(mats: list[scipy.sparse.csr_matrix]):
    def mv(X: np.ndarray) -> np.ndarray:
        return np.stack([m @ x for m, x in zip(mats, X, strict=True)])

    return mv


def _window(cells: int = 30) -> GridModel:
    loop = ebenv.preset("paper_network").loops[0]
    return GridModel(loop, 1.0, 3, cells=cells)


def _dense(mv, N: int) -> np.ndarray:
    """The matrix of a ``(1, N) -> (1, N)`` operator, column by column."""
    eye = np.eye(N)
    return np.stack([mv(eye[j][None, :])[0] for j in range(N)], axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_systems_match_spsolve(seed):
    A, b = _random_system(300, seed)
    x = gmres(_batched([A]), b[None, :], rtol=1e-12)[0]
    ref = scipy.sparse.linalg.spsolve(A.tocsc(), b)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert np.linalg.norm(A @ x - b) <= 1e-11 * np.linalg.norm(b) * 10


def test_batch_of_different_systems_equals_one_by_one():
    systems = [_random_system(200, s) for s in range(4)]
    mats = [A for A, _ in systems]
    rhs = np.stack([b for _, b in systems])
    batch = gmres(_batched(mats), rhs, rtol=1e-12)
    for i, (A, b) in enumerate(systems):
        ref = scipy.sparse.linalg.spsolve(A.tocsc(), b)
        np.testing.assert_allclose(batch[i], ref, atol=1e-10 * np.abs(ref).max())


def test_agrees_with_scipy_gmres():
    A, b = _random_system(250, 7)
    x = gmres(_batched([A]), b[None, :], rtol=1e-12)[0]
    ref, info = scipy.sparse.linalg.gmres(A, b, rtol=1e-12, restart=30, maxiter=200)
    assert info == 0
    np.testing.assert_allclose(x, ref, atol=1e-9 * np.abs(ref).max())


def test_restart_still_converges():
    # a short Krylov space forces many restarts; the answer is the same
    A, b = _random_system(300, 3)
    ref = scipy.sparse.linalg.spsolve(A.tocsc(), b)
    x = gmres(_batched([A]), b[None, :], rtol=1e-12, restart=3, max_restarts=400)[0]
    np.testing.assert_allclose(x, ref, atol=1e-9 * np.abs(ref).max())


def test_zero_rhs():
    A, b = _random_system(100, 4)
    assert np.array_equal(gmres(_batched([A]), np.zeros((1, 100))), np.zeros((1, 100)))
    # a zero system in a batch stays zero, the other is solved
    x = gmres(_batched([A, A]), np.stack([np.zeros(100), b]), rtol=1e-12)
    assert np.array_equal(x[0], np.zeros(100))
    np.testing.assert_allclose(x[1], scipy.sparse.linalg.spsolve(A.tocsc(), b), atol=1e-9)


def test_x0_is_used_and_not_modified():
    A, b = _random_system(150, 5)
    ref = scipy.sparse.linalg.spsolve(A.tocsc(), b)
    x0 = ref[None, :].copy()
    kept = x0.copy()
    x = gmres(_batched([A]), b[None, :], rtol=1e-12, x0=x0)
    assert np.array_equal(x0, kept)
    np.testing.assert_allclose(x[0], ref, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("c", [0.05, 0.5, 0.97])
@pytest.mark.parametrize("scale", [1.0, 0.8])
def test_real_window_systems_match_direct_solve(c, scale):
    gm = _window(30)
    N = gm.n**2
    mv = gm._window_operator(c, scale)
    rng = np.random.default_rng(0)
    rhs = rng.random(N)
    x = gmres(mv, rhs[None, :], rtol=1e-12)[0]
    ref = np.linalg.solve(_dense(mv, N), rhs)
    np.testing.assert_allclose(x, ref, atol=1e-9 * np.abs(ref).max())


def test_window_operator_keeps_its_own_values():
    # an operator built earlier is not changed by one built later at another c (the old
    # implementation wrote every operator's values into one shared sparse matrix)
    gm = _window(30)
    N = gm.n**2
    v = np.random.default_rng(1).random((1, N))
    first = gm._window_operator(0.3, 1.0)
    before = first(v).copy()
    gm._window_operator(0.9, 1.0)
    assert np.array_equal(first(v), before)


def test_threads_solving_different_systems_match_serial():
    gm = _window(40)
    N = gm.n**2
    rng = np.random.default_rng(2)
    jobs = [("window", c, rng.random(N)) for c in np.linspace(0.05, 0.95, 8)]
    jobs += [("random", s, None) for s in range(8)]

    def solve(job) -> np.ndarray:
        kind, param, rhs = job
        if kind == "window":
            return gmres(gm._window_operator(float(param), 1.0), rhs[None, :], rtol=1e-11)[0]
        A, b = _random_system(N, int(param))
        return gmres(_batched([A]), b[None, :], rtol=1e-11)[0]

    serial = [solve(j) for j in jobs]
    barrier = threading.Barrier(8)

    def solve_together(job) -> np.ndarray:
        barrier.wait(timeout=30)  # start the first eight at once
        return solve(job)

    for _ in range(2):
        with ThreadPoolExecutor(max_workers=8) as pool:
            first = list(pool.map(solve_together, jobs[:8]))
        with ThreadPoolExecutor(max_workers=8) as pool:
            rest = list(pool.map(solve, jobs[8:]))
        for got, want in zip(first + rest, serial, strict=True):
            assert np.array_equal(got, want)


def test_threads_running_grid_models_match_serial():
    # one model per thread (a model memoises and warm-starts on itself), F = 3 window solves
    loop = ebenv.preset("paper_network").loops[0]
    deltas = [0.5, 1.0, 2.0, 4.0]
    cs = np.linspace(0.1, 0.9, 5)
    serial = [GridModel(loop, d, 3, cells=48).event_probs(cs) for d in deltas]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(lambda d: GridModel(loop, d, 3, cells=48).event_probs(cs), deltas))
    for got, want in zip(threaded, serial, strict=True):
        assert np.array_equal(got, want)
