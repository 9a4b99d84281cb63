"""Co-simulation bridge against what a user would write instead: TraCI clients, same work.

Every side runs the same SUMO scenario — the built intersection_a network **with its signal
program** (``<site>.tls.add.xml``), the same SYNTHETIC fringe-to-fringe flows file, seed 42, step
0.1 s — and drives the same ego (``moveToXY`` keepRoute 2 along a through movement, inserted the
way the bridge inserts it). Each step the client process must end up holding every vehicle's
position, angle, speed and signals, its type, class and size, and every light's state:

* ``bridge_packed``: a ``citysim-twin cosim --mode flows`` server process (libsumo) and this
  process as its :class:`~citysim_twin.cosim.Client`, ``layout="columns", encoding="packed"``;
* ``bridge_records``: the same with the default ``records`` layout (a map per vehicle);
* ``traci_lean``: ``sumo`` + a lean TraCI client in this process — ``moveToXY`` of the ego,
  ``simulationStep``, subscriptions of 4 dynamic variables (3D position, angle, speed, signals)
  and of the lights' states, the static ones (type, class, length, width, height) read once per
  vehicle; it does not convert to box centres or to the export frame (the bridge does);
* ``traci_carla_style``: as CARLA's SUMO bridge does it — 9 variables subscribed per vehicle
  (type, class, length, width, height, 3D position, angle, speed, signals).

All four stay alive and step in lockstep: warm-up until ~``--vehicles`` background vehicles, then
the **state of every side is checked equal** (same vehicle ids, positions within 1 µm, same light
states) before anything is timed, and again after. Timing: blocks of ``--block`` steps, sides
alternated by :mod:`harness` (≥ 5 rounds); a block's figure is its median step time (round trip:
ego pose out → whole state in, decoded). Target: ``traci_lean / bridge_packed`` ≥ 1.3. Also
reported: the blocks' mean step time, and the CPU time per step of the client thread plus the
SUMO-side process (bridge server or ``sumo``) — the work, which a loaded machine inflates less
than the wall time. The bridge clients block in ``recv`` as TraCI does (``Client.spin_s`` = 0,
``--spin-s`` to change).
Prints JSON. Usage: ``python benchmarks/bench_cosim.py [--vehicles 150] [--repeats 7]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing as mp
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import traci  # the baselines are TraCI clients, as a user writes them
import traci.constants as tc
from harness import Bench, Seconds

from citysim_twin.cosim import Client
from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.cosim.protocol import parse_step, vehicle_count, vehicle_records
from citysim_twin.cosim.run import FLOWS_FILE, resolve_network
from citysim_twin.cosim.server import ego_commands
from citysim_twin.scenario import load_scenario
from citysim_twin.sumo import session
from citysim_twin.sumo.session import sumo_args, sumo_binary

SITE = "intersection_a"
TARGET = 1.3
EGO_TYPE = "cosim_ego"  # as the bridge names it (cosim.engine.EGO_TYPE)
DYNAMIC = [tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SIGNALS]
CARLA_STYLE = [tc.VAR_TYPE, tc.VAR_VEHICLECLASS, tc.VAR_LENGTH, tc.VAR_WIDTH, tc.VAR_HEIGHT,
               tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SIGNALS]


def ego_path(welcome: dict) -> np.ndarray:
    """A through movement's lanes (approach + exit) in the local frame, from the handshake."""
    def heading(a, b):
        return math.atan2(b[1] - a[1], b[0] - a[0])

    links = [lk for t in welcome["traffic_lights"] for lk in t["links"] if lk["from_lane"]]
    link = min(links, key=lambda lk: abs(math.remainder(
        heading(*lk["to_shape"][:2]) - heading(*lk["from_shape"][-2:]), math.tau)))
    return np.array(link["from_shape"] + link["to_shape"])


def ego_poses(path: np.ndarray, n: int, speed: float, dt: float) -> list[dict]:
    """``n`` poses (box centre, local frame) going back and forth along ``path`` at ``speed``."""
    seg = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path, axis=0).T))]
    out = []
    span = seg[-1] - 2.0
    for k in range(n):
        u = (k * speed * dt) % (2.0 * span)  # a triangle wave: no jump at the ends (the bridge
        forward = u < span                     # refuses implausible moves of an existing ego)
        s = 1.0 + (u if forward else 2.0 * span - u)
        ahead = s + 1.0 if forward else s - 1.0
        x, y = np.interp(s, seg, path[:, 0]), np.interp(s, seg, path[:, 1])
        x2, y2 = np.interp(ahead, seg, path[:, 0]), np.interp(ahead, seg, path[:, 1])
        out.append({"id": "ego", "x": float(x), "y": float(y), "yaw": math.atan2(y2 - y, x2 - x)})
    return out


class BridgeSide:
    """A ``citysim-twin cosim`` server process and this process as its client."""

    def __init__(self, out: Path, rate: float, layout: str, encoding: str = "plain",
                 spin_s: float | None = None):
        cmd = [sys.executable, "-m", "citysim_twin", "-q", "cosim", SITE, "--mode", "flows",
               "--port", "0", "--out", str(out), "--flow-rate", str(rate)]
        self.out = out / SITE / "cosim"
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        match = re.search(r":(\d+) ", line)
        if not match:
            self.proc.kill()
            raise RuntimeError(f"cosim server did not start: {line!r}")
        self.pid = self.proc.pid
        self.client = Client(port=int(match.group(1)), name=f"bench {layout}/{encoding}",
                             layout=layout, encoding=encoding,
                             token=(self.out / "token").read_text().strip())  # the run's secret
        if spin_s is not None:
            self.client.spin_s = spin_s
        self.state: dict = {}

    def step(self, pose: dict) -> None:
        self.state = self.client.step(pose)

    def snapshot(self, net_offset) -> dict:
        """id → (centre x, y [local m], light states) of the last state."""
        return {v["id"]: (float(v["x"]), float(v["y"]))
                for v in vehicle_records(self.state["vehicles"])}

    def lights(self) -> dict:
        return {t["id"]: t["state"] for t in self.state["traffic_lights"]}

    def close(self) -> dict:
        self.client.close()
        self.proc.wait(60)
        return json.loads((self.out / "cosim_timing.json").read_text())


class TraciSide:
    """``sumo`` + a TraCI client in this process; ``variables``: subscribed per vehicle,
    ``static``: read once per vehicle (the lean client) or not at all (CARLA style)."""

    def __init__(self, label: str, args: list[str], variables: list[int], static: bool):
        with contextlib.redirect_stdout(sys.stderr):  # traci prints its connection retries
            traci.start([sumo_binary(), *args], label=label, stdout=subprocess.DEVNULL)
        self.conn = traci.getConnection(label)
        self.pid = self.conn._process.pid  # the sumo process (its CPU time is counted)
        self.variables, self.read_static = variables, static
        self.static: dict[str, tuple] = {}
        self.results: dict = {}
        self.tls: dict = {}
        conn = self.conn
        conn.vehicletype.copy("DEFAULT_VEHTYPE", EGO_TYPE)
        conn.vehicletype.setColor(EGO_TYPE, (255, 40, 40, 255))
        conn.simulation.subscribe([tc.VAR_DEPARTED_VEHICLES_IDS, tc.VAR_ARRIVED_VEHICLES_IDS])
        for tls in conn.trafficlight.getIDList():
            conn.trafficlight.subscribe(tls, [tc.TL_RED_YELLOW_GREEN_STATE])
        self.ego_added = False

    def add_ego(self, command) -> None:
        """The ego inserted as the bridge inserts it (nearest edge, own size, no own will)."""
        conn = self.conn
        edge = conn.simulation.convertRoad(command.x, command.y, False, command.vclass)[0]
        conn.route.add(f"{EGO_TYPE}_route_{command.id}", [edge])
        conn.vehicle.add(command.id, f"{EGO_TYPE}_route_{command.id}", typeID=EGO_TYPE,
                         depart="now", departLane="best")
        conn.vehicle.setVehicleClass(command.id, command.vclass)
        conn.vehicle.setLength(command.id, command.length)
        conn.vehicle.setWidth(command.id, command.width)
        conn.vehicle.setSpeedMode(command.id, 0)
        conn.vehicle.setLaneChangeMode(command.id, 0)
        self.ego_added = True

    def step(self, command) -> None:
        conn = self.conn
        if not self.ego_added:
            self.add_ego(command)
        conn.vehicle.moveToXY(command.id, "", -1, command.x, command.y, command.angle, 2)
        conn.simulationStep()
        sim = conn.simulation.getSubscriptionResults()
        veh = conn.vehicle
        for vid in sim[tc.VAR_DEPARTED_VEHICLES_IDS]:
            veh.subscribe(vid, self.variables)
            if self.read_static:
                self.static[vid] = (veh.getTypeID(vid), veh.getVehicleClass(vid),
                                    veh.getLength(vid), veh.getWidth(vid), veh.getHeight(vid))
        for vid in sim[tc.VAR_ARRIVED_VEHICLES_IDS]:
            self.static.pop(vid, None)
        self.results = veh.getAllSubscriptionResults()
        self.tls = conn.trafficlight.getAllSubscriptionResults()

    def snapshot(self, net_offset) -> dict:
        """id → box centre (x, y) [local m] (front bumper moved back by length / 2)."""
        out = {}
        for vid, r in self.results.items():
            x, y, _z = r[tc.VAR_POSITION3D]
            a = math.radians(r[tc.VAR_ANGLE])
            length = self.static[vid][2] if self.read_static else r[tc.VAR_LENGTH]
            out[vid] = (x - 0.5 * length * math.sin(a) - net_offset[0],
                        y - 0.5 * length * math.cos(a) - net_offset[1])
        return out

    def lights(self) -> dict:
        return {tls: r[tc.TL_RED_YELLOW_GREEN_STATE] for tls, r in self.tls.items()}

    def close(self) -> None:
        self.conn.close()


def process_cpu_s(pid: int) -> float:
    """User + system CPU time [s] a process has used so far (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sumo_read_costs(mode: str, args: list[str], vehicles: int, steps: int = 300) -> dict:
    """Where a libsumo reader's time goes (run in a spawned process, one simulation each):
    median ``simulationStep`` time and median time to read the 4 dynamic variables of every
    vehicle [ms], ``mode``: ``getters`` (no subscription, per-vehicle getters after the step),
    ``subscriptions`` (one per vehicle, as the bridge) or ``context`` (one context subscription
    covering the whole net)."""
    sumo = session.start(args)
    tc = sumo.constants
    variables = [tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SIGNALS]
    veh = sumo.vehicle

    def subscribe_new() -> None:
        if mode == "subscriptions":
            for vid in sumo.simulation.getDepartedIDList():
                veh.subscribe(vid, variables)

    def read() -> object:
        if mode == "subscriptions":
            return veh.getAllSubscriptionResults()
        if mode == "context":
            return sumo.junction.getAllContextSubscriptionResults()
        return [(veh.getPosition3D(v), veh.getAngle(v), veh.getSpeed(v), veh.getSignals(v))
                for v in veh.getIDList()]

    for _ in range(20000):
        sumo.simulationStep()
        subscribe_new()
        if veh.getIDCount() >= vehicles:
            break
    if mode == "context":
        sumo.junction.subscribeContext(sumo.junction.getIDList()[0], tc.CMD_GET_VEHICLE_VARIABLE,
                                       1e6, variables)
    step_t, read_t, counts = [], [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        sumo.simulationStep()
        t1 = time.perf_counter()
        subscribe_new()
        t2 = time.perf_counter()
        read()
        step_t.append(t1 - t0)
        read_t.append(time.perf_counter() - t2)
        counts.append(veh.getIDCount())
    session.close(sumo)
    return {"step_ms": 1e3 * statistics.median(step_t), "read_ms": 1e3 * statistics.median(read_t),
            "vehicles_median": statistics.median(counts)}


def read_cost_breakdown(args: list[str], vehicles: int) -> dict:
    """:func:`sumo_read_costs` for each way of reading, alternating rounds of fresh processes."""
    ctx = mp.get_context("spawn")
    out: dict[str, list[dict]] = {m: [] for m in ("getters", "subscriptions", "context")}
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        for k in range(3):
            for mode in (list(out) if k % 2 == 0 else list(out)[::-1]):
                out[mode].append(pool.apply(sumo_read_costs, (mode, args, vehicles)))
    return {mode: {key: statistics.median(r[key] for r in runs) for key in runs[0]}
            for mode, runs in out.items()} | {
        "note": "median of 3 fresh runs each; 'getters': the step has no subscription to "
                "evaluate, the read is per-vehicle getters — what the bridge does with flows "
                "(with a replay background it uses 'subscriptions')"}


def check_equal(sides: dict, net_offset, when: str) -> dict:
    """Every side holds the same vehicles at the same positions and the same light states."""
    ref_name = next(iter(sides))
    ref = sides[ref_name].snapshot(net_offset)
    ref_lights = sides[ref_name].lights()
    worst = 0.0
    for name, side in sides.items():
        snap = side.snapshot(net_offset)
        if set(snap) != set(ref):
            raise AssertionError(f"{when}: {name} holds other vehicles than {ref_name}: "
                                 f"{sorted(set(snap) ^ set(ref))[:5]}")
        if side.lights() != ref_lights:
            raise AssertionError(f"{when}: {name}'s light states differ from {ref_name}'s")
        for vid, (x, y) in snap.items():
            worst = max(worst, math.hypot(x - ref[vid][0], y - ref[vid][1]))
    if worst > 1e-6:
        raise AssertionError(f"{when}: positions differ by up to {worst} m between sides")
    return {"vehicles": len(ref), "lights": len(ref_lights), "max_position_difference_m": worst}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=150, help="background vehicles to reach")
    ap.add_argument("--flow-rate", type=float, default=6500.0, help="synthetic demand [veh/h]")
    ap.add_argument("--max-warmup", type=int, default=4000, help="warm-up steps at most")
    ap.add_argument("--block", type=int, default=300, help="steps per timed block")
    ap.add_argument("--repeats", type=int, default=7, help="timed blocks per side (≥ 5)")
    ap.add_argument("--no-breakdown", action="store_true",
                    help="leave out where a libsumo reader's time goes (3 × 3 short SUMO runs)")
    ap.add_argument("--spin-s", type=float, default=0.0,
                    help="Client.spin_s of the bridge clients [s] (0: sleep in recv, as TraCI)")
    args = ap.parse_args()
    bench = Bench("cosim", target={"traci_lean/bridge_packed": TARGET})
    scenario = load_scenario(SITE)
    network = resolve_network(scenario)
    with tempfile.TemporaryDirectory(prefix="bench_cosim_") as tmp:
        work = Path(tmp)
        bridges = {"bridge_packed": BridgeSide(work / "packed", args.flow_rate, "columns",
                                               "packed", args.spin_s),
                   "bridge_records": BridgeSide(work / "records", args.flow_rate, "records",
                                                "plain", args.spin_s)}
        welcome = bridges["bridge_packed"].client.welcome
        flows = bridges["bridge_packed"].out / FLOWS_FILE
        run_args = sumo_args(network.net_file, additional=network.additional,
                             route_files=[flows], step_length=welcome["step_length"], seed=42)
        traci_sides = {"traci_lean": TraciSide("lean", run_args, DYNAMIC, True),
                       "traci_carla_style": TraciSide("carla", run_args, CARLA_STYLE, False)}
        sides: dict = {**bridges, **traci_sides}
        n_steps = args.max_warmup + args.block * (args.repeats + 1)
        poses = ego_poses(ego_path(welcome), n_steps, 10.0, welcome["step_length"])
        frame = CosimFrame(network.georef)
        sizes: dict = {}
        commands = [ego_commands(frame, parse_step({"seq": 1, "egos": [p]}, 1, "local"), "local",
                             sizes)[0] for p in poses]
        net_offset = welcome["frame"]["net_offset"]
        k = 0

        def advance(name: str, side, n: int, start: int, times: list[float]) -> None:
            items = poses if name.startswith("bridge") else commands
            for i in range(start, start + n):
                t0 = time.perf_counter()
                side.step(items[i])
                times.append(time.perf_counter() - t0)

        while k < args.max_warmup:  # all sides together until the background is dense enough
            for name, side in sides.items():
                advance(name, side, 1, k, [])
            k += 1
            if vehicle_count(bridges["bridge_packed"].state["vehicles"]) - 1 >= args.vehicles:
                break
        equal_before = check_equal(sides, net_offset, "before timing")
        per_step: dict[str, list[float]] = {name: [] for name in sides}
        means: dict[str, list[float]] = {name: [] for name in sides}
        cpu: dict[str, list[float]] = {name: [] for name in sides}
        counts: list[int] = []
        cursor = {name: k for name in sides}

        def block(name: str) -> Callable[[], Seconds]:
            def run() -> Seconds:
                times: list[float] = []
                cpu0, sim0 = time.thread_time(), process_cpu_s(sides[name].pid)
                advance(name, sides[name], args.block, cursor[name], times)
                cpu[name].append((time.thread_time() - cpu0
                                  + process_cpu_s(sides[name].pid) - sim0) / args.block)
                cursor[name] += args.block
                per_step[name] += times
                means[name].append(sum(times) / len(times))
                if name == "bridge_packed":
                    counts.append(vehicle_count(sides[name].state["vehicles"]) - 1)
                return Seconds(statistics.median(times))
            return run

        times = bench.alternate({name: block(name) for name in sides}, repeats=args.repeats)
        equal_after = check_equal(sides, net_offset, "after timing")
        server_timing = {name: side.close() for name, side in bridges.items()}
        for side in traci_sides.values():
            side.close()
        breakdown = None if args.no_breakdown else read_cost_breakdown(run_args, args.vehicles)
    results = {"median_step_per_block": bench.result(times),
               "mean_step_per_block": bench.result(means),
               "cpu_per_step_client_plus_sumo_process": bench.result(cpu)}
    extra = {
        "network": f"{SITE} (built, with its signal program {network.additional[0].name})",
        "background": "SYNTHETIC fringe-to-fringe flows, same file and seed 42 on every side",
        "step_length_s": welcome["step_length"],
        "warmup_steps": k,
        "steps_per_block": args.block,
        "background_vehicles": {"min": min(counts), "median": statistics.median(counts),
                                "max": max(counts)},
        "state_check_before_timing": equal_before,
        "state_check_after_timing": equal_after,
        "round_trip_ms_all_steps": {name: {"median": 1e3 * statistics.median(t),
                                           "p90": 1e3 * float(np.percentile(t, 90))}
                                    for name, t in per_step.items()},
        "bridge_server_step_ms": {name: {"wall_median": t["server_step_time"]["median_ms"],
                                         "cpu_median": t["server_step_cpu_time"]["median_ms"]}
                                  for name, t in server_timing.items()},
        "libsumo_read_costs": breakdown,
        "note": ("ratio 'traci_lean/bridge_packed' > 1: the bridge is that many times faster "
                 "per step than the lean TraCI client doing the same work"),
    }
    return bench.print(results, extra)


if __name__ == "__main__":
    sys.exit(main())
