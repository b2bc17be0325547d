"""The one writer of results: atomic files, sets of files, strict JSON; faults injected mid-write."""

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ebenv.outputs import (
    MANIFEST,
    atomic_path,
    atomic_write,
    csv_text,
    dumps_json,
    hold_interrupts,
    loads_json,
    result_set,
    writable_dir,
    write_json,
)


def strict_loads(text: str):
    """A JSON parser as strict as JavaScript's JSON.parse: NaN and Infinity are errors."""

    def reject(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=reject)


def leftovers(folder: Path) -> list[str]:
    """Temporary or staging files left in ``folder``."""
    return sorted(p.name for p in folder.rglob("*") if ".tmp" in p.name or p.name.startswith(".ebenv-staging"))


class Boom(Exception):
    pass


class FailingFile:
    """A writer that accepts ``limit`` bytes and then fails like a full disk."""

    def __init__(self, fh, limit: int) -> None:
        self.fh, self.limit, self.count = fh, limit, 0

    def write(self, data: bytes) -> None:
        room = self.limit - self.count
        if len(data) > room:
            self.fh.write(data[: max(room, 0)])
            self.fh.flush()
            raise OSError(28, "No space left on device")
        self.fh.write(data)
        self.count += len(data)


@pytest.mark.parametrize("fail_at", [0, 1, 7, 100, 4095])
def test_a_write_failing_at_any_byte_keeps_the_old_file_and_leaves_no_tmp(tmp_path, fail_at):
    target = tmp_path / "result.json"
    atomic_write(target, "old result\n")
    new = b"x" * 5000
    with pytest.raises(OSError), atomic_path(target) as tmp, open(tmp, "wb") as fh:
        FailingFile(fh, fail_at).write(new)
    assert target.read_text() == "old result\n"
    assert leftovers(tmp_path) == []


def test_ctrl_c_inside_a_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "model.zip"
    atomic_write(target, b"good checkpoint")
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise KeyboardInterrupt
    assert target.read_bytes() == b"good checkpoint" and leftovers(tmp_path) == []


def test_atomic_write_replaces_and_keeps_the_usual_file_mode(tmp_path):
    target = atomic_write(tmp_path / "a.txt", "one")
    atomic_write(target, "two")
    assert target.read_text() == "two"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600


def test_atomic_path_keeps_the_suffix_for_writers_that_choose_the_format_from_it(tmp_path):
    with atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"png")
    assert (tmp_path / "fig.png").read_bytes() == b"png"


def test_hold_interrupts_delivers_ctrl_c_after_the_block():
    done = []
    with pytest.raises(KeyboardInterrupt), hold_interrupts():
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)  # a second press is not lost work either
        done.append("finished")
    assert done == ["finished"]


def write_set(out: Path, version: str, files: list[str], fail_after: int | None = None) -> None:
    with result_set(out) as rs:
        for i, name in enumerate(files):
            if fail_after is not None and i == fail_after:
                raise Boom("disk full")
            rs.write_text(name, f"{version} {name}\n")


@pytest.mark.parametrize("fail_after", [0, 1, 2])
def test_a_result_set_is_all_old_or_all_new(tmp_path, fail_after):
    out = tmp_path / "sweep"
    files = ["sweep.csv", "sweep.json", "sweep.png"]
    write_set(out, "old", files)
    with pytest.raises(Boom):
        write_set(out, "new", files, fail_after=fail_after)
    assert {p.name: p.read_text() for p in out.iterdir() if p.name != MANIFEST} == {n: f"old {n}\n" for n in files}
    assert leftovers(tmp_path) == []
    write_set(out, "new", files)
    assert all((out / n).read_text() == f"new {n}\n" for n in files) and leftovers(tmp_path) == []


def test_a_new_set_removes_the_old_sets_files_it_does_not_have(tmp_path):
    out = tmp_path / "r"
    write_set(out, "old", ["a.csv", "a.png", "sub/b.txt"])
    (out / "notes.txt").write_text("the user's own file")
    write_set(out, "new", ["a.csv"])
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == [MANIFEST, "a.csv", "notes.txt"]
    assert json.loads((out / MANIFEST).read_text()) == {"files": ["a.csv"]}


def test_result_set_names_stay_inside_the_folder(tmp_path):
    with pytest.raises(ValueError, match="inside"), result_set(tmp_path) as rs:
        rs.write_text("../escape.txt", "x")
    assert not (tmp_path.parent / "escape.txt").exists()


def test_strict_json_has_no_nan_or_infinity_tokens():
    value = {"cost": math.inf, "low": -math.inf, "missing": math.nan, "arr": np.array([1.0, np.inf, np.nan])}
    text = dumps_json(value)
    data = strict_loads(text)
    assert data == {"cost": "inf", "low": "-inf", "missing": None, "arr": [1.0, "inf", None]}
    assert loads_json(text)["cost"] == math.inf and float(data["cost"]) == math.inf


def test_write_json_and_csv_text_agree_on_special_values(tmp_path):
    write_json(tmp_path / "r.json", [{"a": math.inf, "b": math.nan, "c": [1, 2]}])
    assert strict_loads((tmp_path / "r.json").read_text()) == [{"a": "inf", "b": None, "c": [1, 2]}]
    assert csv_text([{"a": math.inf, "b": math.nan, "c": [1, 2]}]) == "a,b,c\ninf,,1;2\n"


def test_an_unwritable_folder_is_one_clear_error(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="cannot write to output folder"):
        writable_dir(tmp_path / "file" / "sub")


def run_with_file_size_limit(script: str, limit_bytes: int, cwd: Path) -> subprocess.CompletedProcess:
    """Run ``script`` with RLIMIT_FSIZE set (a full disk: writes past the limit fail with EFBIG)."""
    prelude = f"import resource\nresource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))\n"
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(script)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_simulate_out_under_a_full_disk_keeps_the_old_result(tmp_path):
    cli = "import sys; from ebenv.cli import main; sys.exit(main(sys.argv[1:] or {args!r}))"
    args = ["simulate", "--preset", "two_loops_no_retx", "--networks", "4", "--periods", "50", "--out", "res"]
    ok = subprocess.run(
        [sys.executable, "-c", cli.format(args=args)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert ok.returncode == 0, ok.stderr
    good = (tmp_path / "res" / "simulation.json").read_text()
    assert len(good) > 200
    proc = run_with_file_size_limit(cli.format(args=args + ["--seed", "1"]), 200, tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert (tmp_path / "res" / "simulation.json").read_text() == good
    assert leftovers(tmp_path) == []


def test_sweep_out_under_a_full_disk_keeps_the_old_set(tmp_path):
    pytest.importorskip("matplotlib")
    cli = "import sys; from ebenv.cli import main; sys.exit(main({args!r}))"
    args = ["sweep", "--preset", "two_loops_no_retx", "--deltas", "0,2", "--networks", "4", "--periods", "50"]
    args += ["--out", "sw"]
    ok = subprocess.run(
        [sys.executable, "-c", cli.format(args=args)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert ok.returncode == 0, ok.stderr
    before = {p.name: p.read_bytes() for p in (tmp_path / "sw").iterdir()}
    assert {"sweep.csv", "sweep.json", "sweep.png", "sweep.svg"} <= set(before)
    proc = run_with_file_size_limit(cli.format(args=args + ["--seed", "3"]), 20_000, tmp_path)  # the PNG is larger
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert {p.name: p.read_bytes() for p in (tmp_path / "sw").iterdir()} == before
    assert leftovers(tmp_path) == []
