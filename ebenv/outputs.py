"""Writing results: output folders, atomic files, sets of files, strict JSON, CSV, figures.

Every file that ebenv's API, its commands and its scripts write goes through this module, so
that the guarantees below hold everywhere:

* **Atomic files.** :func:`atomic_write` and :func:`atomic_path` write to a uniquely named
  temporary file in the destination folder, flush it to disk and rename it into place. A
  fault at any byte (a full disk, an exception, Ctrl-C) leaves the previous file untouched and
  removes the temporary file: no ``*.tmp`` is left behind.
* **Sets of files.** :func:`result_set` stages every file of one result (a table, its CSV,
  its JSON and its figures) in a hidden folder inside the output folder; only when all of them
  are complete are they renamed into place (Ctrl-C is held back during the renames, which
  write no data), and a manifest naming the set is written last. Files of the previous set
  that the new one does not have are removed. So a fault leaves either the whole old result
  or the whole new one, never a mix.
* **Strict JSON.** :func:`dumps_json` never writes the ``NaN``/``Infinity`` tokens that
  strict parsers reject: ``inf`` and ``-inf`` are written as the strings ``"inf"`` and
  ``"-inf"`` (``float("inf")`` reads them back), ``nan`` (a missing or undefined value) as
  ``null``. :func:`loads_json` reads such a document back with the infinities as floats.
* **Clear errors.** An unusable output folder is reported as one :class:`ValueError` that
  names it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ebenv.errors import InvalidInputError

__all__ = [
    "MANIFEST",
    "ResultSet",
    "atomic_path",
    "atomic_write",
    "csv_text",
    "dumps_json",
    "hold_interrupts",
    "loads_json",
    "plain",
    "result_set",
    "strict",
    "write_json",
    "writable_dir",
    "writable_file",
]

MANIFEST = ".ebenv-manifest.json"
"""Name of the file, written last, that lists the files of a result set in its folder."""


# --------------------------------------------------------------------------- folders


def writable_dir(path: str | Path) -> Path:
    """Create ``path`` if needed and check that files can be written there.

    Raises:
        ValueError: the folder cannot be created or written, naming it and the reason.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".ebenv-write-test-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InvalidInputError(f"cannot write to output folder {str(out)!r}: {exc.strerror or exc}") from None
    return out


def writable_file(path: str | Path) -> Path:
    """Check, before any work, that ``path`` can be written (its folder is created if needed)."""
    path = Path(path)
    if path.is_dir():
        raise InvalidInputError(f"output file {str(path)!r} is a folder")
    writable_dir(path.parent if str(path.parent) else Path("."))
    return path


# --------------------------------------------------------------------------- atomic files


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


_held = threading.local()


@contextlib.contextmanager
def hold_interrupts() -> Iterator[None]:
    """Hold Ctrl-C back for the duration of the block, then deliver it as ``KeyboardInterrupt``.

    For short critical sections that must not be cut in the middle (renaming a set of files,
    saving a checkpoint). Any number of Ctrl-C presses inside the block count as one. Blocks
    nest: an inner block leaves the delivery to the outermost one. Outside the main thread
    (where Python cannot install signal handlers) the block runs unprotected.
    """
    if threading.current_thread() is not threading.main_thread() or getattr(_held, "depth", 0) > 0:
        yield
        return
    pending: list[Any] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(frame))
    except ValueError:  # signals unavailable here (e.g. an embedded interpreter)
        yield
        return
    _held.depth = 1
    try:
        yield
    finally:
        _held.depth = 0
        signal.signal(signal.SIGINT, previous)
        if pending:
            raise KeyboardInterrupt


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path`` through, for libraries that write files themselves.

    ``with atomic_path("model.zip") as tmp: model.save(tmp)``: on a clean exit ``tmp`` is
    renamed to ``path`` (Ctrl-C held back during the rename); on any exception the temporary
    file is removed and ``path`` keeps its previous content. ``tmp`` keeps ``path``'s suffix
    (some writers choose the format from it).
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent or ".")
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, _FILE_MODE)  # mkstemp makes 0600; a result file gets the usual umask mode
    try:
        yield tmp
        with hold_interrupts():
            if tmp.exists():
                with open(tmp, "rb") as fh:
                    os.fsync(fh.fileno())
            os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically; returns ``path``."""
    path = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())
    return path


# --------------------------------------------------------------------------- values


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


def strict(value: Any) -> Any:
    """:func:`plain`, with ``inf``/``-inf`` as ``"inf"``/``"-inf"`` and ``nan`` as ``None``."""
    value = plain(value)
    if isinstance(value, float):
        if math.isnan(value):
            return None
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value
    if isinstance(value, dict):
        return {str(k): strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def dumps_json(value: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``value`` (numpy values included); see the module docstring."""
    return json.dumps(strict(value), indent=indent, allow_nan=False)


def _revive(value: Any) -> Any:
    if value == "inf":
        return math.inf
    if value == "-inf":
        return -math.inf
    if isinstance(value, list):
        return [_revive(v) for v in value]
    if isinstance(value, dict):
        return {k: _revive(v) for k, v in value.items()}
    return value


def loads_json(text: str) -> Any:
    """Read a document written by :func:`dumps_json`, with ``"inf"``/``"-inf"`` as floats."""
    return _revive(json.loads(text))


def write_json(path: str | Path, value: Any) -> Path:
    """Write ``value`` as strict JSON to ``path``, atomically."""
    return atomic_write(path, dumps_json(value) + "\n")


def csv_text(rows: Iterable[Mapping[str, Any]], fieldnames: list[str] | None = None) -> str:
    """CSV text of ``rows`` (one dict each; the first row's keys are the columns by default).

    Values are written as in strict JSON: ``inf`` as ``inf``, ``nan``/``None`` as an empty
    cell, lists as ``a;b;c``.
    """
    rows = list(rows)
    names = fieldnames or (list(rows[0]) if rows else [])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=names, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        cells = {}
        for k in names:
            v = strict(row.get(k))
            cells[k] = ";".join("" if x is None else str(x) for x in v) if isinstance(v, list) else v
        writer.writerow(cells)
    return buf.getvalue()


# --------------------------------------------------------------------------- sets of files


class ResultSet:
    """Files staged for one result; see :func:`result_set`.

    Every writer returns the final path of its file (where it will be once the set is
    committed); :meth:`path` gives a staging path for libraries that write files themselves.
    """

    def __init__(self, out: Path, staging: Path) -> None:
        self.out = out
        self.staging = staging
        self.names: list[str] = []

    def path(self, name: str) -> Path:
        """The staging path of file ``name`` (relative to the result folder; may hold ``/``)."""
        rel = Path(name)
        if rel.is_absolute() or ".." in rel.parts:
            raise InvalidInputError(f"result file names must stay inside the result folder, got {name!r}")
        if name not in self.names:
            self.names.append(name)
        target = self.staging / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        return target

    def write_text(self, name: str, text: str) -> Path:
        """Stage a text file (UTF-8)."""
        self.path(name).write_text(text, encoding="utf-8")
        return self.out / name

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Stage a binary file."""
        self.path(name).write_bytes(data)
        return self.out / name

    def write_json(self, name: str, value: Any) -> Path:
        """Stage a strict-JSON file."""
        return self.write_text(name, dumps_json(value) + "\n")

    def write_csv(self, name: str, rows: Iterable[Mapping[str, Any]], fieldnames: list[str] | None = None) -> Path:
        """Stage a CSV file (see :func:`csv_text`)."""
        return self.write_text(name, csv_text(rows, fieldnames))

    def save_figure(self, fig: Any, stem: str, dpi: int = 110) -> list[Path]:
        """Stage a matplotlib figure as ``stem.png`` and ``stem.svg``; close it.

        Saved with ``bbox_inches="tight"``: the image holds everything drawn, a legend placed
        beside the axes included (nothing is clipped at the edges)."""
        import matplotlib.pyplot as plt

        try:
            paths = []
            for ext in ("png", "svg"):
                fig.savefig(self.path(f"{stem}.{ext}"), dpi=dpi, format=ext, bbox_inches="tight")
                paths.append(self.out / f"{stem}.{ext}")
        finally:
            plt.close(fig)
        return paths

    def _commit(self) -> None:
        old = _read_manifest(self.out)
        with hold_interrupts():
            for name in self.names:
                src = self.staging / name
                dst = self.out / name
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
            for name in old:
                if name not in self.names:
                    with contextlib.suppress(OSError):
                        (self.out / name).unlink()
            atomic_write(self.out / MANIFEST, json.dumps({"files": self.names}, indent=2) + "\n")
        _fsync_dir(self.out)


def _read_manifest(out: Path) -> list[str]:
    try:
        data = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        return [str(n) for n in data.get("files", [])]
    except (OSError, ValueError, AttributeError):
        return []


@contextlib.contextmanager
def result_set(out: str | Path) -> Iterator[ResultSet]:
    """Write several files of one result as a set: all of them or none.

    ``with result_set("results/sweep") as rs: rs.write_csv("sweep.csv", rows); rs.save_figure(fig, "sweep")``.
    The files are staged in a hidden folder inside ``out`` and renamed into place when the
    block ends without an exception; on an exception (a full disk, Ctrl-C) the staging folder
    is removed and ``out`` keeps its previous result.
    """
    folder = writable_dir(out)
    staging = Path(tempfile.mkdtemp(prefix=".ebenv-staging-", dir=folder))
    rs = ResultSet(folder, staging)
    try:
        yield rs
        rs._commit()
    finally:
        shutil.rmtree(staging, ignore_errors=True)
