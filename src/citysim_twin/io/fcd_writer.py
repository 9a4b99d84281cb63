"""Canonical tracks → a SUMO FCD file (``<fcd-export>``), byte-deterministic.

One ``<timestep time="…">`` per frame of the clock (``t`` [s]), in time order; in it one
``<vehicle>`` per road user (``<person>`` for pedestrians), sorted by id, as SUMO's
``--fcd-output`` writes them: ``x``, ``y`` the **front bumper** centre in SUMO network
coordinates (site → local → ``+ netOffset`` through the georeference; SUMO's own FCD
convention), ``angle`` the SUMO angle [deg] (0 = north, clockwise), ``speed`` [m/s], ``type``
the road user's class (``vclass`` column, else ``DEFAULT_VEHTYPE``), ``length``/``width`` [m]
as extra attributes; ``pos``/``lane`` are left out (the recording is not on a network; SUMO
tools treat them as optional). Segments are written one after another with ids
``<segment>_<car_id>`` when there are several.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.fileio import atomic_write_bytes
from citysim_twin.geo import Georeference
from citysim_twin.tracks import front_from_centre

PERSON_CLASSES = frozenset({"pedestrian"})
"""Classes written as ``<person>`` (SUMO's FCD element for persons)."""


def fcd_bytes(tracks: pd.DataFrame, georef: Georeference, *, decimals: int = 2) -> bytes:
    """The FCD XML of ``tracks`` (canonical table, site frame) as bytes."""
    df = tracks
    n = len(df)
    x, y = df["x"].to_numpy(np.float64), df["y"].to_numpy(np.float64)
    heading = df["heading"].to_numpy(np.float64)
    fx, fy = front_from_centre(x, y, heading, df["length"].to_numpy(np.float64))
    sx, sy = georef.site_to_sumo(fx, fy)
    angle = np.mod(np.round(georef.site_heading_to_bearing(heading), 2), 360.0)
    multi = df["segment"].nunique() > 1 if n else False
    car = df["car_id"].to_numpy(np.int64)
    seg = df["segment"].to_numpy(np.int64)
    ids = (np.char.add(np.char.add(seg.astype(str), "_"), car.astype(str)) if multi
           else car.astype(str))
    vclass = (df["vclass"].astype(str).to_numpy() if "vclass" in df.columns
              else np.full(n, "DEFAULT_VEHTYPE", dtype=object))
    t = np.round(df["t"].to_numpy(np.float64), 3)
    order = np.lexsort((car, seg, t))
    fmt = f"{{:.{decimals}f}}"
    buf = io.StringIO()
    buf.write('<?xml version="1.0" encoding="UTF-8"?>\n')
    buf.write('<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
              'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">\n')
    cols = [ids, [fmt.format(v) for v in sx], [fmt.format(v) for v in sy],
            [f"{v:.2f}" for v in angle], vclass,
            [f"{v:.2f}" for v in df["speed"].to_numpy(np.float64)],
            [f"{v:.2f}" for v in df["length"].to_numpy(np.float64)],
            [f"{v:.2f}" for v in df["width"].to_numpy(np.float64)]]
    current = None
    for i in order.tolist():
        if t[i] != current:
            if current is not None:
                buf.write("    </timestep>\n")
            current = t[i]
            buf.write(f'    <timestep time="{t[i]:.2f}">\n')
        tag = "person" if vclass[i] in PERSON_CLASSES else "vehicle"
        buf.write(f'        <{tag} id="{cols[0][i]}" x="{cols[1][i]}" y="{cols[2][i]}" '
                  f'angle="{cols[3][i]}" type="{cols[4][i]}" speed="{cols[5][i]}" '
                  f'length="{cols[6][i]}" width="{cols[7][i]}"/>\n')
    if current is not None:
        buf.write("    </timestep>\n")
    buf.write("</fcd-export>\n")
    return buf.getvalue().encode("utf-8")


def write_fcd(path: str | Path, tracks: pd.DataFrame, georef: Georeference) -> Path:
    """Write ``tracks`` as a SUMO FCD file atomically."""
    return atomic_write_bytes(Path(path), fcd_bytes(tracks, georef))
