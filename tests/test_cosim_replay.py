"""Co-simulation on the real intersection_a build with replayed background traffic (bundled
SYNTHETIC 60 s sample): the example controller's ego drives among replayed vehicles."""

from __future__ import annotations

import math
import runpy
import sys
from pathlib import Path

import pytest
from test_cosim_server import SITE, Server

from citysim_twin.cosim import Client, vehicles_by_id
from citysim_twin.scenario import load_scenario

SAMPLE = Path(__file__).resolve().parents[1] / "scenarios" / "samples" / SITE


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["exact", "model", "hybrid"])
def test_ego_among_replayed_traffic(tmp_path, mode):
    server = Server(None, tmp_path, "--mode", mode, "--data", str(SAMPLE), "--max-steps", "120")
    with Client(port=server.port, token=server.token) as client:
        assert client.welcome["background"] == mode
        assert client.welcome["background_synthetic"] is True  # the bundled sample is synthetic
        frame = client.welcome["frame"]
        assert frame["proj4"] == load_scenario(SITE).georef.proj4
        link = client.welcome["traffic_lights"][0]["links"][0]
        (x0, y0), (x1, y1) = link["from_shape"][0], link["from_shape"][-1]
        yaw = math.atan2(y1 - y0, x1 - x0)
        others = set()
        for k in range(120):
            x, y = x0 + k * 0.8 * math.cos(yaw), y0 + k * 0.8 * math.sin(yaw)
            state = client.step({"id": "ego", "x": x, "y": y, "yaw": yaw})
            v = vehicles_by_id(state)["ego"]
            assert math.hypot(v["x"] - x, v["y"] - y) < 0.01
            others |= {o["id"] for o in state["vehicles"] if not o["ego"]}
    assert server.wait() == 0
    assert len(others) >= 10, "replayed vehicles are in the returned states"
    report = server.report()
    assert report["background"] == mode and report["steps"] == 120 and not report["errors"]


@pytest.mark.slow
def test_example_client_runs(tmp_path, monkeypatch):
    server = Server(None, tmp_path, "--mode", "exact", "--data", str(SAMPLE), "--max-steps", "300")
    monkeypatch.setattr(sys, "argv", ["cosim_ego_client.py", str(server.port)])
    monkeypatch.setenv("CITYSIM_TWIN_COSIM_TOKEN", server.token)  # the example reads it
    runpy.run_path(str(SAMPLE.parents[2] / "examples" / "cosim_ego_client.py"), run_name="__main__")
    assert server.wait() == 0
    assert server.report()["ego_samples"] > 100
