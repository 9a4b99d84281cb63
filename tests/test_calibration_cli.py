"""The ``calibrate`` command: bad input exits 2 with a message; the bundled sample end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from citysim_twin.cli import main
from citysim_twin.paths import scenarios_dir


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--min-duration", "0"], "min-duration"),
        (["--scheduler", "localhost:8786"], "tcp://HOST:PORT"),
        (["--scheduler", "tcp://"], "no host"),
        (["--scheduler", "tcp://localhost:port"], "port must be a number"),
        (["--val-fraction", "1"], "--val-fraction"),
        (["--max-pairs", "0"], "--max-pairs"),
        (["--workers", "0"], "--workers"),
        (["--data", "/nonexistent/citysim"], "not found"),
        (["--speed-weight", "-1"], "speed-weight"),
    ],
)
def test_bad_options_exit_2_with_a_message(tmp_path, capsys, extra, message):
    """Refused before the recording is read: the default one would be synthesised first
    (a minute or more), so each case takes a fraction of a second."""
    code = main(["-q", "calibrate", "intersection_a", "--out", str(tmp_path)] + extra)
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "intersection_a" / "calibration_report.json").exists()


def test_unknown_site_exits_2(tmp_path, capsys):
    assert main(["-q", "calibrate", "nowhere", "--out", str(tmp_path)]) == 2
    assert "unknown site" in capsys.readouterr().err


@pytest.mark.slow
def test_calibrate_bundled_sample_end_to_end(tmp_path, capsys):
    sample = scenarios_dir() / "samples" / "intersection_a"
    code = main(["-q", "calibrate", "intersection_a", "--data", str(sample), "--out",
                 str(tmp_path), "--min-duration", "10", "--workers", "2"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "SYNTHETIC" in out and "NRMSE" in out
    site = Path(tmp_path) / "intersection_a"
    report = json.loads((site / "calibration_report.json").read_text())
    assert report["synthetic"] is True and report["pairs_used"] >= 3
    assert report["pair_extraction"]["class_source"] == "given (ground truth)"
    assert "ground_truth" in report
    assert (site / "intersection_a.vtypes.add.xml").is_file()
