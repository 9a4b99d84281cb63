"""Small SYNTHETIC motion scenes built with numpy (no SUMO): closed-form test cases and a
stand-in traffic generator for benchmarks. Tables are canonical (:mod:`citysim_twin.tracks`)
and carry ``attrs['synthetic'] = True``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from citysim_twin.tracks import conform


def straight_track(car_id: int, x0: float, y0: float, heading: float, speed: float, *,
                   length: float = 4.5, width: float = 1.8, t0: float = 0.0, t1: float = 10.0,
                   fps: float = 30.0, lane_id: int = -1) -> pd.DataFrame:
    """Rows of a vehicle at constant speed [m/s] and heading [rad], at (x0, y0) [m] at time t0."""
    frames = np.arange(int(round(t0 * fps)), int(round(t1 * fps)) + 1)
    t = frames / fps
    return pd.DataFrame({
        "t": t, "frame": frames, "car_id": car_id,
        "x": x0 + speed * np.cos(heading) * (t - t0), "y": y0 + speed * np.sin(heading) * (t - t0),
        "heading": heading, "speed": speed, "length": length, "width": width, "lane_id": lane_id,
    })


def scene(parts: list[pd.DataFrame], fps: float = 30.0, site: str = "scene") -> pd.DataFrame:
    """A canonical, SYNTHETIC track table from rows of several vehicles."""
    df = conform(pd.concat(parts, ignore_index=True))
    df.attrs.update(site=site, source="citysim_twin.safety.scenes (SYNTHETIC)", synthetic=True,
                    fps=float(fps), frame="site")
    return df


def crossing_traffic(minutes: float, *, seed: int = 0, fps: float = 30.0,
                     vehicles_per_min: float = 60.0, half_size_m: float = 80.0) -> pd.DataFrame:
    """SYNTHETIC four-leg crossing traffic (stand-in for benchmarks): vehicles enter at random
    times from the four legs, drive straight through the centre at constant speeds, and leave.

    Two lanes per direction (3.5 m); Poisson arrivals; speeds 6–14 m/s; cars and some trucks.
    """
    rng = np.random.default_rng(seed)
    duration = minutes * 60.0
    n = rng.poisson(vehicles_per_min * minutes)
    start = np.sort(rng.uniform(0.0, duration, n))
    leg = rng.integers(0, 4, n)
    lane = rng.integers(0, 2, n)
    speed = rng.uniform(6.0, 14.0, n)
    truck = rng.random(n) < 0.08
    length = np.where(truck, rng.uniform(9.0, 13.0, n), rng.uniform(4.0, 5.2, n))
    width = np.where(truck, 2.5, rng.uniform(1.7, 2.0, n))
    heading = leg * (np.pi / 2)  # 0 eastbound, π/2 northbound, π westbound, −π/2 southbound
    right = 1.75 + 3.5 * lane  # right-hand traffic: lanes right of the centre line [m]
    c, s = np.cos(heading), np.sin(heading)
    x0 = -half_size_m * c + right * s  # the right normal of (c, s) is (s, −c)
    y0 = -half_size_m * s - right * c
    travel = 2.0 * half_size_m / speed
    parts = []
    for k in range(n):
        parts.append(straight_track(k + 1, x0[k], y0[k], float(np.arctan2(s[k], c[k])), speed[k],
                                    length=length[k], width=width[k], t0=start[k],
                                    t1=min(start[k] + travel[k], duration), fps=fps,
                                    lane_id=int(leg[k] * 2 + lane[k])))
    return scene(parts, fps, site="crossing_traffic")
