"""Atomic outputs: nothing half-written, ordinary permissions, deterministic JSON."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from citysim_twin.fileio import atomic_dir, atomic_write_text, sha256_file, write_json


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
