"""The project's own error types: what the ``ebenv`` command reports as bad input.

Everything the library raises for a bad value, configuration or file derives from
:class:`EbenvError`; the command line prints those as one line and exits with 2, and lets any
other exception through as a traceback (a bug). :class:`InvalidInputError` is also a
``ValueError``, so ``except ValueError`` and ``pytest.raises(ValueError)`` keep working.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "EXTRA_OF_MODULE",
    "EbenvError",
    "InvalidInputError",
    "MissingExtraError",
    "UsageError",
    "UserFileError",
]

#: The optional extra (``pip install "ebenv[EXTRA]"``) that provides each optional top-level module.
EXTRA_OF_MODULE: dict[str, str] = {
    "torch": "rl",
    "stable_baselines3": "rl",
    "tensorboard": "rl",
    "matplotlib": "plot",
    "supersuit": "bench",
    "mpe2": "bench",
    "pygame": "bench",
    "ray": "ray",
}

_EXTRA_PURPOSE = {
    "rl": "PyTorch and stable-baselines3, for training and running learned triggers",
    "plot": "matplotlib, for the figures",
    "bench": "SuperSuit and mpe2, for the comparisons of the benchmarks",
    "ray": "Ray and RLlib, for sweeps and training on a Ray cluster and the RLlib path",
}


class EbenvError(Exception):
    """Base of every error ebenv raises on purpose (bad input, a missing optional extra)."""


class InvalidInputError(EbenvError, ValueError):
    """A bad value, configuration, model or file given by the user."""


class UsageError(InvalidInputError):
    """Bad use of the command line (an option's value, options that exclude each other)."""


class UserFileError(InvalidInputError):
    """A file or folder the user named cannot be read or written (the ``OSError`` as its cause).

    Attributes:
        path: the file or folder.
    """

    def __init__(self, path: str | Path, action: str, exc: OSError) -> None:
        self.path = Path(path)
        reason = exc.strerror or str(exc) or type(exc).__name__
        super().__init__(f"cannot {action} {str(path)!r}: {reason}")


class MissingExtraError(EbenvError, ImportError):
    """An optional dependency is not installed; the message says which extra provides it.

    Also an ``ImportError``, so code that degrades without an optional package keeps working.

    Attributes:
        extra: the extra's name (``rl``, ``plot`` or ``bench``).
    """

    def __init__(self, extra: str, module: str | None = None) -> None:
        self.extra = extra
        what = f"{module} is not installed" if module else f"the {extra} extra is not installed"
        purpose = _EXTRA_PURPOSE.get(extra)
        super().__init__(
            f"{what}; install the {extra} extra{f' ({purpose})' if purpose else ''}: "
            f'pip install "ebenv[{extra}]" (in a source checkout: pip install -e ".[{extra}]")',
            name=module,
        )

    @classmethod
    def from_import_error(cls, exc: ImportError) -> MissingExtraError | None:
        """The extra that provides the module ``exc`` failed to import, or ``None`` if no extra does."""
        if isinstance(exc, MissingExtraError):
            return exc
        top = (exc.name or "").split(".")[0]
        extra = EXTRA_OF_MODULE.get(top)
        return None if extra is None else cls(extra, top)
