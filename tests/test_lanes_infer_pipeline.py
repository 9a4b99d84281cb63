"""site_with_lanes and the lanes infer job on the bundled short sample (SYNTHETIC), with the
scenario's lane file taken away: inferred lanes load as a lane file with count and roles, are
cached by recording hash, and bad input names the file."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from citysim_twin.cli import main
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.pipeline.lanes import INFERRED, LANE_FILE, site_with_lanes
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import load_scenario


def test_site_with_lanes_infers_caches_and_keeps_a_lane_file(tmp_path):
    scenario = load_scenario("intersection_a")
    sample = scenario.sample_dir
    assert sample is not None and sample.is_dir()
    same, source = site_with_lanes(scenario, sample, out=tmp_path)
    assert source == LANE_FILE and same is scenario
    bare = replace(scenario, lanes_path=None)
    inferred, source = site_with_lanes(bare, sample, out=tmp_path)
    assert source == INFERRED
    polygons = site_lane_polygons(inferred)  # frame and count checks pass
    assert len(polygons) == inferred.lanes.count >= 8
    roles = lane_roles(inferred)
    assert {roles.role(i) for i in range(len(polygons))} <= {"approach", "right_turn", "junction"}
    lane_file = inferred.lanes_path
    stamp = lane_file.stat().st_mtime_ns
    again, source = site_with_lanes(bare, sample, out=tmp_path)
    assert source == INFERRED and again.lanes_path == lane_file
    assert lane_file.stat().st_mtime_ns == stamp  # reused, not rewritten
    report = json.loads((lane_file.parent / "lanes_report.json").read_text())
    assert report["lanes_inferred"] == sum(r != "junction" for r in
                                           (roles.role(i) for i in range(len(polygons))))
    assert {"movements", "seconds", "recording_sha256"} <= set(report)


def test_cli_folder_without_tracks_is_user_error(tmp_path, capsys):
    folder = tmp_path / "intersection_a"
    folder.mkdir()
    assert main(["lanes", "infer", str(folder), "--out", str(tmp_path / "out")]) == 2
    assert "no trajectory files" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_lanes_infer_writes_every_output(tmp_path):
    scenario = load_scenario("intersection_a")
    out = tmp_path / "out"
    assert main(["lanes", "infer", "intersection_a", "--data", str(scenario.sample_dir),
                 "--out", str(out)]) == 0
    site = out / "intersection_a"
    for name in ("intersection_a.lanes.npy", "intersection_a.lanes.geojson", "lanes.png",
                 "movements.csv", "lanes_report.json"):
        assert (site / name).is_file(), name
    report = json.loads((site / "lanes_report.json").read_text())
    for key in ("lanes_inferred", "lanes_matched_fraction", "offset_mean_m", "offset_p95_m",
                "width_error_mean_m", "movements", "seconds"):
        assert key in report
    assert report["offset_mean_m"] < 0.3
    assert report["reference"]["lanes_without_polygon"] == 0
