"""A network built on INFERRED lanes (a site copy without its lane file) replays its recording
exactly: the issue-22 exact-replay targets (p99 <= 0.05 m, lanes >= 99.5 %, 0 lost, every vehicle
routed) on Expressway A, whose ramps and auxiliary lanes must come out as lanes of their own
(a lane ends where it leaves or joins the carriageway beside it), and on Intersection A, whose
inferred lanes end at staggered stop lines and exit lanes begin staggered (and whose model-driven
travel times must be within 20 % of the OSM-based network's). The recordings are the sites'
10-minute SYNTHETIC samples (generated into the cache on first use)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from citysim_twin import pipeline
from citysim_twin.pipeline.georef import read_recording
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.inferred_site import noisy_recording, without_lane_file


@pytest.mark.slow
def test_expressway_a_on_inferred_lanes_meets_the_exact_replay_targets(tmp_path):
    data = resolve_recording(load_scenario("expressway_a"))  # 10-min SYNTHETIC sample
    site = str(without_lane_file("expressway_a", tmp_path))
    assert load_scenario(site).lanes_path is None
    out = tmp_path / "out"
    built = pipeline.build(pipeline.BuildJob(site=site, out=out, data=data, from_tracks=True))
    r = built.report
    assert r["lanes_source"] == "inferred from tracks"
    lanes = json.loads((out / "expressway_a_inferred" / "lanes_report.json").read_text())
    roles = [lane["role"] for lane in lanes["lanes"]]
    # six mainline lanes, an auxiliary lane per direction, its on- and off-ramp apart from it
    assert roles.count("mainline") == 6 and roles.count("auxiliary") == 2
    assert roles.count("ramp") >= 4
    assert len(r["from_tracks"]["branches"]) == 4
    assert {b["kind"] for b in r["from_tracks"]["branches"]} == {"on", "off"}
    exact = pipeline.replay(pipeline.ReplayJob(site=site, data=data, out=out,
                                               mode="exact")).report
    assert exact["network"].endswith("expressway_a_inferred.net.xml")
    assert exact["position_error_p99_m"] <= 0.05
    assert exact["lane_agreement"] >= 0.995
    assert exact["vehicles_lost"] == 0 and exact["teleports"] == 0
    assert exact["vehicles_unmatched"] == 0
    assert exact["vehicles_replayed"] >= exact["vehicles_observed"] - 2


def test_a_site_copy_without_its_lane_file_keeps_everything_else(tmp_path):
    original = load_scenario("intersection_a")
    copy = load_scenario(str(without_lane_file("intersection_a", tmp_path)))
    assert original.lanes_path is not None and copy.lanes_path is None
    assert copy.name == "intersection_a_inferred"
    assert "refine_lanes" not in copy.section("build")
    assert copy.georef.proj4 == original.georef.proj4
    assert Path(copy.section("build")["signal_log"]).is_file()  # relative paths resolved


@pytest.mark.slow
def test_intersection_a_on_inferred_lanes_meets_the_targets(tmp_path):
    data = resolve_recording(load_scenario("intersection_a"))  # 10-min SYNTHETIC sample
    site = str(without_lane_file("intersection_a", tmp_path))
    out = tmp_path / "out"
    r = pipeline.build(pipeline.BuildJob(site=site, out=out, data=data, from_tracks=True)).report
    assert r["lanes_source"] == "inferred from tracks"
    legs = r["from_tracks"]["legs"]
    assert len(legs) == 8  # four approaches, four departures: no stub a leg of its own
    moves = r["movement_connections"]
    assert moves["made"] == moves["observed"] >= 30
    exact = pipeline.replay(pipeline.ReplayJob(site=site, data=data, out=out,
                                               mode="exact")).report
    assert exact["position_error_p99_m"] <= 0.05
    assert exact["lane_agreement"] >= 0.995
    assert exact["vehicles_lost"] == 0 and exact["teleports"] == 0
    assert exact["vehicles_unmatched"] <= 2
    model = pipeline.replay(pipeline.ReplayJob(site=site, data=data, out=tmp_path / "model",
                                               network=out / "intersection_a_inferred",
                                               mode="model")).report
    pipeline.build(pipeline.BuildJob(site="intersection_a", out=tmp_path / "osm"))
    osm = pipeline.replay(pipeline.ReplayJob(site="intersection_a", data=data,
                                             network=tmp_path / "osm" / "intersection_a",
                                             out=tmp_path / "model_osm", mode="model")).report
    assert model["travel_time_mae_s"] <= 1.2 * osm["travel_time_mae_s"]


def test_a_noisy_recording_copy_has_the_noise_and_the_rows_it_says(tmp_path):
    scenario = load_scenario("intersection_a")
    source = scenario.sample_dir  # bundled 60-s SYNTHETIC sample
    copy = noisy_recording("intersection_a", source, tmp_path / "noisy", 0.3, drop=0.05)
    assert "SYNTHETIC" in (copy / "SYNTHETIC.md").read_text(encoding="utf-8")
    before = read_recording(scenario, source).tracks
    after = read_recording(scenario, copy).tracks
    assert 0.93 < len(after) / len(before) < 0.97
    both = before.merge(after, on=["car_id", "frame"], suffixes=("", "_n"))
    jitter = np.r_[both["x_n"] - both["x"], both["y_n"] - both["y"]]
    assert abs(float(np.std(jitter)) - 0.3) < 0.03 and abs(float(np.mean(jitter))) < 0.01


@pytest.mark.slow
def test_intersection_a_on_lanes_inferred_under_position_noise_routes_every_vehicle(tmp_path):
    """±0.3 m noise, 1 % of rows dropped (SYNTHETIC copy of the 10-min sample): a turning trace
    inferred over a departure's lanes must not split that departure into two legs (it did: 90
    of 811 vehicles not routed)."""
    scenario = load_scenario("intersection_a")
    data = noisy_recording("intersection_a", resolve_recording(scenario), tmp_path / "noisy", 0.3)
    site = str(without_lane_file("intersection_a", tmp_path))
    out = tmp_path / "out"
    r = pipeline.build(pipeline.BuildJob(site=site, out=out, data=data, from_tracks=True)).report
    assert len(r["from_tracks"]["legs"]) == 8
    moves = r["movement_connections"]
    assert moves["made"] == moves["observed"] >= 30
    exact = pipeline.replay(pipeline.ReplayJob(site=site, data=data, out=out,
                                               mode="exact")).report
    assert exact["vehicles_unmatched"] <= 2 and exact["vehicles_lost"] == 0
    assert exact["lane_agreement"] >= 0.995
