"""How many threads the numerical libraries use: one, unless the user says otherwise.

The engine steps small batched numpy arrays and the learned policies are tiny MLPs: neither
gains from BLAS or torch thread pools, and on a machine whose cores are shared the pools' spinning
threads make every command several times slower (``BENCHMARKS.md``, "Threads"). So every
command of the ``ebenv`` CLI and the entry points that compute (:func:`ebenv.simulate`,
:func:`ebenv.analyze`, :func:`ebenv.analysis.optimize_threshold`, :func:`ebenv.reproduce.reproduce`,
the ``ebenv.baselines`` searches, ``agents.ppo.train``, ``agents.compare.compare``) run under
:func:`thread_limit`, which limits the BLAS/OpenMP pools (threadpoolctl) and torch's intra-op
threads, when torch is loaded, for the duration of the call and restores them afterwards.

The number of threads, first found wins:

1. the ``threads`` argument (``ebenv ... --threads N``);
2. the environment variable ``EBENV_THREADS``: a positive integer, or ``0`` to leave every
   library's own default alone;
3. ``OMP_NUM_THREADS``, when the user has set it (its first number);
4. otherwise one.

Importing this module changes nothing; a loop of your own over ``NetworkEngine.step`` or an
environment can use ``with thread_limit(): ...`` the same way.

Results whose digits must not depend on the machine take one more step. A multithreaded BLAS
splits a matrix product or a reduction among its threads and adds the parts in an order that
depends on how many there are, so the last digits change with the thread count.
:func:`one_blas_thread` runs a block with every BLAS and OpenMP pool limited to one thread,
whatever :func:`thread_limit` allows, and restores them afterwards; it is re-entrant and safe to
enter from several threads at once (the outermost entry sets the limit, the last one to leave
restores it). :func:`serial` is the same as a decorator; the analysis's entry points use it, so
an analysis gives the same bits serially, on a process pool and on Ray.
"""

from __future__ import annotations

import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

from ebenv.errors import InvalidInputError

__all__ = ["ENV_VAR", "one_blas_thread", "serial", "thread_limit"]

#: The environment variable that sets the number of threads (``0``: no limit).
ENV_VAR = "EBENV_THREADS"

_active: list[int | None] = []  # the numbers of the blocks in force, innermost last (None: no limit)


def _wanted(threads: int | None) -> int | None:
    """The number of threads asked for (see the module), ``None`` for no limit; inside a block,
    ``threads=None`` keeps the block's number."""
    if threads is None and _active:
        return _active[-1]
    if threads is None:
        text = os.environ.get(ENV_VAR, "").strip()
        if text:
            try:
                threads = int(text)
            except ValueError:
                raise InvalidInputError(f"{ENV_VAR} must be an integer >= 0 (0: no limit), got {text!r}") from None
            if threads < 0:
                raise InvalidInputError(f"{ENV_VAR} must be an integer >= 0 (0: no limit), got {text!r}")
            return threads or None
        omp = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
        if omp:
            return int(omp) if omp.isdigit() and int(omp) >= 1 else None  # the user's setting, unparsed: theirs
        return 1
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
        raise InvalidInputError(f"threads must be an integer >= 0 (0: no limit), got {threads!r}")
    return threads or None


@contextmanager
def thread_limit(threads: int | None = None) -> Iterator[int | None]:
    """Limit the BLAS/OpenMP pools and torch's threads for the block; yield the number (``None``: no limit).

    ``threads``: the number (``0``: no limit); ``None`` (default): the enclosing block's number
    (so ``ebenv ... --threads N`` holds for everything the command calls), else ``EBENV_THREADS``,
    else the user's ``OMP_NUM_THREADS``, else one. Nested blocks with the same number cost next to
    nothing (only torch, if loaded since, is set). Also a decorator (``@thread_limit()``).

    Raises:
        InvalidInputError: a bad ``threads`` or ``EBENV_THREADS``.
    """
    n = _wanted(threads)
    if n is None:
        _active.append(None)
        try:
            yield None
        finally:
            _active.pop()
        return
    torch = sys.modules.get("torch")
    torch_before = torch.get_num_threads() if torch is not None else None
    pools = None
    if not _active or _active[-1] != n:
        from threadpoolctl import threadpool_limits

        pools = threadpool_limits(limits=n)
    if torch is not None and torch_before != n:
        torch.set_num_threads(n)
    _active.append(n)
    try:
        yield n
    finally:
        _active.pop()
        if torch is not None and torch_before is not None and torch.get_num_threads() != torch_before:
            torch.set_num_threads(torch_before)
        if pools is not None:
            pools.restore_original_limits()


_F = TypeVar("_F", bound=Callable[..., Any])

_lock = threading.Lock()
_depth = 0
_limiter: Any = None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit every BLAS/OpenMP thread pool to one thread while the block runs."""
    global _depth, _limiter
    from threadpoolctl import threadpool_limits

    with _lock:
        if _depth == 0:
            # the libraries are looked up at every outermost entry: one loaded since is limited too
            _limiter = threadpool_limits(limits=1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _limiter.restore_original_limits()
                _limiter = None


def serial(fn: _F) -> _F:
    """Run ``fn`` under :func:`one_blas_thread`."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with one_blas_thread():
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
