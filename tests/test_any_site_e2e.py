"""A site the package does not ship, end to end, as a new user meets it.

The recording is SYNTHETIC (:mod:`citysim_twin.testing.osm_recording`): SUMO traffic on the plain
network of a real OpenStreetMap extract the tests carry (Tempe AZ, osm2streets, see
tests/data/osm/PROVENANCE.md), written in the CitySim format with Lat/Lon and noise, no lane
polygons, no signal log, seen by a drone frame rotated 78° and off the junction. From an empty
folder holding only that recording: ``site init`` → ``build --osm EXTRACT`` → ``info``,
``replay --mode exact``, ``replay --mode model``, ``conflicts``, ``calibrate``, ``export``,
``cosim``; each must exit 0 with figures checked against the generator's truth.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from pyproj import Transformer

from citysim_twin.cli import main
from citysim_twin.cosim import Client
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.osm_recording import (
    OsmRecordingSpec,
    frame_corners_lonlat,
    write_osm_recording,
)

OSM = Path(__file__).parent / "data" / "osm" / "osm2streets_tempe_split.osm"
SPEC = OsmRecordingSpec(minutes=2.0)
TOKEN = "any-site-e2e-token-0123456789"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("new_site")
    rec = write_osm_recording(OSM, root / "data", SPEC)
    assert sorted(p.name for p in (root / "data").iterdir()) == ["SYNTHETIC.md", "Trajectories"]
    return root, rec


def run(capsys, *args: str) -> str:
    code = main(["-q", *args])
    out = capsys.readouterr().out
    assert code == 0, (args, out)
    return out


def test_a_new_site_from_an_empty_folder(site, capsys):
    root, rec = site
    out, data = str(root / "out"), str(root / "data")

    # site init: the scenario file from the data (frame, scale and georeference from Lat/Lon)
    run(capsys, "site", "init", data, "--name", "tempe_split", "--osm", str(OSM), "--out",
        str(root))
    toml = root / "tempe_split.toml"
    scenario = load_scenario(toml)
    assert scenario.frame_size_px == SPEC.frame_size_px and scenario.lanes_path is None
    assert scenario.georef.px_per_m == pytest.approx(SPEC.px_per_m, rel=1e-4)
    corners_true = frame_corners_lonlat(rec.truth, SPEC.frame_size_px)
    corners_init = frame_corners_lonlat(scenario.georef, SPEC.frame_size_px)
    for (lon_a, lat_a), (lon_b, lat_b) in zip(corners_true, corners_init):
        assert math.hypot((lon_a - lon_b) * 93_000, (lat_a - lat_b) * 111_000) < 0.5  # [m]
    truth_rows = pd.read_parquet(next((rec.ground_truth / "ground_truth").glob("*.parquet")))
    vehicles = rec.metadata["segments"][0]["vehicles"]

    # build the site's network from the extract (no lane polygons, no signal log)
    run(capsys, "build", str(toml), "--osm", str(OSM), "--out", out)
    net = root / "out" / "tempe_split" / "tempe_split.net.xml"
    assert net.is_file()

    # info: the scale and the WGS84 frame fitted from the data recover the generator's
    info = json.loads(run(capsys, "info", str(toml), "--data", data, "--json"))["recording"]
    assert info["vehicles"] == vehicles and info["synthetic"] is True
    assert info["fitted_px_per_m"] == pytest.approx(SPEC.px_per_m, rel=1e-4)
    fit = info["georeference"]
    assert fit["wgs84_fit"]["rms_m"] < 0.05
    assert fit["image_x_bearing_deg"] == pytest.approx(SPEC.image_x_bearing_deg, abs=0.05)

    # replay exact: every vehicle on the net, centimetre positions
    run(capsys, "replay", str(toml), "--out", out, "--mode", "exact")  # [data] recording
    rep = json.loads((root / "out" / "tempe_split" / "replay_report.json").read_text())
    assert rep["network"] == str(net)
    assert rep["georeference"]["network_frame"] == "network projection"
    assert rep["vehicles_replayed"] == rep["vehicles_observed"] == vehicles
    assert rep["vehicles_lost"] == 0 and rep["position_error_p99_m"] < 0.05
    assert rep["lane_agreement"] > 0.95

    # replay model: SUMO drives the observed demand; travel times close to the observed
    run(capsys, "replay", str(toml), "--data", data, "--out", out, "--mode", "model")
    rep = json.loads((root / "out" / "tempe_split" / "replay_report.json").read_text())
    assert rep["model_vehicles"] >= 0.9 * vehicles
    assert rep["travel_time_mae_s"] < 15.0 and rep["speed_rmse_mps"] < 5.0

    # conflicts: the noisy observation finds what the noise-free truth has (within 15 %)
    run(capsys, "conflicts", str(toml), "--data", data, "--out", out)
    observed = json.loads((root / "out" / "tempe_split" / "conflicts_report.json").read_text())
    truth_file = root / "truth.parquet"
    truth_rows.to_parquet(truth_file)
    run(capsys, "conflicts", str(toml), "--tracks", str(truth_file), "--out", str(root / "t"))
    truth = json.loads((root / "t" / "tempe_split" / "conflicts_report.json").read_text())
    rear_obs, rear_truth = (r["by_type"]["rear_end"]["events"] for r in (observed, truth))
    assert rear_truth >= 20 and abs(rear_obs - rear_truth) <= 0.15 * rear_truth

    # calibrate: pairs from lanes map-matched on the built net; IDM within plausible ranges of
    # the generating distributions (SUMO defaults tau 1, minGap 2.5 for cars ± spread)
    printed = run(capsys, "calibrate", str(toml), "--data", data, "--out", out, "--max-pairs",
                  "16")
    assert "lanes: map-matched on the network" in printed
    cal = json.loads((root / "out" / "tempe_split" / "calibration_report.json").read_text())
    assert cal["lanes_source"] == "map-matched on the network"
    assert cal["lanes"]["network"] == str(net) and cal["lanes"]["rows_on_lane"] > 0.6
    assert cal["pairs_fitted"] >= 8
    glob = {k: v["value"] for k, v in cal["params"]["global"].items()}
    gen = json.loads((rec.ground_truth / "ground_truth.json").read_text())
    taus = [v["idm"]["tau"] for v in gen["vehicles"].values() if "idm" in v]
    gaps = [v["idm"]["minGap"] for v in gen["vehicles"].values() if "idm" in v]
    assert glob["tau"] == pytest.approx(sum(taus) / len(taus), rel=0.3)
    assert glob["minGap"] == pytest.approx(sum(gaps) / len(gaps), rel=0.35)
    assert isinstance(cal["at_bound"], list)

    # export: the base map in the net's own frame
    run(capsys, "export", str(toml), "--out", out, "--format", "usd")
    exp = json.loads((root / "out" / "tempe_split" / "export_report.json").read_text())
    assert exp["validation_errors"] == 0 and exp["triangles"] > 100
    assert exp["georeference"]["net_projection"] in net.read_text()[:3000]

    # cosim: the recording replayed as background; poses in the net's projection land inside
    # the drone frame the generator used
    cmd = [sys.executable, "-m", "citysim_twin", "-q", "cosim", str(toml), "--data", data,
           "--out", out, "--port", "0", "--token", TOKEN, "--accept-timeout", "60",
           "--max-steps", "40"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        port = re.search(r":(\d+) \(site tempe_split", line)
        assert port, (line, proc.stderr.read())
        with Client(port=int(port.group(1)), token=TOKEN) as client:
            frame = client.welcome["frame"]
            for _ in range(40):
                state = client.step([])
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert frame["proj4"] in net.read_text()[:3000]
    to_wgs = Transformer.from_crs(frame["proj4"], "EPSG:4326", always_xy=True)
    corners = [rec.truth.site_to_wgs84(*rec.truth.px_to_site(float(X), float(Y)))
               for X, Y in ((0, 0), (3840, 0), (3840, 2160), (0, 2160))]
    lons, lats = [float(c[0]) for c in corners], [float(c[1]) for c in corners]
    assert len(state["vehicles"]) >= 3
    for v in state["vehicles"]:
        lon, lat = to_wgs.transform(v["x"], v["y"])
        # inside the frame's bounding box (+ 10 m: boxes entering/leaving)
        pad = 10.0 / 111_000
        assert min(lons) - pad / math.cos(math.radians(lat)) <= lon <= max(lons) + pad
        assert min(lats) - pad <= lat <= max(lats) + pad
