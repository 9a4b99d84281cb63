"""Calibration without CitySim laneIds: lanes map-matched on a built net, the no-pair error that
names its cause, and the estimates flagged at a bound. Tracks are SYNTHETIC, in closed form."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from citysim_twin.calibration.aggregate import ParamEstimate
from citysim_twin.calibration.models import get_model
from citysim_twin.calibration.pairs import PairOptions, extract_pairs
from citysim_twin.calibration.run import at_bound, no_pairs_message
from citysim_twin.cli import main
from citysim_twin.network.netxml import read_location
from citysim_twin.pipeline.calibrate import (
    MAP_MATCHED,
    RECORDING_LANES,
    CalibrateJob,
    lanes_for_pairs,
    map_matched_lanes,
)
from citysim_twin.pipeline.georef import read_recording
from citysim_twin.pipeline.lanes import INFERRED
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.cosim_testnet import build_cross_net
from citysim_twin.testing.osm_recording import OsmRecordingSpec, write_osm_recording
from citysim_twin.tracks import conform

FPS = 30.0
OSM = Path(__file__).parent / "data" / "osm" / "osm2streets_tempe_split.osm"


def _track(car_id, x, y, heading, lane, length=4.5):
    n = len(x)
    frames = np.arange(n)
    return pd.DataFrame({
        "t": frames / FPS, "frame": frames, "car_id": car_id, "x": x, "y": y,
        "heading": np.full(n, heading), "speed": 0.0, "length": length, "width": 1.8,
        "lane_id": np.full(n, lane),
    })


def _table(*tracks):
    df = conform(pd.concat(tracks, ignore_index=True))
    df.attrs.update(fps=FPS, synthetic=True)
    return df


def _pair(seconds: float, lane_leader: int, lane_follower: int, lateral: float = 0.0):
    n = int(seconds * FPS)
    s = 8.0 * np.arange(n) / FPS
    return _table(_track(1, 30.0 + s, np.zeros(n), 0.0, lane_leader),
                  _track(2, 10.0 + s, np.full(n, lateral), 0.0, lane_follower))


def _message(tracks, **extra) -> str:
    options = PairOptions(min_duration_s=15.0)
    pairs, report = extract_pairs(tracks, options)
    assert pairs == []
    return no_pairs_message(report, options, extra)


def test_no_lane_information_is_named_not_min_duration():
    msg = _message(_pair(30, -1, -1), lanes={"why": ["only 0% of the rows have a laneId"]})
    assert "no lane information" in msg and "only 0% of the rows" in msg
    assert "--min-duration" not in msg


def test_no_following_episodes():
    msg = _message(_pair(30, 0, 1), lanes_source="map-matched on the network")
    assert "no following episodes" in msg and "map-matched on the network" in msg
    assert "--min-duration" not in msg


def test_all_too_short_names_the_longest():
    msg = _message(_pair(10, 0, 0))
    assert "shorter than --min-duration 15 s" in msg
    assert re.search(r"longest lasts (9\.9|10\.0) s", msg), msg


def test_failed_checks_are_named():
    msg = _message(_pair(30, 0, 0, lateral=3.0))
    assert "failed the pair checks" in msg and "beside the follower" in msg


def test_estimates_within_2_percent_of_a_bound_are_flagged():
    idm = get_model("idm")
    tau = next(p for p in idm.params if p.name == "tau")  # bounds 0.3 .. 3.0
    est = lambda v: ParamEstimate(value=v, std_error=0.0, ci95=(v, v), iqr=(v, v), n_pairs=5)  # noqa: E731
    width = tau.upper - tau.lower
    estimates = {"car": {"tau": est(tau.upper - 0.019 * width)},
                 "global": {"tau": est(tau.lower + 0.021 * width)},
                 "truck": {"tau": est(tau.lower + 0.01 * width)}}
    flagged = at_bound(estimates, idm)
    assert [(f["class"], f["param"], f["bound"]) for f in flagged] == [
        ("car", "tau", "upper"), ("truck", "tau", "lower")]
    assert flagged[0]["bound_value"] == tau.upper


def test_pairs_from_lanes_map_matched_on_a_built_net(tmp_path):
    """Two cars following 20 m apart eastbound on the cross net's west arm, no laneIds: the
    map-matched lane is the same for both, and the pair's gap is the closed form."""
    georef = load_scenario("intersection_a").georef
    net = build_cross_net(tmp_path, georef)
    n = int(18 * FPS)
    e = -185.0 + 8.0 * np.arange(n) / FPS
    north = np.full(n, -4.8)  # centre of the outer eastbound lane (2 lanes of 3.2 m)
    heading = -georef.rotation_rad  # local east in the site frame
    lx, ly = georef.local_to_site(e, north)
    fx, fy = georef.local_to_site(e - 20.0, north)
    tracks = _table(_track(1, lx, ly, heading, -1, length=5.0),
                    _track(2, fx, fy, heading, -1, length=4.0))
    matched, facts = map_matched_lanes(tracks, net,
                                       georef.with_net_offset(read_location(net).net_offset))
    assert facts["vehicles_matched"] == 2 and facts["rows_on_lane"] > 0.9
    lanes = matched.groupby("track_id")["lane_id"].agg(lambda s: set(s[s >= 0]))
    assert len(lanes.iloc[0]) == 1 and lanes.iloc[0] == lanes.iloc[1]
    pairs, report = extract_pairs(matched, PairOptions(min_duration_s=10.0))
    assert report.pairs == 1
    np.testing.assert_allclose(pairs[0].gap, 20.0 - 4.5, atol=0.05)
    assert math.isclose(float(np.median(pairs[0].follower_speed)), 8.0, abs_tol=0.05)


@pytest.fixture(scope="module")
def new_site(tmp_path_factory):
    """A SYNTHETIC 90 s recording of the Tempe OSM extract (no laneIds) and its scenario."""
    root = tmp_path_factory.mktemp("lanes_site")
    write_osm_recording(OSM, root / "data", OsmRecordingSpec(minutes=1.5, warmup_s=60.0))
    toml = root / "tempe_split.toml"
    toml.write_text(
        '[site]\nname = "tempe_split"\npaper_name = "Tempe Split"\nrepo_name = "TempeSplit"\n'
        'kind = "intersection"\n[data]\ntrajectory_patterns = ["*-[0-9][0-9].csv.gz"]\n'
        "[frame]\nwidth_px = 3840\nheight_px = 2160\n[scale]\npx_per_m = \"fit from data\"\n"
        "estimate_px_per_m = 11.0\n[georeference]\norigin_lat = 33.423\norigin_lon = -111.938\n"
        "image_x_bearing_deg = 70.0\n", encoding="utf-8")
    return root, toml


def test_lanes_come_from_the_built_net_else_from_the_tracks(new_site, tmp_path):
    root, toml = new_site
    scenario = load_scenario(toml)
    recording = read_recording(scenario, root / "data")
    assert (recording.tracks["lane_id"] < 0).all()  # no laneIds, no polygons
    # no network anywhere (no [build] osm, no build in out): lanes inferred from the tracks
    job = CalibrateJob(site=str(toml), out=tmp_path / "a", data=root / "data")
    tracks, facts = lanes_for_pairs(scenario, recording, job)
    assert facts["lanes_source"] == INFERRED and facts["lanes"]["rows_on_lane"] > 0.5
    assert "no network to map-match on" not in str(facts)
    # a build in <out>/<site>/: map-matched on it
    out = tmp_path / "b"
    assert main(["-q", "build", str(toml), "--osm", str(OSM), "--out", str(out)]) == 0
    job = CalibrateJob(site=str(toml), out=out, data=root / "data")
    matched, facts = lanes_for_pairs(scenario, recording, job)
    assert facts["lanes_source"] == MAP_MATCHED and facts["lanes"]["rows_on_lane"] > 0.6
    assert facts["lanes"]["vehicles_matched"] == facts["lanes"]["vehicles"]
    # the same vehicles share lanes in both: cars one behind the other on an approach
    both = (tracks["lane_id"] >= 0) & (matched["lane_id"] >= 0)
    assert both.mean() > 0.4


def test_a_recording_with_its_own_lanes_keeps_them(tmp_path):
    scenario = load_scenario("intersection_a")
    recording = read_recording(scenario, scenario.sample_dir)
    job = CalibrateJob(site="intersection_a", out=tmp_path)
    tracks, facts = lanes_for_pairs(scenario, recording, job)
    assert facts["lanes_source"] == RECORDING_LANES and facts["lanes"]["rows_on_lane"] > 0.5
    assert tracks is recording.tracks
