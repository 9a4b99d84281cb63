"""Co-simulation bridge: round-trip step latency with ~150 background vehicles, and throughput.

Runs on the intersection_a network (``ensure_network``; falls back to the synthetic test cross)
with SYNTHETIC fringe-to-fringe flows, an ego driven along a through movement:

* **bridged**: a real ``citysim-twin cosim`` server process, this process as the TCP client;
  per-step round trip (send poses → state of every vehicle and light received and decoded);
* **baseline** (same run without the bridge): the same engine, network, flows, seed, ego path and
  warm-up stepped in-process (spawned process; libsumo allows one simulation per process);
* **bare SUMO**: moveToXY + simulationStep only, no state read (the floor).

The round trip is measured with the default ``records`` layout and with ``columns``: two servers
stepped alternately, so both layouts see the same machine load.

Target: median round trip ≤ 2 ms with 150 background vehicles, judged on the default ``records``
layout; ``columns`` is reported next to it. Prints a JSON summary.
Usage: ``python benchmarks/bench_cosim.py [--steps 1500] [--vehicles 150]``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SITE = "intersection_a"
TARGET_MEDIAN_MS = 2.0


def site_network(work: Path):
    """(net_file, additional, georef): the built site, or the synthetic cross as a fallback."""
    from citysim_twin.scenario import load_scenario

    scenario = load_scenario(SITE)
    try:
        from citysim_twin.cosim.run import resolve_network

        net = resolve_network(scenario)
        return net.net_file, list(net.additional), net.georef, "intersection_a (built)"
    except Exception as exc:  # noqa: BLE001 - build part missing or failing: say so and use the test cross
        from citysim_twin.network.netxml import read_location
        from citysim_twin.testing.cosim_testnet import build_cross_net

        net_file = build_cross_net(work, scenario.georef, lanes=3)
        print(f"note: site network unavailable ({exc}); using the synthetic cross", file=sys.stderr)
        return net_file, [], scenario.georef.with_net_offset(read_location(net_file).net_offset), "synthetic cross"


def ego_path(welcome: dict) -> np.ndarray:
    """A through movement's lanes (approach + exit) in the local frame, from the handshake."""
    def heading(a, b):
        return math.atan2(b[1] - a[1], b[0] - a[0])

    links = [l for t in welcome["traffic_lights"] for l in t["links"] if l["from_lane"]]
    link = min(links, key=lambda l: abs(math.remainder(
        heading(*l["to_shape"][:2]) - heading(*l["from_shape"][-2:]), math.tau)))
    return np.array(link["from_shape"] + link["to_shape"])


def ego_poses(path: np.ndarray, n: int, speed: float, dt: float) -> list[dict]:
    """``n`` poses going back and forth along ``path`` at ``speed`` [m/s]."""
    seg = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path, axis=0).T))]
    out = []
    for k in range(n):
        s = (k * speed * dt) % (seg[-1] - 2.0) + 1.0
        x, y = np.interp(s, seg, path[:, 0]), np.interp(s, seg, path[:, 1])
        x2, y2 = np.interp(s + 1, seg, path[:, 0]), np.interp(s + 1, seg, path[:, 1])
        out.append({"id": "ego", "x": float(x), "y": float(y), "yaw": math.atan2(y2 - y, x2 - x)})
    return out


def bridged(net_file: Path, out: Path, rate: float, steps: int, vehicles: int, max_warm: int):
    """Two servers (records and columns layout), stepped alternately so both see the same load."""
    from citysim_twin.cosim import Client
    from citysim_twin.cosim.protocol import vehicle_count

    layouts = ("records", "columns")
    procs, clients = [], []
    try:
        for layout in layouts:
            cmd = [sys.executable, "-m", "citysim_twin", "-q", "cosim", SITE, "--mode", "flows",
                   "--net", str(net_file), "--port", "0", "--out", str(out / layout),
                   "--flow-rate", str(rate)]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True,
                                          env=dict(os.environ, PYTHONUNBUFFERED="1")))
            port = int(re.search(r":(\d+) ", procs[-1].stdout.readline()).group(1))
            clients.append(Client(port=port, name=f"bench {layout}", layout=layout))
        welcome = clients[0].welcome
        poses = ego_poses(ego_path(welcome), max_warm + steps, 10.0, clients[0].step_length)
        warm = 0
        while warm < max_warm:  # until the background reaches the target (same in both runs)
            states = [c.step(poses[warm]) for c in clients]
            warm += 1
            if vehicle_count(states[0]["vehicles"]) - 1 >= vehicles:
                break
        rtt = {layout: [] for layout in layouts}
        cpu = {layout: [] for layout in layouts}
        counts = []
        for k in range(warm, warm + steps):
            for layout, client in zip(layouts, clients):
                t0, c0 = time.perf_counter(), time.thread_time()
                state = client.step(poses[k])
                rtt[layout].append(time.perf_counter() - t0)
                cpu[layout].append(time.thread_time() - c0)
            counts.append(vehicle_count(state["vehicles"]) - 1)
        for client in clients:
            client.close()
        for proc in procs:
            proc.wait(30)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    cpu_summary = {}
    for layout in layouts:
        timing = json.loads((out / layout / SITE / "cosim" / "cosim_timing.json").read_text())
        cpu_summary[layout] = {"client_median_ms": dist(cpu[layout])["median_ms"],
                               "server_median_ms": timing["server_step_cpu_time"]["median_ms"]}
    return welcome, poses, warm, rtt, counts, cpu_summary


def in_process(net_file, additional, georef, flows, poses, warm, steps, bare, queue):
    """The same run without the bridge (runs in a spawned process)."""
    from citysim_twin.cosim.engine import (
        CosimEngine,
        EngineConfig,
        RouteFileBackground,
    )
    from citysim_twin.cosim.frame import CosimFrame
    from citysim_twin.cosim.protocol import parse_step
    from citysim_twin.cosim.server import ego_commands

    frame = CosimFrame(georef)
    engine = CosimEngine(EngineConfig(Path(net_file), additional,
                                      RouteFileBackground([Path(flows)]), seed=42))
    engine.start()
    sizes = {}
    commands = [ego_commands(frame, parse_step({"seq": 1, "egos": [p]}, 1, "local"), "local", sizes)
                for p in poses[: warm + steps]]
    sumo = engine.sumo
    times = []
    for k in range(warm + steps):
        t0 = time.perf_counter()
        if bare and k >= warm:
            c = commands[k][0]
            sumo.vehicle.moveToXY(c.id, "", -1, c.x, c.y, c.angle, 2)
            sumo.simulationStep()
        else:
            engine.step(commands[k])
        if k >= warm:
            times.append(time.perf_counter() - t0)
    engine.close()
    queue.put(times)


def spawn_run(*args):
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=in_process, args=(*args, queue))
    proc.start()
    times = queue.get(timeout=600)
    proc.join(60)
    return times


def dist(seconds):
    from citysim_twin.cosim.recorder import distribution_ms

    return {k: round(v, 4) if isinstance(v, float) else v for k, v in distribution_ms(seconds).items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1500, help="measured steps")
    ap.add_argument("--vehicles", type=int, default=150, help="background vehicles to reach")
    ap.add_argument("--flow-rate", type=float, default=6500.0, help="synthetic demand [veh/h]")
    ap.add_argument("--max-warmup", type=int, default=4000, help="warm-up steps at most")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_cosim_") as tmp:
        tmp = Path(tmp)
        net_file, additional, georef, net_name = site_network(tmp)
        welcome, poses, warm, rtts, counts, cpu = bridged(
            net_file, tmp / "out", args.flow_rate, args.steps, args.vehicles, args.max_warmup
        )
        rtt, rtt_columns = rtts["records"], rtts["columns"]
        flows = tmp / "out" / "records" / SITE / "cosim" / "background_flows.rou.xml"
        engine_t = spawn_run(str(net_file), additional, georef, str(flows), poses, warm, args.steps, False)
        bare_t = spawn_run(str(net_file), additional, georef, str(flows), poses, warm, args.steps, True)
    med = float(np.median(rtt) * 1e3)
    summary = {
        "benchmark": "cosim",
        "network": net_name,
        "background": "SYNTHETIC fringe-to-fringe flows",
        "step_length_s": welcome["step_length"],
        "warmup_steps": warm,
        "measured_steps": args.steps,
        "background_vehicles": {"min": int(min(counts)), "median": float(np.median(counts)),
                                "max": int(max(counts))},
        "round_trip": dist(rtt),
        "round_trip_columns_layout": dist(rtt_columns),
        "cpu_per_step": cpu | {
            "note": "CPU time spent in the client and in the server per step: the round trip on an "
                    "idle machine is about their sum plus the loopback hop",
        },
        "round_trip_share_within_target": float(np.mean(np.asarray(rtt) * 1e3 <= TARGET_MEDIAN_MS)),
        "baseline_in_process_step": dist(engine_t),
        "bare_sumo_step": dist(bare_t),
        "throughput_steps_per_s": {"bridged": len(rtt) / sum(rtt),
                                   "in_process": len(engine_t) / sum(engine_t),
                                   "bare_sumo": len(bare_t) / sum(bare_t)},
        "target_median_ms": TARGET_MEDIAN_MS,
        "machine": {"cpus": os.cpu_count(), "load_average_1_5_15": list(os.getloadavg())},
        "median_ms": med,
        "median_ms_columns": float(np.median(rtt_columns) * 1e3),
    }
    enough = bool(np.median(counts) >= 0.95 * args.vehicles)
    summary["target_met"] = {
        "records": bool(enough and med <= TARGET_MEDIAN_MS),
        "columns": bool(enough and summary["median_ms_columns"] <= TARGET_MEDIAN_MS),
    }
    summary["passed"] = summary["target_met"]["records"]  # the default layout
    tp = summary["throughput_steps_per_s"]
    summary["throughput_ratio_bridged_vs_in_process"] = tp["bridged"] / tp["in_process"]
    summary["throughput_ratio_bridged_vs_bare_sumo"] = tp["bridged"] / tp["bare_sumo"]
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0 if summary["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
