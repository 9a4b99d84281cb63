"""The georeference fitted to a recording flows through the pipeline (real netconvert + SUMO).

A SYNTHETIC Freeway C recording is written, with the package's CitySim writer, by a camera whose
true pixel scale is 3 % off the scenario's estimate: its vehicles drive on the lane centres of the
network built in that true frame. ``pipeline.replay`` must fit the scale, build the network in the
fitted frame, and put every vehicle on the true SUMO lane within 0.05 m, with the right CitySim
lane ids; the report says the georeference was ``fitted``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import sumolib

from citysim_twin import pipeline
from citysim_twin import tracks as tr
from citysim_twin.io.citysim_writer import citysim_table
from citysim_twin.io.lanes import load_lane_polygons
from citysim_twin.network import ensure_network
from citysim_twin.pipeline.georef import FRAME_TOLERANCE_M, frame_difference_m
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.citysim_factory import write_csv

SITE = "freeway_c"
SCALE_ERROR = 1.03
"""true pixel scale [ft/px] / the scenario's estimate"""
SPEED_MPS = 25.0
FRAMES = 120  # 4 s at 30 fps


def _true_tracks(net_file, georef, frame_size_px, fps: float) -> tuple[pd.DataFrame, dict[int, str]]:
    """Three cars on the centres of the three longest in-frame lanes (site frame), and their lanes."""
    net = sumolib.net.readNet(str(net_file), withInternal=False)
    w, h = frame_size_px
    candidates = []
    for edge in net.getEdges():
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape(), float)
            seg = np.hypot(*np.diff(shape, axis=0).T)
            s = np.r_[0.0, np.cumsum(seg)]
            st = np.arange(0.0, s[-1], SPEED_MPS / fps)
            xs, ys = np.interp(st, s, shape[:, 0]), np.interp(st, s, shape[:, 1])
            X, Y = georef.site_to_px(*georef.sumo_to_site(xs, ys))
            inside = (X > 20) & (X < w - 20) & (Y > 20) & (Y < h - 20)
            if inside.sum() >= FRAMES + 30:
                first = int(np.flatnonzero(inside)[15])
                candidates.append((int(inside.sum()), lane.getID(), xs, ys, first))
    candidates.sort(key=lambda c: (-c[0], c[1]))
    rows, lanes = [], {}
    for car, (_n, lane_id, xs, ys, first) in enumerate(candidates[:3], start=1):
        k = np.arange(first, first + FRAMES)
        x, y = georef.sumo_to_site(xs[k], ys[k])
        heading = np.arctan2(np.gradient(y), np.gradient(x))
        frames = np.arange(FRAMES) + 10 * car
        rows.append(pd.DataFrame({"t": frames / fps, "frame": frames, "car_id": car, "x": x, "y": y,
                                  "heading": heading, "speed": SPEED_MPS, "length": 4.6,
                                  "width": 1.9}))
        lanes[car] = lane_id
    return tr.conform(pd.concat(rows, ignore_index=True)), lanes


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("georef")
    scenario = load_scenario(SITE)
    true_georef = scenario.georef.with_ft_per_px(scenario.georef.ft_per_px * SCALE_ERROR)
    assert frame_difference_m(true_georef, scenario.georef, scenario.frame_size_px) > 1.0
    truth_net = ensure_network(scenario, tmp / "truth_net", georef=true_georef)
    tracks, lanes = _true_tracks(truth_net.net_file, truth_net.georef, scenario.frame_size_px,
                                 scenario.fps)
    polygons = load_lane_polygons(scenario.lanes_path)
    # the package's own writer, in the true frame (pixels = site / true scale; Lat/Lon too)
    true_frame = citysim_table(tracks, true_georef, polygons).reset_index(drop=True)
    folder = tmp / "FreewayC"
    write_csv(folder / "Trajectories" / "FreewayC-01.csv", true_frame)
    result = pipeline.replay(pipeline.ReplayJob(SITE, out=tmp / "out", data=folder,
                                                network=tmp / "net"))
    return scenario, truth_net, tracks, lanes, true_frame, result, folder


def test_report_says_fitted_and_the_network_is_built_in_the_fitted_frame(replayed):
    scenario, truth_net, _tracks, _lanes, _frame, result, _folder = replayed
    geo = result.report["georeference"]
    assert geo["source"] == "fitted" and geo["network_frame"] == "fitted"
    assert geo["px_per_m"] == pytest.approx(scenario.georef.px_per_m / SCALE_ERROR, rel=1e-6)
    assert geo["scenario_difference_m"] > 1.0 > FRAME_TOLERANCE_M
    assert result.network is not None
    assert result.network.report["georeference"]["source"] == "fitted"
    fitted = result.network.georef
    assert frame_difference_m(fitted, truth_net.georef, scenario.frame_size_px) < 1e-3


def test_lane_ids_and_sumo_positions_match_the_truth(replayed):
    _scenario, truth_net, tracks, lanes, true_frame, result, _folder = replayed
    rep = result.report
    assert rep["vehicles_lost"] == 0 and rep["teleports"] == 0
    assert rep["position_error_p99_m"] < 0.05 and rep["lane_agreement"] == 1.0
    sim = result.outcome.tracks
    # SUMO lane of every replayed sample = the lane the car drives on in the true network
    assert set(sim["sumo_lane"]) <= set(lanes.values())
    assert (sim["sumo_lane"].to_numpy() == sim["car_id"].map(lanes).to_numpy()).all()
    # SUMO positions: replayed centres (fitted frame → SUMO) vs the truth in the true network
    merged = sim.merge(tracks[["car_id", "frame", "x", "y"]], on=["car_id", "frame"],
                       suffixes=("", "_true"))
    assert len(merged) == len(sim) > 100
    sx, sy = result.network.georef.site_to_sumo(merged["x"], merged["y"])
    tx, ty = truth_net.georef.site_to_sumo(merged["x_true"], merged["y_true"])
    error = np.hypot(sx - tx, sy - ty)
    assert error.max() < 0.05
    # CitySim lane ids of the replayed boxes = the recording's own laneId (true pixels)
    observed = true_frame.set_index(["carId", "frameNum"])["laneId"]
    want = observed.reindex(pd.MultiIndex.from_arrays([merged["car_id"], merged["frame"]]))
    assert (merged["lane_id"].to_numpy() == want.to_numpy()).all()
    assert (merged["lane_id"] >= 0).all()


def test_build_with_data_uses_the_same_fitted_frame(replayed, tmp_path):
    scenario, _truth_net, _tracks, _lanes, _frame, result, folder = replayed
    built = pipeline.build(pipeline.BuildJob(SITE, out=tmp_path, data=folder))
    assert built.report["georeference"]["source"] == "fitted"
    assert built.network is not None and set(built.outputs) >= {"freeway_c.net.xml",
                                                                  "build_report.json"}
    assert built.network.net_file.read_bytes() == result.network.net_file.read_bytes()
    plain = pipeline.build(pipeline.BuildJob(SITE, out=tmp_path / "plain"))
    assert plain.report["georeference"]["source"] == "scenario estimate"
