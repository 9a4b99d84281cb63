"""`info` tells a user what they have (classes, speeds, accelerations, flows, row density, signal
coverage) and catches wrong lane polygons. Closed forms on hand-made tracks; the SYNTHETIC
recordings of tests/site_recording.py against their generator's truth."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pandas as pd
import pytest
from site_recording import Place, write_signal_csv, write_site_recording

from citysim_twin import tracks as tr
from citysim_twin.cli import main
from citysim_twin.errors import DataValidationError
from citysim_twin.io.citysim import read_tracks
from citysim_twin.paths import scenarios_dir
from citysim_twin.pipeline import SiteInitJob, site_init
from citysim_twin.pipeline.lane_check import check_lane_polygons
from citysim_twin.pipeline.recording_stats import recording_stats
from citysim_twin.scenario import load_scenario

FPS = 30.0
SAMPLE_A = scenarios_dir() / "samples" / "intersection_a"


def straight(track: int, heading: float, v0: float, a: float, seconds: float, *,
             first: int = 0, length: float = 4.5) -> pd.DataFrame:
    n = int(seconds * FPS)
    t = (first + np.arange(n)) / FPS
    tt = t - t[0]
    s = v0 * tt + 0.5 * a * tt**2
    return pd.DataFrame({"t": t, "frame": first + np.arange(n), "track_id": track,
                         "car_id": track, "x": s * math.cos(heading), "y": s * math.sin(heading),
                         "heading": heading, "speed": v0 + a * tt, "length": length,
                         "width": 1.8, "lane_id": -1})


def test_closed_forms_speed_acceleration_flows_density():
    georef = load_scenario("intersection_a").georef  # image +X is north: bearing = 90 - heading
    parts = [straight(1, 0.0, 5.0, 1.5, 10.0),                       # north-bound: from S
             straight(2, math.pi, 10.0, 0.0, 10.0, length=9.0),       # south-bound: from N
             straight(3, math.pi / 2, 8.0, -0.5, 10.0)]               # heading +y = west: from E
    df = tr.conform(pd.concat(parts, ignore_index=True))
    st = recording_stats(df, georef, FPS)
    assert st["duration_s"] == pytest.approx(10.0)
    acc = st["acceleration_mps2"]
    assert acc["p95"] == pytest.approx(1.5, abs=1e-9) and acc["p5"] == pytest.approx(-0.5, abs=1e-9)
    assert acc["p50"] == pytest.approx(0.0, abs=1e-9)
    assert st["speed_mps"]["mean"] == pytest.approx(np.mean(df["speed"]), abs=1e-12)
    flows = st["flows_veh_per_h"]["per_approach"]
    assert flows == {"N": 360.0, "E": 360.0, "S": 360.0, "W": 0.0}  # 1 vehicle in 10 s
    assert st["classes"]["vehicles"] == {"car": 2, "truck": 1}
    dens = st["row_density"]
    assert dens["rows_per_s"] == pytest.approx(900 / 10.0)
    assert dens["completeness"] == pytest.approx(1.0)
    thin = df.drop(df.index[::10])  # every 10th row lost, each vehicle's first among them
    assert recording_stats(thin, georef, FPS)["row_density"]["completeness"] == pytest.approx(
        3 * 270 / (3 * 299), abs=1e-12)
    assert st["signal_coverage"] is None


@pytest.fixture(scope="module")
def oak(tmp_path_factory):
    """A West Oakland recording (two segments), its truth and its site file."""
    base = tmp_path_factory.mktemp("oak")
    root, truths = write_site_recording(base / "OakSt", "intersection", seed=11)
    write_signal_csv(root / "Signals" / "OakSt-01-signal.csv", seconds=45.0)  # 60 s: 2 cycles
    result = site_init(SiteInitJob(root, "oak", out=base))
    return root, truths, base / "oak.toml", result


def test_info_figures_match_the_generators_truth(oak, capsys):
    root, truths, toml, _ = oak
    assert main(["info", str(toml), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)["recording"]["stats"]
    truth = pd.concat(truths, ignore_index=True)
    v = truth["v_obs"].to_numpy()  # written in mph with 3 decimals; one NaN cell dropped
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    assert st["speed_mps"]["p50"] == pytest.approx(p50, abs=2e-3)
    assert st["speed_mps"]["p95"] == pytest.approx(p95, abs=2e-3)
    assert st["speed_mps"]["p5"] == pytest.approx(p5, abs=2e-3)
    # approach = the compass side where each vehicle's path starts (the generator's truth); the
    # vehicle that appears mid-frame (car 1) is seen first inside the junction: left out
    place = Place()
    b = math.radians(place.bearing_deg)
    sides: dict[str, int] = {}
    for tt in truths:
        start = tt.groupby("car")[["u0", "w0"]].first().dropna()
        east = start["u0"] * math.sin(b) - start["w0"] * math.cos(b)
        north = start["u0"] * math.cos(b) + start["w0"] * math.sin(b)
        bearing = np.mod(np.degrees(np.arctan2(east, north)), 360.0)
        for s in np.asarray(["N", "E", "S", "W"])[(np.floor((bearing + 45) / 90).astype(int)) % 4]:
            sides[s] = sides.get(s, 0) + 1
    hours = st["duration_s"] / 3600.0
    got = {k: round(v * hours) for k, v in st["flows_veh_per_h"]["per_approach"].items()}
    want = {k: sides.get(k, 0) for k in ("N", "E", "S", "W")}
    assert sum(abs(got[k] - want[k]) for k in want) <= 2  # at most car 1 of each segment moved
    assert sum(got.values()) == sum(want.values())  # every moving vehicle has an approach
    frames = sum(int(t["frame"].max()) - int(t["frame"].min()) + 1 for t in truths)
    assert st["duration_s"] == pytest.approx(frames / 30.0)
    assert st["classes"]["source"].startswith("box length")
    assert sum(st["classes"]["vehicles"].values()) == 2 * 31


def test_signal_coverage_against_the_log_span(oak, capsys):
    root, truths, toml, result = oak
    assert result.report["signals"]["events"] > 0
    assert main(["info", str(toml), "--json"]) == 0
    cov = json.loads(capsys.readouterr().out)["recording"]["stats"]["signal_coverage"]
    seg1 = (int(truths[0]["frame"].max()) - int(truths[0]["frame"].min()) + 1) / 30.0
    log_s = 60.0  # write_signal_csv: whole 60 s cycles until 45 s are passed
    by_seg = {s["segment"]: s for s in cov["segments"]}
    assert by_seg[0]["covered_s"] == pytest.approx(min(log_s, seg1), abs=1 / 30)
    # the folder's only log is every segment's (the reader's rule, Recording.signal_for)
    seg2 = (int(truths[1]["frame"].max()) - int(truths[1]["frame"].min()) + 1) / 30.0
    assert by_seg[1]["covered_s"] == pytest.approx(min(log_s, seg2), abs=1 / 30)
    assert by_seg[1]["signal_file"] == "OakSt-01-signal.csv"
    assert cov["fraction"] == pytest.approx(cov["covered_s"] / cov["recording_s"])
    assert main(["info", str(toml)]) == 0
    assert f"signal log  covers {cov['covered_s']:.1f} s of" in capsys.readouterr().out


def test_another_sites_polygons_are_caught(oak, capsys, caplog):
    root, _, _, _ = oak
    file = root / "Trajectories" / "OakSt-01.csv"
    with caplog.at_level(logging.WARNING):
        assert main(["info", str(file), "--site", "intersection_a", "--json"]) == 0
    check = json.loads(capsys.readouterr().out)["recording"]["lane_check"]
    assert not check["ok"] and check["explained_fraction"] < 0.9
    assert check["laneid_disagreement_fraction"] is None  # the file has no laneIds (all -1)
    assert f"explain only {check['explained_fraction']:.1%}" in caplog.text
    assert main(["info", str(file), "--site", "intersection_a", "--strict"]) == 2


def test_laneids_of_other_polygons_are_caught(capsys):
    assert main(["info", str(SAMPLE_A), "--site", "intersection_b", "--json"]) == 0
    check = json.loads(capsys.readouterr().out)["recording"]["lane_check"]
    assert check["laneid_disagreement_fraction"] > 0.9 and len(check["problems"]) == 2
    assert main(["info", str(SAMPLE_A), "--json"]) == 0  # its own site: both figures fine
    own = json.loads(capsys.readouterr().out)["recording"]["lane_check"]
    assert own["ok"] and own["explained_fraction"] > 0.99
    assert own["laneid_disagreement_fraction"] == pytest.approx(0.0, abs=1e-3)


def test_strict_stops_on_the_polygon_check_itself():
    scenario = load_scenario("intersection_b")
    df, report = read_tracks(SAMPLE_A, scenario)
    with pytest.raises(DataValidationError, match="explain only"):
        check_lane_polygons(scenario, df, report, strict=True)


def test_a_signal_log_outside_the_folder_and_the_trajectories_folder_given(tmp_path, capsys):
    root, truths = write_site_recording(tmp_path / "Elm", "intersection", segments=1, seed=5,
                                       name="Elm", odd=False)
    log = write_signal_csv(tmp_path / "logs" / "elm_timing_export.csv", seconds=20.0)  # 60 s
    result = site_init(SiteInitJob(root / "Trajectories", "elm", signals=log, out=tmp_path))
    s = result.scenario
    assert s is not None and s.repo_name == "Elm" and s.signalized
    assert main(["info", str(s.path), "--json"]) == 0
    cov = json.loads(capsys.readouterr().out)["recording"]["stats"]["signal_coverage"]
    first, last = int(truths[0]["frame"].min()), int(truths[0]["frame"].max())
    assert first > 0  # the log (frames 0-1800) starts before the first vehicle is seen
    assert cov["covered_s"] == pytest.approx((min(1800, last + 1) - first) / 30.0, abs=1e-9)
    assert cov["segments"][0]["signal_file"] == "elm_timing_export.csv"
