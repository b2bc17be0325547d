"""Writing results: output folders, atomic files, figures as PNG and SVG, JSON-ready values.

Every command and script that writes results goes through these helpers, so that a finished
file is never half-written (write to a temporary name, then rename) and an unusable output
folder is reported as one clear :class:`ValueError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write", "plain", "save_figure", "writable_dir"]


def writable_dir(path: str | Path) -> Path:
    """Create ``path`` if needed and check that files can be written there."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".ebenv-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write to output folder {str(out)!r}: {exc.strerror}") from None
    return out


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file renamed into place."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(data, bytes):
        tmp.write_bytes(data)
    else:
        tmp.write_text(data)
    os.replace(tmp, path)
    return path


def save_figure(fig: Any, out: str | Path, stem: str, dpi: int = 110) -> list[Path]:
    """Save a matplotlib figure as ``stem.png`` and ``stem.svg`` in ``out``; close it."""
    import matplotlib.pyplot as plt

    paths = []
    for ext in ("png", "svg"):
        path = Path(out) / f"{stem}.{ext}"
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    plt.close(fig)
    return paths


def plain(value: Any) -> Any:
    """numpy arrays and scalars (also inside dicts, lists, tuples) as plain Python values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.floating | np.integer | np.bool_):
        return value.item()
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value
