"""CARLA integration, by construction (CARLA cannot run here): the exported .xodr, the SUMO net
that CARLA's own SUMO bridge would load, and the co-simulation frame share one set of offsets.

CARLA's bridge (Co-Simulation/Sumo, ``BridgeHelper``) maps a SUMO pose to CARLA by: front bumper
→ box centre, minus the net's ``netOffset`` (``sumolib ... getLocationOffset()``), then y → −y
(left-handed) and yaw = SUMO angle − 90°. The map CARLA loads is our exported OpenDRIVE.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest
import sumolib

from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.network.netxml import read_location
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.cosim_testnet import build_cross_net


def carla_bridge_pose(front_x, front_y, angle_deg, length, offset):
    """CARLA's documented SUMO → CARLA transform (re-derived here, not imported)."""
    yaw = math.radians(90.0 - angle_deg)
    cx = front_x - math.cos(yaw) * length / 2.0 - offset[0]
    cy = front_y - math.sin(yaw) * length / 2.0 - offset[1]
    return cx, -cy, angle_deg - 90.0


def test_xodr_roads_sit_in_the_cosim_frame(tmp_path):
    from citysim_twin.export.formats import write_opendrive

    georef = load_scenario("intersection_a").georef
    net_file = build_cross_net(tmp_path, georef)
    offset = read_location(net_file).net_offset
    assert offset != (0.0, 0.0), "the test must exercise a non-zero netOffset"
    xodr = write_opendrive(net_file, tmp_path / "cross.xodr", offset)
    root = ET.parse(xodr).getroot()
    header = root.find("header")
    assert header.find("geoReference").text.strip() == read_location(net_file).proj
    assert header.find("geoReference").text.strip() == georef.proj4
    frame = CosimFrame(georef.with_net_offset(offset))
    net = sumolib.net.readNet(str(net_file))
    starts = []
    for edge in net.getEdges():
        (x, y), (x2, y2) = edge.getShape()[0], edge.getShape()[1]
        lx, ly = frame.sumo_to_frame(x, y)
        width = sum(lane.getWidth() for lane in edge.getLanes())
        starts.append((float(lx), float(ly), math.atan2(y2 - y, x2 - x), width))
    roads = [r for r in root.iter("road") if r.get("junction") == "-1"]
    assert len(roads) == len(starts)
    for road in roads:  # reference line = the edge's start, moved sideways within the road
        g = road.find("planView/geometry")
        gx, gy, hdg = float(g.get("x")), float(g.get("y")), float(g.get("hdg"))
        same_dir = [s for s in starts if abs(math.remainder(s[2] - hdg, math.tau)) < 0.01]
        ex, ey, _, width = min(same_dir, key=lambda s: math.hypot(s[0] - gx, s[1] - gy))
        along = (gx - ex) * math.cos(hdg) + (gy - ey) * math.sin(hdg)
        across = -(gx - ex) * math.sin(hdg) + (gy - ey) * math.cos(hdg)
        assert abs(along) < 0.01 and abs(across) <= width + 0.01, road.get("id")
    # header bounds = the net's boundary in the local frame
    x0, _y0, _x1, y1 = map(float, read_location(net_file).attrib["convBoundary"].split(","))
    assert float(header.get("west")) == pytest.approx(x0 - offset[0], abs=0.01)
    assert float(header.get("north")) == pytest.approx(y1 - offset[1], abs=0.01)


@pytest.mark.parametrize("angle", [0.0, 37.5, 90.0, 211.0, 359.0])
def test_cosim_pose_equals_carla_bridge_pose(angle):
    """The pose the bridge returns (local frame) is CARLA's pose with y and yaw mirrored."""
    frame = CosimFrame(load_scenario("intersection_a").georef.with_net_offset((200.0, 187.5)))
    fx, fy, length = 231.4, 150.2, 4.6
    yaw = float(frame.angle_to_yaw(angle))
    cx, cy = frame.front_to_centre(fx, fy, yaw, length)
    lx, ly = frame.sumo_to_frame(cx, cy)
    carla_x, carla_y, carla_yaw = carla_bridge_pose(fx, fy, angle, length, frame.net_offset)
    assert float(lx) == pytest.approx(carla_x, abs=1e-9)
    assert float(ly) == pytest.approx(-carla_y, abs=1e-9)
    assert math.cos(math.radians(-math.degrees(yaw) - carla_yaw)) == pytest.approx(1.0)
