"""Which side of the road traffic drives on, from a map's location.

A small bundled table (``data/left_hand_traffic.json``, simplified hand-drawn outlines of the
countries and territories that drive on the left, see ``data/PROVENANCE.md``) is looked up with the
centre of the extract. Everywhere else traffic drives on the right. The outlines are coarse (tens
of km near land borders): the user overrides with ``--lefthand`` / ``--righthand``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from shapely.geometry import Point, Polygon
from shapely.prepared import prep

from citysim_twin.errors import UserInputError

SIDES = ("left", "right")
TABLE = "left_hand_traffic.json"


@dataclass(frozen=True)
class DrivingSide:
    """``side`` (``"left"``/``"right"``), where it came from (``source``) and, when the table
    decided it, the ``region`` of the table it fell in (None: outside every left-hand region)."""

    side: str
    source: str
    region: str | None = None

    @property
    def lefthand(self) -> bool:
        return self.side == "left"

    def describe(self) -> dict:
        return {"driving_side": self.side, "driving_side_source": self.source,
                "driving_side_region": self.region}


@lru_cache(maxsize=1)
def _regions() -> tuple[tuple[str, object], ...]:
    text = resources.files("citysim_twin.network").joinpath("data", TABLE).read_text("utf-8")
    table = json.loads(text)["regions"]
    return tuple((name, prep(Polygon(ring))) for name, ring in sorted(table.items()))


def left_hand_region(lon: float, lat: float) -> str | None:
    """The table's left-hand region containing (lon, lat) [deg], or None."""
    point = Point(float(lon), float(lat))
    for name, region in _regions():
        if region.covers(point):  # type: ignore[attr-defined]
            return name
    return None


def driving_side(lon: float, lat: float, override: str | None = None) -> DrivingSide:
    """The driving side at (lon, lat) [deg]; ``override`` ("left"/"right", from the user) wins."""
    if override is not None:
        if override not in SIDES:
            raise UserInputError(f"driving side {override!r}: expected 'left' or 'right'")
        return DrivingSide(override, "user option (--lefthand/--righthand)")
    region = left_hand_region(lon, lat)
    where = f"extract centre {lat:.4f}, {lon:.4f}"
    if region is not None:
        return DrivingSide("left", f"bundled left-hand-traffic table ({where})", region)
    return DrivingSide("right", f"bundled left-hand-traffic table ({where}: no left-hand region)")
