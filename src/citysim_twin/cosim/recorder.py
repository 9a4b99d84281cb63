"""What a co-simulation run leaves behind, written atomically when the run ends (any reason).

Files under the run folder (``<out>/<site>/cosim/``):

* ``ego_tracks.parquet`` — every external ego as SUMO placed it, in the canonical track schema
  (site frame, :mod:`citysim_twin.tracks`), plus ``vehicle_id``, ``local_x/local_y`` (export frame
  [m]) and ``pose_error_m`` (distance between the pose sent and the pose SUMO returned).
* ``cosim_report.json`` — deterministic summary: site, mode, clock, steps, end reason, client,
  errors by code, egos, maximum ego pose error, vehicles per step.
* ``cosim_timing.json`` — server time per step (message in → reply out), wall clock and CPU;
  not deterministic, hence kept out of the report.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.cosim.protocol import vehicle_count, vehicle_records
from citysim_twin.fileio import OutputSet, atomic_write_bytes, write_json
from citysim_twin.tracks import conform

log = logging.getLogger(__name__)

REPORT_FILE = "cosim_report.json"
TIMING_FILE = "cosim_timing.json"
EGO_TRACKS_FILE = "ego_tracks.parquet"


def distribution_ms(seconds: list[float]) -> dict[str, float]:
    """Median / percentiles / extremes of durations, in milliseconds."""
    if not seconds:
        return {"n": 0}
    a = np.asarray(seconds, float) * 1e3
    q = np.percentile(a, [5, 25, 50, 75, 90, 99])
    return {
        "n": int(a.size),
        "min_ms": float(a.min()),
        "p5_ms": float(q[0]),
        "p25_ms": float(q[1]),
        "median_ms": float(q[2]),
        "p75_ms": float(q[3]),
        "p90_ms": float(q[4]),
        "p99_ms": float(q[5]),
        "max_ms": float(a.max()),
        "mean_ms": float(a.mean()),
    }


class CosimRecorder:
    """Collects the egos' poses and the run's bookkeeping; :meth:`finish` writes the files once."""

    def __init__(self, out_dir: Path, frame: CosimFrame, info: dict[str, Any]):
        self.out_dir = Path(out_dir)
        self.frame = frame
        self.info = dict(info)
        self.client = ""
        self.client_frame = "local"
        self.errors: Counter[str] = Counter()
        self.rows: list[tuple] = []
        self.step_seconds: list[float] = []
        self.step_cpu_seconds: list[float] = []
        self.vehicle_counts: list[int] = []
        self.steps = 0
        self.end_time: float | None = None
        self._ego_index: dict[str, int] = {}
        self._summary: dict[str, Any] | None = None

    def error(self, code: str) -> None:
        self.errors[code] += 1

    def timing(self, wall_s: float, cpu_s: float) -> None:
        """Server time for one step, message received → reply sent: wall and CPU [s]."""
        self.step_seconds.append(wall_s)
        self.step_cpu_seconds.append(cpu_s)

    def step(self, seq: int, time_s: float, poses, reply: dict) -> None:
        """Record one successful step: the poses sent and what the server returned for them."""
        self.steps = seq
        self.end_time = time_s
        self.vehicle_counts.append(vehicle_count(reply["vehicles"]))
        if not poses:
            return
        returned = {v["id"]: v for v in vehicle_records(reply["vehicles"], egos_only=True)}
        for pose in poses:
            v = returned.get(pose.id)
            if v is None:
                continue
            index = self._ego_index.setdefault(pose.id, len(self._ego_index))
            self.rows.append(
                (time_s, seq, index, pose.id, pose.x, pose.y, v["x"], v["y"], v["yaw"],
                 v["speed"], v["length"], v["width"])
            )

    def ego_tracks(self) -> pd.DataFrame:
        """The egos as a canonical track table (site frame) with export-frame extras."""
        cols = ["t", "frame", "car_id", "vehicle_id", "sent_x", "sent_y", "rx", "ry", "yaw",
                "speed", "length", "width"]
        df = pd.DataFrame(self.rows, columns=cols)
        georef = self.frame.georef
        if self.client_frame == "wgs84":
            df["sent_x"], df["sent_y"] = georef.wgs84_to_local(df["sent_x"], df["sent_y"])
            df["rx"], df["ry"] = georef.wgs84_to_local(df["rx"], df["ry"])
        df["local_x"], df["local_y"] = df.pop("rx"), df.pop("ry")
        df["pose_error_m"] = np.hypot(df["local_x"] - df["sent_x"], df["local_y"] - df["sent_y"])
        df["x"], df["y"] = georef.local_to_site(df["local_x"], df["local_y"])
        bearing = np.mod(90.0 - np.degrees(df.pop("yaw").to_numpy(float)), 360.0)
        df["heading"] = georef.bearing_to_site_heading(bearing)
        df = df.drop(columns=["sent_x", "sent_y"])
        out = conform(df)
        out.attrs.update(
            {"site": self.info.get("site", ""), "source": "cosim", "synthetic": False,
             "fps": 1.0 / float(self.info.get("step_length", 1.0)), "frame": "site"}
        )
        return out

    def finish(self, reason: str) -> dict[str, Any]:
        """Write the outputs (first call only) and return the summary."""
        if self._summary is not None:
            return self._summary
        tracks = self.ego_tracks()
        err = tracks["pose_error_m"].to_numpy(float) if len(tracks) else np.zeros(0)
        counts = np.asarray(self.vehicle_counts or [0])
        report = {
            **self.info,
            "client": self.client,
            "client_frame": self.client_frame,
            "end_reason": reason,
            "steps": self.steps,
            "end_time_s": self.end_time,
            "errors": dict(sorted(self.errors.items())),
            "egos": sorted(self._ego_index),
            "ego_samples": len(tracks),
            "ego_pose_error_max_m": float(err.max()) if err.size else None,
            "vehicles_per_step": {"max": int(counts.max()), "mean": float(counts.mean())},
            "outputs": [EGO_TRACKS_FILE, REPORT_FILE, TIMING_FILE],
        }
        # the whole set is staged and swapped in at once, the report last (an interrupted or
        # failed write leaves the previous run's set as it was)
        with OutputSet(self.out_dir, "cosim", last=[REPORT_FILE]) as outputs:
            atomic_write_bytes(outputs.path / EGO_TRACKS_FILE, tracks.to_parquet(index=False))
            write_json(
                outputs.path / TIMING_FILE,
                {"server_step_time": distribution_ms(self.step_seconds),
                 "server_step_cpu_time": distribution_ms(self.step_cpu_seconds),
                 "steps": self.steps},
            )
            write_json(outputs.path / REPORT_FILE, report)
        log.info("co-simulation ended (%s) after %d steps; outputs in %s", reason, self.steps,
                 self.out_dir)
        self._summary = {"end_reason": reason, "out_dir": str(self.out_dir)}
        return self._summary
