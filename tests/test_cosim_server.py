"""Co-simulation end to end over loopback: a real `citysim-twin cosim` process, a real client.

The network is a small georeferenced signalised cross built by netconvert (tests/cosim_testnet.py);
background traffic is the synthetic ``flows`` mode, so no recording or site build is needed.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import msgpack
import pandas as pd
import pytest
import sumolib
from pyproj import Transformer
from test_cosim_carla import carla_bridge_pose

from citysim_twin.cosim import Client, ServerError, vehicles_by_id
from citysim_twin.cosim import protocol as P
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.cosim_testnet import build_cross_net

SITE = "intersection_a"
TOKEN = "test-cosim-token-0123456789"
"""The shared secret the test servers are started with (``--token``)."""


@pytest.fixture(scope="module")
def net(tmp_path_factory) -> Path:
    return build_cross_net(tmp_path_factory.mktemp("cosim_net"), load_scenario(SITE).georef)


class Server:
    """A `citysim-twin cosim` subprocess on an ephemeral loopback port (flows on ``net``, or
    ``net=None`` and ``--mode ...`` in ``extra`` for the site's own network)."""

    def __init__(self, net: Path | None, out: Path, *extra: str):
        where = ["--mode", "flows", "--net", str(net), "--flow-rate", "3000"] if net else []
        cmd = [sys.executable, "-m", "citysim_twin", "-q", "cosim", SITE, *where, "--port", "0",
               "--out", str(out), "--accept-timeout", "60", "--token", TOKEN, *extra]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env)
        line = self.proc.stdout.readline()
        match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        if not match:
            self.proc.kill()
            raise AssertionError(f"server did not start: {line!r} {self.proc.stderr.read()}")
        self.port = int(match.group(1))
        self.token = TOKEN
        self.out = out / SITE / "cosim"

    def wait(self, timeout: float = 30) -> int:
        try:
            return self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()

    def report(self) -> dict:
        return json.loads((self.out / "cosim_report.json").read_text())


def drive(client: Client, steps: int, *, turn: bool = True):
    """A fixed ego path: eastbound on W_in, then a left turn through the junction."""
    states = []
    x, y, yaw = -150.0, -4.8, 0.0
    for _ in range(steps):
        if turn and x > -10 and yaw < math.pi / 2:
            yaw = min(math.pi / 2, yaw + 0.05)
        x += 1.2 * math.cos(yaw)
        y += 1.2 * math.sin(yaw)
        ego = {"id": "ego", "x": x, "y": y, "yaw": yaw, "signals": 2 if turn and x > -40 else 0}
        states.append((ego, client.step(ego)))
    return states


def test_lockstep_determinism_and_outputs(net, tmp_path):
    runs = []
    for i in range(2):
        server = Server(net, tmp_path / f"run{i}")
        with Client(port=server.port, token=server.token, name="determinism") as client:
            assert client.welcome["protocol"] == P.PROTOCOL_VERSION
            assert client.step_length == pytest.approx(0.1)
            states = [msgpack.packb(s) for _, s in drive(client, 200)]
        assert server.wait() == 0
        runs.append((states, server))
    (a, sa), (b, sb) = runs
    assert a == b, "same inputs must give byte-identical states"
    last = msgpack.unpackb(a[-1])
    assert last["seq"] == 200 and last["time"] == pytest.approx(20.0)
    assert len(last["vehicles"]) > 5, "background traffic is running"
    for name in ("cosim_report.json", "ego_tracks.parquet"):
        assert (sa.out / name).read_bytes() == (sb.out / name).read_bytes(), name
    report = sa.report()
    assert report["end_reason"] == "client_bye" and report["steps"] == 200
    assert report["background_synthetic"] is True
    tracks = pd.read_parquet(sa.out / "ego_tracks.parquet")
    assert len(tracks) == 200 and (tracks["vehicle_id"] == "ego").all()


def test_ego_pose_in_sumo_and_in_states_within_1cm(net, tmp_path):
    server = Server(net, tmp_path, "--fcd")
    with Client(port=server.port, token=server.token) as client:
        offset = client.welcome["frame"]["net_offset"]
        sent = drive(client, 150)
    assert server.wait() == 0
    for ego, state in sent:
        v = vehicles_by_id(state)["ego"]
        assert v["ego"] and v["type"] == "cosim_ego"
        assert math.hypot(v["x"] - ego["x"], v["y"] - ego["y"]) < 0.01
        assert math.cos(v["yaw"] - ego["yaw"]) > math.cos(0.001)
        assert v["signals"] & 2 == ego["signals"] & 2
    # SUMO's own record (fcd: front bumper, net coordinates) of the same ego
    fcd = {}
    for step in ET.parse(server.out / "fcd.xml").getroot().iter("timestep"):
        for veh in step.iter("vehicle"):
            if veh.get("id") == "ego":
                fcd[round(float(step.get("time")), 3)] = tuple(
                    float(veh.get(k)) for k in ("x", "y", "angle")
                )
    assert len(fcd) >= 149
    step = client.step_length
    for ego, state in sent:
        t = round(state["time"] - step, 3)  # SUMO labels outputs with the step's start time
        if t not in fcd:
            continue
        fx = ego["x"] + offset[0] + 2.3 * math.cos(ego["yaw"])  # length 4.6 m default
        fy = ego["y"] + offset[1] + 2.3 * math.sin(ego["yaw"])
        assert math.hypot(fcd[t][0] - fx, fcd[t][1] - fy) < 0.01, t
        # ... and CARLA's SUMO bridge would place it where our frame does (y, yaw mirrored)
        v = vehicles_by_id(state)["ego"]
        cx, cy, cyaw = carla_bridge_pose(*fcd[t], v["length"], offset)
        assert math.hypot(cx - v["x"], -cy - v["y"]) < 0.01
        assert math.cos(math.radians(cyaw + math.degrees(v["yaw"]))) > math.cos(0.001)
    assert server.report()["ego_pose_error_max_m"] < 0.01


def test_frame_matches_usd_georeference_and_sumo_projection(net, tmp_path):
    from pxr import Usd

    from citysim_twin.export.pipeline import export_network

    server = Server(net, tmp_path, "--max-steps", "50")
    with Client(port=server.port, token=server.token, frame="local") as client:
        frame = client.welcome["frame"]
        for _ in range(50):
            state = client.step([])
        assert state["final"] and client.ended
        with pytest.raises(ServerError):
            client.step([])
    assert server.wait() == 0
    assert server.report()["end_reason"] == "simulation_ended"
    # the USD base map of the same network, as `citysim-twin export` writes it
    usd = export_network(net, tmp_path / "usd", "cross", formats=("usd",), validate=False)
    stage = Usd.Stage.Open(str(usd.files["usd"][0]))
    usd_geo = stage.GetRootLayer().customLayerData["citysimTwin:georeference"]
    assert list(usd_geo["net_offset"]) == frame["net_offset"]
    cesium = stage.GetPrimAtPath("/World/CesiumGeoreference")
    usd_origin = (cesium.GetAttribute("cesium:georeferenceOrigin:longitude").Get(),
                  cesium.GetAttribute("cesium:georeferenceOrigin:latitude").Get())
    usd_to_wgs = Transformer.from_crs(usd_geo["proj4"], "EPSG:4326", always_xy=True)
    to_wgs = Transformer.from_crs(frame["proj4"], "EPSG:4326", always_xy=True)
    sumo_net = sumolib.net.readNet(str(net))
    points = [(v["x"], v["y"]) for v in state["vehicles"]] + [(0.0, 0.0), (120.0, -80.0)]
    assert len(points) > 5

    def metres(a, b):
        return math.hypot((a[0] - b[0]) * 111320 * math.cos(math.radians(a[1])), (a[1] - b[1]) * 110540)

    for x, y in points:
        ours = to_wgs.transform(x, y)
        sumo = sumo_net.convertXY2LonLat(x + frame["net_offset"][0], y + frame["net_offset"][1])
        assert metres(ours, usd_to_wgs.transform(x, y)) < 0.1
        assert metres(ours, sumo) < 0.1
    assert metres(to_wgs.transform(0.0, 0.0), usd_origin) < 0.1
    assert metres((frame["origin_lon"], frame["origin_lat"]), usd_origin) < 0.1


def test_wgs84_frame_round_trip(net, tmp_path):
    server = Server(net, tmp_path)
    georef = load_scenario(SITE).georef
    with Client(port=server.port, token=server.token, frame="wgs84", layout="columns") as client:
        lon, lat = georef.local_to_wgs84(-120.0, -4.8)
        for _ in range(30):
            state = client.step({"id": "ego", "x": float(lon), "y": float(lat), "yaw": 0.0})
        columns = state["vehicles"]
        assert isinstance(columns, dict) and len(columns["id"]) == len(columns["yaw"]) > 1
        v = vehicles_by_id(state)["ego"]
        other = next(i for i, ego in zip(columns["id"], columns["ego"]) if not ego)
        with pytest.raises(ServerError) as err:  # SUMO refuses: nothing advances
            client.step([{"id": other, "x": float(lon), "y": float(lat), "yaw": 0.0}])
        assert err.value.code == P.E_SIMULATION
        again = client.step({"id": "ego", "x": float(lon), "y": float(lat), "yaw": 0.0})
        assert again["seq"] == 31 and again["time"] == pytest.approx(state["time"] + 0.1)
        assert "ego" not in vehicles_by_id(client.step([])), "an ego left out is removed"
    e, n = georef.wgs84_to_local(v["x"], v["y"])
    assert math.hypot(float(e) + 120.0, float(n) + 4.8) < 0.01
    assert server.wait() == 0


def test_packed_columns_carry_the_values_of_the_records_layout(net, tmp_path):
    """Three runs of the same drive: records, plain columns, packed columns — same values; only
    a client that asked for ``packed`` sees the revision-1 keys in its welcome."""
    runs = {}
    for layout, encoding in (("records", "plain"), ("columns", "plain"), ("columns", "packed")):
        server = Server(net, tmp_path / f"{layout}_{encoding}")
        with Client(port=server.port, token=server.token, layout=layout, encoding=encoding) as client:
            welcome = client.welcome
            runs[layout, encoding] = [P.vehicle_records(s["vehicles"]) for _, s in drive(client, 80)]
        assert server.wait() == 0
        packed = encoding == "packed"
        assert ("encoding" in welcome) is packed and ("packed_dtypes" in welcome) is packed
        if packed:
            assert welcome["protocol_revision"] == P.PROTOCOL_REVISION
    records = runs["records", "plain"]
    assert sum(len(step) for step in records) > 80, "background traffic is running"
    for key in (("columns", "plain"), ("columns", "packed")):
        other = runs[key]
        for a, b in zip(records, other):
            assert [v["id"] for v in a] == [v["id"] for v in b]
            for va, vb in zip(a, b):
                assert {k: (bool(x) if k == "ego" else x) for k, x in vb.items()} == va, key


def raw_connect(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    return sock


def expect_error(sock, code):
    reply = P.recv_message(sock, timeout=10)
    assert reply["type"] == "error" and reply["code"] == code, reply
    return reply


def test_malformed_and_out_of_order_input_never_desynchronise(net, tmp_path):
    server = Server(net, tmp_path, "--max-message-bytes", "4096")
    sock = raw_connect(server.port)
    ego = {"id": "ego", "x": -100.0, "y": -4.8, "yaw": 0.0}
    P.send_message(sock, {"type": "step", "seq": 1, "egos": [ego]})
    expect_error(sock, P.E_NOT_READY)
    P.send_message(sock, {"type": "hello", "protocol": 7})
    expect_error(sock, P.E_VERSION)
    P.send_message(sock, {"type": "hello", "protocol": 1, "client": "raw", "token": TOKEN})
    assert P.recv_message(sock, timeout=10)["type"] == "welcome"
    sock.sendall(b"\x00\x00\x00\x03\xc1\xc1\xc1")  # not MessagePack
    expect_error(sock, P.E_MALFORMED)
    sock.sendall(P.encode({"type": "step", "pad": "x" * 10000}))  # over the bound
    expect_error(sock, P.E_TOO_LARGE)
    P.send_message(sock, {"type": "step", "seq": 2, "egos": [ego]})
    assert expect_error(sock, P.E_OUT_OF_ORDER)["seq"] == 2
    P.send_message(sock, {"type": "step", "seq": 1, "egos": [ego | {"x": float("nan")}]})
    expect_error(sock, P.E_INVALID)
    P.send_message(sock, {"type": "teleport"})
    expect_error(sock, P.E_UNKNOWN_TYPE)
    P.send_message(sock, {"type": "hello", "protocol": 1, "token": TOKEN})
    expect_error(sock, P.E_NOT_READY)
    # after all that the server is still at step 1, time 0
    P.send_message(sock, {"type": "step", "seq": 1, "egos": [ego]})
    state = P.recv_message(sock, timeout=10)
    assert state["type"] == "state" and state["seq"] == 1 and state["time"] == pytest.approx(0.1)
    P.send_message(sock, {"type": "step", "seq": 2, "egos": [ego | {"x": -99.0}]})
    assert P.recv_message(sock, timeout=10)["seq"] == 2
    sock.close()  # abrupt disconnect: the run still ends cleanly with outputs
    assert server.wait() == 0
    report = server.report()
    assert report["end_reason"] == "client_disconnected" and report["steps"] == 2
    assert sum(report["errors"].values()) == 8
    assert len(pd.read_parquet(server.out / "ego_tracks.parquet")) == 2


def test_step_timeout_and_fatal_framing(net, tmp_path):
    server = Server(net, tmp_path / "timeout", "--step-timeout", "1")
    with pytest.raises(ServerError) as err, Client(port=server.port, token=server.token, timeout=10) as client:
        client.step([])
        client.receive()  # silence: the server gives up after 1 s and says so
    assert err.value.code == "timeout"
    assert server.wait() == 0 and server.report()["end_reason"] == "step_timeout"

    server = Server(net, tmp_path / "fatal")
    sock = raw_connect(server.port)
    P.send_message(sock, {"type": "hello", "protocol": 1, "token": TOKEN})
    assert P.recv_message(sock, timeout=10)["type"] == "welcome"
    sock.sendall((2**31).to_bytes(4, "big"))  # the client itself breaks the framing
    expect_error(sock, P.E_TOO_LARGE)
    assert server.wait() == 0 and server.report()["end_reason"] == "protocol_error"
    with pytest.raises(OSError):  # one client per run: the port is closed
        raw_connect(server.port).recv(1)


def test_background_traffic_reacts_to_the_ego(tmp_path):
    """A stopped ego on a one-lane approach: SUMO's vehicles queue behind it, none drive through."""
    net = build_cross_net(tmp_path / "net1", load_scenario(SITE).georef, lanes=1)
    server = Server(net, tmp_path / "out")
    ego = {"id": "ego", "x": -60.0, "y": -1.6, "yaw": 0.0}
    with Client(port=server.port, token=server.token) as client:
        for _ in range(600):
            state = client.step(ego)
    assert server.wait() == 0
    same_lane = [v for v in state["vehicles"] if not v["ego"] and abs(v["y"] + 1.6) < 0.5
                 and abs(math.remainder(v["yaw"], math.tau)) < 0.1]
    queued = [v for v in same_lane if -60.0 - 30.0 < v["x"] < -60.0 and v["speed"] < 0.2]
    assert queued, "a vehicle waits behind the ego"
    leader = max(queued, key=lambda v: v["x"])
    gap = (-60.0 - 4.6 / 2) - (leader["x"] + leader["length"] / 2)
    assert 0.5 < gap < 5.0, gap  # stopped at about minGap (2.5 m) behind the ego's rear
    assert not [v for v in same_lane if -55.0 < v["x"] < -12.0], "nobody passed through the ego"


def _random_value(rng, depth=0):
    kinds = ["int", "float", "str", "bytes", "none", "bool"] + (["list", "map"] if depth < 2 else [])
    kind = rng.choice(kinds)
    if kind == "int":
        return rng.choice([0, 1, -1, 2**40, -(2**63), rng.randint(-1000, 1000)])
    if kind == "float":
        return rng.choice([0.0, -1e308, 1e308, float("nan"), float("inf"), rng.uniform(-1e3, 1e3)])
    if kind == "str":
        return "".join(rng.choice("ab\x00é☃ ") for _ in range(rng.randint(0, 8)))
    if kind == "bytes":
        return rng.randbytes(rng.randint(0, 8))
    if kind in ("none", "bool"):
        return None if kind == "none" else rng.random() < 0.5
    if kind == "list":
        return [_random_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    return {rng.choice(["x", "y", "yaw", "id", "seq", "egos", "type"]): _random_value(rng, depth + 1)
            for _ in range(rng.randint(0, 4))}


def test_fuzzed_messages_never_crash_or_desynchronise(net, tmp_path):
    import random

    rng = random.Random(1234)
    server = Server(net, tmp_path, "--max-message-bytes", "2048")
    with Client(port=server.port, token=server.token, name="fuzz") as client:
        sock = client.sock
        good = {"id": "ego", "x": -100.0, "y": -4.8, "yaw": 0.0}
        advanced = 0
        for _ in range(300):
            pick = rng.random()
            if pick < 0.3:
                payload = rng.randbytes(rng.randint(0, 40))
            elif pick < 0.6:
                payload = msgpack.packb(_random_value(rng), use_bin_type=True)
            else:  # a step with one field replaced by garbage
                ego = dict(good)
                ego[rng.choice(list(ego))] = _random_value(rng)
                msg = {"type": "step", "seq": client.seq + 1 + rng.choice([0, 0, 1, -1]),
                       "egos": rng.choice([[ego], ego, [ego, ego], None])}
                payload = msgpack.packb(msg, use_bin_type=True)
            sock.sendall(len(payload).to_bytes(4, "big") + payload)
            reply = P.recv_message(sock, timeout=10)
            if reply["type"] == "state":  # the garbage happened to be a valid step
                client.seq += 1
                advanced += 1
            else:
                codes = {P.E_MALFORMED, P.E_TOO_LARGE, P.E_INVALID, P.E_UNKNOWN_TYPE,
                         P.E_NOT_READY, P.E_OUT_OF_ORDER}
                assert reply["type"] == "error" and reply["code"] in codes, reply
        client.step([])  # drop the ego wherever the fuzz left it: a jump back would be refused
        state = client.step(good)  # still in lockstep
        assert state["seq"] == client.seq
    assert server.wait() == 0
    report = server.report()
    assert report["end_reason"] == "client_bye" and report["steps"] == advanced + 2
    assert sum(report["errors"].values()) == 300 - advanced
