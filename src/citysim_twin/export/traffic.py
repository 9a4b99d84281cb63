"""Animated traffic as USD: each vehicle a box of its own size with time-sampled transforms.

Input is a canonical track table (:mod:`citysim_twin.tracks`, site frame) from observation or
simulation. Positions go to the export's local frame through the Georeference; the stage's
``timeCodesPerSecond`` is the data rate, one time code per frame, so nothing is resampled.
Segments (several recording files) are played one after the other. The traffic layer sublayers
the base map, so opening it shows both.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.export.names import escape_prim_name
from citysim_twin.export.usd_stage import StageWriter, set_stage_metadata
from citysim_twin.geo import Georeference

log = logging.getLogger(__name__)

CAR_HEIGHT_M = 1.5
TRUCK_HEIGHT_M = 3.2
TRUCK_LENGTH_M = 7.5
_PALETTE = np.array([
    (0.6, 0.05, 0.05), (0.05, 0.2, 0.6), (0.8, 0.8, 0.8), (0.1, 0.1, 0.1), (0.5, 0.5, 0.55),
    (0.9, 0.6, 0.1), (0.1, 0.45, 0.15), (0.35, 0.2, 0.1),
])


def data_rate(tracks: pd.DataFrame, default: float = 30.0) -> float:
    """Frames per second of a track table (``attrs['fps']``, else from t/frame)."""
    fps = tracks.attrs.get("fps")
    if fps:
        return float(fps)
    sub = tracks[tracks["frame"] > tracks["frame"].min()]
    if len(sub):
        est = np.median((sub["frame"] - tracks["frame"].min())
                        / np.maximum(sub["t"] - tracks["t"].min(), 1e-9))
        if np.isfinite(est) and est > 0:
            return float(round(est, 6))
    return default


def write_traffic_stage(
    tracks: pd.DataFrame, georef: Georeference, path: Path, base_map: str, georef_info: dict,
) -> dict:
    """Write the animated traffic layer to ``path`` (sublayering ``base_map`` unless empty);
    returns counts (vehicles, samples, fps)."""
    from pxr import Gf, Sdf, Vt  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    for col in ("frame", "segment", "track_id", "x", "y", "heading", "length", "width"):
        if col not in tracks.columns:
            raise UserInputError(f"tracks lack column '{col}' (expected the canonical track table)")
    if tracks.empty:
        raise UserInputError("the track table is empty: nothing to animate")
    fps = data_rate(tracks)
    finite = np.isfinite(tracks[["x", "y", "heading"]].to_numpy(float)).all(axis=1)
    if not finite.any():
        raise UserInputError("no track row has a finite position and heading: nothing to animate")
    if not finite.all():
        log.warning("%d track row(s) without a finite position/heading skipped", int((~finite).sum()))
    df = tracks[finite].sort_values(["segment", "track_id", "frame"], kind="stable")
    # segments one after the other on one clock [frames]
    seg_span = df.groupby("segment")["frame"].agg(["min", "max"])
    seg_start = (seg_span["max"] - seg_span["min"] + 1).cumsum().shift(fill_value=0) - seg_span["min"]
    code = df["frame"].to_numpy(np.int64) + seg_start.loc[df["segment"]].to_numpy(np.int64)
    e, n = georef.site_to_local(df["x"].to_numpy(), df["y"].to_numpy())
    yaw_deg = np.degrees(df["heading"].to_numpy() + georef.rotation_rad)
    ids = df["track_id"].to_numpy()
    cuts = np.flatnonzero(np.diff(ids)) + 1
    bounds = np.concatenate([[0], cuts, [len(ids)]])

    layer = Sdf.Layer.CreateNew(str(path))
    with Sdf.ChangeBlock():
        w = StageWriter(layer)
        set_stage_metadata(layer, georef_info)
        if base_map:
            layer.subLayerPaths.append(base_map)
        layer.framesPerSecond = fps
        layer.timeCodesPerSecond = fps
        layer.startTimeCode = float(code.min())
        layer.endTimeCode = float(code.max())
        w.prim("/World", "Xform", kind="assembly")
        t = w.prim("/World/Traffic", "Xform")
        w.attr(t, "citysim:synthetic", "Bool", bool(tracks.attrs.get("synthetic", False)), custom=True)
        w.attr(t, "citysim:source", "String", str(tracks.attrs.get("source", "")), custom=True)
        w.attr(t, "citysim:dataRateHz", "Double", fps, custom=True)
        for a, b in zip(bounds[:-1], bounds[1:]):
            tid = int(ids[a])
            length = float(np.nanmedian(df["length"].to_numpy()[a:b]))
            width = float(np.nanmedian(df["width"].to_numpy()[a:b]))
            if not (math.isfinite(length) and math.isfinite(width)) or length <= 0 or width <= 0:
                length, width = 4.5, 1.8
            height = TRUCK_HEIGHT_M if length >= TRUCK_LENGTH_M else CAR_HEIGHT_M
            vpath = f"/World/Traffic/{escape_prim_name(f'veh_{tid}')}"
            v = w.prim(vpath, "Cube", api=["SemanticsLabelsAPI:class"])
            w.attr(v, "size", "Double", 1.0)
            w.attr(v, "extent", "Float3Array", Vt.Vec3fArray([Gf.Vec3f(-0.5), Gf.Vec3f(0.5)]))
            w.attr(v, "semantics:labels:class", "TokenArray", Vt.TokenArray(["vehicle"]))
            w.attr(v, "primvars:displayColor", "Color3fArray",
                   Vt.Vec3fArray([Gf.Vec3f(*map(float, _PALETTE[tid % len(_PALETTE)]))]),
                   interpolation="constant")
            w.attr(v, "citysim:trackId", "Int64", tid, custom=True)
            w.attr(v, "xformOp:scale", "Float3", Gf.Vec3f(length, width, height))
            tr = w.attr(v, "xformOp:translate", "Double3", None)
            rz = w.attr(v, "xformOp:rotateZ", "Float", None)
            w.attr(v, "xformOpOrder", "TokenArray",
                   Vt.TokenArray(["xformOp:translate", "xformOp:rotateZ", "xformOp:scale"]), uniform=True)
            vis = w.attr(v, "visibility", "Token", None)
            for k in range(a, b):
                c = float(code[k])
                layer.SetTimeSample(tr.path, c, Gf.Vec3d(float(e[k]), float(n[k]), height / 2))
                layer.SetTimeSample(rz.path, c, float(yaw_deg[k]))
            first, last = float(code[a]), float(code[b - 1])
            layer.SetTimeSample(vis.path, first - 1, "invisible")
            layer.SetTimeSample(vis.path, first, "inherited")
            layer.SetTimeSample(vis.path, last + 1, "invisible")
    layer.Save()
    return {"vehicles": len(bounds) - 1, "samples": int(len(df)), "fps": fps}
