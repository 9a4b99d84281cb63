"""Building footprints and heights from an OpenStreetMap extract (.osm, .osm.gz, .osm.bz2).

Closed ways tagged ``building=*`` (and ``type=multipolygon`` relations with closed outer/inner
member ways) become footprints in WGS84. Height [m]: the ``height`` tag (metres, or feet with
``'``/``ft``), else ``building:levels`` × :data:`LEVEL_HEIGHT_M` (+ ``roof:levels``), else
:data:`DEFAULT_HEIGHT_M`. ``min_height`` lifts the base.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

from lxml import etree

from citysim_twin.errors import UserInputError
from citysim_twin.io.compressed import open_bounded
from citysim_twin.network.osm_input import node_coordinate, osm_limits

log = logging.getLogger(__name__)

LEVEL_HEIGHT_M = 3.0
DEFAULT_HEIGHT_M = 6.0
_NUMBER = re.compile(r"^\s*([0-9]+(?:\.[0-9]+)?)\s*(m|ft|')?\s*$")


@dataclass(frozen=True)
class Building:
    """One footprint: ``osm_id`` like ``way/123``; ``outer``/``holes`` as [(lon, lat), ...] [deg];
    ``height_m`` top above ground, ``base_m`` bottom above ground [m]; ``kind`` = building tag."""

    osm_id: str
    outer: list[tuple[float, float]]
    holes: list[list[tuple[float, float]]]
    height_m: float
    base_m: float
    kind: str


def parse_length_m(text: str | None) -> float | None:
    """An OSM length tag in metres (``"12"``, ``"12.5 m"``, ``"40 ft"``, ``"40'"``), or None."""
    if not text:
        return None
    m = _NUMBER.match(text)
    if not m:
        return None
    value = float(m.group(1))
    return value * 0.3048 if m.group(2) in ("ft", "'") else value


def building_height(tags: dict[str, str]) -> tuple[float, float]:
    """(height, base) [m] from OSM tags, see the module docstring."""
    height = parse_length_m(tags.get("height"))
    if height is None:
        try:
            levels = float(tags.get("building:levels", "nan")) + float(tags.get("roof:levels", 0))
        except ValueError:
            levels = float("nan")
        height = levels * LEVEL_HEIGHT_M if levels == levels and levels > 0 else DEFAULT_HEIGHT_M
    base = parse_length_m(tags.get("min_height")) or 0.0
    return height, min(base, height - 0.5) if height > 0.5 else 0.0


def read_buildings(osm_file: str | Path) -> list[Building]:
    """All building footprints of ``osm_file`` (sorted by OSM id for deterministic output)."""
    path = Path(osm_file)
    if not path.is_file():
        raise UserInputError(f"{path}: OSM file not found")
    nodes: dict[str, tuple[float, float]] = {}
    ways: dict[str, list[str]] = {}
    building_ways: dict[str, dict[str, str]] = {}
    relations: list[tuple[str, dict[str, str], list[tuple[str, str]]]] = []
    try:
        with open_bounded(path, osm_limits()) as fh:  # a decompression bomb is refused (exit 2)
            for _, el in etree.iterparse(fh, events=("end",), tag=("node", "way", "relation"),
                                         resolve_entities=False, no_network=True,
                                         load_dtd=False):
                tags = {t.get("k"): t.get("v") for t in el.iterfind("tag")}
                if el.tag == "node":
                    nodes[el.get("id")] = (node_coordinate(el, "lon", 180.0, str(path)),
                                           node_coordinate(el, "lat", 90.0, str(path)))
                elif el.tag == "way":
                    ways[el.get("id")] = [nd.get("ref") for nd in el.iterfind("nd")]
                    if "building" in tags:
                        building_ways[el.get("id")] = tags
                elif tags.get("type") == "multipolygon" and "building" in tags:
                    members = [
                        (m.get("ref"), m.get("role", "")) for m in el.iterfind("member")
                        if m.get("type") == "way"
                    ]
                    relations.append((el.get("id"), tags, members))
                el.clear()
    except (etree.XMLSyntaxError, OSError, EOFError) as exc:
        raise UserInputError(f"{path}: not a readable OSM XML file ({exc})") from None

    def ring(way_id: str) -> list[tuple[float, float]] | None:
        refs = ways.get(way_id)
        if not refs or len(refs) < 4 or refs[0] != refs[-1] or any(r not in nodes for r in refs):
            return None
        return [nodes[r] for r in refs]

    out: list[Building] = []
    for wid, tags in building_ways.items():
        outer = ring(wid)
        if outer is None:
            continue
        h, b = building_height(tags)
        out.append(Building(f"way/{wid}", outer, [], h, b, tags["building"]))
    for rid, tags, members in relations:
        outers = [r for r in (ring(w) for w, role in members if role == "outer") if r]
        holes = [r for r in (ring(w) for w, role in members if role == "inner") if r]
        h, b = building_height(tags)
        for k, outer in enumerate(outers):
            out.append(Building(f"relation/{rid}/{k}", outer, holes if k == 0 else [], h, b,
                                tags["building"]))
    out.sort(key=lambda bld: bld.osm_id)
    log.debug("%s: %d buildings", path, len(out))
    return out
