"""Synthetic recordings end to end on small real SUMO networks (netconvert) in the site frame.

The networks are built here from plain XML so these tests exercise the synthesizer itself; the
site networks of the build part are exercised by the slow test in test_synth_samples.py.
Recordings are 20 s long to keep the suite fast.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import sumolib

from citysim_twin.io.citysim import read_tracks
from citysim_twin.io.lanes import lane_id_at, load_lane_polygons
from citysim_twin.scenario import load_scenario
from citysim_twin.synth.config import NoiseModel
from citysim_twin.synth.synthesize import synthesize

SECONDS = 20.0


def _local(sc, X, Y):
    e, n = sc.georef.site_to_local(*sc.georef.px_to_site(X, Y))
    return float(e), float(n)


def _netconvert(folder: Path, name: str, nodes: dict, edges: list) -> Path:
    nod = "".join(f'<node id="{i}" x="{x:.3f}" y="{y:.3f}" type="{t}"/>'
                  for i, (x, y, t) in nodes.items())
    edg = "".join(f'<edge id="{i}" from="{a}" to="{b}" numLanes="{n}" speed="{v}"/>'
                  for i, a, b, n, v in edges)
    (folder / f"{name}.nod.xml").write_text(f"<nodes>{nod}</nodes>")
    (folder / f"{name}.edg.xml").write_text(f"<edges>{edg}</edges>")
    net = folder / f"{name}.net.xml"
    subprocess.run(
        [sumolib.checkBinary("netconvert"), "-n", f"{name}.nod.xml", "-e", f"{name}.edg.xml",
         "-o", net.name, "--offset.disable-normalization", "--no-turnarounds",
         "--tls.default-type", "static", "--no-warnings"],
        cwd=folder, check=True, capture_output=True)
    return net


def small_network(site: str, folder: Path) -> SimpleNamespace:
    """A BuiltNetwork-like test network: net coordinates = local tmerc (net offset 0)."""
    sc = load_scenario(site)
    if site == "intersection_a":
        ext = 60 * 23.4
        nodes = {"C": (*_local(sc, 1950, 1150), "traffic_light")}
        ends = {"L": (-ext, 1150), "R": (3840 + ext, 1150), "T": (1950, -ext), "B": (1950, 2160 + ext)}
        nodes |= {k: (*_local(sc, *xy), "priority") for k, xy in ends.items()}
        edges = [e for k in ends for e in ((f"{k}_in", k, "C", 5, 17.9), (f"{k}_out", "C", k, 3, 17.9))]
    else:
        ext = 80 * 17.9129
        pts = {"a0": (-ext, 880), "a1": (1500, 900), "a2": (3920, 890), "a3": (5120 + ext, 880),
               "ar_on": (534 - 0.6 * ext, 1322 + 0.6 * ext), "ar_off": (4734 + 0.6 * ext, 1328 + 0.6 * ext),
               "b0": (5120 + ext, 520), "b1": (3920, 480), "b2": (1555, 480), "b3": (-ext, 520),
               "br_on": (4808 + 0.6 * ext, -0.6 * ext), "br_off": (625 - 0.6 * ext, -0.6 * ext)}
        nodes = {k: (*_local(sc, *xy), "priority") for k, xy in pts.items()}
        edges = []
        for c in "ab":
            u = c.upper()
            edges += [(f"{u}_up", f"{c}0", f"{c}1", 3, 27.8), (f"{u}_weave", f"{c}1", f"{c}2", 4, 27.8),
                      (f"{u}_down", f"{c}2", f"{c}3", 3, 27.8), (f"{u}_on", f"{c}r_on", f"{c}1", 1, 16.7),
                      (f"{u}_off", f"{c}2", f"{c}r_off", 1, 16.7)]
    net = _netconvert(folder, site, nodes, edges)
    return SimpleNamespace(net_file=net, tls_file=None, sumocfg=None, report={},
                           georef=sc.georef.with_net_offset((0.0, 0.0)))


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """{(site, noise): folder} of 20 s recordings, default noise and noise off."""
    out = {}
    for site in ("intersection_a", "expressway_a"):
        work = tmp_path_factory.mktemp(f"net-{site}")
        net = small_network(site, work)
        sc = load_scenario(site)
        for label, noise in (("default", None), ("off", NoiseModel.off())):
            folder = work / f"rec-{label}"
            synthesize(sc, folder, minutes=SECONDS / 60.0, noise=noise, network=net)
            out[site, label] = folder
    return out


def _truth(folder: Path) -> pd.DataFrame:
    return pd.concat([pd.read_parquet(p) for p in sorted((folder / "ground_truth").glob("*.parquet"))])


def _matched(site, folder):
    sc = load_scenario(site)
    tracks, report = read_tracks(folder, sc, use_cache=False)
    m = tracks.merge(_truth(folder), on=["car_id", "frame"], suffixes=("", "_true"))
    return tracks, report, m


@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_reading_back_matches_truth_within_the_noise(recordings, site):
    tracks, report, m = _matched(site, recordings[site, "default"])
    assert report.synthetic
    assert len(m) == len(tracks) > 5000  # every observed row has its true state
    err = np.hypot(m["x"] - m["x_true"], m["y"] - m["y_true"])
    rmse = float(np.sqrt(np.mean(err**2)))
    assert 0.05 < rmse <= 0.15  # noise is there, and within the default σ = 0.1 m per axis
    dh = np.angle(np.exp(1j * (m["heading"] - m["heading_true"])))
    assert np.degrees(np.std(dh)) == pytest.approx(0.5, rel=0.2)


@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_noise_off_reproduces_truth_to_a_millimetre(recordings, site):
    tracks, _, m = _matched(site, recordings[site, "off"])
    truth = _truth(recordings[site, "off"])
    assert len(m) == len(tracks) == len(truth)  # no dropped frames or rows
    err = np.hypot(m["x"] - m["x_true"], m["y"] - m["y_true"])
    assert float(np.sqrt(np.mean(err**2))) <= 1e-3
    assert np.allclose(m["speed"], m["speed_true"], atol=1e-3)
    assert np.allclose(m["length"], m["length_true"], atol=2e-3)
    dh = np.angle(np.exp(1j * (m["heading"] - m["heading_true"])))
    assert np.abs(dh).max() < 1e-3


@pytest.mark.parametrize("label", ["default", "off"])
@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_lane_id_follows_the_polygon_rule_on_every_row(recordings, site, label):
    sc = load_scenario(site)
    polygons = load_lane_polygons(sc.lanes_path)
    for csv in sorted((recordings[site, label] / "Trajectories").glob("*.csv.gz")):
        df = pd.read_csv(csv)
        expected = lane_id_at(polygons, df["carCenterX"], df["carCenterY"])
        assert (df["laneId"].to_numpy() == expected).all()
        assert (df["laneId"] >= 0).mean() > 0.2  # vehicles do drive in the lane polygons


@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_output_passes_the_strict_reader_without_dropouts(recordings, site):
    sc = load_scenario(site)
    tracks, report = read_tracks(recordings[site, "off"], sc, strict=True, use_cache=False)
    assert len(tracks) and not report.problems


def test_default_noise_drops_frames_so_strict_reading_reports_gaps(recordings):
    from citysim_twin.errors import DataValidationError

    sc = load_scenario("intersection_a")
    with pytest.raises(DataValidationError, match="gap"):
        read_tracks(recordings["intersection_a", "default"], sc, strict=True, use_cache=False)


@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_files_columns_and_conventions(recordings, site):
    from citysim_twin.io.schema import CITYSIM_COLUMNS
    from citysim_twin.units import MS_TO_MPH

    folder = recordings[site, "off"]
    sc = load_scenario(site)
    name = sc.paper_name.replace(" ", "")
    csv = folder / "Trajectories" / f"{name}-01.csv.gz"
    df = pd.read_csv(csv)
    assert tuple(df.columns) == CITYSIM_COLUMNS
    assert df["frameNum"].min() == 0 and df["frameNum"].max() == SECONDS * 30 - 1
    W, H = sc.frame_size_px
    assert df["carCenterX"].between(0, W).all() and df["carCenterY"].between(0, H).all()
    # corners: 1 FR, 2 RR, 3 RL, 4 FL -> head between 1 and 4, tail between 2 and 3
    assert np.allclose(df["headX"], (df["boundingBox1X"] + df["boundingBox4X"]) / 2, atol=2e-3)
    assert np.allclose(df["tailY"], (df["boundingBox2Y"] + df["boundingBox3Y"]) / 2, atol=2e-3)
    # front-right is to the right of the heading on screen (y down): cross(head dir, FR-FL) > 0
    fx, fy = df["headX"] - df["tailX"], df["headY"] - df["tailY"]
    rx, ry = df["boundingBox1X"] - df["boundingBox4X"], df["boundingBox1Y"] - df["boundingBox4Y"]
    assert ((fx * ry - fy * rx) > 0).all()
    course = np.degrees(np.arctan2(fy, fx)) % 360
    moving = df["speed"] > 1
    d = (course - df["course"] + 180) % 360 - 180
    assert np.abs(d[moving]).max() < 0.05
    assert df["course"].between(0, 360, inclusive="left").all()
    # heading is the compass bearing: image +X is north at this site (scenario), so equal course
    assert np.abs((df["heading"] - df["course"] + 180) % 360 - 180).max() < 0.01
    # feet = pixel * k, constant k
    k = df["carCenterXft"] / df["carCenterX"].where(df["carCenterX"] > 10)
    assert np.nanstd(k) < 1e-5 and np.nanmean(k) == pytest.approx(sc.georef.ft_per_px, rel=1e-6)
    # speed in mph against the truth
    truth = _truth(folder).sort_values(["frame", "car_id"])
    assert np.allclose(df["speed"], truth["speed"] * MS_TO_MPH, atol=1e-3)
    # vehicles enter and leave at the frame edges: first/last boxes are near an edge
    ends = pd.concat([df.groupby("carId").head(1), df.groupby("carId").tail(1)])
    margin = np.minimum.reduce([ends["carCenterX"], W - ends["carCenterX"],
                                ends["carCenterY"], H - ends["carCenterY"]])
    inside = (ends["frameNum"] > 0) & (ends["frameNum"] < SECONDS * 30 - 1)
    assert (margin[inside] < 20 * sc.georef.px_per_m).mean() > 0.95


def test_labelled_synthetic_with_ground_truth(recordings):
    folder = recordings["intersection_a", "default"]
    meta = json.loads((folder / "metadata.json").read_text())
    truth = json.loads((folder / "ground_truth.json").read_text())
    assert meta["synthetic"] is True and truth["synthetic"] is True
    assert "SYNTHETIC" in (folder / "SYNTHETIC.md").read_text()
    assert meta["noise"]["position_sigma_m"] == 0.1 and meta["sumo_version"].startswith("1.")
    vehicles = truth["vehicles"]
    seen = [v for v in vehicles.values() if v["appears_in"]]
    assert seen and {v["type"] for v in vehicles.values()} <= {"car", "suv", "truck", "bus"}
    v = seen[0]
    assert set(v["idm"]) == {"accel", "decel", "tau", "minGap", "delta", "speedFactor"}
    assert v["route"] and v["movement"].split("-")[1] in ("left", "through", "right")
    # every file listed in metadata exists with the recorded hash
    from citysim_twin.fileio import sha256_file

    for rel, digest in meta["files_sha256"].items():
        assert sha256_file(folder / rel) == digest


def test_same_seed_same_bytes(recordings, tmp_path):
    sc = load_scenario("expressway_a")
    net = small_network("expressway_a", tmp_path)
    again = tmp_path / "again"
    synthesize(sc, again, minutes=SECONDS / 60.0, network=net)
    first = recordings["expressway_a", "default"]
    for rel in ("Trajectories/ExpresswayA-01.csv.gz", "ground_truth.json"):
        assert (again / rel).read_bytes() == (first / rel).read_bytes()
    seeded = tmp_path / "seeded"
    synthesize(sc, seeded, minutes=SECONDS / 60.0, network=net, seed=7)
    assert (seeded / "ground_truth.json").read_bytes() != (first / "ground_truth.json").read_bytes()


def test_segments_split_the_same_run_into_files(recordings, tmp_path):
    """10 s segments of the 20 s run: same truth as one file, frames and carIds per file."""
    from dataclasses import replace

    from citysim_twin.synth.config import load_synth_config

    sc = load_scenario("intersection_a")
    cfg = replace(load_synth_config(sc), segment_minutes=10 / 60)
    folder = tmp_path / "split"
    meta = synthesize(sc, folder, minutes=SECONDS / 60.0, noise=NoiseModel.off(),
                      network=small_network("intersection_a", tmp_path), config=cfg)
    assert [s["file"] for s in meta["segments"]] == [
        "Trajectories/IntersectionA-01.csv.gz", "Trajectories/IntersectionA-02.csv.gz"]
    parts = [pd.read_parquet(folder / s["ground_truth"]) for s in meta["segments"]]
    assert [p["frame"].max() for p in parts] == [299, 299]
    whole = _truth(recordings["intersection_a", "off"])
    parts[1]["frame"] += 300
    split = pd.concat(parts)
    m = split.merge(whole, on=["sumo_id", "frame"], suffixes=("", "_one"))
    assert len(m) == len(split) == len(whole)
    assert np.abs(m["x"] - m["x_one"]).max() < 1e-9
    first = pd.read_csv(folder / "Trajectories" / "IntersectionA-02.csv.gz")
    assert first["carId"].min() == 1 and first["frameNum"].min() == 0


def test_rerun_keeps_other_outputs_and_leaves_no_stale_segments(tmp_path):
    from dataclasses import replace

    from citysim_twin.synth.config import load_synth_config

    sc = load_scenario("expressway_a")
    net = small_network("expressway_a", tmp_path)
    out = tmp_path / "out" / "expressway_a"
    cfg = replace(load_synth_config(sc), segment_minutes=5 / 60)
    synthesize(sc, out, minutes=10 / 60, network=net, config=cfg)
    assert len(list((out / "Trajectories").iterdir())) == 2
    (out / "conflicts_report.json").write_text("{}")  # another command's output
    synthesize(sc, out, minutes=5 / 60, network=net, config=cfg)
    assert [p.name for p in (out / "Trajectories").iterdir()] == ["ExpresswayA-01.csv.gz"]
    assert (out / "conflicts_report.json").read_text() == "{}"
