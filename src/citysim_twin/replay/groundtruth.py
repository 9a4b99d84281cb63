"""SYNTHETIC ground truth for replay tests and benchmarks: SUMO-driven vehicles recorded as tracks.

Runs SUMO freely (its own car-following and lane-changing) on a network, records every vehicle's
pose each step and converts it into the canonical track schema in the site frame, exactly as a
drone would see it (box centre = front bumper − length/2 along the heading). Because SUMO drove
the vehicles, their true route and lane per sample are known: map matching and exact replay can
be checked against them. Tables made here carry ``attrs["synthetic"] = True``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import sumolib

from citysim_twin.geo import Georeference
from citysim_twin.sumo import session
from citysim_twin.tracks import conform

log = logging.getLogger(__name__)


@dataclass
class GroundTruth:
    """Recorded tracks plus the truth: route per vehicle, SUMO lane and signal states per step."""

    tracks: pd.DataFrame  # canonical (site frame) + column ``true_lane`` (SUMO lane id)
    routes: dict[int, list[str]]  # track_id → edge ids
    signals: dict[str, list[str]]  # tls id → state string per recorded frame


def random_routes(net_file: str | Path, n: int, seed: int, min_edges: int = 3, max_edges: int = 6):
    """``n`` random connected routes (lists of normal edge ids) on the net, reproducible by seed."""
    net = sumolib.net.readNet(str(net_file))
    rng = np.random.default_rng(seed)
    edges = sorted((e for e in net.getEdges() if e.allows("passenger")), key=lambda e: e.getID())
    routes: list[list[str]] = []
    while len(routes) < n:
        e = edges[rng.integers(len(edges))]
        route = [e.getID()]
        for _ in range(int(rng.integers(min_edges, max_edges + 1)) - 1):
            nxt = sorted((x for x in e.getOutgoing() if x.allows("passenger")), key=lambda x: x.getID())
            nxt = [x for x in nxt if x.getToNode() != e.getFromNode()]  # no U-turns
            if not nxt:
                break
            e = nxt[rng.integers(len(nxt))]
            route.append(e.getID())
        if len(route) >= min_edges:
            routes.append(route)
    return routes


def record_free_run(
    net_file: str | Path,
    georef: Georeference,
    *,
    vehicles: int = 40,
    headway_s: float = 1.0,
    step_length: float = 0.1,
    frames_per_step: int = 3,
    fps: float = 30.0,
    seed: int = 7,
    jitter_m: float = 0.0,
    extra_args: tuple[str, ...] = (),
) -> GroundTruth:
    """Drive ``vehicles`` on random routes with SUMO and record them as canonical tracks.

    ``step_length`` [s] is SUMO's step; each step is stamped ``frames_per_step`` frames of the
    ``fps`` clock (so 0.1 s ↔ 3 frames at 30 fps). ``jitter_m`` adds Gaussian noise [m] to
    the box centre (a drone tracker's jitter). Vehicles appear from their first moving step.
    """
    routes = random_routes(net_file, vehicles, seed)
    rng = np.random.default_rng(seed + 1)
    args = session.sumo_args(net_file, step_length=step_length, seed=seed, extra=list(extra_args))
    rows = []
    signals: dict[str, list[str]] = {}
    with session.simulation(args) as sumo:
        for i, route in enumerate(routes):
            rid = f"r{i}"
            sumo.route.add(rid, route)
            vid = str(i + 1)
            sumo.vehicle.add(vid, rid, depart=f"{i * headway_s:.3f}", departLane="best",
                             departSpeed="max")
            sumo.vehicle.setLength(vid, float(rng.uniform(3.8, 5.5)))
            sumo.vehicle.setWidth(vid, float(rng.uniform(1.7, 2.0)))
        tls = sorted(sumo.trafficlight.getIDList())
        k = 0
        while sumo.simulation.getMinExpectedNumber() > 0:
            sumo.simulationStep()
            k += 1
            frame = k * frames_per_step
            for t in tls:
                signals.setdefault(t, []).append(sumo.trafficlight.getRedYellowGreenState(t))
            for vid in sumo.vehicle.getIDList():
                x, y = sumo.vehicle.getPosition(vid)
                rows.append((
                    frame, int(vid), x, y, sumo.vehicle.getAngle(vid), sumo.vehicle.getSpeed(vid),
                    sumo.vehicle.getLength(vid), sumo.vehicle.getWidth(vid),
                    sumo.vehicle.getLaneID(vid),
                ))
    df = pd.DataFrame(rows, columns=["frame", "car_id", "fx", "fy", "angle", "speed", "length",
                                     "width", "true_lane"])
    heading = georef.bearing_to_site_heading(df["angle"].to_numpy())
    fx, fy = georef.sumo_to_site(df["fx"].to_numpy(), df["fy"].to_numpy())
    half = df["length"].to_numpy() / 2.0 / georef.scale
    df["x"] = fx - half * np.cos(heading)
    df["y"] = fy - half * np.sin(heading)
    if jitter_m > 0:
        df["x"] += rng.normal(0.0, jitter_m, len(df))
        df["y"] += rng.normal(0.0, jitter_m, len(df))
    df["heading"] = heading
    df["t"] = df["frame"] / fps
    df = conform(df.drop(columns=["fx", "fy", "angle"]))
    df.attrs.update(site="synthetic", source="record_free_run", synthetic=True, fps=fps,
                    frame="site")
    truth = {i + 1: r for i, r in enumerate(routes)}
    return GroundTruth(tracks=df, routes=truth, signals=signals)
