"""Co-simulation protocol: framing, bounds and validation (no SUMO; a socketpair)."""

from __future__ import annotations

import math
import socket
import stat
from pathlib import Path

import msgpack
import pytest

from citysim_twin.cosim import access
from citysim_twin.cosim import protocol as P
from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.scenario import load_scenario


@pytest.fixture
def pair():
    a, b = socket.socketpair()
    yield a, b
    a.close()
    b.close()


def test_roundtrip_and_header(pair):
    a, b = pair
    msg = {"type": "step", "seq": 3, "egos": [{"id": "ego", "x": 1.5, "y": -2.0, "yaw": 0.1}]}
    data = P.encode(msg)
    assert int.from_bytes(data[:4], "big") == len(data) - 4
    P.send_message(a, msg)
    assert P.recv_message(b, timeout=1) == msg


def test_oversized_message_is_skipped_and_stream_stays_in_sync(pair):
    a, b = pair
    big = P.encode({"type": "step", "pad": "x" * 5000})
    a.sendall(big + P.encode({"type": "bye"}))
    with pytest.raises(P.ProtocolError) as err:
        P.recv_message(b, max_bytes=1024, timeout=1)
    assert err.value.code == P.E_TOO_LARGE and not err.value.fatal
    assert P.recv_message(b, max_bytes=1024, timeout=1) == {"type": "bye"}


def test_absurd_length_is_fatal(pair):
    a, b = pair
    a.sendall((2**31).to_bytes(4, "big"))
    with pytest.raises(P.ProtocolError) as err:
        P.recv_message(b, timeout=1)
    assert err.value.fatal


@pytest.mark.parametrize(
    "payload",
    [b"\xc1\xc1\xc1", msgpack.packb([1, 2, 3]), msgpack.packb({"no_type": 1}), b""],
)
def test_malformed_payloads(pair, payload):
    a, b = pair
    a.sendall(len(payload).to_bytes(4, "big") + payload)
    with pytest.raises(P.ProtocolError) as err:
        P.recv_message(b, timeout=1)
    assert err.value.code == P.E_MALFORMED


def test_timeout_and_close(pair):
    a, b = pair
    a.sendall(b"\x00\x00")  # half a header
    with pytest.raises(P.MessageTimeout):
        P.recv_message(b, timeout=0.2)
    a.close()
    with pytest.raises(P.ConnectionClosed):
        P.recv_message(b, timeout=1)


def test_step_validation():
    good = {"type": "step", "seq": 1, "egos": [{"id": "e", "x": 1, "y": 2, "yaw": 0.5}]}
    (pose,) = P.parse_step(good, 1, "local")
    assert (pose.x, pose.y, pose.yaw, pose.speed) == (1.0, 2.0, 0.5, None)
    with pytest.raises(P.ProtocolError) as err:
        P.parse_step(good, 2, "local")
    assert err.value.code == P.E_OUT_OF_ORDER
    bad_egos = [
        {"id": "e", "x": math.nan, "y": 0, "yaw": 0},
        {"id": "e", "x": 0, "y": 0},
        {"id": "", "x": 0, "y": 0, "yaw": 0},
        {"id": "e", "x": "1", "y": 0, "yaw": 0},
        {"id": "e", "x": True, "y": 0, "yaw": 0},
        {"id": "e", "x": 1e9, "y": 0, "yaw": 0},
        {"id": "e", "x": 0, "y": 0, "yaw": 0, "signals": -1},
        {"id": "e", "x": 0, "y": 0, "yaw": 0, "vclass": "tank"},
    ]
    for ego in bad_egos:
        with pytest.raises(P.ProtocolError) as err:
            P.parse_step({"seq": 1, "egos": [ego]}, 1, "local")
        assert err.value.code == P.E_INVALID, ego
    with pytest.raises(P.ProtocolError):
        P.parse_step({"seq": 1, "egos": [good["egos"][0]] * 2}, 1, "local")
    with pytest.raises(P.ProtocolError) as err:
        P.parse_step({"seq": 1, "egos": [{"id": "e", "x": 500, "y": 0, "yaw": 0}]}, 1, "wgs84")
    assert err.value.code == P.E_INVALID


def test_hello_validation():
    assert P.parse_hello({"protocol": 1, "frame": "wgs84"})["frame"] == "wgs84"
    with pytest.raises(P.ProtocolError) as err:
        P.parse_hello({"protocol": 99})
    assert err.value.code == P.E_VERSION
    with pytest.raises(P.ProtocolError):
        P.parse_hello({"protocol": 1, "frame": "utm"})


def test_frame_centre_front_and_angles_roundtrip():
    frame = CosimFrame(load_scenario("intersection_a").georef.with_net_offset((250.0, -30.0)))
    for yaw in (0.0, 0.7, -2.5, math.pi):
        angle = frame.yaw_to_angle(yaw)
        assert 0 <= angle < 360
        assert math.isclose(math.cos(float(frame.angle_to_yaw(angle)) - yaw), 1.0, abs_tol=1e-12)
        fx, fy = frame.centre_to_front(10.0, 20.0, yaw, 4.0)
        assert math.isclose(math.hypot(fx - 10, fy - 20), 2.0)
        cx, cy = frame.front_to_centre(fx, fy, yaw, 4.0)
        assert math.isclose(cx, 10.0) and math.isclose(cy, 20.0)
    sx, sy = frame.frame_to_sumo(1.0, 2.0)
    assert (float(sx), float(sy)) == (251.0, -28.0)
    lon, lat = frame.sumo_to_frame(250.0, -30.0, "wgs84")
    assert math.isclose(float(lon), -81.20777, abs_tol=1e-9)
    assert math.isclose(float(lat), 28.59778, abs_tol=1e-9)


@pytest.mark.parametrize(
    "argv",
    [
        ["--port", "70000"],
        ["--host", "no such host name!"],
        ["--step-timeout", "0"],
        ["--step-length", "0"],
        ["--max-message-bytes", "10"],
        ["--mode", "flows", "--net", "missing.net.xml"],
        ["--vtypes", "missing.add.xml"],
        ["--token", "short"],
        ["--token", " spaces around the token "],
    ],
)
def test_cli_bad_input_exits_2_without_traceback(argv, capsys, tmp_path):
    from citysim_twin.cli import main

    assert main(["cosim", "intersection_a", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir()), "nothing written"
    assert not Path("missing.net.xml").exists(), "no network built under a missing file's name"


def test_hello_encoding_negotiation():
    assert P.parse_hello({"protocol": 1})["encoding"] == "plain"
    hello = P.parse_hello({"protocol": 1, "layout": "columns", "encoding": "packed"})
    assert (hello["layout"], hello["encoding"]) == ("columns", "packed")
    for bad in ({"encoding": "packed"}, {"layout": "columns", "encoding": "zip"}):
        with pytest.raises(P.ProtocolError) as err:  # packed needs columns; unknown encodings
            P.parse_hello({"protocol": 1, **bad})
        assert err.value.code == P.E_INVALID


def test_packed_columns_travel_as_one_bin_each_and_decode_to_the_same_values():
    columns = {"id": ["a", "b"], "type": ["t", "t"], "vclass": ["passenger", "bus"],
               "length": [4.6, 12.0], "width": [1.9, 2.5], "height": [1.5, 3.4],
               "x": [0.1, -1e3 / 3], "y": [2.0, 3.0], "z": [0.0, 0.0], "yaw": [math.pi, -0.5],
               "speed": [0.0, 13.9], "signals": [8, 0], "ego": [True, False]}
    message = {"type": "state", "seq": 1, "vehicles": P.pack_columns(columns)}
    payload = P.encode(message)[4:]
    raw = msgpack.unpackb(payload)
    assert isinstance(raw["vehicles"]["x"], bytes) and len(raw["vehicles"]["x"]) == 16
    assert raw["vehicles"]["id"] == ["a", "b"], "string columns stay MessagePack arrays"
    decoded = P.unpack_columns(P.decode(payload)["vehicles"])
    for key, values in columns.items():
        assert list(decoded[key]) == values, key
    assert decoded["ego"].dtype == bool
    assert P.vehicle_records(decoded, egos_only=True)[0]["id"] == "a"
    assert P.vehicle_count(decoded) == 2


def test_plain_messages_keep_their_bytes():
    """The numpy hook of ``encode`` only sees what msgpack cannot pack: plain messages (records,
    plain columns) encode exactly as plain msgpack does."""
    message = {"type": "state", "seq": 7, "time": 0.7,
               "vehicles": [{"id": "v", "x": 1.25, "signals": 3, "ego": False}]}
    assert P.encode(message)[4:] == msgpack.packb(message, use_bin_type=True)


def test_access_token_and_bind_address(tmp_path, monkeypatch):
    monkeypatch.delenv(access.TOKEN_ENV, raising=False)
    token, origin = access.resolve_token(None)
    assert origin == "generated" and len(token) >= 32 and token != access.resolve_token(None)[0]
    assert access.resolve_token("a-chosen-secret") == ("a-chosen-secret", "--token")
    monkeypatch.setenv(access.TOKEN_ENV, "from-the-environment")
    assert access.resolve_token(None) == ("from-the-environment", "environment")
    path = tmp_path / "cosim" / access.TOKEN_FILE
    path.parent.mkdir()
    path.write_text("old\n")
    path.chmod(0o644)
    assert access.write_token_file(path.parent, token) == path
    assert path.read_text() == token + "\n" and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert access.token_matches(token, token)
    for offered in (None, 123, token + "x", token[:-1], "", b"bytes", "x" * 10_000):
        assert not access.token_matches(offered, token)
    assert access.bind_address("::1", 5)[0] == socket.AF_INET6
    assert access.bind_address("127.0.0.1", 5) == (socket.AF_INET, ("127.0.0.1", 5))
    assert access.is_loopback("::1") and access.is_loopback("localhost")
    assert not access.is_loopback("0.0.0.0")
