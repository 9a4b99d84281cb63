"""Reading a user's OSM extract: streamed, bounded, checked before netconvert sees it.

:func:`scan_osm` reads an ``.osm`` / ``.osm.gz`` / ``.osm.bz2`` once in chunks through the bounded
decompression of :mod:`citysim_twin.io.compressed` (a decompression bomb is refused, never
written out), parses it incrementally with entities, DTDs and the network off, checks every
node's WGS84 coordinates, counts the ways per ``highway`` value, collects the traffic-signal
nodes (``highway=traffic_signals``, ``crossing=traffic_signals``) and whether a drivable way
passes through each, and optionally writes the plain XML copy netconvert reads.
:func:`check_drivable` refuses an extract without a road a car may
use. Every error is a :class:`~citysim_twin.errors.UserInputError` naming the user's file.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lxml import etree

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.io.compressed import (
    CHUNK_BYTES,
    MAX_RATIO_ENV,
    DecompressionLimits,
    open_bounded,
)

DRIVABLE_HIGHWAYS = frozenset({
    "motorway", "trunk", "primary", "secondary", "tertiary", "unclassified", "residential",
    "living_street", "service", "road", "motorway_link", "trunk_link", "primary_link",
    "secondary_link", "tertiary_link"})
"""OSM ``highway`` values of ways a passenger car may use (what the import keeps)."""

OSM_MAX_RATIO = 50.0
"""Default expansion ratio allowed for a compressed OSM extract: OSM XML is repetitive (bzip2'd
extracts reach 15-30:1, gzip 8-12:1), and an extract is streamed, never held in memory, so only
the staging copy grows; the absolute cap and :data:`MAX_RATIO_ENV` still apply."""


def osm_limits() -> DecompressionLimits:
    """Decompression limits for an OSM extract: the reader's, with :data:`OSM_MAX_RATIO` unless
    the user set :data:`~citysim_twin.io.compressed.MAX_RATIO_ENV`."""
    limits = DecompressionLimits.from_env()
    if MAX_RATIO_ENV in os.environ:
        return limits
    return dataclasses.replace(limits, max_ratio=OSM_MAX_RATIO)


SIGNAL_TAGS = (("highway", "traffic_signals"), ("crossing", "traffic_signals"))
"""OSM node tags that mean a traffic signal (the second on ``highway=crossing`` nodes)."""


@dataclass(frozen=True)
class OsmSignal:
    """A traffic-signal node of the extract: OSM id, WGS84 position [deg], the tag that makes it a
    signal (``highway=traffic_signals`` or ``crossing=traffic_signals``) and its degree in the
    :data:`DRIVABLE_HIGHWAYS` ways: how many drivable way ends meet there (a way passing through
    counts 2, a way ending there 1), and the ``highway`` values of all ways through it."""

    id: str
    lon: float
    lat: float
    tag: str
    drivable_degree: int
    road_kinds: tuple[str, ...] = ()

    @property
    def on_drivable_way(self) -> bool:
        return self.drivable_degree > 0

    @property
    def dead_end(self) -> bool:
        """Only one drivable way ends here (e.g. cut by the extract's edge): no traffic crosses."""
        return self.drivable_degree == 1


@dataclass(frozen=True)
class OsmScan:
    """What one streaming pass over an extract found: node extent [deg], highway counts and the
    traffic-signal nodes."""

    extent: tuple[float, float, float, float]
    """(min lon, min lat, max lon, max lat) of the nodes [deg]."""
    highways: dict[str, int]
    """Ways per ``highway`` value."""
    signals: tuple[OsmSignal, ...] = ()
    """Traffic-signal nodes, sorted by OSM id (numerically when they are numbers)."""
    roundabout_ways: int = 0
    """Drivable ways tagged ``junction=roundabout`` (or ``circular``)."""

    @property
    def centre(self) -> tuple[float, float]:
        """(lon, lat) of the extent's centre [deg]."""
        lon0, lat0, lon1, lat1 = self.extent
        return 0.5 * (lon0 + lon1), 0.5 * (lat0 + lat1)

    @property
    def drivable(self) -> int:
        """Ways with a :data:`DRIVABLE_HIGHWAYS` value."""
        return sum(n for kind, n in self.highways.items() if kind in DRIVABLE_HIGHWAYS)


def node_coordinate(el, key: str, bound: float, source: str) -> float:
    """Attribute ``key`` of the OSM element ``el`` as degrees in [-bound, bound], else raise
    :class:`UserInputError` naming ``source``, the line and the node."""
    text = el.get(key)
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = float("nan")
    if not -bound <= value <= bound:  # also NaN and a missing attribute
        raise UserInputError(
            f"{source}: line {el.sourceline}: node {el.get('id')} has {key}={text!r}, "
            f"outside [-{bound:g}, {bound:g}] degrees")
    return value


def scan_osm(path: Path, copy_to: Path | None = None) -> OsmScan:
    """Stream the extract ``path`` (``.osm``, ``.osm.gz``, ``.osm.bz2``) once, within the bounded
    decompression limits (:mod:`citysim_twin.io.compressed`): check it is OSM XML with WGS84 node
    coordinates, count its highways and, with ``copy_to``, write the plain XML there.

    Raises :class:`UserInputError` naming ``path`` (never the copy)."""
    source = display_path(path)
    parser = etree.XMLPullParser(events=("end",), tag=("node", "way", "relation"),
                                 resolve_entities=False, no_network=True, load_dtd=False,
                                 remove_comments=True, remove_pis=True)
    extent = [np.inf, np.inf, -np.inf, -np.inf]  # running min lon, min lat, max lon, max lat
    highways: dict[str, int] = {}
    signals: dict[str, tuple[float, float, str]] = {}  # OSM node id -> (lon, lat, tag)
    degree: dict[str, int] = {}
    kinds: dict[str, set[str]] = {}
    roundabouts = 0
    root_tag = None

    def consume() -> None:
        nonlocal root_tag, roundabouts
        for _, el in parser.read_events():
            if root_tag is None:
                root_tag = el.getroottree().getroot().tag
            if el.tag == "node":
                lon = node_coordinate(el, "lon", 180.0, source)
                lat = node_coordinate(el, "lat", 90.0, source)
                extent[:] = (min(extent[0], lon), min(extent[1], lat),
                             max(extent[2], lon), max(extent[3], lat))
                tag = signal_tag(el)
                if tag is not None:
                    signals[str(el.get("id"))] = (lon, lat, tag)
            elif el.tag == "way":
                tags = {t.get("k"): t.get("v") for t in el.iterfind("tag")}
                kind = tags.get("highway")
                if kind is not None:
                    highways[kind] = highways.get(kind, 0) + 1
                drivable = kind in DRIVABLE_HIGHWAYS
                roundabouts += drivable and tags.get("junction") in ("roundabout", "circular")
                if signals and kind is not None:
                    refs = [nd.get("ref") for nd in el.iterfind("nd")]
                    for k, ref in enumerate(refs):
                        if ref not in signals:
                            continue
                        kinds.setdefault(ref, set()).add(kind)
                        if drivable:
                            degree[ref] = degree.get(ref, 0) + (1 if k in (0, len(refs) - 1)
                                                                else 2)
            el.clear()
            while el.getprevious() is not None:  # keep the tree flat: memory stays bounded
                del el.getparent()[0]

    out = open(copy_to, "wb") if copy_to is not None else None  # noqa: SIM115 - closed below
    try:
        with open_bounded(path, osm_limits()) as src:
            while chunk := src.read(CHUNK_BYTES):
                if out is not None:
                    out.write(chunk)
                parser.feed(chunk)
                consume()
        root = parser.close()
        consume()
        root_tag = root.tag
    except etree.XMLSyntaxError as exc:
        raise UserInputError(f"{source}: not a readable OSM XML file ({exc})") from None
    finally:
        if out is not None:
            out.close()
    if root_tag != "osm":
        raise UserInputError(f"{source}: not an OSM XML file (root element <{root_tag}>, "
                             "expected <osm>)")
    if extent[0] > extent[2]:
        raise UserInputError(f"{source}: the OSM file has no nodes")
    lon0, lat0, lon1, lat1 = map(float, extent)
    found = tuple(OsmSignal(i, lon, lat, tag, degree.get(i, 0), tuple(sorted(kinds.get(i, ()))))
                  for i, (lon, lat, tag) in sorted(signals.items(), key=lambda kv: osm_id_key(kv[0])))
    return OsmScan((lon0, lat0, lon1, lat1), highways, found, roundabouts)


def signal_tag(el) -> str | None:
    """``"highway=traffic_signals"`` / ``"crossing=traffic_signals"`` when the OSM node ``el`` is
    a traffic signal (:data:`SIGNAL_TAGS`), else None."""
    for t in el.iterfind("tag"):
        kv = (t.get("k"), t.get("v"))
        if kv in SIGNAL_TAGS:
            return f"{kv[0]}={kv[1]}"
    return None


def osm_id_key(osm_id: str) -> tuple[int, int, str]:
    """Sort key of an OSM id: numbers numerically, then anything else as text."""
    try:
        return (0, int(osm_id), "")
    except ValueError:
        return (1, 0, osm_id)


def check_drivable(scan: OsmScan, source: str) -> None:
    """Raise unless the extract has a way a car may drive on (else netconvert loads no edge)."""
    if scan.drivable:
        return
    found = ", ".join(f"{kind} ×{n}" for kind, n in
                      sorted(scan.highways.items(), key=lambda kv: (-kv[1], kv[0])))
    raise UserInputError(f"no drivable roads in {source} (found: {found or 'no highway ways'})")
