"""SYNTHETIC recordings in the published layouts of other datasets, from a known ground truth.

For tests and benchmarks of :mod:`citysim_twin.io.datasets`: these datasets' licences forbid
bundling their files, so fixtures are written here from each format's public description
(columns, units, frame rates, axis conventions — see ``docs/datasets.md``). Two ground truths:

* :func:`freeway_truth` — straight lanes, lane heads driving a speed profile, followers under IDM
  with known parameters (:data:`IDM_TRUTH`), cars and trucks; both directions or one;
* :func:`intersection_truth` — a four-arm junction with two alternating flows (E–W, N–S, and
  turns), pedestrians on crosswalks, a bicycle, and one pedestrian–car crossing designed with a
  closed-form box PET (:data:`DESIGNED_PET_S`).

Truth tables: ``id, frame, t, x, y, heading, speed, length, width, vclass`` (metres, y up,
radians). Writers (``write_highd`` …) put a truth into one dataset's files and frame; they
return the truth as the reader should see it (same frame as the reader's local frame).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.units import FT_TO_M

IDM_TRUTH = {"v0": 30.0, "T": 1.3, "s0": 2.0, "a": 1.2, "b": 1.8, "delta": 4.0}
"""The car-following parameters followers of :func:`freeway_truth` drive with."""
LANE_W = 3.75
DESIGNED_PET_S = 2.0
"""Box PET [s] of the designed pedestrian–car crossing of :func:`intersection_truth`."""
US_FT_M = 1200.0 / 3937.0


def _idm_acc(v, gap, dv, p=IDM_TRUTH):
    s_star = p["s0"] + np.maximum(0.0, v * p["T"] + v * dv / (2 * math.sqrt(p["a"] * p["b"])))
    return p["a"] * (1 - (v / p["v0"]) ** p["delta"] - (s_star / np.maximum(gap, 0.1)) ** 2)


def freeway_truth(*, duration_s: float = 60.0, fps: float = 25.0, length_m: float = 420.0,
                  lanes: int = 3, directions: tuple[int, ...] = (1, -1), headway_s: float = 2.6,
                  truck_share: float = 0.15, seed: int = 0) -> pd.DataFrame:
    """Vehicles on ``lanes`` straight lanes per direction along x in [0, length_m]; lane k of
    direction +1 is centred at y = −(k + 0.5)·LANE_W − 1 (right of a median at y = 0), of −1
    at y = +(k + 0.5)·LANE_W + 1."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    n_steps = int(round(duration_s * fps))
    rows = []
    next_id = 1
    for d in directions:
        for k in range(lanes):
            yc = -d * ((k + 0.5) * LANE_W + 1.0)
            cars: list[dict] = []  # ordered front first
            next_entry = rng.uniform(0, headway_s)
            phase = rng.uniform(0, 2 * math.pi)
            for step in range(n_steps):
                t = step * dt
                if t >= next_entry and (not cars or cars[-1]["s"] > 25.0):
                    truck = rng.random() < truck_share
                    L = float(rng.uniform(10.0, 16.0) if truck else rng.uniform(4.0, 5.2))
                    W = float(rng.uniform(2.4, 2.6) if truck else rng.uniform(1.7, 2.0))
                    v = cars[-1]["v"] if cars else 20.0
                    cars.append({"id": next_id, "s": 0.0, "v": float(v), "L": L, "W": W,
                                 "cls": "truck" if truck else "car"})
                    next_id += 1
                    next_entry = t + headway_s * rng.uniform(0.7, 1.4)
                for i, c in enumerate(cars):
                    if i == 0:
                        target = 18.0 + 5.0 * math.sin(2 * math.pi * t / 30.0 + phase)
                        acc = np.clip((target - c["v"]) * 0.8, -3, 2)
                    else:
                        ahead = cars[i - 1]
                        gap = ahead["s"] - ahead["L"] / 2 - c["s"] - c["L"] / 2
                        acc = _idm_acc(c["v"], gap, c["v"] - ahead["v"])
                    c["acc"] = float(acc)
                for c in cars:
                    c["v"] = max(0.0, c["v"] + c["acc"] * dt)
                    c["s"] += c["v"] * dt
                    x = c["s"] if d > 0 else length_m - c["s"]
                    rows.append((c["id"], step, x, yc, 0.0 if d > 0 else math.pi, c["v"],
                                 c["L"], c["W"], c["cls"]))
                cars = [c for c in cars if c["s"] < length_m]
    df = pd.DataFrame(rows, columns=["id", "frame", "x", "y", "heading", "speed", "length",
                                     "width", "vclass"])
    df["t"] = df["frame"] / fps
    return df.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)


def _path_rows(vid, start_t, pts_fn, total, speed, L, W, cls, fps, duration):
    """Rows of a road user moving along ``pts_fn(s)`` (s: distance [m]) at constant speed."""
    rows = []
    n = int(total / speed * fps) + 1
    for i in range(n):
        t = start_t + i / fps
        if t > duration:
            break
        s = min(i / fps * speed, total)
        x, y, h = pts_fn(s)
        rows.append((vid, int(round(t * fps)), x, y, h, speed, L, W, cls))
    return rows


def _platoon_rows(platoon, vid0, pts_fn, total, fps, duration):
    """Rows of vehicles entering one path at the given times: the first drives its desired
    speed, every other one follows its leader under IDM (:data:`IDM_TRUTH`, with its own
    desired speed); a vehicle enters only when the one ahead is 5 m in."""
    dt = 1.0 / fps
    rows = []
    state = []  # [id, s, v, L, W, cls, v_des]
    pending = list(platoon)
    step = int(round(min(t for t, *_ in platoon) * fps)) if platoon else 0
    while (pending or state) and step * dt <= duration:
        t = step * dt
        if pending and pending[0][0] <= t and (not state or state[-1][1] - state[-1][3] > 5.0):
            _, L, W, cls, v_des = pending.pop(0)
            v0 = state[-1][2] if state else v_des
            state.append([vid0 + len(platoon) - len(pending) - 1, 0.0, v0, L, W, cls, v_des])
        acc = []
        for i, c in enumerate(state):
            p = dict(IDM_TRUTH, v0=c[6])
            if i == 0:
                acc.append(float(_idm_acc(c[2], 1e9, 0.0, p)))
            else:
                a = state[i - 1]
                acc.append(float(_idm_acc(c[2], a[1] - a[3] / 2 - c[1] - c[3] / 2, c[2] - a[2],
                                          p)))
        for c, a in zip(state, acc):
            c[2] = max(0.0, c[2] + a * dt)
            c[1] += c[2] * dt
            x, y, h = pts_fn(c[1])
            rows.append((c[0], step, x, y, h, c[2], c[3], c[4], c[5]))
        state = [c for c in state if c[1] < total]
        step += 1
    return rows


def intersection_truth(*, duration_s: float = 60.0, fps: float = 10.0, arm_m: float = 60.0,
                       seed: int = 0, bicycle: bool = True, following: bool = True
                       ) -> pd.DataFrame:
    """A four-arm junction at the origin: one lane per direction (right-hand, lane centres
    1.75 m right of the axis), E–W traffic in [0, 30) s of each minute, N–S in [30, 60);
    pedestrians on the crosswalks at |x| = 10 / |y| = 10 while their parallel flow has green;
    ``following``: the vehicles of a phase enter 1.6–2.6 s apart and follow under IDM
    (:data:`IDM_TRUTH`, own desired speeds 10–13 m/s), else each drives its own constant speed,
    3–5 s apart; one pedestrian crossing the westbound lane just before car 1 (box PET
    :data:`DESIGNED_PET_S`), and a bicycle."""
    rng = np.random.default_rng(seed)
    rows = []
    vid = 1
    half = 1.75

    def straight(x0, y0, h):
        c, s = math.cos(h), math.sin(h)
        return lambda d: (x0 + c * d, y0 + s * d, h)

    approaches = {  # heading, start point (lane right of the road axis)
        "WB": (math.pi, (arm_m, half)), "EB": (0.0, (-arm_m, -half)),
        "SB": (-math.pi / 2, (-half, arm_m)), "NB": (math.pi / 2, (half, -arm_m)),
    }
    # the designed crossing: car 1 westbound at 10 m/s, front at x = 60 - ... at t = 1 s
    v_car, L_car, W_car = 10.0, 4.5, 1.8
    t0_car = 1.0
    # car front reaches x = 10.25 (the pedestrian box's east edge) at t_front
    t_front = t0_car + (arm_m - L_car / 2 - 10.25) / v_car
    v_ped = 1.4
    # pedestrian rear edge leaves y = half + W_car/2 at t_front - PET
    t_leave = t_front - DESIGNED_PET_S
    y_rear_target = half + W_car / 2
    y_start = -6.0
    t0_ped = t_leave - (y_rear_target + 0.25 - y_start) / v_ped
    rows += _path_rows(vid, t0_car, straight(arm_m, half, math.pi), 2 * arm_m, v_car, L_car,
                       W_car, "car", fps, duration_s)
    vid += 1
    rows += _path_rows(1_000_001, max(t0_ped, 0.0),
                       straight(10.0, y_start + max(0.0, -t0_ped) * v_ped, math.pi / 2), 12.0,
                       v_ped, 0.5, 0.5, "pedestrian", fps, duration_s)
    # regular traffic
    for cycle_start in np.arange(0.0, duration_s, 60.0):
        for names, g0 in ((("WB", "EB"), cycle_start), (("SB", "NB"), cycle_start + 30.0)):
            for name in names:
                h, (x0, y0) = approaches[name]
                t = g0 + (8.0 if name == "WB" and g0 == 0.0 else rng.uniform(0.5, 2.0))
                platoon = []
                if not following:  # free flow: each vehicle at its own constant speed, 3-5 s apart
                    while t < g0 + 20.0 and t < duration_s:
                        truck = rng.random() < 0.1
                        rows += _path_rows(vid, t, straight(x0, y0, h), 2 * arm_m,
                                           float(rng.uniform(9.0, 12.0)),
                                           11.0 if truck else float(rng.uniform(4.2, 5.0)),
                                           2.5 if truck else float(rng.uniform(1.7, 1.9)),
                                           "truck" if truck else "car", fps, duration_s)
                        vid += 1
                        t += float(rng.uniform(3.0, 5.0))
                while following and t < g0 + 20.0 and t < duration_s:
                    truck = rng.random() < 0.1
                    platoon.append((t, 11.0 if truck else float(rng.uniform(4.2, 5.0)),
                                    2.5 if truck else float(rng.uniform(1.7, 1.9)),
                                    "truck" if truck else "car", float(rng.uniform(10.0, 13.0))))
                    t += float(rng.uniform(1.6, 2.6))
                sim = _platoon_rows(platoon, vid, straight(x0, y0, h), 2 * arm_m, fps,
                                    duration_s)
                rows += sim
                vid += len(platoon)
        # pedestrians on the N and S crosswalks (crossing x) during the E-W green
        for k, y_cw in enumerate((10.0, -10.0)):
            t = cycle_start + 5.0 + 3 * k
            if t < duration_s:
                rows += _path_rows(1_000_100 + vid, t, straight(-6.0, y_cw, 0.0), 12.0, 1.3,
                                   0.5, 0.5, "pedestrian", fps, duration_s)
                vid += 1
    if bicycle:
        rows += _path_rows(vid, 2.0, straight(-arm_m, -3.2, 0.0), 2 * arm_m, 5.0, 1.8, 0.6,
                           "bicycle", fps, duration_s)
    df = pd.DataFrame(rows, columns=["id", "frame", "x", "y", "heading", "speed", "length",
                                     "width", "vclass"])
    df = df.drop_duplicates(["id", "frame"]).sort_values(["id", "frame"], kind="stable")
    df["t"] = df["frame"] / fps
    return df.reset_index(drop=True)


def designed_pet_pair() -> tuple[int, int]:
    """(car id, pedestrian id) of the designed crossing in :func:`intersection_truth`."""
    return 1, 1_000_001


def noisy(truth: pd.DataFrame, sigma_m: float, seed: int = 1) -> pd.DataFrame:
    """The truth with Gaussian position noise of ``sigma_m`` [m] (a detector's jitter)."""
    rng = np.random.default_rng(seed)
    out = truth.copy()
    out["x"] = out["x"] + rng.normal(0, sigma_m, len(out))
    out["y"] = out["y"] + rng.normal(0, sigma_m, len(out))
    return out


def _csv(path: Path, df: pd.DataFrame, float_format: str = "%.4f") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(path, index=False, float_format=float_format, lineterminator="\n")
    return path


# ------------------------------------------------------------------ highD

def write_highd(folder: Path, truth: pd.DataFrame, *, rid: str = "01", fps: float = 25.0,
                lanes: int = 3, y_shift_m: float = 20.0) -> pd.DataFrame:
    """highD files of a :func:`freeway_truth`: upper-left box corners in a y-down frame
    (y_down = y_shift − y), width = length, height = width, velocities in the y-down frame,
    lane markings in the recording meta. Returns the truth in the reader's y-up frame
    (y = −y_down of the centre)."""
    d = truth
    ydown_c = y_shift_m - d["y"]
    tracks = pd.DataFrame({
        "frame": d["frame"] + 1, "id": d["id"],
        "x": d["x"] - d["length"] / 2, "y": ydown_c - d["width"] / 2,
        "width": d["length"], "height": d["width"],
        "xVelocity": d["speed"] * np.cos(d["heading"]),
        "yVelocity": -d["speed"] * np.sin(d["heading"]),
        "xAcceleration": 0.0, "yAcceleration": 0.0, "frontSightDistance": 100.0,
        "backSightDistance": 100.0, "dhw": 0.0, "thw": 0.0, "ttc": 0.0,
        "precedingXVelocity": 0.0, "precedingId": 0, "followingId": 0, "leftPrecedingId": 0,
        "leftAlongsideId": 0, "leftFollowingId": 0, "rightPrecedingId": 0,
        "rightAlongsideId": 0, "rightFollowingId": 0, "laneId": 2,
    })
    _csv(folder / f"{rid}_tracks.csv", tracks, "%.3f")
    per = d.groupby("id").agg(L=("length", "first"), W=("width", "first"), f0=("frame", "min"),
                              f1=("frame", "max"), cls=("vclass", "first"),
                              h=("heading", "first")).reset_index()
    meta = pd.DataFrame({
        "id": per["id"], "width": per["L"], "height": per["W"], "initialFrame": per["f0"] + 1,
        "finalFrame": per["f1"] + 1, "numFrames": per["f1"] - per["f0"] + 1,
        "class": per["cls"].str.capitalize(),
        "drivingDirection": np.where(np.cos(per["h"]) < 0, 1, 2),
        "traveledDistance": 0.0, "minXVelocity": 0.0, "maxXVelocity": 0.0,
        "meanXVelocity": 0.0, "minDHW": -1, "minTHW": -1, "minTTC": -1, "numLaneChanges": 0,
    })
    _csv(folder / f"{rid}_tracksMeta.csv", meta, "%.3f")
    upper = [round(y_shift_m - (1.0 + k * LANE_W), 2) for k in range(lanes, -1, -1)]
    lower = [round(y_shift_m + 1.0 + k * LANE_W, 2) for k in range(lanes + 1)]
    rec = pd.DataFrame({
        "id": [int(rid)], "frameRate": [int(fps)], "locationId": [2], "speedLimit": [-1.0],
        "month": ["09.2017"], "weekDay": ["Tue"], "startTime": ["08:38"],
        "duration": [float(truth["t"].max())], "totalDrivenDistance": [0.0],
        "totalDrivenTime": [0.0], "numVehicles": [int(per.shape[0])],
        "numCars": [int((per["cls"] == "car").sum())],
        "numTrucks": [int((per["cls"] == "truck").sum())],
        "upperLaneMarkings": [";".join(f"{v:.2f}" for v in upper)],
        "lowerLaneMarkings": [";".join(f"{v:.2f}" for v in lower)],
    })
    _csv(folder / f"{rid}_recordingMeta.csv", rec)
    out = truth.copy()
    out["y"] = -ydown_c
    return out


# ------------------------------------------------------------------ inD / rounD / exiD

UTM_ORIGIN = (293487.0, 5629982.0)
"""A UTM 32N point in Aachen (the origin of the local frame of the levelX fixtures)."""
LATLON = (50.782, 6.072)


def write_levelx_xcenter(folder: Path, truth: pd.DataFrame, *, variant: str = "ind",
                         rid: str = "00", fps: float = 25.0, offset=(80.0, -70.0),
                         with_map: bool = True) -> pd.DataFrame:
    """inD / rounD / exiD files of a truth: centre in a local y-up frame (truth + ``offset``),
    heading in degrees [0, 360), VRU sizes 0, class names of the variant, UTM origin and
    orthoPxToMeter in the recording meta; the Lanelet2 map of the junction (lat/lon) in
    ``folder/../maps/lanelets/``. Returns the truth in the reader's local frame."""
    d = truth.copy()
    d["x"] = d["x"] + offset[0]
    d["y"] = d["y"] + offset[1]
    names = {"ind": {"car": "car", "truck": "truck_bus", "bus": "truck_bus"},
             "round": {"car": "van", "truck": "trailer", "bus": "bus"},
             "exid": {"car": "car", "truck": "truck", "bus": "bus"},
             "unid": {"car": "car", "truck": "truck_bus", "bus": "truck_bus"}}[variant]
    vru = d["vclass"].isin(["pedestrian", "bicycle"])
    tracks = pd.DataFrame({
        "recordingId": int(rid), "trackId": d["id"], "frame": d["frame"],
        "trackLifetime": d["frame"] - d.groupby("id")["frame"].transform("min"),
        "xCenter": d["x"], "yCenter": d["y"],
        "heading": np.mod(np.degrees(d["heading"]), 360.0),
        "width": np.where(vru, 0.0, d["width"]), "length": np.where(vru, 0.0, d["length"]),
        "xVelocity": d["speed"] * np.cos(d["heading"]),
        "yVelocity": d["speed"] * np.sin(d["heading"]),
        "xAcceleration": 0.0, "yAcceleration": 0.0, "lonVelocity": d["speed"],
        "latVelocity": 0.0, "lonAcceleration": 0.0, "latAcceleration": 0.0,
    })
    if variant == "exid":
        tracks["traveledDistance"] = 0.0
        tracks["latLaneCenterOffset"] = 0.0
        tracks["laneWidth"] = 3.5
        tracks["laneletId"] = "1000"
    _csv(folder / f"{rid}_tracks.csv", tracks)
    per = d.groupby("id").agg(L=("length", "first"), W=("width", "first"), f0=("frame", "min"),
                              f1=("frame", "max"), cls=("vclass", "first")).reset_index()
    vper = per["cls"].isin(["pedestrian", "bicycle"])
    meta = pd.DataFrame({
        "recordingId": int(rid), "trackId": per["id"], "initialFrame": per["f0"],
        "finalFrame": per["f1"], "numFrames": per["f1"] - per["f0"] + 1,
        "width": np.where(vper, 0.0, per["W"]), "length": np.where(vper, 0.0, per["L"]),
        "class": [names.get(c, c) for c in per["cls"]],
    })
    _csv(folder / f"{rid}_tracksMeta.csv", meta)
    rec = pd.DataFrame({
        "recordingId": [int(rid)], "locationId": [4], "frameRate": [fps], "speedLimit": [13.89],
        "weekday": ["Tuesday"], "startTime": [8], "duration": [float(truth["t"].max())],
        "numTracks": [len(per)], "numVehicles": [int((~vper).sum())],
        "numVRUs": [int(vper.sum())], "latLocation": [LATLON[0]], "lonLocation": [LATLON[1]],
        "xUtmOrigin": [UTM_ORIGIN[0]], "yUtmOrigin": [UTM_ORIGIN[1]],
        "orthoPxToMeter": [0.0126999352667008 * 12],
    })
    _csv(folder / f"{rid}_recordingMeta.csv", rec, "%.10f")
    if with_map:
        from pyproj import Transformer  # noqa: PLC0415 (heavy; fixture maps only)

        tf = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True)

        def to_ll(x, y):
            lon, lat = tf.transform(np.asarray(x) + UTM_ORIGIN[0], np.asarray(y) + UTM_ORIGIN[1])
            return np.asarray(lat), np.asarray(lon)

        write_lanelet2(folder.parent / "maps" / "lanelets" / "04_location" / "location4.osm",
                       junction_lanelets(offset), to_ll)
    return d


# ------------------------------------------------------------------ Lanelet2

def _corner(p0, d0, p1, d1):
    """Where the line through p0 along d0 meets the line through p1 along d1."""
    a = np.array([[d0[0], -d1[0]], [d0[1], -d1[1]]])
    u = np.linalg.solve(a, np.asarray(p1) - np.asarray(p0))
    return np.asarray(p0) + u[0] * np.asarray(d0)


def _bezier(p0, c, p1, n=6):
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * c + t ** 2 * p1


def junction_lanelets(offset=(0.0, 0.0), arm_m: float = 75.0, width: float = 3.5
                      ) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(left bound, right bound, subtype) of the :func:`intersection_truth` junction's lanelets
    in metres + ``offset``: per arm and direction an approach and an exit lanelet, per approach
    a straight, a right-turn and a left-turn lanelet through the junction (bounds meeting the
    approach and exit bounds, as Lanelet2 successors do), and a crosswalk."""
    out = []
    inner = 8.0
    heads = (0.0, math.pi / 2, math.pi, -math.pi / 2)

    def bounds(h, t):
        c, s = math.cos(h), math.sin(h)
        left = np.column_stack([c * t, s * t])
        return left, left + np.array([s, -c]) * width

    for h in heads:
        for a, b in ((-arm_m, -inner), (inner, arm_m)):
            left, right = bounds(h, np.linspace(a, b, 4))
            out.append((left + offset, right + offset, "road"))
    for h in heads:
        ls, rs = bounds(h, np.array([-inner]))
        for turn in (0.0, -math.pi / 2, math.pi / 2):
            h1 = h + turn
            le, re = bounds(h1, np.array([inner]))
            if turn == 0.0:
                left = np.vstack([ls, le])
                right = np.vstack([rs, re])
                left = np.column_stack([np.linspace(left[0, 0], left[1, 0], 5),
                                        np.linspace(left[0, 1], left[1, 1], 5)])
                right = np.column_stack([np.linspace(right[0, 0], right[1, 0], 5),
                                         np.linspace(right[0, 1], right[1, 1], 5)])
            else:
                d0 = (math.cos(h), math.sin(h))
                d1 = (math.cos(h1), math.sin(h1))
                left = _bezier(ls[0], _corner(ls[0], d0, le[0], d1), le[0])
                right = _bezier(rs[0], _corner(rs[0], d0, re[0], d1), re[0])
            out.append((left + offset, right + offset, "road"))
    cw = np.array([[8.5, -6.0], [8.5, 6.0]])
    out.append((cw + offset, cw + [3.0, 0.0] + offset, "crosswalk"))
    return out


def write_lanelet2(path: Path, lanelets, to_latlon=None, *, local_tags: bool = False,
                   negative_ids: bool = False) -> Path:
    """A Lanelet2 OSM XML map of (left, right, subtype) bounds in local metres; nodes get
    lat/lon from ``to_latlon(x, y) -> (lat, lon)`` (and ``local_x``/``local_y`` tags with
    ``local_tags``); ``negative_ids``: JOSM's ids of unsaved objects (−1, −2, …), as in the
    SinD and INTERACTION maps."""
    lines = ["<?xml version='1.0' encoding='UTF-8'?>", "<osm version='0.6' generator='fixture'>"]
    nid, wid, rid = 1, 1, 1
    sign = -1 if negative_ids else 1
    ways, rels = [], []
    for left, right, subtype in lanelets:
        members = []
        for bound in (left, right):
            refs = []
            if to_latlon is not None:
                lat, lon = to_latlon(bound[:, 0], bound[:, 1])
            else:
                lat = lon = np.zeros(len(bound))
            for (x, y), la, lo in zip(bound, np.atleast_1d(lat), np.atleast_1d(lon)):
                tags = (f"<tag k='local_x' v='{x:.4f}'/><tag k='local_y' v='{y:.4f}'/>"
                        if local_tags else "")
                lines.append(f"  <node id='{sign * nid}' visible='true' version='1' "
                             f"lat='{la:.11f}' lon='{lo:.11f}'>{tags}</node>")
                refs.append(sign * nid)
                nid += 1
            ways.append(f"  <way id='{sign * wid}' visible='true' version='1'>" + "".join(
                f"<nd ref='{r}'/>" for r in refs) + "<tag k='type' v='line_thin'/>"
                "<tag k='subtype' v='solid'/></way>")
            members.append(sign * wid)
            wid += 1
        rels.append(f"  <relation id='{sign * rid}' visible='true' version='1'>"
                    f"<member type='way' ref='{members[0]}' role='left'/>"
                    f"<member type='way' ref='{members[1]}' role='right'/>"
                    "<tag k='type' v='lanelet'/>"
                    f"<tag k='subtype' v='{subtype}'/><tag k='location' v='urban'/></relation>")
        rid += 1
    lines += ways + rels + ["</osm>"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# ------------------------------------------------------------------ INTERACTION

def write_interaction(root: Path, truth: pd.DataFrame, *, scenario: str = "DR_USA_Intersection_FX",
                      rid: str = "000", offset=(1000.0, 960.0)) -> pd.DataFrame:
    """``root/recorded_trackfiles/<scenario>/vehicle_tracks_<rid>.csv`` (+ pedestrian file with
    ``P<n>`` ids, bicycles as ``pedestrian/bicycle``) and ``root/maps/<scenario>.osm`` (lat/lon by
    the UTM projector with origin (0, 0)). Returns the truth in the local frame."""
    from pyproj import Transformer  # noqa: PLC0415 (heavy; fixture maps only)

    d = truth.copy()
    d["x"] = d["x"] + offset[0]
    d["y"] = d["y"] + offset[1]
    folder = root / "recorded_trackfiles" / scenario
    veh = d[~d["vclass"].isin(["pedestrian", "bicycle"])]
    ped = d[d["vclass"].isin(["pedestrian", "bicycle"])]
    vt = pd.DataFrame({
        "track_id": veh["id"], "frame_id": veh["frame"] + 1,
        "timestamp_ms": (veh["frame"] + 1) * 100, "agent_type": veh["vclass"],
        "x": veh["x"], "y": veh["y"], "vx": veh["speed"] * np.cos(veh["heading"]),
        "vy": veh["speed"] * np.sin(veh["heading"]), "psi_rad": veh["heading"],
        "length": veh["length"], "width": veh["width"]})
    _csv(folder / f"vehicle_tracks_{rid}.csv", vt, "%.3f")
    pid = np.where(ped["id"] >= 1_000_000, ped["id"] - 1_000_000, ped["id"])
    pt = pd.DataFrame({
        "track_id": [f"P{int(i)}" for i in pid], "frame_id": ped["frame"] + 1,
        "timestamp_ms": (ped["frame"] + 1) * 100,
        "agent_type": np.where(ped["vclass"] == "bicycle", "pedestrian/bicycle", "pedestrian"),
        "x": ped["x"], "y": ped["y"], "vx": ped["speed"] * np.cos(ped["heading"]),
        "vy": ped["speed"] * np.sin(ped["heading"])})
    _csv(folder / f"pedestrian_tracks_{rid}.csv", pt, "%.3f")
    tf = Transformer.from_crs("EPSG:32631", "EPSG:4326", always_xy=True)

    def to_ll(x, y):
        lon, lat = tf.transform(np.asarray(x) + 166021.44308054162, np.asarray(y))
        return np.asarray(lat), np.asarray(lon)

    write_lanelet2(root / "maps" / f"{scenario}.osm", junction_lanelets(offset), to_ll)
    out = d.copy()
    out.loc[out["vclass"].isin(["pedestrian", "bicycle"]), "id"] = 1_000_000 + pid
    out.loc[out["vclass"] == "bicycle", "vclass"] = "pedestrian"  # INTERACTION's own label
    out.loc[out["vclass"] == "pedestrian", ["length", "width"]] = 0.5
    out["frame"] = out["frame"] + 1
    return out


def write_interaction_cases(root: Path, truth: pd.DataFrame, *,
                            scenario: str = "DR_USA_Intersection_FX", split: str = "train",
                            case_s: float = 4.0, offset=(1000.0, 960.0)) -> dict[int, pd.DataFrame]:
    """The prediction release's ``root/<split>/<scenario>_<split>.csv`` of a 10 Hz truth: the
    recording cut into consecutive cases of ``case_s`` seconds, each on its own clock
    (``frame_id`` 1…, ``timestamp_ms`` 100…), its vehicles numbered 1… in order of appearance
    and pedestrians/bicycles ``P1``… in the same file with ``psi_rad``, ``length``, ``width``
    empty; rows in (case, frame, track) order; the map in ``root/maps/``. Returns each case's
    truth in the reader's frame (ids as read, frames from 1)."""
    from pyproj import Transformer  # noqa: PLC0415 (heavy; fixture maps only)

    d = truth.copy()
    d["x"] = d["x"] + offset[0]
    d["y"] = d["y"] + offset[1]
    per = int(round(case_s * 10))
    d["case"] = d["frame"] // per + 1
    d["fid"] = d["frame"] % per + 1
    parts, truths = [], {}
    for case, g in d.groupby("case", sort=True):
        walk = g["vclass"].isin(["pedestrian", "bicycle"])
        first = g.sort_values(["fid", "id"]).drop_duplicates("id")
        vnum = {i: k + 1 for k, i in enumerate(first.loc[~first["vclass"].isin(
            ["pedestrian", "bicycle"]), "id"])}
        pnum = {i: k + 1 for k, i in enumerate(first.loc[first["vclass"].isin(
            ["pedestrian", "bicycle"]), "id"])}
        label = [f"P{pnum[i]}" if w else str(vnum[i]) for i, w in zip(g["id"], walk)]
        parts.append(pd.DataFrame({
            "case_id": case, "track_id": label, "frame_id": g["fid"],
            "timestamp_ms": g["fid"] * 100,
            "agent_type": np.where(walk, "pedestrian/bicycle", g["vclass"]),
            "x": g["x"], "y": g["y"], "vx": g["speed"] * np.cos(g["heading"]),
            "vy": g["speed"] * np.sin(g["heading"]),
            "psi_rad": np.where(walk, np.nan, g["heading"]),
            "length": np.where(walk, np.nan, g["length"]),
            "width": np.where(walk, np.nan, g["width"])}))
        t = g.copy()
        t["id"] = [1_000_000 + pnum[i] if w else vnum[i] for i, w in zip(g["id"], walk)]
        t["frame"] = g["fid"]
        t.loc[walk, "vclass"] = "pedestrian"
        t.loc[walk, ["length", "width"]] = 0.5
        truths[int(case)] = t.drop(columns=["case", "fid"]).reset_index(drop=True)
    table = pd.concat(parts).sort_values(["case_id", "frame_id"], kind="stable")
    _csv(root / split / f"{scenario}_{split}.csv", table, "%.3f")
    tf = Transformer.from_crs("EPSG:32631", "EPSG:4326", always_xy=True)

    def to_ll(x, y):
        lon, lat = tf.transform(np.asarray(x) + 166021.44308054162, np.asarray(y))
        return np.asarray(lat), np.asarray(lon)

    write_lanelet2(root / "maps" / f"{scenario}.osm", junction_lanelets(offset), to_ll)
    return truths


# ------------------------------------------------------------------ SinD

SIND_RAW_FPS = 29.97
"""SinD's video frame rate [Hz]; its data frames are every 3rd video frame (``Frame * 3 =
RawFrameID``), 100.1 ms apart."""


def write_sind(folder: Path, truth: pd.DataFrame, *, offset=(20.0, 15.0),
               lights: str = "tianjin") -> pd.DataFrame:
    """A SinD recording folder of a 10 Hz truth as the SinD repository releases it: data frame
    ``frame_id`` from 0, ``timestamp_ms`` a float on the 29.97/3 Hz clock (0.0, 100.1001, …),
    vehicles with ``yaw_rad`` (box heading) and ``heading_rad`` (motion), pedestrians ``P0``,
    ``P1``, … without yaw or size, ``Veh_tracks_meta.csv`` (width before length) and
    ``Ped_tracks_meta.csv``; the traffic-light file of the Tianjin recordings
    (``TrafficLight_<rec>.csv``, lights 1–8, ``lights="tianjin"``) or of the later cities
    (``Traffic_Lights.csv``, ``Vehicle Traffic light N``, ``lights="city"``); the Lanelet2 map in
    the folder above (JOSM ids < 0, lat/lon near 0° by the UTM projector with origin (0, 0), no
    local tags). Returns the truth in the reader's frame (frame = frame_id)."""
    from pyproj import Transformer  # noqa: PLC0415 (heavy; fixture maps only)

    d = truth.copy()
    d["x"] = d["x"] + offset[0]
    d["y"] = d["y"] + offset[1]
    step_ms = 3000.0 / SIND_RAW_FPS
    ts = d["frame"] * step_ms
    ped_mask = d["vclass"] == "pedestrian"
    veh = d[~ped_mask]
    vt = pd.DataFrame({
        "track_id": veh["id"], "frame_id": veh["frame"], "timestamp_ms": ts[~ped_mask],
        "agent_type": veh["vclass"], "x": veh["x"], "y": veh["y"],
        "vx": veh["speed"] * np.cos(veh["heading"]), "vy": veh["speed"] * np.sin(veh["heading"]),
        "yaw_rad": veh["heading"], "heading_rad": veh["heading"], "length": veh["length"],
        "width": veh["width"], "ax": 0.0, "ay": 0.0, "v_lon": veh["speed"], "v_lat": 0.0,
        "a_lon": 0.0, "a_lat": 0.0})
    _csv(folder / "Veh_smoothed_tracks.csv", vt, "%.10g")
    ped = d[ped_mask]
    pnum = np.where(ped["id"] >= 1_000_000, ped["id"] - 1_000_000, ped["id"]).astype(int)
    pt = pd.DataFrame({
        "track_id": [f"P{i}" for i in pnum], "frame_id": ped["frame"],
        "timestamp_ms": ts[ped_mask], "agent_type": "pedestrian", "x": ped["x"], "y": ped["y"],
        "vx": ped["speed"] * np.cos(ped["heading"]), "vy": ped["speed"] * np.sin(ped["heading"]),
        "ax": 0.0, "ay": 0.0})
    _csv(folder / "Ped_smoothed_tracks.csv", pt, "%.10g")
    per = veh.groupby("id").agg(f0=("frame", "min"), f1=("frame", "max"), W=("width", "first"),
                                L=("length", "first"), cls=("vclass", "first")).reset_index()
    _csv(folder / "Veh_tracks_meta.csv", pd.DataFrame({
        "trackId": per["id"], "initialFrame": per["f0"], "finalFrame": per["f1"],
        "Frame_nums": per["f1"] - per["f0"] + 1, "width": per["W"], "length": per["L"],
        "class": per["cls"], "CrossType": "StraightCross",
        "Signal_Violation_Behavior": "No violation of traffic lights"}))
    pper = pd.DataFrame({"n": pnum, "f": ped["frame"].to_numpy()}).groupby("n")["f"].agg(
        ["min", "max"]).reset_index()
    _csv(folder / "Ped_tracks_meta.csv", pd.DataFrame({
        "trackId": [f"P{i}" for i in pper["n"]], "initialFrame": pper["min"],
        "finalFrame": pper["max"], "Frame_nums": pper["max"] - pper["min"] + 1}))
    raw = np.array([0, 900])
    if lights == "tianjin":
        light = pd.DataFrame({"RawFrameID": raw, "timestamp(ms)": raw * 1000.0 / SIND_RAW_FPS,
                              **{f"Traffic light {k}": [1, 0] if k in (1, 2, 5, 6) else [0, 1]
                                 for k in range(1, 9)}})
        _csv(folder / f"TrafficLight_{folder.name}.csv", light, "%.5f")
    else:
        light = pd.DataFrame({"RawFrameID": raw, "timestamp(ms)": raw * 1000.0 / SIND_RAW_FPS,
                              "Vehicle Traffic light 1": [1, 0],
                              "Vehicle Traffic light 2": [0, 1]})
        _csv(folder / "Traffic_Lights.csv", light, "%.5f")
    tf = Transformer.from_crs("EPSG:32631", "EPSG:4326", always_xy=True)

    def to_ll(x, y):
        lon, lat = tf.transform(np.asarray(x) + 166021.44308054162, np.asarray(y))
        return np.asarray(lat), np.asarray(lon)

    write_lanelet2(folder.parent / f"mapfile-{folder.parent.name or 'sind'}.osm",
                   junction_lanelets(offset), to_ll, negative_ids=True)
    return d


# ------------------------------------------------------------------ NGSIM

NGSIM_GLOBAL = {"us-101": (6451000.0, 1873000.0, math.radians(-33.0)),
                "i-80": (6042000.0, 2133000.0, math.radians(-20.0)),
                "lankershim": (6452000.0, 1872000.0, math.radians(10.0)),
                "peachtree": (2230000.0, 1375000.0, math.radians(2.0))}
"""Fixture placement of each location's local frame in its state plane: origin [US ft], angle."""


NGSIM_LAYOUTS = ("dot", "api", "site", "txt")
"""How :func:`write_ngsim` writes: ``dot`` the data.transportation.gov CSV export (header
``…,Global_Y,v_length,v_Width,…,Location``), ``api`` its Socrata resource CSV (lower-case
names, every value quoted), ``site`` a per-site CSV with the data dictionary's spellings
(``v_Length``), ``txt`` the original per-site text file (no header, whitespace runs, 18 columns
on the freeways, 24 on the arterials)."""


def write_ngsim(path: Path, truth: pd.DataFrame, *, location: str = "us-101",
                with_location: bool = True, duplicates: int = 3, layout: str = "dot"
                ) -> pd.DataFrame:
    """An NGSIM file of a one-direction :func:`freeway_truth` (travel +x): Local_Y = x, Local_X =
    −y (lateral to the right), both of the **front centre**, in feet; Global_X/Y by a fixed
    rotation + offset into the state plane; v_Vel ft/s; ``duplicates`` exact duplicate rows (as
    in the combined release); ``layout`` one of :data:`NGSIM_LAYOUTS`. Returns the truth in the
    reader's local frame (x = Local_X, y = Local_Y, metres, box centre). NGSIM has no
    pedestrians or bicycles: they are left out."""
    d = truth[~truth["vclass"].isin(["pedestrian", "bicycle"])].copy()
    # truth frame → NGSIM local: rotate +90° (travel +x → +y)
    lx, ly = -d["y"].to_numpy(), d["x"].to_numpy()
    h = d["heading"].to_numpy() + math.pi / 2
    fx = lx + d["length"].to_numpy() / 2 * np.cos(h)
    fy = ly + d["length"].to_numpy() / 2 * np.sin(h)
    gx0, gy0, rot = NGSIM_GLOBAL[location]
    c, s = math.cos(rot), math.sin(rot)
    gx = gx0 + (c * fx - s * fy) / US_FT_M
    gy = gy0 + (s * fx + c * fy) / US_FT_M
    cls = d["vclass"].map({"motorcycle": 1, "car": 2, "truck": 3}).fillna(2).astype(int)
    out = pd.DataFrame({
        "Vehicle_ID": d["id"], "Frame_ID": d["frame"] + 100,
        "Total_Frames": d.groupby("id")["frame"].transform("size"),
        "Global_Time": 1118846980200 + (d["frame"] + 100) * 100,
        "Local_X": fx / FT_TO_M, "Local_Y": fy / FT_TO_M, "Global_X": gx, "Global_Y": gy,
        "v_Length": d["length"] / FT_TO_M, "v_Width": d["width"] / FT_TO_M, "v_Class": cls,
        "v_Vel": d["speed"] / FT_TO_M, "v_Acc": 0.0,
        "Lane_ID": np.rint((np.abs(d["y"]) - 1.0) / LANE_W - 0.5).astype(int) + 1,
        "O_Zone": "", "D_Zone": "",
        "Int_ID": "", "Section_ID": "", "Direction": "", "Movement": "",
        "Preceding": 0, "Following": 0, "Space_Headway": 0.0, "Time_Headway": 0.0,
    })
    if with_location and layout != "txt":
        out["Location"] = location
    if duplicates:
        out = pd.concat([out, out.iloc[:duplicates]], ignore_index=True)
    if layout == "txt":
        _ngsim_text(path, out, arterial=location in ("lankershim", "peachtree"))
    elif layout == "api":
        path.parent.mkdir(parents=True, exist_ok=True)
        out.rename(columns=str.lower).to_csv(path, index=False, float_format="%.3f",
                                             lineterminator="\n", quoting=1)
    else:
        _csv(path, out.rename(columns={"v_Length": "v_length"}) if layout == "dot" else out,
             "%.3f")
    res = d.copy()
    res["x"], res["y"], res["heading"] = lx, ly, np.mod(h + math.pi, 2 * math.pi) - math.pi
    return res


def _ngsim_text(path: Path, out: pd.DataFrame, *, arterial: bool) -> None:
    """The original text layout: right-aligned fields in space runs, no header."""
    zero = np.zeros(len(out), np.int64)
    cols = [out["Vehicle_ID"], out["Frame_ID"], out["Total_Frames"], out["Global_Time"],
            out["Local_X"], out["Local_Y"], out["Global_X"], out["Global_Y"], out["v_Length"],
            out["v_Width"], out["v_Class"], out["v_Vel"], out["v_Acc"], out["Lane_ID"]]
    fmts = ["%5d", "%6d", "%5d", "%14d", "%9.3f", "%9.3f", "%12.3f", "%12.3f", "%5.1f", "%5.1f",
            "%2d", "%6.2f", "%6.2f", "%3d"]
    tail = ([zero] * 6 if arterial else []) + [zero, zero, zero, zero]
    tail_fmts = (["%3d"] * 6 if arterial else []) + ["%5d", "%5d", "%8.2f", "%8.2f"]
    table = np.column_stack([np.asarray(c, np.float64) for c in cols + tail])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, table, fmt=fmts + tail_fmts, delimiter=" ")

