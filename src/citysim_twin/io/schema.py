"""The CitySim trajectory CSV schema: the 48 columns in their official order, and aliases."""

from __future__ import annotations

POINTS: tuple[str, ...] = (
    "carCenter",
    "head",
    "tail",
    "boundingBox1",
    "boundingBox2",
    "boundingBox3",
    "boundingBox4",
)
"""The 7 box points: centre, front-centre, rear-centre, corners 1 FR, 2 RR, 3 RL, 4 FL."""

PIXEL_COLUMNS: tuple[str, ...] = tuple(f"{p}{a}" for p in POINTS for a in "XY")
FEET_COLUMNS: tuple[str, ...] = tuple(f"{p}{a}ft" for p in POINTS for a in "XY")
LATLON_COLUMNS: tuple[str, ...] = tuple(f"{p}{a}" for p in POINTS for a in ("Lat", "Lon"))

CITYSIM_COLUMNS: tuple[str, ...] = (
    ("frameNum", "carId") + PIXEL_COLUMNS + FEET_COLUMNS + LATLON_COLUMNS
    + ("speed", "heading", "course", "laneId")
)
"""The official 48 columns, in file order."""

ALIASES: dict[str, str] = {"carID": "carId", "frameNUM": "frameNum", "laneNumber": "laneId"}
"""Older/raw spellings → official names."""

OPTIONAL_COLUMNS: frozenset[str] = frozenset(LATLON_COLUMNS)
"""Columns a valid file may lack (Lat/Lon exist only at US sites)."""

assert len(CITYSIM_COLUMNS) == 48
