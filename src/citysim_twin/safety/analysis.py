"""The conflict analysis of one track table: scan → PET → events → counts.

One implementation for observed CitySim data, synthetic samples and simulated (replay) tracks.

:func:`analyse_conflicts` returns a :class:`ConflictAnalysis` (events table, counts report and
the grids the plots need); :func:`write_conflict_outputs` writes the files of
``citysim-twin conflicts`` atomically.
"""

from __future__ import annotations

import io
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin import tracks as tr
from citysim_twin.console import progress_task
from citysim_twin.errors import UserInputError
from citysim_twin.fileio import atomic_write_bytes, atomic_write_text, write_json
from citysim_twin.safety.events import (
    EventParams,
    event_types,
    freeway_events,
    intersection_events,
    pair_summary,
)
from citysim_twin.safety.grid import heat_grid
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.safety.pet import PetParams, pair_pet
from citysim_twin.safety.plots import write_plots
from citysim_twin.safety.ttc_scan import frame_stride, infer_fps, scan_ttc

log = logging.getLogger(__name__)

EVENTS_PARQUET = "conflict_events.parquet"
EVENTS_CSV = "conflict_events.csv"
REPORT_JSON = "conflicts_report.json"
REPORT_VERSION = 1


@dataclass(frozen=True)
class ConflictParams:
    """Everything that changes the result: thresholds [s], sampling step [s], grids [m]."""

    ttc_thresholds_s: tuple[float, ...] = (1.5, 3.0, 5.0)
    pet_thresholds_s: tuple[float, ...] = (1.0, 2.5, 5.0)
    drac_thresholds_mps2: tuple[float, ...] = (3.4,)
    step_s: float = 0.1
    heat_cell_m: float = 2.0
    pet_cell_m: float = 4.0
    lane_change_window_s: float = 3.0

    @property
    def event_params(self) -> EventParams:
        return EventParams(ttc_max_s=max(self.ttc_thresholds_s),
                           pet_max_s=max(self.pet_thresholds_s),
                           window_s=self.lane_change_window_s)

    @property
    def pet_params(self) -> PetParams:
        return PetParams(horizon_s=max(self.pet_thresholds_s), step_s=self.step_s,
                         cell_m=self.pet_cell_m)

    def describe(self) -> dict:
        return asdict(self) | {"event": asdict(self.event_params), "pet": asdict(self.pet_params)}


@dataclass
class ConflictAnalysis:
    """Result of :func:`analyse_conflicts`."""

    site: str
    kind: str
    events: pd.DataFrame
    report: dict
    params: ConflictParams
    extent: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax [m] of the tracks
    density: np.ndarray  # track sample counts per heat cell (background of the heatmaps)
    timings_s: dict = field(default_factory=dict)

    @property
    def event_types(self) -> tuple[str, ...]:
        return event_types(self.kind)


def analyse_conflicts(tracks: pd.DataFrame, scenario, params: ConflictParams = ConflictParams(),
                      *, label: str | None = None) -> ConflictAnalysis:
    """Events and counts of a canonical track table (any source) at ``scenario``'s site."""
    if tracks.empty:
        raise UserInputError(f"{label or 'tracks'}: the track table has no rows")
    fps = infer_fps(tracks)
    step = frame_stride(fps, params.step_s) / fps
    roles = lane_roles(scenario)
    timings = {"scan": 0.0, "pet": 0.0, "events": 0.0}
    parts, work = [], {"frames": 0, "candidate_pairs": 0, "all_pairs": 0}
    n_frames = sum(len(np.unique(s["frame"].to_numpy())) // frame_stride(fps, params.step_s) + 1
                   for _, s in tr.iter_segments(tracks))
    with progress_task(f"conflicts {label or scenario.name}", n_frames) as advance:
        for seg, sub in tr.iter_segments(tracks):
            sub = sub.sort_values(["track_id", "frame"], kind="stable")
            t0 = time.perf_counter()
            scan = scan_ttc(sub, horizon_s=max(params.ttc_thresholds_s), step_s=params.step_s,
                            advance=advance)
            t1 = time.perf_counter()
            pet = pair_pet(sub, params.pet_params)
            t2 = time.perf_counter()
            for k in work:
                work[k] += getattr(scan, k)
            if scenario.kind == "freeway":
                ev = freeway_events(sub, scan.pair_frames, pet, roles, seg, fps, step,
                                    params.event_params)
            else:
                ev = intersection_events(pair_summary(scan.pair_frames, step), pet, seg,
                                         params.event_params)
            parts.append(ev)
            timings["scan"] += t1 - t0
            timings["pet"] += t2 - t1
            timings["events"] += time.perf_counter() - t2
    events = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    events = events.sort_values(["segment", "t_start", "track_a", "track_b", "event_type"],
                                kind="stable").reset_index(drop=True)
    events.insert(0, "event_id", np.arange(len(events), dtype=np.int64))
    for c in ("track_a", "track_b", "segment"):
        events[c] = events[c].astype(np.int64)
    extent = (float(tracks["x"].min()) - 5.0, float(tracks["x"].max()) + 5.0,
              float(tracks["y"].min()) - 5.0, float(tracks["y"].max()) + 5.0)
    sample = tracks.iloc[:: max(1, frame_stride(fps, 1.0))]
    density = heat_grid(sample["x"], sample["y"], extent, params.heat_cell_m)
    kind = scenario.kind
    report = conflict_report(events, params, event_types(kind))
    report.update({
        "report_version": REPORT_VERSION,
        "site": scenario.name,
        "kind": kind,
        "source": tracks.attrs.get("source", label),
        "synthetic": bool(tracks.attrs.get("synthetic", False)),
        "tracks": tr.summary(tracks),
        "params": params.describe(),
        "sampling": {"fps": fps, "step_s": step},
        "extent_m": [float(tracks["x"].min()), float(tracks["x"].max()),
                     float(tracks["y"].min()), float(tracks["y"].max())],
        "work": work,
    })
    log.info("conflicts: %d events (%s); scan %.1f s, PET %.1f s", len(events), label or
             scenario.name, timings["scan"], timings["pet"])
    return ConflictAnalysis(scenario.name, kind, events, report, params, extent, density, timings)


def _key(v: float) -> str:
    return f"{v:g}"


def threshold_counts(events: pd.DataFrame, params: ConflictParams) -> dict:
    """Event counts at each threshold: {"ttc": {"box": {"1.5": n}, "centre": ...}, "pet": ...};
    ``drac`` counts events whose maximum box DRAC is at least the threshold [m/s²]."""
    out: dict = {}
    for measure, thresholds in (("ttc", params.ttc_thresholds_s), ("pet", params.pet_thresholds_s)):
        out[measure] = {}
        for variant in ("box", "centre"):
            col = f"min_{measure}_{variant}"
            v = events[col].to_numpy(np.float64) if col in events else np.zeros(0)
            out[measure][variant] = {_key(t): int((v < t).sum()) for t in thresholds}
    drac = events["max_drac"].to_numpy(np.float64) if "max_drac" in events else np.zeros(0)
    out["drac"] = {"box": {_key(t): int((drac >= t).sum()) for t in params.drac_thresholds_mps2}}
    return out


def conflict_report(events: pd.DataFrame, params: ConflictParams, types) -> dict:
    """Counts for ``conflicts_report.json``: overall and by event type, box vs centre."""
    by_type = {}
    for t in types:
        sub = events[events["event_type"] == t] if len(events) else events
        by_type[t] = {"events": int(len(sub)), "overlaps": int(sub["overlap"].sum())
                      if len(sub) else 0} | threshold_counts(sub, params)
    return {
        "events": int(len(events)),
        "overlaps": int(events["overlap"].sum()) if len(events) else 0,
        "counts": threshold_counts(events, params),
        "by_type": by_type,
        "thresholds": {"ttc_s": list(params.ttc_thresholds_s),
                       "pet_s": list(params.pet_thresholds_s)},
        "definitions": {
            "count": "events (vehicle pairs / manoeuvres), not frames, with the minimum below the "
                     "threshold (strictly less than)",
            "box": "exact rotated-rectangle measures (separating-axis TTC; footprint PET)",
            "centre": "centre-point baseline (TTC: following pairs, centre distance / closing "
                      "speed; PET: crossing point of the centre paths)",
            "overlap": "boxes overlapping at the same time (flagged, not given a TTC/PET)",
        },
    }


def events_parquet_bytes(events: pd.DataFrame) -> bytes:
    buf = io.BytesIO()
    events.to_parquet(buf, index=False)
    return buf.getvalue()


def write_conflict_outputs(analysis: ConflictAnalysis, out_dir: str | Path) -> dict[str, Path]:
    """Events (Parquet, CSV), report JSON and PNG plots into ``out_dir``, each atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "events_parquet": atomic_write_bytes(out_dir / EVENTS_PARQUET,
                                             events_parquet_bytes(analysis.events)),
        "events_csv": atomic_write_text(out_dir / EVENTS_CSV,
                                        analysis.events.to_csv(index=False, float_format="%.6g")),
    }
    paths |= write_plots(analysis, out_dir)
    report = dict(analysis.report)
    report["files"] = {k: p.name for k, p in sorted(paths.items())}
    paths["report"] = write_json(out_dir / REPORT_JSON, report)
    return paths


def load_conflict_outputs(folder: str | Path) -> tuple[pd.DataFrame, dict]:
    """Events table and report of a folder written by :func:`write_conflict_outputs`."""
    folder = Path(folder)
    ev, rep = folder / EVENTS_PARQUET, folder / REPORT_JSON
    for p in (ev, rep):
        if not p.is_file():
            raise UserInputError(f"{p}: missing; is {folder} a conflicts output folder?")
    try:
        report = json.loads(rep.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise UserInputError(f"{rep}: not valid JSON ({exc})") from None
    return pd.read_parquet(ev), report
