"""``citysim-twin plot``: the site figures' data, checked against the tracks and against theory
(bundled 60 s samples; the network's lanes are left out except in the CLI test)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from citysim_twin import pipeline
from citysim_twin.cli import main
from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.plots import FIGURES, FigureSource, SiteData
from citysim_twin.plots.figures import decimated_segments, space_time_figures, turning_counts
from citysim_twin.plots.measures import (
    LEGS,
    continuous_time,
    detectors,
    edie,
    lane_axes,
    segment_offsets,
)
from citysim_twin.safety.lanes import LaneRoles
from citysim_twin.scenario import load_scenario

plot_job = sys.modules["citysim_twin.pipeline.plot"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def sample_site(tmp_path_factory) -> tuple[SiteData, Path]:
    """The bundled intersection_a sample as the figures see it (isolated cache)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CITYSIM_TWIN_CACHE", str(tmp_path_factory.mktemp("cache")))
        scenario = load_scenario("intersection_a")
        recording = pipeline.read_recording(scenario, scenario.sample_dir)
        data = SiteData(
            tracks=recording.tracks,
            source=FigureSource(scenario.name, recording.label, recording.read.synthetic),
            georef=recording.georef, kind=scenario.kind,
            outlines=plot_job.lane_outlines(scenario, recording),
            roles=plot_job.lane_roles(scenario),
            extent=plot_job.frame_extent(scenario, recording),
            centre=plot_job.junction_centre(scenario, recording),
            signals=plot_job.signal_segments(scenario, recording),
        )
    assert scenario.sample_dir is not None
    return data, scenario.sample_dir


def test_space_time_data_range_equals_the_tracks(sample_site):
    data, _ = sample_site
    figures = space_time_figures(data)
    assert {f.name for f in figures} == {"spacetime_NB", "spacetime_SB", "spacetime_EB",
                                         "spacetime_WB"}
    time = continuous_time(data.tracks)
    lanes_drawn = 0
    for fig in figures:
        assert fig.png.startswith(PNG_MAGIC)
        for lane, st in fig.values.items():  # type: ignore[union-attr]
            rows = data.tracks["lane_id"].to_numpy() == lane
            assert st.t_range == (time[rows].min(), time[rows].max())
            assert len(st.t) == rows.sum()
            assert sorted(np.unique(st.track)) == sorted(data.tracks.loc[rows, "track_id"].unique())
            axis = data.axes[lane]
            # every row of the lane lies along the lane polygon's axis (1 m of slack at the ends)
            assert -1.0 <= st.station_range[0] and st.station_range[1] <= axis.length + 1.0
            summary = fig.summary["lanes"][str(lane)]
            assert summary["t_range_s"] == list(st.t_range)
            segments, _speed, _k = decimated_segments(st, max_segments=500)
            assert len(segments) <= len(st.t)
            if len(segments):  # decimation keeps each track's first and last row
                assert segments[:, :, 0].min() == pytest.approx(st.t_range[0], abs=0.25)
                assert segments[:, :, 0].max() == pytest.approx(st.t_range[1], abs=0.25)
            lanes_drawn += 1
    assert lanes_drawn == len(data.flow_lanes()) >= 20


def test_signal_states_are_drawn_on_inbound_approach_lanes_only(sample_site):
    data, _ = sample_site
    lanes = {}
    for fig in space_time_figures(data):
        lanes |= fig.summary["lanes"]
    with_signal = {lane: s for lane, s in lanes.items() if s["signal_events_drawn"]}
    assert with_signal, "a signalised site with a log draws states at the stop lines"
    log = data.signals[0].log
    for s in with_signal.values():
        assert s["movement"][:2] in ("NB", "EB", "SB", "WB")
        assert s["signal_events_drawn"] == len(log)  # one bar piece per logged event


def _crossing_vehicles(tracks: pd.DataFrame, centre, georef: Georeference, radius: float
                       ) -> pd.DataFrame:
    """The definition of a crossing, written out independently with pandas."""
    ends = tracks.groupby("track_id").agg(x0=("x", "first"), y0=("y", "first"),
                                          x1=("x", "last"), y1=("y", "last"))

    def leg(dx, dy):
        bearing = (90.0 - np.degrees(np.arctan2(dy, dx) + georef.rotation_rad)) % 360.0
        return np.array(LEGS)[(((bearing + 45.0) % 360.0) // 90.0).astype(int)]

    ends["entry"] = leg(ends.x0 - centre[0], ends.y0 - centre[1])
    ends["exit"] = leg(ends.x1 - centre[0], ends.y1 - centre[1])
    far = (np.hypot(ends.x0 - centre[0], ends.y0 - centre[1]) >= radius) & \
        (np.hypot(ends.x1 - centre[0], ends.y1 - centre[1]) >= radius)
    return ends[far & (ends.entry != ends.exit)]


def test_turning_counts_sum_to_the_vehicles_that_cross(sample_site):
    data, sample = sample_site
    drawn = turning_counts(data)
    tm = drawn.values
    crossing = _crossing_vehicles(data.tracks, data.centre, data.georef, tm.radius_m)
    assert int(tm.counts["vehicles"].sum()) == len(crossing) == drawn.summary["vehicles_crossing"]
    assert sum(drawn.summary["by_movement"].values()) == len(crossing) > 20
    assert set(tm.vehicles["track_id"]) == set(crossing.index)
    # against the synthetic ground truth: arrival leg and turn of every crossing vehicle
    truth = json.loads((sample / "ground_truth.json").read_text())
    movement = {}
    for v in truth["vehicles"].values():
        for seen in v["appears_in"]:
            leg, turn = v["movement"].split("-")
            movement[seen["carId"]] = (leg, {"left": "L", "through": "T", "right": "R"}[turn])
    got = {int(r.track_id): (r.entry, r.turn) for r in tm.vehicles.itertuples()}
    agree = sum(movement.get(tid) == m for tid, m in got.items())
    assert agree / len(got) >= 0.95


def test_edie_matches_closed_form_on_uniform_traffic():
    """Vehicles at v = 15 m/s every h = 2 s on a straight 200 m lane: q = 1800 veh/h,
    k = q / v = 33.3 veh/km, v = 54 km/h in every detector and whole window."""
    fps, v, headway, duration = 30.0, 15.0, 2.0, 300.0
    frames = []
    for n in range(int(duration / headway) + 20):
        t_enter = n * headway - 20.0
        t = np.arange(0, int(duration * fps)) / fps
        x = v * (t - t_enter) + 0.123  # off the 0.5 m row grid: no row sits on a boundary
        on = (x >= 0) & (x < 200.0)
        if on.any():
            frames.append(pd.DataFrame({"t": t[on], "track_id": n, "x": x[on], "y": 0.0,
                                        "heading": 0.0, "speed": v, "lane_id": 0,
                                        "segment": 0, "length": 4.5}))
    tracks = pd.concat(frames, ignore_index=True).sort_values(["track_id", "t"],
                                                               ignore_index=True)
    tracks.attrs["fps"] = fps
    geo = Georeference(0.0, 0.0, 0.1, 0.0, (0.0, 0.0))
    outline = np.array([[0.0, -1.75], [200.0, -1.75], [200.0, 1.75], [0.0, 1.75]])
    axes = lane_axes({0: outline}, tracks, geo)
    assert axes[0].length == pytest.approx(200.0)
    dets = detectors(axes, [0], 50.0)
    assert [(d.s0, d.s1) for d in dets] == [(0, 50), (50, 100), (100, 150), (150, 200)]
    table = edie(tracks, continuous_time(tracks), axes, dets, window_s=60.0)
    full = table[table["window_start_s"] >= 0]
    assert len(full) == 4 * 4  # 4 detectors × 4 whole windows (the partial 5th is dropped)
    assert full["q_veh_h"].to_numpy() == pytest.approx(1800.0, rel=1e-3)
    assert full["k_veh_km"].to_numpy() == pytest.approx(1800.0 / 54.0, rel=1e-3)
    assert full["v_km_h"].to_numpy() == pytest.approx(54.0, rel=1e-6)


def test_segments_are_laid_end_to_end():
    tracks = pd.DataFrame({"t": [0.0, 599.9, 0.0, 300.0], "segment": [0, 0, 1, 1]})
    tracks.attrs["fps"] = 10.0
    assert segment_offsets(tracks) == {0: 0.0, 1: pytest.approx(600.0)}
    assert continuous_time(tracks).tolist() == pytest.approx([0.0, 599.9, 600.0, 900.0])


def test_plot_job_writes_every_figure_with_synthetic_titles(tmp_path):
    result = pipeline.plot(pipeline.PlotJob("intersection_a", out=tmp_path,
                                            data=load_scenario("intersection_a").sample_dir,
                                            network=False))
    folder = tmp_path / "intersection_a"
    report = json.loads((folder / "plot_report.json").read_text())
    assert report == json.loads(json.dumps(result.report))
    assert report["synthetic"] is True
    names = {f["name"] for f in report["figures"]}
    assert {"trajectory_map", "speed_heatmap", "flow_density", "turning_counts",
            "class_mix"} <= names
    assert "compare" in report["skipped"]
    for fig in report["figures"]:
        assert (folder / fig["file"]).read_bytes().startswith(PNG_MAGIC)
        assert "SYNTHETIC" in fig["title"]
        assert fig["data"]
    assert sorted(p.name for p in (folder / "plots").glob("*.png")) == \
        sorted(Path(f["file"]).name for f in report["figures"])
    classes = next(f for f in report["figures"] if f["name"] == "class_mix")["data"]
    assert sum(classes["vehicles"].values()) == report["vehicles"]
    table = pd.read_csv(folder / "plots" / "flow_density.csv")
    assert {"q_veh_h", "k_veh_km", "v_km_h"} <= set(table.columns)
    assert not list(tmp_path.rglob(".*tmp"))


def test_observed_vs_simulated_and_a_subset(tmp_path):
    scenario = load_scenario("intersection_a")
    sample = scenario.sample_dir
    assert sample is not None
    truth = next((sample / "ground_truth").glob("*.parquet"))
    result = pipeline.plot(pipeline.PlotJob("intersection_a", out=tmp_path, data=sample,
                                            tracks=truth, what=("compare", "classes"),
                                            network=False))
    assert [f["name"] for f in result.report["figures"]] == ["class_mix", "observed_vs_simulated"]
    compare = result.report["figures"][1]["data"]
    assert compare["observed"]["rows"] == result.report["rows"]
    assert compare["simulated"]["rows"] > 0
    assert result.report["inputs"]["simulated_tracks"].endswith(".parquet")
    with pytest.raises(UserInputError, match="--what"):
        pipeline.plot(pipeline.PlotJob("intersection_a", out=tmp_path, what=("nope",)))


def test_freeway_detectors_every_50_m_and_no_turning_counts(tmp_path):
    scenario = load_scenario("expressway_a")
    result = pipeline.plot(pipeline.PlotJob("expressway_a", out=tmp_path,
                                            data=scenario.sample_dir,
                                            what=("flow", "turning", "spacetime"),
                                            network=False))
    rep = result.report
    assert "turning" in rep["skipped"]
    flow = next(f for f in rep["figures"] if f["name"] == "flow_density")["data"]
    assert flow["detector_spacing_m"] == 50.0
    assert flow["points"] > 0
    lanes = [f for f in rep["figures"] if f["name"].startswith("spacetime")]
    assert lanes and all("SYNTHETIC" in f["title"] for f in lanes)
    longest = max(s["lane_length_m"] for f in lanes for s in f["data"]["lanes"].values())
    assert flow["detectors"] >= math.floor(longest / 50.0)


def test_titles_say_synthetic_only_for_synthetic_data():
    assert "SYNTHETIC" in FigureSource("s", "rec", True).title("Map")
    assert "SYNTHETIC" not in FigureSource("s", "rec", False).title("Map")


def test_cli_plot_with_network_and_help(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["plot", "--help"])
    text = capsys.readouterr().out
    assert all(f"{name}:" in text for name in FIGURES)
    sample = load_scenario("intersection_a").sample_dir
    assert main(["-q", "plot", "intersection_a", "--data", str(sample), "--what", "map",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "intersection_a" / "plot_report.json").read_text())
    summary = report["figures"][0]["data"]
    assert summary["network_lanes"] > 50 and summary["lane_polygons"] == 47
    assert report["inputs"]["network"].endswith(".net.xml")
    with pytest.raises(SystemExit) as exc:  # argparse refuses an unknown figure name
        main(["plot", "intersection_a", "--what", "nope", "--out", str(tmp_path)])
    assert exc.value.code == 2


def test_lane_roles_pick_the_lanes_with_detectors(sample_site):
    data, _ = sample_site
    roles: LaneRoles = data.roles
    assert all(roles.role(lane) == "approach" for lane in data.flow_lanes())


def test_same_data_same_png_bytes(tmp_path):
    sample = load_scenario("intersection_a").sample_dir
    for run in ("a", "b"):
        pipeline.plot(pipeline.PlotJob("intersection_a", out=tmp_path / run, data=sample,
                                       what=("map", "turning"), network=False))
    a, b = (tmp_path / run / "intersection_a" / "plots" for run in ("a", "b"))
    names = sorted(p.name for p in a.iterdir())
    assert names == ["trajectory_map.png", "turning_counts.csv", "turning_counts.png"]
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_default_simulated_tracks_come_from_the_replay_output(tmp_path, caplog):
    sample = load_scenario("intersection_a").sample_dir
    assert sample is not None
    folder = tmp_path / "intersection_a"
    folder.mkdir()
    (folder / "replay_tracks.parquet").write_bytes(
        next((sample / "ground_truth").glob("*.parquet")).read_bytes())
    (folder / "replay_report.json").write_text(json.dumps({"recording": "/elsewhere"}))
    result = pipeline.plot(pipeline.PlotJob("intersection_a", out=tmp_path, data=sample,
                                            what=("compare",), network=False))
    assert [f["name"] for f in result.report["figures"]] == ["observed_vs_simulated"]
    assert result.report["inputs"]["simulated_from_recording"] == "/elsewhere"
    assert "compares two recordings" in caplog.text
