"""SYNTHETIC platoons with known IDM parameters, simulated in SUMO — for tests and benchmarks.

Each platoon drives on its own straight lane (``lane_id`` = platoon index, along +x): a leader
follows a random stop-and-go speed profile, and each follower is SUMO's IDM with parameters drawn
per vehicle, simulated in the persistent pair simulator behind the vehicle before it. The SUMO
trajectories (0.1 s) are interpolated to the 30 fps frame clock and written as canonical tracks
(``df.attrs["synthetic"] = True``) with optional Gaussian box-centre noise. Returned with the
ground truth (class and vType attributes per track id).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from citysim_twin.calibration.models import get_model
from citysim_twin.calibration.pair_sim import PairRun, get_pair_simulator
from citysim_twin.calibration.simulate import base_types
from citysim_twin.calibration.truth import Truth
from citysim_twin.tracks import conform

CLASS_PARAMS = {
    "car": {"accel": 1.6, "decel": 2.2, "tau": 1.2, "minGap": 2.0, "maxSpeed": 15.0, "length": 4.6},
    "truck": {"accel": 0.9, "decel": 1.8, "tau": 1.5, "minGap": 2.5, "maxSpeed": 13.0,
              "length": 9.5},
}
"""Class means of the synthetic platoons' IDM attributes [SI]."""
RELATIVE_SD = 0.08


def leader_profile(rng: np.random.Generator, n_steps: int, dt: float) -> np.ndarray:
    """A stop-and-go leader speed profile [m/s]: random accelerations in 2–6 s phases."""
    v = np.empty(n_steps)
    speed, k = rng.uniform(6.0, 12.0), 0
    while k < n_steps:
        phase = int(rng.uniform(2.0, 6.0) / dt)
        accel = rng.choice([-2.0, -1.0, 0.0, 0.8, 1.5])
        for _ in range(phase):
            if k >= n_steps:
                break
            speed = float(np.clip(speed + accel * dt, 0.0, 16.0))
            v[k] = speed
            k += 1
    return v


def make_platoons(
    n_platoons: int,
    followers: int,
    duration_s: float = 60.0,
    *,
    seed: int = 1,
    noise_m: float = 0.0,
    truck_share: float = 0.25,
    dt: float = 0.1,
    fps: float = 30.0,
) -> tuple[pd.DataFrame, dict[int, dict]]:
    """Canonical tracks of SYNTHETIC platoons and their ground truth ``{track_id: {...}}``."""
    model = get_model("idm")
    rng = np.random.default_rng(seed)
    n = int(round(duration_s / dt)) + 1
    sim = get_pair_simulator(base_types(model), dt=dt)
    truth: dict[int, dict] = {}
    fronts, speeds, lengths, ids = [], [], [], []
    lead_front = np.empty((n_platoons, n))
    lead_speed = np.empty((n_platoons, n))
    for p in range(n_platoons):
        v = leader_profile(rng, n, dt)
        lead_speed[p] = v
        lead_front[p] = 200.0 + np.r_[0.0, np.cumsum(v[1:] * dt)]
    lead_len = np.full(n_platoons, 4.6)
    for p in range(n_platoons):
        tid = p * 100
        truth[tid] = {"class": "car", "leader": True}
        fronts.append(lead_front[p].copy())
        speeds.append(lead_speed[p].copy())
        lengths.append(4.6)
        ids.append(tid)
    for i in range(1, followers + 1):
        runs = []
        for p in range(n_platoons):
            cls = "truck" if rng.random() < truck_share else "car"
            mean = CLASS_PARAMS[cls]
            attrs = {k: float(mean[k] * np.exp(rng.normal(0.0, RELATIVE_SD)))
                     for k in model.names}
            length = float(mean["length"])
            v0 = float(min(lead_speed[p, 0], attrs["maxSpeed"]))
            gap0 = attrs["minGap"] + v0 * attrs["tau"] + rng.uniform(0.0, 3.0)
            runs.append(PairRun(
                leader_front=lead_front[p], leader_speed0=float(lead_speed[p, 0]),
                leader_length=float(lead_len[p]),
                follower_front0=float(lead_front[p, 0] - lead_len[p] - gap0),
                follower_speed0=v0, follower_length=length, base_type="cal_idm", attrs=attrs,
            ))
            truth[p * 100 + i] = {"class": cls, "params": attrs | dict(model.fixed),
                                  "length": length}
        out = sim.run(runs)
        for p, ((x, v), run) in enumerate(zip(out, runs)):
            fronts.append(x)
            speeds.append(v)
            lengths.append(run.follower_length)
            ids.append(p * 100 + i)
            lead_front[p], lead_speed[p], lead_len[p] = x, v, run.follower_length
    return _to_tracks(fronts, speeds, lengths, ids, dt, fps, noise_m, rng), truth


def _to_tracks(fronts, speeds, lengths, ids, dt, fps, noise_m, rng) -> pd.DataFrame:
    n = len(fronts[0])
    t_sim = np.arange(n) * dt
    frames = np.arange(int(np.floor(t_sim[-1] * fps + 1e-9)) + 1)
    t = frames / fps
    parts = []
    for front, speed, length, tid in zip(fronts, speeds, lengths, ids):
        x = np.interp(t, t_sim, front) - 0.5 * length
        lane = tid // 100
        y = np.full_like(x, -3.5 * lane)
        heading = np.zeros_like(x)
        if noise_m > 0:
            x = x + rng.normal(0.0, noise_m, len(x))
            y = y + rng.normal(0.0, noise_m, len(x))
            heading = heading + rng.normal(0.0, np.radians(0.5), len(x))
        parts.append(pd.DataFrame({
            "t": t, "frame": frames, "car_id": tid, "x": x, "y": y, "heading": heading,
            "speed": np.interp(t, t_sim, speed), "length": length, "width": 1.9, "lane_id": lane,
        }))
    df = conform(pd.concat(parts, ignore_index=True))
    df.attrs.update({"site": "synthetic-platoons", "source": "synthetic (SUMO IDM platoons)",
                     "synthetic": True, "fps": fps, "frame": "site"})
    return df


def as_truth(truth: dict[int, dict]):
    """The platoons' ground truth as a :class:`citysim_twin.calibration.truth.Truth`."""
    classes = {tid: t["class"] for tid, t in truth.items()}
    idm = {tid: t["params"] for tid, t in truth.items() if "params" in t}
    means = {c: {k: v for k, v in p.items() if k != "length"} for c, p in CLASS_PARAMS.items()}
    return Truth(classes, idm, means)
