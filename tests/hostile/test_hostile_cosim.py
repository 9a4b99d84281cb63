"""Hostile and unlucky use of ``citysim-twin cosim`` (issue 14, items 6, 8 and 9).

The server runs as the real CLI in a child process under the corpus's memory limit
(:func:`conftest.run_cli`, in a thread) on a small synthetic cross network with ``flows``
background; the test is its client. Cases:

* access: a stray connection (closing at once, garbage, a 2³¹ length prefix, a hello without or
  with a wrong token) gets an error reply (``unauthorized`` for the token) and is closed without
  ending the run; the real client, with the token from ``<out>/<site>/cosim/token`` (mode 0600),
  runs as usual; a second client while one is connected is refused with ``busy``;
  ``--token`` / ``CITYSIM_TWIN_COSIM_TOKEN`` set the token;
* ``--host ::1`` serves over IPv6;
* an ego moved 9,900 km in one step, or jumping faster than 100 m/s, and a new ego far outside
  the network are refused with ``invalid`` and change nothing.
"""

from __future__ import annotations

import math
import socket
import stat
import threading
import time
from pathlib import Path

import pytest
from conftest import MEMORY_LIMIT_BYTES, CliRun

from citysim_twin.cosim import Client, ServerError
from citysim_twin.cosim import protocol as P
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.cosim_testnet import build_cross_net

SITE = "intersection_a"
PEAK_MB = MEMORY_LIMIT_BYTES / 2**20
EGO = {"id": "ego", "x": -100.0, "y": -4.8, "yaw": 0.0}


@pytest.fixture(scope="module")
def net(tmp_path_factory) -> Path:
    return build_cross_net(tmp_path_factory.mktemp("cosim_net"), load_scenario(SITE).georef)


def free_port(family: int = socket.AF_INET, host: str = "127.0.0.1") -> int:
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class CosimServer:
    """``citysim-twin cosim`` (flows on the cross net) run by the ``cli`` fixture in a thread."""

    def __init__(self, cli, tmp_path: Path, net: Path, *extra: str, host: str = "127.0.0.1",
                 env: dict[str, str] | None = None):
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.host, self.port = host, free_port(family, host)
        self.token_file = tmp_path / "out" / SITE / "cosim" / "token"
        self.run: CliRun | None = None
        args = ["cosim", SITE, "--mode", "flows", "--net", str(net), "--flow-rate", "600",
                "--host", host, "--port", str(self.port), "--out", "out",
                "--accept-timeout", "60", "--step-timeout", "20", *extra]
        self.thread = threading.Thread(
            target=lambda: setattr(self, "run", cli(*args, env=env or {}, timeout=180)))
        self.thread.start()

    def token(self) -> str:
        """The token the server wrote (waits for the file)."""
        deadline = time.monotonic() + 60
        while not self.token_file.is_file() or not self.token_file.read_text().strip():
            assert time.monotonic() < deadline and self.thread.is_alive(), self.finish()
            time.sleep(0.05)
        return self.token_file.read_text().strip()

    def connect(self) -> socket.socket:
        """A raw TCP connection, once the server listens (no connection is made before)."""
        deadline = time.monotonic() + 60
        while True:
            try:
                return socket.create_connection((self.host, self.port), timeout=10)
            except ConnectionRefusedError:
                assert time.monotonic() < deadline and self.thread.is_alive(), self.finish()
                time.sleep(0.05)

    def client(self, **kw) -> Client:
        deadline = time.monotonic() + 60
        kw.setdefault("token", self.token())
        while True:
            try:
                return Client(self.host, self.port, timeout=10, **kw)
            except ConnectionRefusedError:
                assert time.monotonic() < deadline and self.thread.is_alive(), self.finish()
                time.sleep(0.05)

    def finish(self) -> CliRun:
        self.thread.join(180)
        assert self.run is not None
        return self.run


def expect_error(sock: socket.socket, code: str) -> dict:
    reply = P.recv_message(sock, timeout=10)
    assert reply["type"] == "error" and reply["code"] == code, reply
    return reply


def assert_closed(sock: socket.socket) -> None:
    with pytest.raises(P.ConnectionClosed):
        P.recv_message(sock, timeout=10)
    sock.close()


def assert_served(run: CliRun, steps: int) -> None:
    assert run.code == 0, run.output[-3000:]
    assert "Traceback" not in run.output
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, run.peak_mb
    assert "client_bye" in run.output, run.output[-3000:]


def test_stray_connections_do_not_end_the_run(cli, tmp_path, net):
    server = CosimServer(cli, tmp_path, net)
    token = server.token()
    assert stat.S_IMODE(server.token_file.stat().st_mode) == 0o600
    server.connect().close()  # connects and leaves at once
    sock = server.connect()
    sock.sendall((2**31).to_bytes(4, "big"))  # framing broken beyond repair
    expect_error(sock, P.E_TOO_LARGE)
    assert_closed(sock)
    for hello in ({"type": "hello", "protocol": 1},
                  {"type": "hello", "protocol": 1, "token": token[:-1] + "?"},
                  {"type": "hello", "protocol": 1, "token": 12345}):
        sock = server.connect()
        P.send_message(sock, hello)
        expect_error(sock, "unauthorized")
        assert_closed(sock)
    with server.client() as client:
        for k in range(5):
            state = client.step(EGO | {"x": -100.0 + k})
        assert state["seq"] == 5
    run = server.finish()
    assert_served(run, 5)
    assert token not in run.stdout  # printed once, on stderr (and in the file)


def test_second_client_is_refused_busy(cli, tmp_path, net):
    server = CosimServer(cli, tmp_path, net)
    with server.client() as first:
        first.step(EGO)
        with pytest.raises(ServerError) as err:
            server.client()
        assert err.value.code == "busy"
        sock = server.connect()
        expect_error(sock, "busy")
        assert_closed(sock)
        assert first.step(EGO | {"x": -99.0})["seq"] == 2  # the run goes on
    assert_served(server.finish(), 2)


@pytest.mark.parametrize("how", ["--token", "env"])
def test_token_set_by_the_user(cli, tmp_path, net, how):
    secret = "my-shared-secret-0123456789"
    extra = ("--token", secret) if how == "--token" else ()
    env = {"CITYSIM_TWIN_COSIM_TOKEN": secret} if how == "env" else {}
    server = CosimServer(cli, tmp_path, net, *extra, env=env)
    assert server.token() == secret
    with server.client(token=secret) as client:
        client.step(EGO)
    run = server.finish()
    assert_served(run, 1)
    assert secret not in run.output  # a token the user chose is not echoed


def test_ipv6_loopback(cli, tmp_path, net):
    if not socket.has_ipv6:
        pytest.skip("no IPv6")
    server = CosimServer(cli, tmp_path, net, host="::1")
    with server.client() as client:
        assert client.step(EGO)["seq"] == 1
    assert_served(server.finish(), 1)


def test_implausible_ego_poses_are_refused(cli, tmp_path, net):
    server = CosimServer(cli, tmp_path, net)
    with server.client() as client:
        first = client.step(EGO)
        for bad in (EGO | {"x": 9.9e6},  # 9,900 km away
                    EGO | {"x": -100.0 + 200.0},  # 200 m in 0.1 s (> 100 m/s × step + 50 m)
                    [EGO, EGO | {"id": "far", "x": 5e6, "y": 3e6}]):  # a new ego off the map
            with pytest.raises(ServerError) as err:
                client.step(bad)
            assert err.value.code == "invalid", err.value
            assert err.value.seq == 2
        second = client.step(EGO | {"x": -100.0 + 30.0})  # 30 m: within the bound
        assert second["seq"] == 2 and second["time"] == pytest.approx(first["time"] + 0.1)
        ego = next(v for v in second["vehicles"] if v["id"] == "ego")
        assert math.isclose(ego["x"], -70.0, abs_tol=0.05)
        assert [v["id"] for v in second["vehicles"] if v["ego"]] == ["ego"]
    assert_served(server.finish(), 2)
