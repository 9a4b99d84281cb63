"""Every command on any built net: the frame is the net's own projection and offset.

Nets: the plain build of a real OSM extract (Tempe AZ, tests/data/osm; `build --osm FILE --name
tempe`: local tmerc at the extract's centre, about 1.2 km from the junction), the site build of
intersection_a. Recordings: SYNTHETIC (:mod:`citysim_twin.testing.osm_recording`).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sumolib

from citysim_twin.cli import main
from citysim_twin.cosim import Client, vehicles_by_id
from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.network.netxml import read_location
from citysim_twin.pipeline.georef import georef_on_net, reframe
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.osm_recording import OsmRecordingSpec, write_osm_recording

OSM = Path(__file__).parent / "data" / "osm" / "osm2streets_tempe_split.osm"
TOKEN = "any-net-token-0123456789"


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> tuple[Path, Path]:
    """(out root, net) of `citysim-twin build --osm tempe.osm --name tempe --out OUT`."""
    out = tmp_path_factory.mktemp("plain") / "out"
    assert main(["-q", "build", "--osm", str(OSM), "--name", "tempe", "--out", str(out)]) == 0
    return out, out / "tempe" / "tempe.net.xml"


def test_reframe_keeps_every_wgs84_position():
    g = Georeference.from_anchor(origin_lat=33.4219, origin_lon=-111.9400, px_per_m=12.5,
                                 image_x_bearing_deg=78.0, anchor_px=(1920.0, 1080.0))
    moved, residual = reframe(g, (33.4216, -111.9263), (3840, 2160))  # ~1.3 km east
    assert moved.proj4 != g.proj4 and residual < 1e-3
    rng = np.random.default_rng(1)
    X, Y = rng.uniform(-500, 4300, 200), rng.uniform(-500, 2600, 200)
    lon_a, lat_a = g.site_to_wgs84(*g.px_to_site(X, Y))
    lon_b, lat_b = moved.site_to_wgs84(*moved.px_to_site(X, Y))
    metres = np.hypot((lon_a - lon_b) * 111_320 * math.cos(math.radians(33.42)),
                      (lat_a - lat_b) * 110_540)
    assert metres.max() < 2e-3
    # the grid convergence between the two tmercs (~ dlon sin(lat) = 0.0076 deg) is absorbed
    # in the rotation
    turn = moved.image_x_bearing_deg - g.image_x_bearing_deg
    assert turn == pytest.approx(0.0137 * math.sin(math.radians(33.42)), abs=0.002)
    assert moved.px_per_m == g.px_per_m and moved.approximate == g.approximate


def test_georef_on_net_takes_the_net_projection_and_offset(plain):
    _out, net = plain
    site = load_scenario("intersection_a")
    georef, facts = georef_on_net(site.georef, net, site.frame_size_px)
    location = read_location(net)
    assert georef.proj4 == location.proj and georef.net_offset == location.net_offset
    assert facts["reframed"] is True
    # the same site point in WGS84 before and after (through the net's frame)
    lon0, lat0 = site.georef.site_to_wgs84(100.0, -50.0)
    sx, sy = georef.site_to_sumo(100.0, -50.0)
    lon1, lat1 = sumolib.net.readNet(str(net)).convertXY2LonLat(float(sx), float(sy))
    assert abs(lon1 - lon0) < 1e-7 and abs(lat1 - lat0) < 1e-7


def test_georef_on_net_refuses_a_projection_it_cannot_frame(tmp_path):
    net = tmp_path / "utm.net.xml"
    net.write_text('<net><location netOffset="10,20" convBoundary="0,0,1,1" '
                   'projParameter="+proj=utm +zone=12 +ellps=WGS84"/></net>')
    site = load_scenario("intersection_a")
    with pytest.raises(UserInputError, match="utm.net.xml.*not a local transverse Mercator"):
        georef_on_net(site.georef, net, site.frame_size_px)


class Cosim:
    """`citysim-twin cosim ...` on a loopback port (flows unless ``extra`` says otherwise)."""

    def __init__(self, *args: str):
        cmd = [sys.executable, "-m", "citysim_twin", "-q", "cosim", *args, "--port", "0",
               "--token", TOKEN, "--accept-timeout", "60"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        line = self.proc.stdout.readline()
        match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        if not match:
            self.proc.kill()
            raise AssertionError(f"cosim did not start: {line!r} {self.proc.stderr.read()}")
        self.port = int(match.group(1))

    def wait(self) -> int:
        try:
            return self.proc.wait(30)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


def ego_on_a_lane(client: Client, net: Path, frame: str) -> tuple[float, float]:
    """Drive an ego along the net's longest lane, poses given in ``frame``; returns the
    largest distance [m] between what was sent and what SUMO reports, in metres."""
    sumo = sumolib.net.readNet(str(net))
    lane = max((la for e in sumo.getEdges() for la in e.getLanes()), key=lambda la: la.getLength())
    (x0, y0), (x1, y1) = lane.getShape()[0], lane.getShape()[1]
    yaw = math.atan2(y1 - y0, x1 - x0)
    ox, oy = client.welcome["frame"]["net_offset"]
    worst = 0.0
    for k in range(15):
        s = min(6.0 + 0.8 * k, math.hypot(x1 - x0, y1 - y0) - 3.0)
        x, y = x0 + s * math.cos(yaw), y0 + s * math.sin(yaw)  # SUMO net coordinates
        if frame == "wgs84":
            px, py = sumo.convertXY2LonLat(x, y)
        else:
            px, py = x - ox, y - oy
        v = vehicles_by_id(client.step({"id": "ego", "x": px, "y": py, "yaw": yaw}))["ego"]
        if frame == "wgs84":
            bx, by = sumo.convertLonLat2XY(v["x"], v["y"])
            worst = max(worst, math.hypot(bx - x, by - y))
        else:
            worst = max(worst, math.hypot(v["x"] - px, v["y"] - py))
    return worst, yaw


def test_cosim_on_a_plain_osm_build_by_name(plain):
    out, net = plain
    server = Cosim("tempe", "--out", str(out), "--mode", "flows", "--max-steps", "100")
    with Client(port=server.port, token=TOKEN, frame="wgs84") as client:
        frame = client.welcome["frame"]
        assert frame["proj4"] == read_location(net).proj
        assert frame["net_offset"] == list(read_location(net).net_offset)
        worst, _ = ego_on_a_lane(client, net, "wgs84")
    assert server.wait() == 0
    assert worst < 0.01
    report = json.loads((out / "tempe" / "cosim" / "cosim_report.json").read_text())
    assert report["georeference"]["network_frame"] == "network projection"


def test_cosim_of_a_site_on_another_net_announces_that_nets_projection(plain, tmp_path):
    """Old behaviour: the bundled site's projection with the other net's offset, and an ego
    placed (in WGS84) on a real lane of that net refused as off the network."""
    _out, net = plain
    server = Cosim("intersection_a", "--net", str(net), "--out", str(tmp_path), "--mode",
                   "flows", "--max-steps", "100")
    with Client(port=server.port, token=TOKEN, frame="wgs84") as client:
        assert client.welcome["frame"]["proj4"] == read_location(net).proj
        assert client.welcome["frame"]["proj4"] != load_scenario("intersection_a").georef.proj4
        worst, _ = ego_on_a_lane(client, net, "wgs84")
    assert server.wait() == 0
    assert worst < 0.01


def test_export_a_plain_osm_build_by_name(plain, capsys):
    out, net = plain
    assert main(["-q", "export", "tempe", "--out", str(out), "--format", "usd", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["validation_errors"] == 0 and report["meshes"] > 10
    geo = report["georeference"]
    assert geo["proj4"] == read_location(net).proj and geo["source"] == "network projection"
    assert geo["net_offset"] == list(read_location(net).net_offset)


def test_a_plain_build_is_no_recording_site(plain, capsys):
    out, _net = plain
    for args in (["replay", "tempe"], ["conflicts", "tempe"], ["calibrate", "tempe"],
                 ["cosim", "tempe", "--mode", "exact"]):
        assert main([*args, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "tempe is a plain network build" in err and "site init" in err, args
    assert main(["export", "nosuchbuild", "--out", str(out)]) == 2
    assert "nosuchbuild" in capsys.readouterr().err


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    rec = write_osm_recording(OSM, root / "data", OsmRecordingSpec(minutes=0.5, warmup_s=60.0))
    toml = root / "tempe_split.toml"
    toml.write_text(
        '[site]\nname = "tempe_split"\npaper_name = "Tempe Split"\nrepo_name = "TempeSplit"\n'
        'kind = "intersection"\n[data]\ntrajectory_patterns = ["*-[0-9][0-9].csv.gz"]\n'
        "[frame]\nwidth_px = 3840\nheight_px = 2160\n[scale]\npx_per_m = \"fit from data\"\n"
        "estimate_px_per_m = 11.0\n[georeference]\norigin_lat = 33.423\norigin_lon = -111.938\n"
        "image_x_bearing_deg = 70.0\n", encoding="utf-8")
    return root, rec, toml


def test_replay_on_a_net_file_of_another_projection(plain, recording, tmp_path):
    """Old behaviour: ``--network FILE`` refused (only a folder to build in)."""
    _out, net = plain
    root, _rec, toml = recording
    args = ["-q", "replay", str(toml), "--data", str(root / "data"), "--out", str(tmp_path),
            "--network", str(net), "--mode", "exact"]
    assert main(args) == 0
    rep = json.loads((tmp_path / "tempe_split" / "replay_report.json").read_text())
    geo = rep["georeference"]
    assert geo["reframed"] is True and geo["reframe_residual_max_m"] < 1e-3
    assert geo["proj4"] == read_location(net).proj
    assert rep["vehicles_lost"] == 0 and rep["vehicles_replayed"] == rep["vehicles_observed"]
    assert rep["position_error_p99_m"] < 0.05 and rep["lane_agreement"] > 0.95


def test_a_site_without_polygons_uses_its_build_in_out(recording, tmp_path, capsys):
    root, _rec, toml = recording
    out = tmp_path / "out"
    assert main(["-q", "build", str(toml), "--osm", str(OSM), "--out", str(out)]) == 0
    assert main(["-q", "export", str(toml), "--out", str(out), "--format", "usd"]) == 0
    exp = json.loads((out / "tempe_split" / "export_report.json").read_text())
    assert exp["georeference"]["network"] == str(out / "tempe_split" / "tempe_split.net.xml")
