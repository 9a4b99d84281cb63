"""A real CitySim folder as a user receives it (SYNTHETIC vehicles, the release's layout and
quirks written by :mod:`citysim_twin.testing.real_layout`, not by the package's writer): the
reader and the commands on it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from citysim_twin import cli
from citysim_twin import tracks as tr
from citysim_twin.errors import UserInputError
from citysim_twin.io.citysim import find_recording, read_tracks
from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.replay.signals import segment_signal_logs
from citysim_twin.safety.comparison import compare_conflicts
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.real_layout import write_real_folder


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CITYSIM_TWIN_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    """Intersection A, release names, three 6-s segments each counting frames from 0."""
    return write_real_folder(tmp_path_factory.mktemp("release"), seed=3)


@pytest.fixture(scope="module")
def older(tmp_path_factory):
    """Older release names and aliases, frames running on, laneIds of a 36-id labelling."""
    return write_real_folder(tmp_path_factory.mktemp("older"), naming="older", seed=4,
                             frames="continuous", lane_ids="release36")


def _check_against_truth(df, folder, tol_m=0.01):
    """Every segment's vehicles are its own (no merge by carId across files), at the true
    positions and times."""
    assert sorted(df["segment"].unique()) == list(range(len(folder.truth)))
    for seg, truth in enumerate(folder.truth):
        mine = df[df["segment"] == seg]
        assert mine["car_id"].nunique() == truth["car_id"].nunique()
        assert set(mine["track_id"]) == set(tr.make_track_id(seg, truth["car_id"].to_numpy()))
        merged = mine.merge(truth, on=["car_id", "frame"], suffixes=("", "_true"))
        assert len(merged) >= len(truth) - 10  # a few rows with an empty cell dropped
        assert np.abs(merged["x"] - merged["x_true"]).max() < tol_m
        assert np.abs(merged["y"] - merged["y_true"]).max() < tol_m
        assert np.allclose(merged["t"], merged["t_true"])
        assert mine["frame"].min() == truth["frame"].min() >= folder.first_frames[seg]


def test_release_folder_reads_every_segment_apart_and_skips_decoys(release):
    site = load_scenario("intersection_a")
    df, report = read_tracks(release.root, site)
    assert [f.path.split("/")[-1] for f in report.files] == [
        p.name for p in release.trajectory_files]
    _check_against_truth(df, release)
    assert abs(report.describe()["px_per_m"] - site.georef.px_per_m * 0.985) < 0.01
    assert report.georef.fit is not None and report.georef.fit.rms_m < 0.01
    dropped = {(p.file.split("/")[-1], p.row, p.column) for p in report.problems
               if "row dropped" in p.message}
    used = {(f, r, c) for f, r, c in release.empty_cells
            if c in ("speed", "course")}  # headXft and the Lat/Lon are not used per row
    assert used <= dropped


def test_older_release_names_aliases_and_running_frames(older):
    df, report = read_tracks(older.root, load_scenario("intersection_a"))
    assert [f.first_frame for f in report.files] == older.first_frames
    _check_against_truth(df, older)


def test_laneids_of_another_labelling_are_replaced_by_the_polygon_test(older):
    """A release labelled with 36 ids: ``lane_id`` must index the site's lane file (plots,
    calibration pairs and flows use it so), with a warning saying so."""
    site = load_scenario("intersection_a")
    df, report = read_tracks(older.root, site)
    X, Y = report.georef.site_to_px(df["x"].to_numpy(), df["y"].to_numpy())
    expected = lane_id_at(site_lane_polygons(site), X, Y)
    assert (df["lane_id"].to_numpy() == expected).mean() > 0.99
    assert df["lane_id"].max() > 38  # junction regions back, not the release's −1
    assert all(f.lane_agreement < 0.9 for f in report.files)
    assert any("polygon test's laneIds are used" in p.message for p in report.problems)


def test_a_few_wrong_laneids_are_kept_as_written(tmp_path):
    folder = write_real_folder(tmp_path, segments=1, seed=5)
    path = folder.trajectory_files[0]
    lines = path.read_text().splitlines()
    for i in (5, 9):  # two rows relabelled: agreement stays above 90 %
        cells = lines[i].split(",")
        cells[-1] = "7"
        lines[i] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    df, report = read_tracks(folder.root, load_scenario("intersection_a"))
    assert report.files[0].lane_agreement > 0.99
    assert (df["lane_id"] == 7).sum() >= 2


@pytest.mark.parametrize("course", [True, False])
def test_hong_kong_files_without_feet_speed_and_heading(tmp_path, course):
    published = load_scenario("freeway_b").georef.px_per_m
    folder = write_real_folder(tmp_path, "freeway_b", hong_kong=True, segments=2, seed=6, seconds=4,
                               px_per_m=published, course=course)
    header = folder.trajectory_files[0].read_text().splitlines()[0].split(",")
    assert not any(c.endswith("ft") for c in header) and "speed" not in header
    assert "heading" not in header and ("course" in header) == course
    site = load_scenario("freeway_b")
    df, report = read_tracks(folder.root, site)
    _check_against_truth(df, folder)
    for seg, truth in enumerate(folder.truth):
        got = df[df["segment"] == seg].merge(truth, on=["car_id", "frame"], suffixes=("", "_t"))
        err = np.abs(got["speed"] - got["speed_t"])
        assert np.median(err) < 0.3 and got["speed"].between(0, 60).all()
        turn = np.angle(np.exp(1j * (got["heading"] - got["heading_t"])))
        assert np.abs(turn).max() < 1e-3  # [rad]: course as written or from tail -> head
    assert report.ft_per_px is None  # nothing fitted: the published scale is used
    assert any("speed from the box centres" in p.message for p in report.problems)


def test_replay_of_hong_kong_files(tmp_path, capsys):
    folder = write_real_folder(tmp_path, "freeway_b", hong_kong=True, segments=1, seed=7,
                               px_per_m=load_scenario("freeway_b").georef.px_per_m)
    code, _ = _run(capsys, "replay", "freeway_b", "--data", str(folder.root), "--mode", "exact",
                   "--out", str(tmp_path / "out"))
    rep = json.loads((tmp_path / "out/freeway_b/replay_report.json").read_text())
    assert rep["vehicles_lost"] == 0 and rep["teleports"] == 0
    assert rep["matching"]["vehicles"] == folder.truth[0]["car_id"].nunique()
    assert rep["lane_agreement"] > 0.98 and rep["position_error_p99_m"] < 0.05


def test_one_segment_under_two_release_names_is_refused(tmp_path, release, older):
    root = tmp_path / "University@Alafaya"
    shutil.copytree(release.root, root)
    shutil.copy(older.trajectory_files[0], root / "Trajectories")
    with pytest.raises(UserInputError, match="segment 01 is there under 2 names"):
        read_tracks(root, load_scenario("intersection_a"))


def _run(capsys, *args):
    code = cli.main(list(args))
    out = capsys.readouterr()
    assert "Traceback" not in out.err, out.err
    return code, out


def test_commands_on_the_release_folder(release, tmp_path, capsys):
    data, out = str(release.root), str(tmp_path / "out")
    code, _ = _run(capsys, "info", "intersection_a", "--data", data, "--json")
    assert code == 0
    code, _ = _run(capsys, "replay", "intersection_a", "--data", data, "--mode", "exact",
                   "--out", out)
    assert code in (0, 1)  # 1: a fidelity target missed (the kinematic paths are not SUMO's)
    rep = json.loads((tmp_path / "out/intersection_a/replay_report.json").read_text())
    assert rep["signals"]["source"] == "recording signal logs"
    assert [p["log"].split("/")[-1] for p in rep["signals"]["programmes"]] == [
        p.name for p in release.signal_files]
    rows = pd.concat([t.assign(seg=i) for i, t in enumerate(release.truth)]).groupby(
        ["seg", "car_id"]).size()
    assert (rows >= 2).sum() <= rep["matching"]["vehicles"] <= len(rows)  # one-row vehicles
    code, _ = _run(capsys, "conflicts", "intersection_a", "--data", data, "--out", out)
    assert code == 0
    ev = pd.read_parquet(tmp_path / "out/intersection_a/conflict_events.parquet")
    seg_a = ev["track_a"].to_numpy() // tr.TRACK_ID_STRIDE
    seg_b = ev["track_b"].to_numpy() // tr.TRACK_ID_STRIDE
    assert len(ev) and (seg_a == seg_b).all() and (seg_a == ev["segment"]).all()
    code, _ = _run(capsys, "signals", "infer", "intersection_a", "--data", data, "--out", out)
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "out/intersection_a").glob("*-inferred.csv")) == [
        f"IntersectionA-0{i}-signal-inferred.csv" for i in (1, 2, 3)]


def test_signal_logs_named_after_the_release_match_older_trajectory_names(tmp_path, caplog):
    """Older trajectory names beside the release's signal names: each segment its own log (by
    ``-NN``), not the network's programme; a segment without one is named in a warning."""
    folder = write_real_folder(tmp_path, segments=3, seed=9, naming="older")
    for i, sig in enumerate(folder.signal_files):
        sig.rename(sig.with_name(f"IntersectionA-0{i + 1} Signal Timing.csv"))
    site = load_scenario("intersection_a")
    recording = find_recording(folder.root, site)
    found = [recording.signal_for(f) for f in recording.trajectory_files]
    assert [p.name for p in found] == [f"IntersectionA-0{i} Signal Timing.csv" for i in (1, 2, 3)]
    found[2].unlink()
    with caplog.at_level("WARNING"):
        logs = segment_signal_logs(folder.root, site)
    assert logs[2] is None and logs[0] is not None
    assert "University@Alafaya-03.csv: none of the recording's 2 signal log(s)" in caplog.text


def test_compare_crops_a_replay_that_runs_on_after_the_recording(release):
    """Observed vs a simulation that is the observation plus a queue held 300 s after the
    recording's end (a model replay draining): the same duration, the same rates."""
    site = load_scenario("intersection_a")
    observed, _ = read_tracks(release.root, site)
    last = observed.sort_values("t").groupby("track_id").tail(1)
    end = last.groupby("segment")["t"].transform("max")  # the segment's last observed time
    tail = [observed]
    for k in range(1, 301, 10):  # vehicles stopped where they were last seen, from the end
        tail.append(last.assign(t=end + k, frame=(30 * (end + k)).round().astype("int32"),
                                speed=0.0))
    simulated = pd.concat(tail, ignore_index=True)
    simulated.attrs.update(observed.attrs)
    report = compare_conflicts(observed, simulated, site, n_boot=50).report
    assert report["simulated"]["duration_s"] == pytest.approx(report["observed"]["duration_s"])
    for row in report["counts"]:
        assert row["simulated"]["count"] == row["observed"]["count"], row


def test_signal_logs_on_their_own_file_clock_follow_the_segment(tmp_path, capsys, caplog):
    """frameNum runs on across the files while every signal log starts at frame 0: each log
    is replayed from its segment's first frame (it was taken as 0, 6, 12 s earlier)."""
    folder = write_real_folder(tmp_path, segments=3, seed=11, frames="continuous",
                               empty_cells=0, swapped_rows=0)
    for sig in folder.signal_files:
        rows = [line.split(",") for line in sig.read_text().splitlines()]
        first = int(rows[1][0])
        sig.write_text("\n".join(",".join([str(int(r[0]) - first), *r[1:]]) if i else ",".join(r)
                                 for i, r in enumerate(rows)) + "\n")
    with caplog.at_level("WARNING"):
        code, _ = _run(capsys, "replay", "intersection_a", "--data", str(folder.root),
                       "--out", str(tmp_path / "out"))
    assert code in (0, 1)
    rep = json.loads((tmp_path / "out/intersection_a/replay_report.json").read_text())
    programmes = rep["signals"]["programmes"]
    assert [p["clock_shift_frames"] for p in programmes] == [0, 180, 360]
    assert [p["start_s"] for p in programmes] == [0.0, 6.0, 12.0]
    assert "no overlap" in caplog.text


def test_lanes_infer_prints_a_comparison_with_nothing_matched(tmp_path, capsys, monkeypatch):
    """Inferred lanes that match no polygon (seconds of freeway data) have no offsets to print:
    the summary line crashed on None ("unexpected error", exit 1) after writing the outputs."""
    from types import SimpleNamespace

    from citysim_twin.commands import lanes as lanes_command
    report = {"site": "freeway_b", "lanes_inferred": 28, "junction_areas": 0, "movements": [],
              "source": "FOLDER", "synthetic": True, "seconds": 1.0,
              "lanes_matched_fraction": 0.0, "offset_mean_m": None, "offset_p95_m": None,
              "width_error_mean_m": None,
              "reference": {"lane_file": "FreewayBLanes.npy", "reference_polygons": 5,
                            "lanes_without_polygon": 0}}
    monkeypatch.setattr(lanes_command.pipeline, "infer_site_lanes",
                        lambda job: SimpleNamespace(report=report, outputs={}))
    code, out = _run(capsys, "lanes", "infer", "freeway_b", "--out", str(tmp_path))
    assert code == 0, out.err
    assert "0.0% of 5 travelled polygons matched, centre-line offset mean n/a" in out.out


def test_trajectory_files_the_patterns_miss_are_named(tmp_path, caplog):
    """``-4.csv`` and ``.CSV`` are not read (the scenario's patterns say ``-NN.csv``): a warning
    names each, once, instead of a segment silently missing."""
    folder = write_real_folder(tmp_path, segments=2, seed=12, signals=False)
    traj = folder.trajectory_files[0].parent
    shutil.copy(folder.trajectory_files[1], traj / "IntersectionA-4.csv")
    shutil.copy(folder.trajectory_files[1], traj / "IntersectionA-05.CSV")
    with caplog.at_level("WARNING"):
        _, report = read_tracks(folder.root, load_scenario("intersection_a"))
        find_recording(folder.root, load_scenario("intersection_a"))
    assert len(report.files) == 2
    missed = [r.getMessage() for r in caplog.records if "not read as a trajectory" in r.getMessage()]
    assert sorted(m.split(":")[0].rsplit("/", 1)[-1] for m in missed) == [
        "IntersectionA-05.CSV", "IntersectionA-4.csv"]
    assert not any(d.name in " ".join(missed) for d in folder.decoys)


def test_info_of_one_file_reports_its_own_signal_log(release, capsys):
    """``info FOLDER/Trajectories/IntersectionA-02.csv``: the signal log of that segment, not
    the site's bundled (SYNTHETIC) log."""
    code, out = _run(capsys, "info", str(release.trajectory_files[1]), "--json")
    assert code == 0
    signals = json.loads(out.out)["recording"]["signals"]
    assert [s["source"].split("/")[-1] for s in signals] == [release.signal_files[1].name]
