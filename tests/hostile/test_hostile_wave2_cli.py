"""Hostile input to the second-wave commands: ``site init``, its ``--lanes`` file, and the signal
logs of ``build --signal-log`` (CitySim CSV, state changes, ATSPM), run through the real CLI
(:func:`conftest.run_cli`): exit 2, the file / row / column named, bounded memory, no traceback,
nothing written or the previous output intact.

Defects these cases found (each failed before its fix):

* ``site init`` sized the frame from one absurd ``carCenterX`` (5e8 px: a 500 000 000 px frame
  written; 1e300: a message about ``origin_lat inf``, not the cell);
* a lane .npy whose header claims a (10¹¹, 2) float64 array: MemoryError, exit 1;
* a lane file without polygons: the message named the scenario's ``[lanes] count``;
* disk full while ``site init --force`` writes: "error: File too large" naming no file;
* a CitySim signal log with a start frame of 2^63: OverflowError, exit 1; Latin-1 bytes: no row;
  a semicolon-separated log: eleven "missing column" lines.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import test_hostile_io as hio
from conftest import MEMORY_LIMIT_BYTES, CliRun, leftovers
from test_hostile_io import BAD_ROW, with_cell, write_lines

sample_lines = hio.sample_lines  # the fixture: the first rows of the bundled sample
SITE = "intersection_a"
PEAK_MB = MEMORY_LIMIT_BYTES / 2**20


def recording(tmp_path: Path, lines: list[str]) -> Path:
    """A CitySim-format folder ``rec/Trajectories/MySite-01.csv`` of ``lines`` (SYNTHETIC: the
    bundled sample's first rows)."""
    traj = tmp_path / "rec" / "Trajectories"
    traj.mkdir(parents=True)
    write_lines(traj / "MySite-01.csv", lines)
    return tmp_path / "rec"


def refused(run: CliRun, *needles: str) -> None:
    run.assert_user_error(*needles)
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, run.peak_mb


@pytest.mark.parametrize("column, value, shown", [
    ("carCenterX", "1e300", "1e+300 px"),
    ("carCenterY", "500000000", "5e+08 px"),
    ("carCenterX", "-70000", "-70000 px"),
])
def test_site_init_refuses_an_absurd_pixel_that_would_size_the_frame(cli, tmp_path,
                                                                     sample_lines, column,
                                                                     value, shown):
    rec = recording(tmp_path, with_cell(sample_lines, BAD_ROW, column, value))
    run = cli("site", "init", rec, "--name", "mysite", "--out", "out")
    refused(run, "MySite-01.csv", f"row {BAD_ROW}", f"column '{column}'", shown)
    assert leftovers(tmp_path / "out") == []


def huge_header_npy(path: Path) -> Path:
    """A .npy whose header claims a (10¹¹, 2) float64 array (1.6 TB) over 64 bytes of data."""
    header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (100000000000, 2), }"
    header += b" " * (117 - len(header)) + b"\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header
                     + b"\0" * 64)
    return path


def empty_npy(path: Path) -> Path:
    np.save(path, np.zeros((0,), object), allow_pickle=True)  # writing one; never np.load'ed
    return path


@pytest.mark.parametrize("make, needles", [
    (huge_header_npy, ["lanes.npy", "(100000000000, 2)", "64 after it"]),
    (empty_npy, ["lanes.npy", "holds no polygon"]),
])
def test_site_init_lane_file_that_lies_is_refused(cli, tmp_path, sample_lines, make, needles):
    rec = recording(tmp_path, sample_lines)
    lanes = make(tmp_path / "lanes.npy")
    run = cli("site", "init", rec, "--name", "mysite", "--out", "out", "--lanes", lanes)
    refused(run, *needles)
    assert leftovers(tmp_path / "out") == []


def test_site_init_disk_full_keeps_the_previous_toml_and_names_it(cli, tmp_path, sample_lines):
    rec = recording(tmp_path, sample_lines)
    first = cli("site", "init", rec, "--name", "mysite", "--out", "out")
    assert first.code == 0, first.output[-3000:]
    toml = tmp_path / "out" / "mysite.toml"
    before = hashlib.sha256(toml.read_bytes()).hexdigest()
    run = cli("site", "init", rec, "--name", "mysite", "--out", "out", "--force", "--origin",
              "40.0,-75.0", file_size_limit=1000)
    refused(run, "out/mysite.toml", "File too large")
    assert hashlib.sha256(toml.read_bytes()).hexdigest() == before
    assert leftovers(tmp_path / "out") == ["mysite.toml"]


HEADER = "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n"
SIGNALS = {
    "start-2^63.csv": (HEADER + "0,30,r,g,r,r,r,g,r,r\n9223372036854775807,30,r,r,r,g,r,r,r,g\n",
                       None, ["row 2", "column 'startFrame'", "0 ... 2147483647"]),
    "latin1.csv": ((HEADER + "0,30,r,g,r,r,r,g,r,r\n900,30,r,r,r,g,r,r,r,g\n"
                    "1800,30,r,r,r,\xe9,r,r,r,g\n").encode("latin-1"),
                   None, ["row 3", "0xe9 is not UTF-8"]),
    "semicolons.csv": (HEADER.replace(",", ";") + "0;30;r;g;r;r;r;g;r;r\n", None,
                       ["separated by semicolons"]),
    "changes-tabs.csv": ("time\tSBL\tSBT\n0\tr\tg\n", "state_changes",
                         ["separated by tabs"]),
    "changes-latin1.csv": ("time,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n0,r,g,r,r,r,g,r,r\n"
                           "5,r,r,r,\xe9,r,r,r,r\n".encode("latin-1"), None,
                           ["row 2", "0xe9 is not UTF-8"]),
    "atspm-param.csv": ("SignalID,Timestamp,EventCode,EventParam\n1,2024-05-01 07:00:00.0,1,"
                        + "9" * 5000 + "\n1,2024-05-01 07:00:30.0,8,2\n", None,
                        ["row 1", "column 'EventParam'", "event parameter"]),
}


@pytest.mark.parametrize("name", sorted(SIGNALS))
def test_bad_signal_log_of_wave2_exits_2_naming_the_cell(cli, tmp_path, name):
    text, fmt, needles = SIGNALS[name]
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    args = ["build", SITE, "--signal-log", path, "--out", "out"]
    if fmt is not None:
        args += ["--signal-format", fmt]
    run = cli(*args)
    refused(run, name, *needles)
    assert len(run.output) < 20_000  # a 5000-digit cell is not echoed whole
    assert leftovers(tmp_path / "out") == []


def test_site_init_on_a_header_only_file_says_so(cli, tmp_path, sample_lines):
    rec = recording(tmp_path, sample_lines[:1])
    run = cli("site", "init", rec, "--name", "mysite", "--out", "out")
    refused(run, "MySite-01.csv", "no data rows")
    assert leftovers(tmp_path / "out") == []


@pytest.mark.parametrize("name, content", [
    ("garbage.csv", bytes(range(256)) * 20),
    ("zero.csv", b""),
    ("x.npy", b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }"
              + b" " * 58 + b"\n" + b"\0" * 24),
    ("map.osm", b"<osm version='0.6'></osm>\n"),
    ("bad.parquet", b"PAR1 not really"),
    ("IntersectionA-02.csv.gz", b"\x1f\x8b\x08\x00" + b"\0" * 40),
])
def test_info_on_any_file_is_exit_2_naming_it(cli, tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    run = cli("info", path, "--site", SITE)
    refused(run, name)
    assert not any(ord(ch) < 32 and ch not in "\n\t" for ch in run.output)


def test_no_source_file_unpickles_with_np_load():
    """Lane files come from third parties: only :func:`citysim_twin.io.lanes.safe_load_npy`
    (numpy-only unpickler) may read an object array; ``np.load(..., allow_pickle=True)`` would
    run whatever a file's pickle says."""
    import re

    import citysim_twin

    root = Path(citysim_twin.__file__).parent
    hits = [f"{p.relative_to(root)}:{n}" for p in sorted(root.rglob("*.py"))
            for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if re.search(r"np\.load\(|numpy\.load\(|pickle\.loads?\(", line)]
    assert hits == [], hits
