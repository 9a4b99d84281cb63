"""A real CitySim folder's own signal logs (SYNTHETIC vehicles and logs, the release's layout
written by :mod:`citysim_twin.testing.real_layout`): the build programmes the lights from them,
and every consumer reads a segment's log on that segment's clock, the same way."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from citysim_twin import cli
from citysim_twin.io.signals import SignalLog
from citysim_twin.io.signals.segments import SegmentLog, merged_segment_log, read_segment_logs
from citysim_twin.pipeline.georef import read_recording
from citysim_twin.pipeline.plot import signal_segments
from citysim_twin.pipeline.signals import true_logs
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.real_layout import write_real_folder


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CITYSIM_TWIN_CACHE", str(tmp_path / "cache"))


def _run(capsys, *args):
    code = cli.main(list(args))
    out = capsys.readouterr()
    assert "Traceback" not in out.err, out.err
    return code, out


def _build(capsys, tmp_path, data, *extra):
    """``build intersection_a --data DATA``: (output, build report)."""
    code, out = _run(capsys, "build", "intersection_a", "--data", str(data), *extra,
                     "--out", str(tmp_path / "out"))
    assert code == 0
    report = json.loads((tmp_path / "out/intersection_a/build_report.json").read_text())
    return out, report


def _logs_from_zero(folder):
    """Every segment's log rewritten to count from frame 0 (its own file's clock)."""
    for sig in folder.signal_files:
        rows = [line.split(",") for line in sig.read_text().splitlines()]
        first = int(rows[1][0])
        sig.write_text("\n".join(",".join([str(int(r[0]) - first), *r[1:]]) if i else ",".join(r)
                                 for i, r in enumerate(rows)) + "\n")


@pytest.fixture
def running_on(tmp_path):
    """frameNum runs on across three 8-s files; each signal log counts from 0."""
    folder = write_real_folder(tmp_path / "running", segments=3, seconds=8.0, seed=21,
                               frames="continuous", empty_cells=0, swapped_rows=0)
    _logs_from_zero(folder)
    return folder


def test_build_with_data_programmes_the_lights_from_the_recordings_own_log(tmp_path, capsys):
    folder = write_real_folder(tmp_path / "rec", segments=2, seconds=10.0, seed=22)
    out, report = _build(capsys, tmp_path, folder.root)
    notes = report["signal_input"]["notes"]
    assert notes["programme_from"] == "recording signal log"
    assert notes["recording_logs"] == [p.name for p in folder.signal_files]
    chosen = folder.signal_files[notes["segment"]]
    assert report["signal_input"]["file"].endswith(chosen.name)
    assert chosen.name in report["signal_programs"]["replay"]["timing_from"]
    assert "synthetic" not in report["signal_programs"]["replay"]["timing_from"].lower()
    assert "traffic lights" in out.out and chosen.name in out.out
    tls = (tmp_path / "out/intersection_a/intersection_a.tls.add.xml").read_text()
    assert chosen.name in tls


def test_build_with_one_trajectory_file_takes_its_own_segments_log(tmp_path, capsys):
    """``--data FOLDER/Trajectories/IntersectionA-02.csv``: that segment's log, not the site's
    bundled one (the loader finds it as for a folder, by name or ``-NN``)."""
    folder = write_real_folder(tmp_path / "rec", segments=2, seed=26)
    _, report = _build(capsys, tmp_path, folder.trajectory_files[1])
    notes = report["signal_input"]["notes"]
    assert notes["recording_logs"] == [folder.signal_files[1].name]
    assert report["signal_input"]["file"].endswith(folder.signal_files[1].name)


def test_build_with_data_without_logs_says_the_bundled_log_is_used(tmp_path, capsys, caplog):
    folder = write_real_folder(tmp_path / "rec", segments=1, seed=23, signals=False)
    with caplog.at_level("WARNING"):
        _, report = _build(capsys, tmp_path, folder.root)
    notes = report["signal_input"]["notes"]
    assert notes["programme_from"] == "site's bundled log (SYNTHETIC)"
    assert notes["recording_logs"] == []
    assert "has no signal log of its own" in caplog.text


def test_signal_log_option_wins_over_the_recordings_logs(tmp_path, capsys):
    folder = write_real_folder(tmp_path / "rec", segments=2, seed=24)
    other = write_real_folder(tmp_path / "other", segments=1, seconds=12.0, seed=25)
    mine = other.signal_files[0].rename(tmp_path / "mine-signal.csv")
    _, report = _build(capsys, tmp_path, folder.root, "--signal-log", str(mine))
    assert report["signal_input"]["file"].endswith("mine-signal.csv")
    assert "programme_from" not in report["signal_input"]["notes"]


def test_build_merges_logs_that_follow_each_other_on_the_segments_clocks(running_on, tmp_path,
                                                                        capsys):
    """Each log counts from 0, the frames run on: on their segments' clocks the three logs
    follow each other, so the network's programme is the whole recording's (24 s), merged."""
    out, report = _build(capsys, tmp_path, running_on.root)
    notes = report["signal_input"]["notes"]
    assert notes["programme_from"] == "recording signal logs, merged"
    assert notes["clock_shift_frames"] == {"0": 0, "1": 240, "2": 480}
    assert notes["recording_logs"] == [p.name for p in running_on.signal_files]
    log = report["signal_program"]["log"]
    assert log["first_frame"] == 0 and log["duration_s"] == pytest.approx(24.0, abs=0.05)
    assert "merged" in out.out


def test_merged_log_joins_an_event_cut_at_a_boundary(tmp_path):
    """Two SYNTHETIC segment logs of one controller cut in the middle of a green: one event
    across the boundary; a log starting 2 frames late (another clock) is not merged."""
    green, red = list("rgrrrgrr"), list("rrrgrrrg")
    a = SignalLog([0, 150], [5.0, 3.0], states=[green, red])  # frames 0-240
    b = SignalLog([240, 300], [2.0, 6.0], states=[red, green])  # red runs on to 300
    merged = merged_segment_log([SegmentLog(1, Path("b.csv"), b), SegmentLog(0, Path("a.csv"), a)])
    assert merged is not None
    assert merged.start_frame.tolist() == [0, 150, 300]
    assert merged.duration_s.tolist() == pytest.approx([5.0, 5.0, 6.0])
    assert merged.state_strings() == ["".join(green), "".join(red), "".join(green)]
    late = SignalLog([242], [2.0], states=[red])
    assert merged_segment_log([SegmentLog(0, Path("a.csv"), a),
                               SegmentLog(1, Path("c.csv"), late)]) is None


def test_every_consumer_reads_a_segments_log_on_its_clock(running_on, caplog):
    """The one loader: info, plots and ``signals infer``'s scoring get the logs shifted the
    same way (180/360 frames would have been the phases of another time)."""
    site = load_scenario("intersection_a")
    recording = read_recording(site, running_on.root)
    with caplog.at_level("WARNING"):
        logs = read_segment_logs(running_on.root, site, recording.tracks)
    assert [s.clock_shift_frames for s in logs] == [0, 240, 480]
    assert [s.log.start_frame[0] for s in logs] == running_on.first_frames
    assert "no overlap" in caplog.text
    truths = true_logs(recording, site)
    assert [t.start_frame[0] for t in truths] == running_on.first_frames
    plotted = signal_segments(site, recording)
    assert [s.log.start_frame[0] for s in plotted] == running_on.first_frames


def test_info_reports_the_logs_on_their_segments_clock(running_on, capsys):
    code, out = _run(capsys, "info", "intersection_a", "--data", str(running_on.root), "--json")
    assert code == 0
    signals = json.loads(out.out)["recording"]["signals"]
    assert [s["clock_shift_frames"] for s in signals] == [0, 240, 480]
    assert [s["first_frame"] for s in signals] == running_on.first_frames
    code, out = _run(capsys, "info", str(running_on.trajectory_files[2]), "--json")
    assert code == 0
    (one,) = json.loads(out.out)["recording"]["signals"]
    assert one["clock_shift_frames"] == 480 and one["first_frame"] == 480
