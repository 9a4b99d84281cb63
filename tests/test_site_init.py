"""`citysim-twin site init`: a scenario file for a place the package does not ship, from its data.

Recordings are SYNTHETIC, written from the CitySim format description at places we do not ship
(tests/site_recording.py), with noise and odd cases; the expected values are the generator's
truth (position, bearing, scale of the drone frame), not the package's own output.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from site_recording import Place, write_signal_csv, write_site_recording

from citysim_twin.cli import main
from citysim_twin.pipeline import SiteInitJob, site_init
from citysim_twin.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
OAKLAND_OSM = ROOT / "tests" / "data" / "osm" / "osmnx_West-Oakland.osm.bz2"
PASADENA = Place(lat=34.14240, lon=-118.17775, bearing_deg=-100.0, px_per_m=6.4,
                 frame=(5120, 2880))
"""A freeway frame like Freeway B's (5120 x 2880 px at 6.4 px/m), rotated against north."""


def metres_between(lat1, lon1, lat2, lon2) -> float:
    """Distance [m] between two nearby points (equirectangular; < 1 mm error at these ranges)."""
    k = math.pi / 180 * 6371008.8
    return math.hypot((lat2 - lat1) * k, (lon2 - lon1) * k * math.cos(math.radians(lat1)))


@pytest.fixture(scope="module")
def oakland(tmp_path_factory):
    """An intersection recording in West Oakland (two segments, Lat/Lon, odd cases)."""
    root = tmp_path_factory.mktemp("rec") / "OakSt"
    write_site_recording(root, "intersection", seed=3)
    return root


@pytest.fixture(scope="module")
def oak_init(oakland, tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    result = site_init(SiteInitJob(oakland, "oak_st", osm=OAKLAND_OSM, out=out))
    return result, out / "oak_st.toml"


def test_the_written_file_recovers_the_frame_scale_and_georeference(oak_init):
    result, path = oak_init
    s = load_scenario(path)  # the typed scenario reader accepts it
    truth = Place()
    assert s.name == "oak_st" and s.kind == "intersection"
    assert s.frame_size_px == (3840, 2160) and s.fps == 30.0
    assert s.georef.px_per_m == pytest.approx(truth.px_per_m, rel=1e-5)
    assert s.px_per_m is None  # refitted from each recording
    assert metres_between(s.georeference.origin_lat, s.georeference.origin_lon,
                          truth.lat, truth.lon) < 0.05  # the frame centre
    assert s.georeference.image_x_bearing_deg == pytest.approx(truth.bearing_deg, abs=0.02)
    assert not s.georef.approximate
    res = result.report["georeference"]["residual_m"]
    assert res["points"] > 10_000 and res["rms_m"] < 0.02 and res["max_m"] < 0.05
    # the frame's corners land where the generator put them
    lon, lat = s.georef.site_to_wgs84(*s.georef.px_to_site(3840.0, 0.0))
    u, w = truth.half_m
    lat_t, lon_t = truth.latlon(np.array([u]), np.array([w]))
    assert metres_between(float(lat), float(lon), float(lat_t[0]), float(lon_t[0])) < 0.1


def test_every_key_has_a_comment_and_paths_are_relative_to_the_file(oak_init, oakland,
                                                                     monkeypatch, tmp_path):
    _, path = oak_init
    text = path.read_text(encoding="utf-8")
    keys = [line for line in text.splitlines() if "=" in line and not line.startswith("#")]
    assert len(keys) >= 20
    assert all(" # " in line for line in keys), [k for k in keys if " # " not in k]
    raw = tomllib.loads(text)
    assert not Path(raw["data"]["recording"]).is_absolute()
    assert not Path(raw["build"]["osm"]).is_absolute()
    assert raw["data"]["trajectory_patterns"] == ["*-[0-9][0-9].csv"]
    assert raw["lanes"]["source"] == "inferred from tracks"
    monkeypatch.chdir(tmp_path)  # loads from anywhere: paths follow the file
    s = load_scenario(path)
    assert s.recording_dir == oakland.resolve()
    assert s.resolve(s.build.osm or "") == OAKLAND_OSM.resolve()


def test_what_could_not_be_decided_is_reported(oak_init):
    result, path = oak_init
    undecided = {u["key"]: u["why"] for u in result.report["undecided"]}
    assert set(undecided) == {"frame.fps"}  # CitySim files carry no time column
    assert "30 fps" in undecided["frame.fps"]
    assert "NOT DECIDED" in path.read_text(encoding="utf-8")


def test_info_and_build_work_with_the_written_file(oak_init, capsys):
    _, path = oak_init
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    rec = info["recording"]
    assert rec["vehicles"] == 2 * 31 and rec["georeference"]["source"] == "fitted"
    assert rec["lanes_source"] == "inferred from tracks" and rec["lane_check"] is None
    out = path.parent / "out"
    assert main(["build", str(path), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    net = (out / "oak_st" / "oak_st.net.xml").read_text(encoding="utf-8")
    assert report["georeference"]["approximate"] is False  # the net is in the fitted frame
    assert report["georeference"]["image_x_bearing_deg"] == pytest.approx(30.0, abs=0.02)
    assert "+lat_0=37.807650" in net and "+lon_0=-122.300420" in net  # centred on the frame


def test_a_freeway_in_gzipped_files_is_a_freeway(tmp_path, capsys):
    root, _ = write_site_recording(tmp_path / "I210", "freeway", place=PASADENA,
                                   suffix=".csv.gz", seed=5)
    assert main(["site", "init", str(root), "--name", "i210", "--out", str(tmp_path),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    s = load_scenario(tmp_path / "i210.toml")
    assert s.kind == "freeway" and report["kind_evidence"]["one_axis_resultant"] > 0.9
    assert s.frame_size_px == (5120, 2880)
    assert s.trajectory_patterns == ("*-[0-9][0-9].csv.gz",)
    assert s.georef.px_per_m == pytest.approx(6.4, rel=1e-5)
    assert s.georeference.image_x_bearing_deg == pytest.approx(260.0, abs=0.05)  # -100 deg


def test_a_roundabout_without_latlon_takes_origin_and_bearing(tmp_path):
    root, _ = write_site_recording(tmp_path / "Circle", "roundabout", latlon=False,
                                   suffix=".parquet", seed=7)
    result = site_init(SiteInitJob(root, "circle", out=tmp_path, origin=(51.5, -0.12),
                                   bearing_deg=45.0))
    s = result.scenario
    assert s is not None and s.kind == "roundabout"
    assert result.report["kind_evidence"]["circling_fraction"] > 0.25
    assert s.trajectory_patterns == ("*-[0-9][0-9].parquet",)
    assert (s.georeference.origin_lat, s.georeference.origin_lon) == (51.5, -0.12)
    assert s.georeference.image_x_bearing_deg == 45.0 and s.georef.approximate
    assert "georeference.origin_lat" not in {u["key"] for u in result.report["undecided"]}


def test_no_latlon_and_no_origin_is_reported_not_guessed_silently(tmp_path):
    root, _ = write_site_recording(tmp_path / "Nowhere", "intersection", latlon=False,
                                   segments=1, seed=2, name="Nowhere")
    (root / "Trajectories" / "Nowhere-01.csv").rename(root / "Trajectories" / "recording.csv")
    result = site_init(SiteInitJob(root, "nowhere", out=tmp_path))
    keys = {u["key"] for u in result.report["undecided"]}
    assert "georeference.origin_lat" in keys
    assert result.scenario is not None and result.scenario.trajectory_patterns == ("*.csv",)
    assert load_scenario(tmp_path / "nowhere.toml").georef.approximate


def test_an_existing_file_is_kept_without_force(oakland, tmp_path, capsys):
    target = tmp_path / "mine.toml"
    target.write_text("# my own edits\n")
    assert main(["site", "init", str(oakland), "--name", "mine", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    assert target.read_text() == "# my own edits\n"
    assert main(["site", "init", str(oakland), "--name", "mine", "--out", str(tmp_path),
                 "--force"]) == 0
    assert load_scenario(target).name == "mine"


def test_bad_options_are_user_errors(oakland, tmp_path, capsys):
    assert main(["site", "init", str(tmp_path / "none"), "--name", "x", "--out",
                 str(tmp_path)]) == 2
    assert main(["site", "init", str(oakland), "--name", "../x", "--out", str(tmp_path)]) == 2
    assert main(["site", "init", str(oakland), "--name", "x", "--bearing", "10", "--out",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not a folder" in err and "--bearing needs --origin" in err


def test_signal_columns_and_codes_found_in_the_csv(oakland, tmp_path):
    ok = write_signal_csv(tmp_path / "OakSt-01-signal.csv", codes=("R", "Y", "G"))
    result = site_init(SiteInitJob(oakland, "sig", signals=ok, out=tmp_path))
    s = result.scenario
    assert s is not None and s.signalized and s.signal_format is not None
    assert s.signal_format.states == {"G": "g", "R": "r", "Y": "y"}
    assert s.resolve(s.build.signal_log or "") == ok.resolve()
    assert result.report["signals"]["events"] == 12
    heads = write_signal_csv(tmp_path / "heads-signal.csv",
                             columns=("A1", "A2", "B1", "B2", "B3", "C1", "C2-1", "C2-2"))
    result = site_init(SiteInitJob(oakland, "heads", signals=heads, out=tmp_path))
    why = {u["key"]: u["why"] for u in result.report["undecided"]}
    assert "A1, A2, B1" in why["signals.columns"]
    digits = write_signal_csv(tmp_path / "digits-signal.csv", codes=("0", "1", "2"))
    result = site_init(SiteInitJob(oakland, "digits", signals=digits, out=tmp_path))
    why = {u["key"]: u["why"] for u in result.report["undecided"]}
    assert "0, 1, 2" in why["signals.states"]
    assert result.scenario is not None and not result.scenario.signalized


def test_a_lane_file_is_referenced_and_its_layout_reported(tmp_path):
    root, _ = write_site_recording(tmp_path / "Lanes", "freeway", place=PASADENA, segments=1)
    # one long rectangle per carriageway along the freeway axis (8 deg off image +X)
    polys = []
    for off in (-30.0, 30.0):
        c, a = np.array([2560.0, 1440.0 + off * 6.4]), math.radians(8.0)
        d, n = np.array([math.cos(a), -math.sin(a)]), np.array([math.sin(a), math.cos(a)])
        corners = [c + s * 2400 * d + t * 80 * n for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        polys.append(np.array(corners, np.int32).reshape(-1, 1, 2))
    arr = np.empty(len(polys), dtype=object)
    arr[:] = polys
    np.save(tmp_path / "LanesLanes.npy", arr, allow_pickle=True)
    result = site_init(SiteInitJob(root, "lanes", lanes=tmp_path / "LanesLanes.npy",
                                   out=tmp_path))
    s = result.scenario
    assert s is not None and s.lanes_source == "file" and s.lanes.count == 2
    assert s.lanes_path == (tmp_path / "LanesLanes.npy").resolve()
    assert result.report["kind_evidence"]["lane_axis_resultant"] == pytest.approx(1.0, abs=1e-6)


def test_the_conversion_example_of_docs_sites_md_runs(tmp_path, monkeypatch):
    """docs/sites.md worked example 2: tracks in metres at 10 Hz → a CitySim folder → site init."""
    text = (ROOT / "docs" / "sites.md").read_text(encoding="utf-8")
    block = text.split("<!-- tests/test_site_init.py runs this block -->\n```python\n", 1)[1]
    code = block.split("```", 1)[0]
    rng = np.random.default_rng(4)
    rows = []
    for v in range(1, 9):  # east-bound and south-bound vehicles, 12 s at 10 Hz, 5 cm noise
        t = np.arange(0.0, 12.0, 0.1) + v
        east = v % 2 == 1
        x = -60 + 11 * (t - v) if east else 1.8 + 0 * t
        y = 2.0 + 0 * t if east else 45 - 10 * (t - v)
        rows.append(np.c_[t, np.full(len(t), v), x + rng.normal(0, 0.05, len(t)),
                          y + rng.normal(0, 0.05, len(t)), np.full(len(t), 4.6),
                          np.full(len(t), 1.9)])
    table = np.vstack(rows)
    monkeypatch.chdir(tmp_path)
    pd.DataFrame(table, columns=["time_s", "vehicle", "x_m", "y_m", "length_m", "width_m"]
                 ).astype({"vehicle": int}).to_csv("my_tracks.csv", index=False)
    exec(compile(code, "docs/sites.md", "exec"), {"__name__": "__main__"})  # noqa: S102
    result = site_init(SiteInitJob(tmp_path / "MySite", "mysite", out=tmp_path))
    s = result.scenario
    assert s is not None and s.fps == pytest.approx(10.0, abs=1e-6)
    assert s.frame_size_px == (3840, 2160) and not s.georef.approximate
    assert s.georeference.image_x_bearing_deg == pytest.approx(90.0, abs=0.01)
    assert result.report["georeference"]["residual_m"]["max_m"] < 0.01
    assert result.report["vehicles"] == 8 and result.report["undecided"] == []
    # the local frame's origin (x = y = 0) is where the example says it is
    lon, lat = s.georef.site_to_wgs84(*s.georef.px_to_site(*_pixel_of_origin(tmp_path)))
    assert metres_between(float(lat), float(lon), 37.80765, -122.30042) < 0.05


def _pixel_of_origin(folder: Path) -> tuple[float, float]:
    """Pixel of x = y = 0 m in the converted file (the linear map from metres to pixels)."""
    src = pd.read_csv(folder / "my_tracks.csv").sort_values(["vehicle", "time_s"])
    out = pd.read_csv(folder / "MySite" / "Trajectories" / "MySite-01.csv").sort_values(
        ["carId", "frameNum"])
    ax = np.polyfit(src["x_m"], out["carCenterX"], 1)
    ay = np.polyfit(src["y_m"], out["carCenterY"], 1)
    return float(ax[1]), float(ay[1])


@pytest.mark.parametrize("kind", ["intersection", "freeway", "roundabout"])
def test_the_kind_survives_half_a_metre_of_position_noise(kind, tmp_path):
    """5x CitySim's stated 10 cm: the turning is summed on smoothed, resampled paths."""
    place = PASADENA if kind == "freeway" else Place()
    root, _ = write_site_recording(tmp_path / "N", kind, place=place, segments=1, vehicles=20,
                                   seed=9, noise_m=0.5)
    result = site_init(SiteInitJob(root, "n", out=tmp_path))
    assert result.report["kind"] == kind, result.report["kind_evidence"]


def test_files_of_two_scales_mixed_are_reported(tmp_path):
    root, _ = write_site_recording(tmp_path / "Mix", "intersection", segments=1, seed=1,
                                   name="Mix", odd=False)
    other, _ = write_site_recording(tmp_path / "Other", "intersection", segments=1, seed=2,
                                    name="Mix", odd=False, place=Place(px_per_m=25.0))
    (other / "Trajectories" / "Mix-01.csv").rename(root / "Trajectories" / "Mix-02.csv")
    result = site_init(SiteInitJob(root, "mix", out=tmp_path))
    why = {u["key"]: u["why"] for u in result.report["undecided"]}
    assert "feet are not pixels times one constant" in why["scale.estimate_px_per_m"]
    assert "disagree with the feet columns" in why["georeference.origin_lat"]
