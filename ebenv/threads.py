"""One BLAS thread for the computations whose digits must not depend on the machine.

A multithreaded BLAS splits a matrix product or a reduction among its threads and adds the
parts in an order that depends on how many there are, so the last digits of a result change
with ``OMP_NUM_THREADS``. :func:`one_blas_thread` runs a block with every BLAS and OpenMP pool
of the process limited to one thread (``threadpoolctl``), and restores them afterwards. It is
re-entrant and safe to enter from several threads at once: the outermost entry sets the limit,
the last one to leave restores it. :func:`serial` is the same as a decorator.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

__all__ = ["one_blas_thread", "serial"]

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
