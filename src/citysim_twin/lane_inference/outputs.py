"""Writers of inferred lanes: the CitySim polygon ``.npy``, GeoJSON (WGS84), ``movements.csv``
and ``lanes.png`` over the trajectory density. Deterministic bytes for the same lanes."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from citysim_twin.geo import Georeference
from citysim_twin.lane_inference.infer import InferredLanes, lane_polygon
from citysim_twin.lane_inference.movements import INTERVAL_S, Movement


def contours_px(rings_m: list[np.ndarray], georef: Georeference,
                frame_size_px: tuple[int, int] | None = None) -> list[np.ndarray]:
    """Rings [m, site frame] → int32 (N, 1, 2) pixel contours (clipped to the frame when given;
    repeated vertices removed)."""
    out = []
    for ring in rings_m:
        X, Y = georef.site_to_px(ring[:, 0], ring[:, 1])
        pts = np.column_stack([np.round(X), np.round(Y)])
        if frame_size_px is not None:
            pts[:, 0] = np.clip(pts[:, 0], 0, frame_size_px[0] - 1)
            pts[:, 1] = np.clip(pts[:, 1], 0, frame_size_px[1] - 1)
        keep = np.r_[True, np.any(np.diff(pts, axis=0) != 0, axis=1)]
        pts = pts[keep]
        out.append(pts.astype(np.int32).reshape(-1, 1, 2))
    return out


def lane_rings_m(result: InferredLanes, with_junctions: bool) -> list[np.ndarray]:
    """The polygons [m] in file order: lanes, then (``with_junctions``) junction areas."""
    rings = [lane_polygon(lane) for lane in result.lanes]
    if with_junctions:
        rings += [np.asarray(j, float) for j in result.junctions]
    return rings


def write_npy(path: Path, contours: list[np.ndarray]) -> Path:
    """A CitySim lane file: 1-D object array of int32 (N, 1, 2) contours."""
    arr = np.empty(len(contours), dtype=object)
    for i, c in enumerate(contours):
        arr[i] = c
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=True)
    path.write_bytes(buf.getvalue())
    return path


def _ll(georef: Georeference, xy: np.ndarray) -> list[list[float]]:
    lon, lat = georef.site_to_wgs84(xy[:, 0], xy[:, 1])
    return [[round(float(a), 8), round(float(b), 8)] for a, b in zip(lon, lat)]


def write_geojson(path: Path, result: InferredLanes, georef: Georeference, *,
                  approximate: bool, with_junctions: bool) -> Path:
    """Lane polygons and centre-lines (and junction areas) as WGS84 GeoJSON features."""
    features = []
    for i, lane in enumerate(result.lanes):
        ring = lane_polygon(lane)
        props = lane.describe(i)
        coords = _ll(georef, np.vstack([ring, ring[:1]]))
        features.append({"type": "Feature", "properties": props | {"feature": "lane"},
                         "geometry": {"type": "Polygon", "coordinates": [coords]}})
        features.append({"type": "Feature", "properties": {"lane": i, "feature": "centreline"},
                         "geometry": {"type": "LineString",
                                      "coordinates": _ll(georef, lane.centreline_m)}})
    if with_junctions:
        for k, ring in enumerate(result.junctions):
            coords = _ll(georef, np.vstack([ring, ring[:1]]))
            features.append({"type": "Feature",
                             "properties": {"feature": "junction",
                                            "polygon": len(result.lanes) + k},
                             "geometry": {"type": "Polygon", "coordinates": [coords]}})
    doc = {"type": "FeatureCollection",
           "properties": {"georeference": "approximate" if approximate else "fitted",
                          "source": "lanes inferred from trajectories"},
           "features": features}
    path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return path


def write_movements_csv(path: Path, moves: list[Movement]) -> Path:
    """Turning-movement counts: one row per movement and 15-min interval."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["entry_lane", "exit_lane", "turn", "segment", "interval_start_s",
                "interval_end_s", "vehicles", "vehicles_total"])
    for m in moves:
        for (seg, start), n in sorted(m.counts.items()):
            w.writerow([m.entry_lane, m.exit_lane, m.turn, seg, f"{start:g}",
                        f"{start + INTERVAL_S:g}", n, m.vehicles])
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def write_png(path: Path, result: InferredLanes, title: str) -> Path:
    """The lanes over the accumulated trajectory density (moving samples, metres driven per
    0.5 m cell, log scale; site metres), junction areas shaded."""
    import matplotlib  # noqa: PLC0415 (heavy; only this writer draws)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 (heavy; only this writer draws)

    smp = result.samples
    cell = 0.5
    x0, y0 = float(smp.x.min()) - 2.0, float(smp.y.min()) - 2.0
    cols = int((smp.x.max() + 2.0 - x0) / cell) + 1
    rows = int((smp.y.max() + 2.0 - y0) / cell) + 1
    density = np.bincount(((smp.y - y0) / cell).astype(np.int64) * cols
                          + ((smp.x - x0) / cell).astype(np.int64), smp.w,
                          rows * cols).reshape(rows, cols)
    extent = (x0, x0 + cols * cell, y0, y0 + rows * cell)
    span = max(extent[1] - extent[0], extent[3] - extent[2])
    fig, ax = plt.subplots(figsize=(12, 12 * (extent[3] - extent[2]) / max(span, 1) + 1.5),
                           dpi=110)
    ax.imshow(np.log1p(density), origin="lower", extent=extent, cmap="Greys",
              interpolation="nearest")
    for ring in result.junctions:
        r = np.vstack([ring, ring[:1]])
        ax.fill(r[:, 0], r[:, 1], color="tab:orange", alpha=0.25, lw=0)
    cmap = plt.get_cmap("tab10")
    for i, lane in enumerate(result.lanes):
        ring = lane_polygon(lane)
        r = np.vstack([ring, ring[:1]])
        color = cmap(i % 10)
        ax.plot(r[:, 0], r[:, 1], color=color, lw=0.8)
        c = lane.centreline_m
        ax.plot(c[:, 0], c[:, 1], color=color, lw=0.6, ls="--")
        mid = c[len(c) // 2]
        ax.annotate(str(i), mid, fontsize=7, color=color, ha="center", va="center")
        if len(c) > 3:
            a, b = c[-3], c[-1]
            ax.annotate("", b, a, arrowprops={"arrowstyle": "->", "color": color, "lw": 0.8})
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
    return path
