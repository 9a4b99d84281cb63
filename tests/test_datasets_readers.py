"""Readers of other datasets (io.datasets): units, axes, headings, box corners, frame rates,
classes, detection, bad input — each on a SYNTHETIC fixture written from the format's public
description by citysim_twin.testing.dataset_factory, compared with the generator's truth."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from citysim_twin.errors import DataValidationError, UserInputError
from citysim_twin.io.datasets import FORMATS, detect_format, read_dataset, read_lanelet2
from citysim_twin.io.datasets.common import PEDESTRIAN_SIZE_M, heading_from_motion
from citysim_twin.io.datasets.interaction import interaction_projection
from citysim_twin.io.datasets.ngsim import US_FT_M
from citysim_twin.testing import dataset_factory as fx


def _joined(tracks: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Reader rows matched to truth rows by (id, frame): the reader's clock starts at the
    recording's first frame."""
    t = truth.rename(columns={"id": "car_id"}).copy()
    t["frame"] = t["frame"] - t["frame"].min()
    m = tracks.merge(t, on=["car_id", "frame"], suffixes=("", "_t"), validate="one_to_one")
    assert len(m) == len(tracks) == len(truth)
    return m


def _ang(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


@pytest.fixture(scope="module")
def freeway():
    return fx.freeway_truth(duration_s=30.0, fps=25.0, seed=3)


@pytest.fixture(scope="module")
def junction10():
    return fx.intersection_truth(duration_s=40.0, fps=10.0, seed=4)


@pytest.fixture(scope="module")
def junction25():
    return fx.intersection_truth(duration_s=40.0, fps=25.0, seed=5)


def test_highd_corner_y_down_frame_and_lane_markings(tmp_path, freeway):
    truth = fx.write_highd(tmp_path, freeway)
    assert detect_format(tmp_path) == "highd"
    rec = read_dataset(tmp_path)
    assert rec.fps == 25.0 and rec.kind == "freeway"
    m = _joined(rec.tracks, truth)
    # upper-left corner (x, y-down) + half the box → centre; y flipped to point up
    assert np.abs(m["x"] - m["x_t"]).max() < 2e-3
    assert np.abs(m["y"] - m["y_t"]).max() < 2e-3
    # heading from the y-down velocities: lower lanes drive +x (0), upper lanes −x (π)
    assert _ang(m["heading"], m["heading_t"]).max() < 1e-6
    assert np.abs(m["speed"] - m["speed_t"]).max() < 2e-3
    # width column = length along x, height = width across
    assert np.abs(m["length"] - m["length_t"]).max() < 2e-3
    assert np.abs(m["width"] - m["width_t"]).max() < 2e-3
    # time from the 25 Hz frame rate: frame 1 → t = 0
    assert np.allclose(m["t"], m["frame"] / 25.0)
    classes = rec.tracks.groupby("car_id")["vclass"].first().astype(str)
    want = freeway.groupby("id")["vclass"].first()
    assert (classes.sort_index().to_numpy() == want.sort_index().to_numpy()).all()
    # 3 lanes per direction between the markings; every vehicle inside its lane band
    assert len(rec.lane_strips) == 6
    assert {s.direction for s in rec.lane_strips} == {-1, 1}
    for s in rec.lane_strips:
        assert s.y_high - s.y_low == pytest.approx(fx.LANE_W, abs=0.02)
    y = rec.tracks["y"].to_numpy()
    inside = np.zeros(len(y), bool)
    for s in rec.lane_strips:
        inside |= (y > s.y_low) & (y < s.y_high)
    assert inside.all()


def test_levelx_ind_round_exid_heading_degrees_vru_sizes_utm(tmp_path, junction25):
    for variant, classes in (("ind", "truck_bus"), ("round", "trailer"), ("exid", "truck")):
        folder = tmp_path / f"{variant}-dataset" / "data"
        truth = fx.write_levelx_xcenter(folder, junction25, variant=variant)
        assert detect_format(folder) == variant
        rec = read_dataset(folder)
        m = _joined(rec.tracks, truth)
        assert np.abs(m["x"] - m["x_t"]).max() < 1e-3
        assert _ang(m["heading"], m["heading_t"]).max() < 1e-5  # degrees → radians
        ped = m["vclass"].astype(str) == "pedestrian"
        assert ped.any()
        # VRUs have width/length 0 in levelX: a 0.5 m box by default
        assert np.allclose(m.loc[ped, "length"], PEDESTRIAN_SIZE_M)
        assert np.allclose(m.loc[ped, "width"], PEDESTRIAN_SIZE_M)
        bike = m["vclass"].astype(str) == "bicycle"
        assert bike.any() and (m.loc[bike, "length"] > 1.0).all()
        assert set(rec.tracks["vclass"].astype(str)) >= {"car", "truck", "pedestrian",
                                                         "bicycle"}
        # UTM origin of the recording meta: the local origin + (xUtmOrigin, yUtmOrigin), 32N
        assert rec.georef is not None and rec.georef.crs == "EPSG:32632"
        e, n = rec.georef.local_to_crs(np.array([0.0]), np.array([0.0]))
        assert (float(e[0]), float(n[0])) == fx.UTM_ORIGIN
        lat, lon, bearing = rec.georef.anchor_wgs84(0.0, 0.0)
        assert lat == pytest.approx(50.78, abs=0.01) and lon == pytest.approx(6.07, abs=0.01)
        # UTM grid east is ~1.6 degrees off true east at 6.07 E (zone meridian 9 E)
        assert 87.0 < bearing < 89.5
        assert rec.map_file is not None and rec.map_file.name == "location4.osm"
        assert rec.kind == {"ind": "intersection", "round": "roundabout", "exid": "freeway"}[
            variant]
        del classes


def test_levelx_release_root_several_recordings_and_unid(tmp_path, junction25):
    """A release root (``uniD-dataset-v1.0/`` holding ``data/``) of several recordings: the
    folder name tells uniD, the first recording is read and the others named; ``recording``
    picks one; an unknown one is refused naming those there."""
    root = tmp_path / "uniD-dataset-v1.0"
    fx.write_levelx_xcenter(root / "data", junction25, variant="unid", rid="00")
    truth = fx.write_levelx_xcenter(root / "data", junction25.head(3000), variant="unid",
                                    rid="01", with_map=False)
    assert detect_format(root) == "unid" and detect_format(root / "data") == "unid"
    rec = read_dataset(root)
    assert rec.name == "unid_00" and rec.kind == "intersection"
    assert any("2 recordings" in p and "--recording" in p for p in rec.problems)
    rec = read_dataset(root, recording="1")
    assert rec.name == "unid_01" and not rec.problems
    _joined(rec.tracks, truth)
    with pytest.raises(UserInputError, match="no recording 7 .have 00, 01"):
        read_dataset(root / "data", recording="7")


def test_levelx_empty_location_cells(tmp_path, junction25):
    """Empty latLocation/lonLocation cells (missing values are written empty): the UTM origin
    still georeferences the recording, in zone 32N, said so."""
    folder = tmp_path / "inD-dataset-v1.0" / "data"
    fx.write_levelx_xcenter(folder, junction25.head(2000), with_map=False)
    meta = folder / "00_recordingMeta.csv"
    df = pd.read_csv(meta)
    df["latLocation"] = np.nan
    df["lonLocation"] = np.nan
    df.to_csv(meta, index=False)
    rec = read_dataset(folder)
    assert rec.georef is not None and rec.georef.crs == "EPSG:32632"
    assert any("zone 32N assumed" in p for p in rec.problems)


def test_highd_speed_limit_minus_one_is_none(tmp_path, freeway):
    fx.write_highd(tmp_path, freeway.head(500))  # speedLimit -1: no limit (highD format)
    assert read_dataset(tmp_path).meta["speedLimit"] is None


def test_interaction_vehicles_and_pedestrians_10hz(tmp_path, junction10):
    truth = fx.write_interaction(tmp_path, junction10)
    folder = tmp_path / "recorded_trackfiles" / "DR_USA_Intersection_FX"
    assert detect_format(folder) == "interaction"
    assert detect_format(folder / "vehicle_tracks_000.csv") == "interaction"
    rec = read_dataset(folder)
    assert rec.fps == 10.0
    # timestamp_ms 100, 200, ... → frame 1, 2, ...; the clock starts at the first one
    m = _joined(rec.tracks, truth)
    assert np.abs(m["x"] - m["x_t"]).max() < 1e-3
    veh = m["vclass"].astype(str) != "pedestrian"
    assert _ang(m.loc[veh, "heading"], m.loc[veh, "heading_t"]).max() < 1e-3
    # pedestrians: heading from the velocity, ids P<n> → 1_000_000 + n, a 0.5 m box
    ped = ~veh
    assert ped.sum() > 0 and (m.loc[ped, "car_id"] > 1_000_000).all()
    assert _ang(m.loc[ped, "heading"], m.loc[ped, "heading_t"]).max() < 1e-2
    assert np.allclose(m.loc[ped, ["length", "width"]], PEDESTRIAN_SIZE_M)
    assert rec.map_file is not None and rec.map_file.suffix == ".osm"


def test_interaction_release_root_scenarios_and_recordings(tmp_path, junction10):
    """The release root (or recorded_trackfiles/) of one scenario reads it; of several, a
    message names them; a scenario folder of several NNN reads the first and names the
    others, --recording NNN picks one."""
    fx.write_interaction(tmp_path, junction10)
    truth = fx.write_interaction(tmp_path, junction10.head(2000), rid="003")
    assert detect_format(tmp_path) == "interaction"
    rec = read_dataset(tmp_path)
    assert rec.meta["recording"] == "000"
    assert any("2 recordings" in p and "--recording" in p for p in rec.problems)
    ped = tmp_path / "recorded_trackfiles" / "DR_USA_Intersection_FX" / "pedestrian_tracks_003.csv"
    assert pd.read_csv(ped).empty  # a header-only pedestrian file (no one walked) is read too
    rec = read_dataset(tmp_path / "recorded_trackfiles", recording="3")
    assert rec.name == "interaction_DR_USA_Intersection_FX_003" and not rec.problems
    _joined(rec.tracks, truth)
    fx.write_interaction(tmp_path, junction10.head(500), scenario="DR_CHN_Merging_ZS")
    with pytest.raises(UserInputError, match="2 INTERACTION scenarios .DR_CHN_Merging_ZS, "
                                             "DR_USA_Intersection_FX"):
        read_dataset(tmp_path, "interaction")
    # the scenario's name tells the kind: merging and lane changing is a freeway site
    assert rec.kind == "intersection"
    assert read_dataset(tmp_path / "recorded_trackfiles" / "DR_CHN_Merging_ZS").kind == "freeway"


def test_interaction_prediction_case_files(tmp_path, junction10):
    """train/<SCENARIO>_train.csv: cases of 4 s with their own clocks and ids, pedestrians in
    the same file with psi_rad/length/width empty, rows in frame order; one case is read."""
    truths = fx.write_interaction_cases(tmp_path, junction10)
    path = tmp_path / "train" / "DR_USA_Intersection_FX_train.csv"
    assert detect_format(path) == "interaction" and detect_format(path.parent) == "interaction"
    rec = read_dataset(path.parent)
    assert rec.meta["case"] == 1 and rec.meta["cases"] == len(truths)
    assert any(f"{len(truths)} cases" in p for p in rec.problems)
    case = sorted(truths)[2]
    rec = read_dataset(path, recording=str(case))
    assert rec.name == f"interaction_DR_USA_Intersection_FX_case{case}"
    truth = truths[case]
    m = _joined(rec.tracks, truth)
    assert np.abs(m["x"] - m["x_t"]).max() < 1e-3
    walk = m["car_id"] >= 1_000_000
    assert walk.any() and (~walk).any()
    assert _ang(m.loc[~walk, "heading"], m.loc[~walk, "heading_t"]).max() < 1e-3
    assert _ang(m.loc[walk, "heading"], m.loc[walk, "heading_t"]).max() < 1e-2
    assert np.allclose(m.loc[walk, ["length", "width"]], PEDESTRIAN_SIZE_M)
    assert np.abs(m.loc[~walk, "length"] - m.loc[~walk, "length_t"]).max() < 1e-3
    assert rec.map_file is not None and rec.map_file.parent.name == "maps"
    with pytest.raises(UserInputError, match="no case 999"):
        read_dataset(path, recording="999")


@pytest.mark.parametrize("city, lights, signal", [
    ("", "tianjin", "TrafficLight_8_02_1.csv"), ("Changchun", "city", "Traffic_Lights.csv")])
def test_sind_yaw_timestamps_signals_and_map(tmp_path, junction10, city, lights, signal):
    """SinD as its repository releases it: float timestamps on the 29.97/3 Hz clock, frame_id
    from 0, pedestrians P0…, the map (lat/lon near 0°, JOSM ids < 0) in the folder above, the
    Tianjin or the later cities' traffic-light file; the data or city folder of one recording
    reads that recording."""
    root = tmp_path / "Data"
    folder = (root / city if city else root) / "8_02_1"
    truth = fx.write_sind(folder, junction10, lights=lights)
    assert detect_format(folder) == "sind" and detect_format(root) == "sind"
    assert detect_format(tmp_path) == "sind"  # the repository root above Data/
    rec = read_dataset(root)
    assert rec.fps == pytest.approx(fx.SIND_RAW_FPS / 3)
    m = _joined(rec.tracks, truth)
    assert np.abs(m["y"] - m["y_t"]).max() < 1e-3
    assert _ang(m["heading"], m["heading_t"]).max() < 1e-3
    assert (m.loc[m["vclass"].astype(str) == "pedestrian", "car_id"] >= 1_000_000).all()
    assert np.allclose(m["t"], m["frame"] * 3 / fx.SIND_RAW_FPS)
    assert [p.name for p in rec.signal_files] == [signal]
    lanelets = read_lanelet2(rec.map_file, rec.map_projection)  # lat/lon, UTM origin (0, 0)
    assert len(lanelets) == 20  # 8 approach/exit + 12 junction; the crosswalk is no lane
    xs = np.concatenate([ll.polygon[:, 0] for ll in lanelets])
    assert xs.min() == pytest.approx(20.0 - 75.0, abs=1e-3)  # the offset of the fixture
    fx.write_sind(folder.with_name("8_03_1"), junction10.head(50), lights=lights)
    with pytest.raises(UserInputError, match="2 SinD recordings"):
        read_dataset(root, "sind")


@pytest.mark.parametrize("location, crs", [("us-101", "EPSG:2229"), ("i-80", "EPSG:2227"),
                                           ("peachtree", "EPSG:2240")])
def test_ngsim_feet_front_centre_state_plane(tmp_path, location, crs):
    truth0 = fx.freeway_truth(duration_s=30.0, fps=10.0, directions=(1,), seed=6)
    path = tmp_path / f"{location}.csv"
    truth = fx.write_ngsim(path, truth0, location=location, with_location=False, duplicates=2)
    assert detect_format(path) == "ngsim"
    rec = read_dataset(path)
    assert rec.fps == 10.0 and rec.meta["location"] == location
    assert any("2 duplicate" in p for p in rec.problems)
    m = _joined(rec.tracks, truth)
    # feet → metres, front centre → box centre (half a length back along the heading)
    assert np.abs(m["x"] - m["x_t"]).max() < 5e-3
    assert np.abs(m["y"] - m["y_t"]).max() < 5e-3
    assert _ang(m["heading"], m["heading_t"]).max() < 1e-3
    assert np.abs(m["length"] - m["length_t"]).max() < 1e-3
    assert np.abs(m["speed"] - m["speed_t"]).max() < 1e-3
    # the state plane: fitted Local → Global with the location's CRS and a mm residual
    g = rec.georef
    assert g is not None and g.crs == crs and g.rms_m < 0.01
    assert math.degrees(g.rotation_rad) == pytest.approx(
        math.degrees(fx.NGSIM_GLOBAL[location][2]), abs=1e-3)
    assert g.unit_m == pytest.approx(US_FT_M)
    # freeway lanes from Lane_ID: 3 straight bands along +y (arterials: none, not straight)
    if location == "peachtree":
        assert rec.kind == "intersection" and rec.lane_strips == []
        return
    assert len(rec.lane_strips) == 3
    widths = [s.x_max - s.x_min for s in rec.lane_strips]
    assert np.allclose(widths, fx.LANE_W, atol=0.05)


@pytest.mark.parametrize("layout, location", [("dot", "us-101"), ("api", "i-80"),
                                              ("site", "us-101"), ("txt", "i-80"),
                                              ("txt", "lankershim")])
def test_ngsim_release_layouts(tmp_path, layout, location):
    """The data.transportation.gov export spells ``v_length``, its Socrata API lower-cases and
    quotes everything, the original text files have no header (18 / 24 columns)."""
    truth0 = fx.freeway_truth(duration_s=12.0, fps=10.0, directions=(1,), seed=8)
    # the release's folders name the place three levels up (US-101-LosAngeles-CA/vehicle-
    # trajectory-data/0750am-0805am/); an unnamed arterial text file is told by its 24 columns
    place = {"us-101": "US-101-LosAngeles-CA", "i-80": "I-80-Emeryville-CA",
             "lankershim": "unnamed"}[location]
    folder = tmp_path / place / "vehicle-trajectory-data" / "0400pm-0415pm"
    path = folder / ("trajectories-0400-0415.txt" if layout == "txt" else "trajectories.csv")
    truth = fx.write_ngsim(path, truth0, location=location, duplicates=1, layout=layout)
    assert detect_format(path) == "ngsim" and detect_format(folder) == "ngsim"
    rec = read_dataset(folder)
    assert rec.meta["location"] == location
    m = _joined(rec.tracks, truth)
    tol = 0.02 if layout == "txt" else 5e-3  # txt: lengths to 0.1 ft, half of it moves y
    assert np.abs(m["x"] - m["x_t"]).max() < tol and np.abs(m["y"] - m["y_t"]).max() < tol
    assert np.abs(m["length"] - m["length_t"]).max() < 0.02
    assert np.abs(m["speed"] - m["speed_t"]).max() < 2e-3
    assert rec.georef is not None and rec.georef.rms_m < 0.01


def test_ngsim_arterial_csv_told_by_its_intersection_ids(tmp_path):
    """A per-site CSV in California zone 5 without Location or a telling name: Lankershim when
    its Int_ID names intersections, US-101 when it is empty."""
    truth0 = fx.freeway_truth(duration_s=8.0, fps=10.0, directions=(1,), seed=9)
    path = tmp_path / "unnamed" / "trajectories.csv"
    fx.write_ngsim(path, truth0, location="lankershim", with_location=False, duplicates=0)
    assert read_dataset(path).meta["location"] == "us-101"  # Int_ID empty: a freeway's file
    df = pd.read_csv(path)
    df["Int_ID"] = np.where(df["Local_Y"] > 100.0, 2, 0)
    df.to_csv(path, index=False)
    assert read_dataset(path).meta["location"] == "lankershim"


def test_ngsim_location_column_and_reused_ids(tmp_path):
    truth0 = fx.freeway_truth(duration_s=20.0, fps=10.0, directions=(1,), seed=7)
    fx.write_ngsim(tmp_path / "a.csv", truth0, duplicates=0)
    df = pd.read_csv(tmp_path / "a.csv")
    later = df.copy()
    later["Global_Time"] += 3_600_000  # the next period: same ids an hour later
    other = df.head(50).copy()
    other["Location"] = "i-80"
    pd.concat([df, later, other]).to_csv(tmp_path / "b.csv", index=False)
    rec = read_dataset(tmp_path / "b.csv", "ngsim")
    assert rec.meta["location"] == "us-101"
    assert any("2 locations" in p for p in rec.problems)
    assert any("reused" in p for p in rec.problems)
    assert rec.tracks["car_id"].nunique() == 2 * df["Vehicle_ID"].nunique()
    rec = read_dataset(tmp_path / "b.csv", "ngsim", recording="i-80")  # --recording LOCATION
    assert rec.meta["location"] == "i-80" and len(rec.tracks) == 50
    with pytest.raises(UserInputError, match="no Location 'peachtree'"):
        read_dataset(tmp_path / "b.csv", "ngsim", recording="peachtree")


def test_heading_from_motion_carries_over_stops():
    tid = np.array([1, 1, 1, 1, 2, 2])
    x = np.array([0.0, 1.0, 1.0, 1.0, 5.0, 5.0])
    y = np.array([0.0, 1.0, 1.0, 1.0, 5.0, 6.0])
    h = heading_from_motion(tid, x, y)
    assert np.allclose(h[:4], math.pi / 4) and np.allclose(h[4:], math.pi / 2)


def test_lanelet2_projection_of_interaction_maps(tmp_path):
    bounds = [(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[0.0, -3.0], [10.0, -3.0]]),
               "road")]
    from pyproj import Transformer

    tf = Transformer.from_crs("EPSG:32631", "EPSG:4326", always_xy=True)

    def to_ll(x, y):
        lon, lat = tf.transform(np.asarray(x) + 166021.44308054162 + 1000.0,
                                np.asarray(y) + 2000.0)
        return np.asarray(lat), np.asarray(lon)

    osm = fx.write_lanelet2(tmp_path / "m.osm", bounds, to_ll)
    (ll,) = read_lanelet2(osm, interaction_projection())
    assert np.abs(ll.polygon - np.array([[1000, 2000], [1010, 2000], [1010, 1997],
                                         [1000, 1997]])).max() < 1e-3
    assert np.allclose(ll.centreline[:, 1], 1998.5, atol=1e-3)


def test_lanelet2_bounds_stored_against_the_driving_direction(tmp_path):
    """A way may bound two lanelets of opposite directions, so it is stored against one of
    them: the bounds are oriented as Lanelet2 does (right bound on the right of the left), so a
    lanelet keeps its driving direction whichever of its ways is reversed in the file."""
    junction = fx.junction_lanelets()
    flips = [(False, False), (True, False), (False, True), (True, True)]
    stored = [(lb[::-1] if fl else lb, rb[::-1] if fr else rb, st)
              for (lb, rb, st), (fl, fr) in zip(junction, flips * len(junction))]
    osm = fx.write_lanelet2(tmp_path / "m.osm", stored, None, local_tags=True)
    read = read_lanelet2(osm, None)
    roads = [(lb, rb) for lb, rb, st in junction if st == "road"]
    assert len(read) == len(roads)
    for ll, (lb, rb) in zip(read, roads):
        assert np.allclose(ll.left, lb, atol=1e-3) and np.allclose(ll.right, rb, atol=1e-3)


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_every_format_refuses_a_file_without_its_columns(tmp_path, fmt):
    bad = tmp_path / "x"
    bad.mkdir()
    names = {"interaction": "vehicle_tracks_000.csv", "sind": "Veh_smoothed_tracks.csv",
             "ngsim": "trajectories.csv"}
    name = names.get(fmt, "01_tracks.csv")
    (bad / name).write_text("a,b\n1,2\n", encoding="utf-8")
    for meta in ("01_tracksMeta.csv", "01_recordingMeta.csv"):
        (bad / meta).write_text("frameRate\n25\n", encoding="utf-8")
    assert detect_format(bad) is None
    with pytest.raises((DataValidationError, UserInputError)) as err:
        read_dataset(bad / name, fmt)
    assert name in str(err.value)


def test_bad_value_names_the_file(tmp_path, freeway):
    fx.write_highd(tmp_path, freeway.head(200))
    p = tmp_path / "01_tracks.csv"
    lines = p.read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = "abc"
    lines[5] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataValidationError) as err:
        read_dataset(tmp_path)
    assert "01_tracks.csv" in str(err.value)


def test_duplicate_rows_of_one_road_user_are_refused(tmp_path, junction10):
    fx.write_interaction(tmp_path, junction10)
    p = tmp_path / "recorded_trackfiles" / "DR_USA_Intersection_FX" / "vehicle_tracks_000.csv"
    df = pd.read_csv(p)
    pd.concat([df, df.iloc[[3]]]).to_csv(p, index=False)
    with pytest.raises(DataValidationError, match="two rows of road user"):
        read_dataset(p.parent)


def test_not_a_dataset(tmp_path):
    (tmp_path / "a.csv").write_text("frameNum,carId\n1,2\n")
    assert detect_format(tmp_path) is None
    with pytest.raises(UserInputError, match="--format"):
        read_dataset(tmp_path)
    with pytest.raises(UserInputError, match="unknown dataset format"):
        read_dataset(tmp_path, "nope")


def test_published_class_spellings():
    """Class names as the releases spell them: highD's capitalised, levelX's truck_bus / van /
    trailer (and tactics2d's levelX mapping's ``cycle``), INTERACTION's pedestrian/bicycle,
    SinD's tricycle and its Format.md's ``pedestrain``."""
    from citysim_twin.io.datasets.common import canonical_class

    names = ["Car", "Truck", "truck_bus", "van", "trailer", "cycle", "pedestrian/bicycle",
             "tricycle", "pedestrain", "motorcycle", "bus"]
    assert list(canonical_class(names)) == ["car", "truck", "truck", "car", "truck", "bicycle",
                                            "pedestrian", "motorcycle", "pedestrian",
                                            "motorcycle", "bus"]
