"""Other datasets through the whole pipeline, as a user runs it: a fixture folder of each format
(SYNTHETIC, written from the format's public description) goes through ``info``, ``replay
--mode exact`` and ``conflicts``; ``calibrate`` on the highD-like and NGSIM-like fixtures
recovers the generator's IDM parameters; ``convert`` writes CitySim and FCD files."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod

from citysim_twin.cli import main
from citysim_twin.io.citysim import read_tracks
from citysim_twin.pipeline.datasets import dataset_site, is_dataset_reference, site_tracks
from citysim_twin.scenario import load_scenario
from citysim_twin.testing import dataset_factory as fx

FORMATS = ("highd", "ind", "round", "exid", "interaction", "sind", "ngsim")


def _write(fmt: str, root: Path) -> Path:
    """A fixture recording of ``fmt`` under ``root``; returns the folder/file to give."""
    if fmt == "highd":
        fx.write_highd(root / "data", fx.freeway_truth(duration_s=40.0, fps=25.0, seed=11))
        return root / "data"
    if fmt == "ngsim":
        truth = fx.freeway_truth(duration_s=60.0, fps=10.0, directions=(1,), seed=12)
        fx.write_ngsim(root / "us-101.csv", truth)
        return root / "us-101.csv"
    fps = 25.0 if fmt in ("ind", "round", "exid") else 10.0
    truth = fx.intersection_truth(duration_s=40.0, fps=fps, seed=13)
    if fmt == "interaction":
        fx.write_interaction(root, truth)
        return root / "recorded_trackfiles" / "DR_USA_Intersection_FX"
    if fmt == "sind":
        fx.write_sind(root / "8_02_1", truth)
        return root / "8_02_1"
    fx.write_levelx_xcenter(root / "data", truth, variant=fmt)
    return root / "data"


@pytest.fixture(scope="module", autouse=True)
def own_cache(tmp_path_factory):
    """A cache of this module's own: dataset sites and their networks are cached by site name
    (``highd_01``...), and other tests in parallel workers write other fixtures of that name."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CITYSIM_TWIN_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("datasets")
    return {fmt: _write(fmt, root / fmt) for fmt in FORMATS}


def _report(out: Path, name: str, file: str) -> dict:
    return json.loads((out / name / file).read_text(encoding="utf-8"))


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_info_replay_exact_conflicts(fmt, folders, tmp_path, capsys):
    src = folders[fmt]
    assert is_dataset_reference(src)
    site = dataset_site(src)
    name = site.scenario.name
    observed = site_tracks(site)
    assert main(["info", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["recording"]["rows"] == len(observed)
    assert info["site"]["name"] == name
    out = tmp_path / "out"
    step = "3" if site.scenario.fps > 20 else "1"
    assert main(["replay", str(src), "--mode", "exact", "--out", str(out), "--step-frames",
                 step]) == 0
    rep = _report(out, name, "replay_report.json")
    walkers = observed.loc[observed["vclass"] == "pedestrian", "track_id"].nunique()
    assert rep["pedestrians_not_replayed"] == walkers
    assert rep["vehicles_observed"] == observed["track_id"].nunique() - walkers
    assert rep["vehicles_lost"] == 0 and rep["teleports"] == 0
    assert rep["position_error_p99_m"] < 0.05 and rep["targets"]["met"]
    assert main(["conflicts", str(src), "--out", str(out)]) == 0
    conf = _report(out, name, "conflicts_report.json")
    assert conf["site"] == name
    events = pd.read_parquet(out / name / "conflict_events.parquet")
    if site.scenario.kind == "freeway":  # highD, exiD, NGSIM US-101: freeway event types only
        return
    # the designed pedestrian–car crossing: box PET 2.0 s (a 0.5 m pedestrian box)
    car, ped = fx.designed_pet_pair()
    pair = events[((events.track_a == car) & (events.track_b == ped))
                  | ((events.track_a == ped) & (events.track_b == car))]
    assert len(pair) == 1
    assert pair["min_pet_box"].iloc[0] == pytest.approx(fx.DESIGNED_PET_S, abs=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["highd", "ngsim"])
def test_calibrate_recovers_the_generators_idm(fmt, folders, tmp_path):
    out = tmp_path / "out"
    assert main(["calibrate", str(folders[fmt]), "--out", str(out), "--model", "idm",
                 "--min-duration", "10", "--workers", "1"]) == 0
    name = dataset_site(folders[fmt]).scenario.name
    rep = _report(out, name, "calibration_report.json")
    assert rep["pairs_used"] >= 10
    fitted = rep["params"]["global"]
    assert fitted["tau"]["value"] == pytest.approx(fx.IDM_TRUTH["T"], abs=0.15)
    assert fitted["accel"]["value"] == pytest.approx(fx.IDM_TRUTH["a"], abs=0.25)
    assert fitted["maxSpeed"]["value"] == pytest.approx(fx.IDM_TRUTH["v0"], abs=3.0)


def test_site_frame_lanes_and_georeference(folders):
    site = dataset_site(folders["ind"])
    sc = load_scenario(site.toml)
    assert sc.px_per_m == 10.0 and not sc.georef.approximate
    tracks = site_tracks(site)
    # site frame: origin at the pseudo image's top-left, y ≤ 0 inside it
    w, h = sc.frame_size_px
    assert (tracks["x"] > 0).all() and (tracks["x"] < w / 10).all()
    assert (tracks["y"] < 0).all() and (tracks["y"] > -h / 10).all()
    # vehicles lie in the Lanelet2 lanes (the official laneId rule on the pseudo pixels)
    veh = tracks[tracks["vclass"].isin(["car", "truck"])]
    assert (veh["lane_id"] >= 0).mean() > 0.99
    # UTM origin → the frame centre's WGS84 position; a point 10 m east stays 10 m east
    lon, lat = sc.georef.site_to_wgs84(np.array([w / 20, w / 20 + 10]), np.array([-h / 20] * 2))
    az, _, dist = Geod(ellps="WGS84").inv(lon[0], lat[0], lon[1], lat[1])
    assert dist == pytest.approx(10.0, abs=1e-3)
    assert 87.0 < az < 89.5  # local +x = UTM grid east, ~1.6 degrees north of true east here
    assert site.info["lanes_source"].startswith("Lanelet2 map")
    # 20 vehicle lanelets: 4 straight-on chains (approach, junction, exit) + 8 turns = 12 lanes
    assert sc.lanes.count == 12
    chains = sorted(len(ids) for ids in site.info["lane_refs"])
    assert chains == [1] * 8 + [3] * 4
    # a straight-through vehicle keeps its through lane's id from entry to exit (whole-lane
    # polygons, winning over the turns they overlap; only the crossing through lane, drawn
    # later, takes the junction square's centre)
    car1 = tracks[tracks["car_id"] == fx.designed_pet_pair()[0]]
    main_lane = int(car1["lane_id"].mode().iloc[0])
    assert len(site.info["lane_refs"][main_lane]) == 3
    assert (car1["lane_id"] == main_lane).mean() > 0.9
    turns = [i for i, ids in enumerate(site.info["lane_refs"]) if len(ids) == 1]
    assert not car1["lane_id"].isin(turns).any()
    highd = load_scenario(dataset_site(folders["highd"]).toml)
    assert highd.georef.approximate and highd.lanes.count == 6 and highd.kind == "freeway"


def test_convert_citysim_round_trip_and_fcd(folders, tmp_path, capsys):
    src = folders["interaction"]
    site = dataset_site(src)
    name = site.scenario.name
    observed = site_tracks(site)
    out = tmp_path / "conv"
    assert main(["convert", str(src), "--to", "citysim", "--out", str(out)]) == 0
    csv = out / name / "Trajectories" / f"{name}-01.csv"
    header = csv.read_text(encoding="utf-8").splitlines()[0].split(",")
    assert len(header) == 48 and header[:2] == ["frameNum", "carId"]
    sc = load_scenario(out / name / f"{name}.toml")
    back, report = read_tracks(out / name, sc)
    assert not report.problems
    m = back.merge(observed, on=["car_id", "frame"], suffixes=("", "_o"))
    assert len(m) == len(observed)
    # written at 1e-3 px (1e-4 m at 10 px/m) and 1e-4 ft
    assert np.abs(m["x"] - m["x_o"]).max() < 1e-3
    assert np.abs(m["y"] - m["y_o"]).max() < 1e-3
    assert (m["lane_id"] == m["lane_id_o"]).mean() > 0.999
    assert main(["convert", str(src), "--to", "fcd", "--out", str(out)]) == 0
    capsys.readouterr()
    root = ET.parse(out / name / f"{name}.fcd.xml").getroot()
    steps = root.findall("timestep")
    assert len(steps) == observed["frame"].nunique()
    persons = {p.get("id") for s in steps for p in s.findall("person")}
    walkers = set(observed.loc[observed["vclass"] == "pedestrian", "car_id"].astype(str))
    assert persons == walkers
    # x, y of a vehicle: its front bumper (centre + half a length along the heading)
    first = observed[observed["frame"] == observed["frame"].min()].iloc[0]
    el = next(e for e in steps[0] if e.get("id") == str(first["car_id"]))
    fx_, fy_ = sc.georef.site_to_sumo(first["x"] + first["length"] / 2 * np.cos(first["heading"]),
                                      first["y"] + first["length"] / 2 * np.sin(first["heading"]))
    assert float(el.get("x")) == pytest.approx(float(fx_), abs=0.006)
    assert float(el.get("y")) == pytest.approx(float(fy_), abs=0.006)
    rep = json.loads((out / name / "convert_report.json").read_text())
    assert rep["classes"]["pedestrian"] == len(walkers)


def test_a_dataset_recording_under_another_site_is_refused(folders, capsys):
    code = main(["conflicts", "intersection_a", "--data", str(folders["highd"])])
    assert code == 2
    assert "give it as the SITE" in capsys.readouterr().err


def test_format_option_names_the_reader(folders, capsys):
    assert main(["info", str(folders["sind"]), "--format", "sind", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["site"]["name"].startswith("sind_")
    assert main(["info", "--format", "ngsim", str(folders["ngsim"])]) == 0


@pytest.mark.slow
def test_no_map_lanes_inferred_from_the_tracks(tmp_path):
    """NGSIM Lankershim (an arterial: no map, no straight Lane_ID bands): `build --from-tracks`
    infers the lanes and lays the network from them; replay and conflicts then run on it."""
    # free-flowing vehicles: with the dense IDM platoons the inferred-lane network's lanes agree
    # with the map-matched ones on only ~0.77 of the rows (a lane inference matter, reported)
    truth = fx.intersection_truth(duration_s=120.0, fps=10.0, seed=21, following=False)
    src = tmp_path / "lankershim.csv"
    fx.write_ngsim(src, truth, location="lankershim")
    site = dataset_site(src)
    assert site.scenario.kind == "intersection" and site.scenario.lanes_path is None
    out = tmp_path / "out"
    assert main(["build", str(src), "--from-tracks", "--out", str(out)]) == 0
    name = site.scenario.name
    build = _report(out, name, "build_report.json")
    assert build.get("lanes_source") == "inferred from tracks"
    assert main(["replay", str(src), "--mode", "exact", "--out", str(out), "--step-frames",
                 "1"]) == 0
    rep = _report(out, name, "replay_report.json")
    assert rep["vehicles_replayed"] == rep["vehicles_observed"] == truth.loc[
        ~truth["vclass"].isin(["pedestrian", "bicycle"]), "id"].nunique()
    assert rep["targets"]["met"]
    assert main(["conflicts", str(src), "--out", str(out)]) == 0
    assert main(["lanes", "infer", str(src), "--out", str(out)]) == 0  # the dataset file as SITE
    lanes = _report(out, name, "lanes_report.json")
    assert lanes["lanes_inferred"] >= 4 and lanes["movements"]


@pytest.mark.slow
def test_calibrate_on_lanelet2_lanes(tmp_path):
    """inD-like junction: followers under IDM (T = 1.3 s) on Lanelet2 lanes joined through the
    junction; the pairs come from those lane polygons and give back the headway."""
    truth = fx.intersection_truth(duration_s=120.0, fps=25.0, seed=13)
    fx.write_levelx_xcenter(tmp_path / "data", truth, variant="ind")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "data"), "--out", str(out), "--model", "idm",
                 "--min-duration", "6", "--workers", "1"]) == 0
    rep = _report(out, "ind_00", "calibration_report.json")
    assert rep["pairs_used"] >= 5
    assert rep["params"]["global"]["tau"]["value"] == pytest.approx(fx.IDM_TRUTH["T"], abs=0.3)


def test_site_is_reused_until_the_recording_changes(tmp_path):
    folder = tmp_path / "data"
    fx.write_highd(folder, fx.freeway_truth(duration_s=10.0, fps=25.0, seed=31))
    first = dataset_site(folder)
    assert dataset_site(folder).folder == first.folder
    fx.write_highd(folder, fx.freeway_truth(duration_s=12.0, fps=25.0, seed=32))
    second = dataset_site(folder)
    assert second.folder != first.folder
    assert len(site_tracks(second)) == len(pd.read_csv(folder / "01_tracks.csv"))


def test_a_rate_sumo_cannot_step_is_resampled(folders):
    """SinD's 29.97/3 Hz has no whole-millisecond step: the site is resampled to 10 Hz, with
    positions interpolated in time (a straight 10 m/s drive stays on x = 10 t) and headings
    through ±π."""
    from citysim_twin.pipeline.datasets import retime, sumo_rate

    assert sumo_rate(fx.SIND_RAW_FPS / 3) == 10.0 and sumo_rate(25.0) == 25.0
    assert sumo_rate(30.0) == 30.0  # 3 frames = 100 ms
    fps = fx.SIND_RAW_FPS / 3
    f = np.arange(0, 40)
    tr = pd.DataFrame({"track_id": np.r_[np.full(40, 1), np.full(40, 2)], "frame": np.r_[f, f + 5],
                       "x": np.r_[10.0 * f / fps, np.zeros(40)], "y": 0.0,
                       "speed": 10.0, "heading": np.r_[np.zeros(40), np.where(f < 20, 3.1, -3.1)],
                       "vclass": "car"})
    out = retime(tr, fps, 10.0)
    one = out[out["track_id"] == 1]
    assert np.allclose(one["x"], 10.0 * one["t"], atol=1e-9)
    assert one["frame"].iloc[0] == 0 and one["t"].iloc[-1] <= 39 / fps + 1e-9
    two = out[out["track_id"] == 2]
    assert np.all(np.abs(np.abs(two["heading"]) - 3.1) < 0.1)  # never through 0
    site = dataset_site(folders["sind"])
    assert site.scenario.fps == 10.0
    assert any("resampled from 9.99 Hz" in p for p in site.info["problems"])


def test_recording_option_picks_one_of_a_folder(tmp_path, capsys):
    """``--recording ID`` (before or after the folder, with or without ``--format``) reads that
    recording of a levelX data/ folder; an unknown one exits non-zero naming those there."""
    folder = tmp_path / "data"
    fx.write_highd(folder, fx.freeway_truth(duration_s=8.0, fps=25.0, seed=41), rid="01")
    fx.write_highd(folder, fx.freeway_truth(duration_s=8.0, fps=25.0, seed=42), rid="02")
    for argv in (["info", str(folder), "--recording", "2", "--json"],
                 ["info", "--recording", "02", str(folder), "--format", "highd", "--json"]):
        assert main(argv) == 0
        assert json.loads(capsys.readouterr().out)["site"]["name"] == "highd_02"
    assert main(["info", str(folder), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["site"]["name"] == "highd_01"
    assert main(["info", str(folder), "--recording", "9"]) != 0
    assert "no recording 9 (have 01, 02)" in capsys.readouterr().err

