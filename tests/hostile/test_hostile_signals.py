"""Hostile signal files for ``citysim-twin build SITE --signal-log FILE`` (issues 14 and 17):
each must exit 2 with one message naming the file, row and column, no traceback, bounded
memory, and nothing written (the check runs before netconvert)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import MEMORY_LIMIT_BYTES, leftovers

SITE = "intersection_a"
HEADER = "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n"
DATA = Path(__file__).resolve().parent.parent / "data" / "signals"
UTDF = (DATA / "utdf_intersection_a.csv").read_text()

CASES = {
    # issue 14: IndexError before
    "header-only.csv": (HEADER, ("header-only.csv", "row 1", "column 'startFrame'",
                                 "no signal event after the header")),
    # issue 14: a child traceback trying to allocate 226 GiB before
    "all-red-forever.csv": (HEADER + "0,999999999,r,r,r,r,r,r,r,r\n",
                            ("all-red-forever.csv", "row 1", "column 'eventDuration'",
                             "longer than the longest")),
    "conflict.csv": (HEADER + "0,30,r,g,r,r,r,g,r,r\n900,30,r,g,r,g,r,g,r,r\n",
                     ("conflict.csv", "row 2", "column 'WBT'", "conflicting greens")),
    "atspm-code.csv": ("SignalID,Timestamp,EventCode,EventParam\n"
                       "1,2024-05-01 07:00:00.0,1,2\n1,2024-05-01 07:00:01.0,999,2\n",
                       ("atspm-code.csv", "row 2", "column 'EventCode'", "not an event code")),
    "lights.csv": ("time,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n0,r,g,r,r,r,g,r,r\n"
                   "5,r,g,r,blue,r,g,r,r\n9,r,r,r,r,r,r,r,r\n",
                   ("lights.csv", "row 2", "column 'WBT'", "unknown signal state 'blue'")),
    "gap.csv": ("time,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n0,r,g,r,r,r,g,r,r\n"
                "999999999,r,r,r,r,r,r,r,r\n1000000000,r,r,r,r,r,r,r,r\n",
                ("gap.csv", "row 1", "column 'SBT'", "longer than the longest")),
    "utdf.csv": (UTDF.replace("Cycle Length,1,160", "Cycle Length,1,99999999"),
                 ("utdf.csv", "column 'DATA'", "Cycle Length")),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_signal_log_exits_2_naming_row_and_column(cli, tmp_path, name):
    text, needles = CASES[name]
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out"
    run = cli("build", SITE, "--signal-log", path, "--out", out)
    run.assert_user_error(*needles)
    assert run.peak_mb is not None and run.peak_mb < MEMORY_LIMIT_BYTES / 2**20
    assert leftovers(out) == []


def test_unknown_signal_format_is_refused(cli, tmp_path):
    path = tmp_path / "x.csv"
    path.write_text(HEADER)
    run = cli("build", SITE, "--signal-log", path, "--signal-format", "excel", "--out",
              tmp_path / "out")
    assert run.code == 2 and "--signal-format" in run.output and "Traceback" not in run.output
