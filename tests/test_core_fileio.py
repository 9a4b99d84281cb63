"""Atomic outputs: nothing half-written, ordinary permissions, deterministic JSON; output sets
staged and swapped in at once (report last), killed runs' staging folders cleaned up."""

from __future__ import annotations

import errno
import os
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from citysim_twin.fileio import (
    OutputSet,
    OutputWriteError,
    atomic_dir,
    atomic_write_text,
    remove_stale_staging,
    sha256_file,
    write_json,
)


def test_atomic_write_gives_ordinary_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
        with atomic_dir(tmp_path / "d") as d:
            (d / "f").write_text("y")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755


def test_atomic_dir_leaves_previous_contents_on_failure(tmp_path):
    final = tmp_path / "out"
    with atomic_dir(final) as d:
        (d / "kept.txt").write_text("first")
    with pytest.raises(RuntimeError):
        with atomic_dir(final) as d:
            (d / "half.txt").write_text("partial")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in final.iterdir()) == ["kept.txt"]


def test_write_json_is_deterministic_and_plain(tmp_path):
    data = {"b": np.float32(1.5), "a": [np.int64(2), (3, 4)], "nan": float("nan")}
    p1 = write_json(tmp_path / "1.json", data)
    p2 = write_json(tmp_path / "2.json", dict(reversed(list(data.items()))))
    assert sha256_file(p1) == sha256_file(p2)
    assert p1.read_text() == '{\n  "a": [\n    2,\n    [\n      3,\n      4\n    ]\n  ],\n  "b": 1.5,\n  "nan": null\n}\n'


def test_staged_outputs_keep_other_commands_files(tmp_path):
    from citysim_twin.fileio import staged_outputs

    final = tmp_path / "site"
    final.mkdir()
    (final / "other_command.json").write_text("kept")
    (final / "mine.json").write_text("old")
    with staged_outputs(final) as stage:
        (stage / "mine.json").write_text("new")
        (stage / "sub").mkdir()
        (stage / "sub" / "f").write_text("x")
    with pytest.raises(RuntimeError):
        with staged_outputs(final) as stage:
            (stage / "mine.json").write_text("half")
            raise RuntimeError("interrupted")
    assert (final / "other_command.json").read_text() == "kept"
    assert (final / "mine.json").read_text() == "new"
    assert (final / "sub" / "f").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site"]


def test_output_set_swaps_the_whole_set_in_report_last(tmp_path, monkeypatch):
    site = tmp_path / "site"
    site.mkdir()
    (site / "other.json").write_text("another command's")
    (site / "plots").mkdir()
    (site / "plots" / "old.png").write_text("old plot")
    (site / "old_extra.csv").write_text("of an earlier, larger set")
    order = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (order.append(Path(b).name), real_replace(a, b)))
    with OutputSet(site, "demo", last=["demo_report.json"], stale=["old_extra*"]) as out:
        assert out.path.parent.name.startswith(f".staging-demo-{os.getpid()}-")
        assert out.path.parent.parent == site
        (out.path / "demo_report.json").write_text("{}")
        (out.path / "a.csv").write_text("a")
        (out.path / "plots").mkdir()
        (out.path / "plots" / "new.png").write_text("new plot")
        staged = out.path / "plots" / "new.png"
    assert out.final(staged) == site / "plots" / "new.png"
    assert [n for n in order if not n.startswith(".")][-1] == "demo_report.json"
    assert sorted(p.name for p in site.iterdir()) == ["a.csv", "demo_report.json", "other.json",
                                                     "plots"]
    assert [p.name for p in (site / "plots").iterdir()] == ["new.png"]  # folders replaced whole


def test_output_set_failure_changes_nothing(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "r_report.json").write_text("old")
    before = sorted(site.iterdir())
    for exc in (RuntimeError("bug"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with OutputSet(site, "demo") as out:
                (out.path / "r_report.json").write_text("half")
                raise exc
        assert sorted(site.iterdir()) == before and (site / "r_report.json").read_text() == "old"


def test_output_set_disk_full_is_a_user_error_naming_the_folder(tmp_path):
    site = tmp_path / "site"
    with pytest.raises(OutputWriteError, match=r"site: cannot write the demo outputs: No space"):
        with OutputSet(site, "demo"):
            raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(OSError, match="elsewhere"):  # not a write into the set: left alone
        with OutputSet(site, "demo"):
            raise OSError(errno.EACCES, "Permission denied", "/elsewhere/input.csv")
    assert list(site.iterdir()) == []


def test_killed_runs_staging_folders_are_removed(tmp_path):
    dead = tmp_path / ".staging-demo-999999999-x"
    dead.mkdir()
    live = tmp_path / f".staging-demo-{os.getppid()}-x"
    live.mkdir()
    stale = tmp_path / f".staging-demo-{os.getppid()}-y"
    stale.mkdir()
    os.utime(stale, (time.time() - 2 * 86400,) * 2)
    unrelated = tmp_path / ".staging-notes"
    unrelated.mkdir()
    assert sorted(p.name for p in remove_stale_staging(tmp_path)) == sorted([dead.name,
                                                                             stale.name])
    assert live.exists() and unrelated.exists()
