"""How faithful a built net is to its OSM extract: signals, driving side, nothing drivable lost.

:class:`OsmFidelity` is prepared before the build's own import (it runs the reference import,
a bare ``netconvert --osm-files X --tls.guess-signals --junctions.join`` of the same plain copy,
and decides the driving side) and reports on the finished net:

* ``osm_signals_controlled_fraction`` and the lists of :func:`~citysim_twin.network.osm_signals.
  signal_control` (uncontrolled OSM signals by id, with the reason);
* ``tls_programs``, ``junctions_per_program_max``, ``programs_over_several_junctions``;
* ``driving_side``, ``driving_side_source``, ``driving_side_region``;
* ``osm_comparison``: per OSM ``highway`` value the ways in the extract and the edges and
  kilometres in the build and in the reference, junction and program counts of both, and for
  every road type the build does not keep, why (``dropped_types``), so that a user sees that
  nothing drivable vanished (``drivable_types_lost`` lists kept-by-reference types open to cars
  that the build lost; it should be empty).
"""

from __future__ import annotations

import logging
import os
import shutil
import weakref
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

from citysim_twin.network import netconvert as nc
from citysim_twin.network.driving_side import DrivingSide, driving_side
from citysim_twin.network.osm_input import OsmScan
from citysim_twin.network.osm_signals import program_figures, read_net_signals, signal_control

log = logging.getLogger(__name__)

JOIN_OUTPUT = "joined_junctions.xml"
"""File name of the build import's ``--junctions.join-output`` (which OSM nodes form a cluster)."""
REFERENCE = "netconvert --osm-files X --tls.guess-signals --junctions.join"
CAR = "passenger"


@dataclass
class TypeStats:
    """Edges of one road type: count and length [m], and those with a lane open to cars."""

    edges: int = 0
    length_m: float = 0.0
    car_edges: int = 0
    car_length_m: float = 0.0


@dataclass
class NetStats:
    """Per road type (OSM ``highway`` value) statistics of a net, its junction count, its
    programs and which OSM signals it controls."""

    types: dict[str, TypeStats] = field(default_factory=dict)
    junctions: int = 0
    programs: dict = field(default_factory=dict)
    signals: dict = field(default_factory=dict)
    program_kinds: dict[str, set[str]] = field(default_factory=dict)
    """Traffic-light id → road kinds of the edges whose connections it controls."""

    def programs_on(self, kinds: set[str]) -> int:
        """Programs controlling a connection from an edge of one of ``kinds``."""
        return sum(1 for k in self.program_kinds.values() if k & kinds)


def road_kind(edge_type: str | None) -> str:
    """OSM ``highway`` value of a SUMO edge type (``highway.primary`` → ``primary``)."""
    if not edge_type:
        return "(no type)"
    parts = [p.split(".", 1)[1] for p in edge_type.split("|") if p.startswith("highway.")]
    return "|".join(parts) if parts else edge_type


def lane_allows_cars(lane) -> bool:
    """Whether a ``<lane>`` element is open to passenger cars (its allow/disallow lists)."""
    allow, disallow = lane.get("allow"), lane.get("disallow")
    if allow is not None:
        return allow == "all" or CAR in allow.split()
    return disallow is None or CAR not in disallow.split()


def net_stats(net_path: Path, scan: OsmScan, join_output: Path | None = None) -> NetStats:
    """:class:`NetStats` of a net (its signals judged against ``scan``'s OSM signal nodes)."""
    root = etree.parse(str(net_path)).getroot()
    stats = NetStats()
    kind_of: dict[str, str] = {}
    for edge in root.iter("edge"):
        if edge.get("function") == "internal":
            continue
        lanes = list(edge.iter("lane"))
        kind_of[edge.get("id")] = road_kind(edge.get("type"))
        t = stats.types.setdefault(kind_of[edge.get("id")], TypeStats())
        length = max((float(ln.get("length", 0)) for ln in lanes), default=0.0)
        t.edges += 1
        t.length_m += length
        if any(lane_allows_cars(ln) for ln in lanes):
            t.car_edges += 1
            t.car_length_m += length
    stats.junctions = sum(1 for j in root.iter("junction") if j.get("type") != "internal")
    for c in root.iter("connection"):
        tl, kind = c.get("tl"), kind_of.get(c.get("from"))
        if tl is not None and kind is not None:
            stats.program_kinds.setdefault(tl, set()).add(kind)
    signals = read_net_signals(net_path)
    stats.programs = program_figures(net_path, signals)
    kept = {kind for kind, t in stats.types.items() if t.car_edges}
    stats.signals = signal_control(scan.signals, net_path, join_output, net=signals,
                                   kept_kinds=kept)
    return stats


def removed_types(options: list[str]) -> set[str]:
    """Road kinds named in ``--remove-edges.by-type`` of an option list."""
    out: set[str] = set()
    for flag, value in zip(options, options[1:]):
        if flag == "--remove-edges.by-type":
            out |= {road_kind(v) for v in value.split(",")}
    return out


def drop_reason(kind: str, reference: TypeStats | None, removed: set[str]) -> tuple[str, bool]:
    """Why the build has no edge of road kind ``kind``: (reason, whether cars could use it)."""
    if kind in removed:
        return "removed by --remove-edges.by-type (not a public road for cars)", False
    if reference is None or reference.edges == 0:
        return ("netconvert's OSM type map imports no edge for it (also absent from the "
                "reference import)"), False
    if reference.car_edges == 0:
        return ("no lane open to passenger cars in SUMO's OSM type map "
                "(--keep-edges.by-vclass passenger)"), False
    return ("open to cars in the reference import but not in the build (isolated from the "
            "road network: --remove-edges.isolated)"), True


class OsmFidelity:
    """The reference import and the driving side of one extract; :meth:`report` compares.

    The reference import runs in the background (beside the build's own import, which needs no
    more than one core) and is collected by :meth:`report`; :meth:`close` ends it early."""

    def __init__(self, scan: OsmScan, side: DrivingSide, folder: Path,
                 job: nc.BackgroundNetconvert):
        self.scan = scan
        self.side = side
        self._folder = folder
        self._job: nc.BackgroundNetconvert | None = job
        self._reference: NetStats | None = None
        weakref.finalize(self, _stop, job, folder)

    @classmethod
    def prepare(cls, osm_plain: Path, scan: OsmScan, work: Path,
                side: str | None = None, *, what: str) -> OsmFidelity:
        """Start the reference import of the plain copy ``osm_plain`` (in a folder of ``work``
        with its own link to the copy, removed when it is read) and decide the driving side
        (``side`` overrides the table)."""
        side_found = driving_side(*scan.centre, side)
        folder = work / "reference_import"
        folder.mkdir()
        source = folder / "input.osm"
        try:
            os.link(osm_plain, source)  # the build removes its copy once imported
        except OSError:
            shutil.copyfile(osm_plain, source)
        job = nc.BackgroundNetconvert(
            ["--osm-files", source.name, *nc.BARE_OSM_OPTIONS,
             "--output-file", "reference.net.xml"], cwd=folder, what=f"{what} (reference import)")
        return cls(scan, side_found, folder, job)

    @property
    def reference(self) -> NetStats:
        """The reference import's statistics (waits for it)."""
        if self._reference is None:
            job, self._job = self._job, None
            if job is None:
                raise RuntimeError("the reference import was stopped")
            try:
                job.wait()
                self._reference = net_stats(self._folder / "reference.net.xml", self.scan)
            finally:
                _stop(job, self._folder)
        return self._reference

    def close(self) -> None:
        """Stop the reference import if it still runs and remove its folder."""
        if self._job is not None:
            _stop(self._job, self._folder)
            self._job = None

    def import_options(self) -> list[str]:
        """Options the build's import adds: driving side and the junction-join output."""
        return [*nc.DRIVING_SIDE_OPTIONS[self.side.side], "--junctions.join-output", JOIN_OUTPUT]

    def report(self, net_path: Path, join_output: Path | None, options: list[str]) -> dict:
        """The build report's fidelity keys for the finished net (see the module doc)."""
        ours = net_stats(net_path, self.scan, join_output)
        reference = self.reference
        removed = removed_types(options)
        kinds = sorted(set(self.scan.highways) | set(ours.types) | set(reference.types))
        by_type, dropped, lost = {}, {}, []
        for kind in kinds:
            mine, ref = ours.types.get(kind), reference.types.get(kind)
            by_type[kind] = {
                "osm_ways": self.scan.highways.get(kind, 0),
                "edges": mine.edges if mine else 0,
                "reference_edges": ref.edges if ref else 0,
                "km": round(mine.length_m / 1000, 3) if mine else 0.0,
                "reference_km": round(ref.length_m / 1000, 3) if ref else 0.0,
                "reference_km_open_to_cars": round(ref.car_length_m / 1000, 3) if ref else 0.0}
            if mine is None or mine.edges == 0:
                reason, drivable = drop_reason(kind, ref, removed)
                dropped[kind] = reason
                if drivable:
                    lost.append(kind)
        car_ref = sum(t.car_length_m for t in reference.types.values())
        car_ours = sum(t.car_length_m for t in ours.types.values())
        comparison = {
            "reference": REFERENCE,
            "edges_by_type": by_type,
            "dropped_types": dropped,
            "drivable_types_lost": lost,
            "km_open_to_cars": {"build": round(car_ours / 1000, 3),
                                "reference": round(car_ref / 1000, 3)},
            "edges": {"build": sum(t.edges for t in ours.types.values()),
                      "reference": sum(t.edges for t in reference.types.values())},
            "junctions": {"build": ours.junctions, "reference": reference.junctions},
            "tls_programs": {"build": ours.programs["tls_programs"],
                             "reference": reference.programs["tls_programs"],
                             "reference_on_kept_roads": reference.programs_on(
                                 {k for k, t in ours.types.items() if t.car_edges})},
            "osm_signals_controlled_fraction": {
                "build": ours.signals["osm_signals_controlled_fraction"],
                "reference": reference.signals["osm_signals_controlled_fraction"]},
        }
        missing = ours.signals["osm_signals_uncontrolled"]
        if missing:
            log.warning("%d of %d OSM traffic signals are not controlled by a SUMO traffic light "
                        "(OSM ids %s; see osm_signals_uncontrolled in build_report.json)",
                        len(missing), ours.signals["osm_signals"], ", ".join(sorted(missing)))
        if lost:
            log.warning("road types open to cars in a bare netconvert import are missing from the "
                        "build: %s (see osm_comparison in build_report.json)", ", ".join(lost))
        return ours.signals | ours.programs | self.side.describe() | {"osm_comparison": comparison}


def _stop(job: nc.BackgroundNetconvert, folder: Path) -> None:
    """End a reference import (if it runs) and remove its folder."""
    job.stop()
    shutil.rmtree(folder, ignore_errors=True)
