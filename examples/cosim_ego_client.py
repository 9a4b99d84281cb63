"""Headless co-simulation client: drive one ego straight through the junction, stopping for red.

Start the server first (`citysim-twin cosim intersection_a --port 8815`), then run
`python examples/cosim_ego_client.py [PORT [TOKEN]]`: the token is the run's shared secret (the
server logs it and writes it to out/intersection_a/cosim/token; default: the environment
variable CITYSIM_TWIN_COSIM_TOKEN, else that file). Controller: follow a through movement's lanes at
12 m/s, brake for a red/yellow light at the stop line and keep a 2 s gap to the vehicle ahead.
"""

import math
import os
import sys
from pathlib import Path

import numpy as np

from citysim_twin.cosim import Client


def heading(a: list[float], b: list[float]) -> float:
    """Direction from point a to point b [rad, counter-clockwise from +x]."""
    return math.atan2(b[1] - a[1], b[0] - a[0])


def turn_angle(link: dict) -> float:
    """How far a signal link turns: its exit lane's heading minus its approach's [rad, 0..pi]."""
    exit_heading = heading(*link["to_shape"][:2])
    approach_heading = heading(*link["from_shape"][-2:])
    return abs(math.remainder(exit_heading - approach_heading, math.tau))


def run_token() -> str | None:
    """The token: the second argument, else $CITYSIM_TWIN_COSIM_TOKEN, else the default run's file."""
    if len(sys.argv) > 2:
        return sys.argv[2]
    token_file = Path("out/intersection_a/cosim/token")
    if os.environ.get("CITYSIM_TWIN_COSIM_TOKEN") or not token_file.is_file():
        return None  # the client reads the environment variable
    return token_file.read_text().strip()


port = int(sys.argv[1]) if len(sys.argv) > 1 else 8815
with Client(port=port, token=run_token(), name="example ego") as sim:
    tls = sim.welcome["traffic_lights"][0]
    link = min((lk for lk in tls["links"] if lk["from_lane"]), key=turn_angle)  # a through movement
    path = np.array(link["from_shape"] + link["to_shape"])  # approach, then the exit lane
    seg = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path, axis=0).T))]
    stop_s = seg[len(link["from_shape"]) - 1] - 3.0  # stop 3 m before the line (box centre)
    s, v, dt = 5.0, 8.0, sim.step_length
    while s < seg[-1] - 5.0 and not sim.ended:
        x, y = np.interp(s, seg, path[:, 0]), np.interp(s, seg, path[:, 1])
        yaw = math.atan2(np.interp(s + 1, seg, path[:, 1]) - y, np.interp(s + 1, seg, path[:, 0]) - x)
        state = sim.step({"id": "ego", "x": x, "y": y, "yaw": yaw, "signals": 8 if v < 1 else 0})
        light = next(t["state"] for t in state["traffic_lights"] if t["id"] == tls["id"])[link["index"]]
        ahead = [math.hypot(o["x"] - x, o["y"] - y) for o in state["vehicles"] if not o["ego"]
                 and abs(math.remainder(math.atan2(o["y"] - y, o["x"] - x) - yaw, math.tau)) < 0.15]
        gap = min(ahead, default=1e9) - 5.0
        if light in "ryu" and s < stop_s:
            gap = min(gap, stop_s - s)
        v = max(0.0, min(v + 2.0 * dt, 12.0, gap / 2.0))  # accelerate, or hold a 2 s gap
        s += v * dt
    print(f"ego done after {state['time']:.1f} s simulated, {len(state['vehicles'])} vehicles around")
