"""Plain OSM builds as faithful as the map: signals kept, driving side, nothing drivable lost, OSM
details (maxspeed, lanes:forward/backward, turn:lanes, oneway=-1, roundabouts) carried.

The two ``handwritten_*`` extracts are hand-written (tests/data/osm/PROVENANCE.md); the others
are real OpenStreetMap extracts. Values are checked on the built ``.net.xml`` itself."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from citysim_twin.cli import main
from citysim_twin.errors import UserInputError
from citysim_twin.network import build_osm_extract, build_site
from citysim_twin.network import netconvert as nc
from citysim_twin.network.driving_side import driving_side, left_hand_region
from citysim_twin.network.netxml import parse_shape
from citysim_twin.network.osm_compare import OsmFidelity
from citysim_twin.network.osm_input import scan_osm
from citysim_twin.network.osm_signals import signal_control
from citysim_twin.scenario import load_scenario

OSM_DIR = Path(__file__).parent / "data" / "osm"
UK = OSM_DIR / "handwritten_uk_staggered_signals.osm"
DETAILS = OSM_DIR / "handwritten_us_osm_details.osm"
EXTRACTS = sorted(p.name for p in OSM_DIR.glob("*.osm*"))
MPH = 0.44704  # m/s per mph
KMH = 1 / 3.6  # m/s per km/h


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> dict[str, tuple[dict, Path]]:
    """Every extract of tests/data/osm built once: name → (report, net file)."""
    out = {}
    for name in EXTRACTS:
        folder = tmp_path_factory.mktemp("osm") / "x"
        report = build_osm_extract(OSM_DIR / name, "x", folder)
        out[name] = (report, folder / "x.net.xml")
    return out


def net_root(path: Path):
    return etree.parse(str(path)).getroot()


def edges_of_way(root, way: str, reverse: bool = False) -> list:
    """The non-internal edges made from OSM way ``way`` (forward, or reverse with ``-``)."""
    out = []
    for e in root.iter("edge"):
        eid = e.get("id")
        if e.get("function") == "internal" or eid.startswith("-") != reverse:
            continue
        if eid.lstrip("-").split("#")[0] == way:
            out.append(e)
    return out


# ---- driving side ------------------------------------------------------------------------------
@pytest.mark.parametrize(("place", "lon", "lat"), [
    ("London", -0.13, 51.51), ("Dublin", -6.26, 53.35), ("Tokyo", 139.69, 35.69),
    ("Sapporo", 141.35, 43.06), ("Mumbai", 72.88, 19.08), ("Dhaka", 90.41, 23.81),
    ("Bangkok", 100.50, 13.75), ("Jakarta", 106.85, -6.21), ("Sydney", 151.21, -33.87),
    ("Auckland", 174.76, -36.85), ("Johannesburg", 28.05, -26.20), ("Nairobi", 36.82, -1.29),
    ("Kingston", -76.79, 18.00), ("Hong Kong", 114.17, 22.30)])
def test_left_hand_places(place, lon, lat):
    side = driving_side(lon, lat)
    assert side.side == "left" and side.region, place
    assert "bundled" in side.source


@pytest.mark.parametrize(("place", "lon", "lat"), [
    ("Calais", 1.86, 50.95), ("Paris", 2.35, 48.86), ("Busan", 129.08, 35.18),
    ("Yuzhno-Sakhalinsk", 142.74, 46.96), ("Taipei", 121.56, 25.03), ("Kabul", 69.21, 34.53),
    ("Yangon", 96.16, 16.87), ("Phnom Penh", 104.92, 11.56), ("Manila", 120.98, 14.60),
    ("Kigali", 30.06, -1.95), ("Luanda", 13.23, -8.84), ("Antananarivo", 47.51, -18.88),
    ("Shenzhen", 114.06, 22.54), ("Miami", -80.19, 25.76), ("Orlando", -81.20, 28.60),
    ("Havana", -82.37, 23.11), ("Caracas", -66.90, 10.49)])
def test_right_hand_places(place, lon, lat):
    assert driving_side(lon, lat).side == "right", place
    assert left_hand_region(lon, lat) is None


def test_the_user_overrides_the_table():
    assert driving_side(-0.13, 51.51, "right").side == "right"
    assert driving_side(-81.2, 28.6, "left").source.startswith("user option")
    with pytest.raises(UserInputError, match="expected 'left' or 'right'"):
        driving_side(0.0, 0.0, "middle")


def _eastbound_north_of_westbound(net: Path) -> bool:
    """Whether the eastbound lane of Oxford Road (OSM way 303, east of the junction) lies north
    of the westbound one (left-hand traffic) [net y]."""
    root = net_root(net)
    east = edges_of_way(root, "303")[0].find("lane")
    west = edges_of_way(root, "303", reverse=True)[0].find("lane")
    return float(parse_shape(east.get("shape"))[:, 1].mean()) > \
        float(parse_shape(west.get("shape"))[:, 1].mean())


def test_a_uk_extract_builds_left_hand(builds):
    report, net = builds[UK.name]
    assert report["driving_side"] == "left"
    assert report["driving_side_region"].startswith("British Isles")
    assert net_root(net).get("lefthand") == "true"
    assert _eastbound_north_of_westbound(net)


def test_righthand_overrides_the_location(tmp_path):
    code = main(["-q", "build", "--osm", str(UK), "--name", "uk", "--righthand",
                 "--out", str(tmp_path)])
    assert code == 0
    report = json.loads((tmp_path / "uk" / "build_report.json").read_text())
    assert report["driving_side"] == "right"
    assert report["driving_side_source"] == "user option (--lefthand/--righthand)"
    net = tmp_path / "uk" / "uk.net.xml"
    assert net_root(net).get("lefthand") is None
    assert not _eastbound_north_of_westbound(net)


def test_lefthand_option_on_a_right_hand_map(tmp_path):
    assert main(["-q", "build", "--osm", str(DETAILS), "--name", "d", "--lefthand",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "d" / "build_report.json").read_text())
    assert report["driving_side"] == "left"
    assert net_root(tmp_path / "d" / "d.net.xml").get("lefthand") == "true"


# ---- signals -----------------------------------------------------------------------------------
def test_the_scan_finds_signal_nodes_and_their_roads():
    signals = {s.id: s for s in scan_osm(UK).signals}
    assert sorted(signals) == ["2", "3", "4"]
    assert signals["2"].tag == "crossing=traffic_signals"
    assert signals["3"].tag == "highway=traffic_signals"
    assert signals["2"].drivable_degree == 2  # mid-way on Oxford Road (the footway not counted)
    assert signals["3"].drivable_degree == 3  # a T junction
    assert not any(s.dead_end for s in signals.values())


@pytest.mark.parametrize("name", EXTRACTS)
def test_every_osm_signal_is_controlled(builds, name):
    report, _ = builds[name]
    assert report["osm_signals_controlled_fraction"] >= 0.98, report["osm_signals_uncontrolled"]
    assert report["osm_signals_controlled"] == report["osm_signals"] - \
        len(report["osm_signals_uncontrolled"])
    # separate intersections keep separate programs: one junction (cluster) per program,
    # and never fewer programs than the bare netconvert import has on the roads the build keeps
    assert report["junctions_per_program_max"] <= 1
    assert report["programs_over_several_junctions"] == {}
    programs = report["osm_comparison"]["tls_programs"]
    assert programs["build"] == report["tls_programs"] >= programs["reference_on_kept_roads"]


def test_staggered_junction_and_crossing_keep_their_own_programs(builds):
    """Two signalised T junctions 30 m apart and a signalised pedestrian crossing: three programs
    (``--tls.join`` made the junctions one program, ``--tls.discard-simple`` dropped the
    crossing)."""
    report, net = builds[UK.name]
    assert report["osm_signals"] == 3 and report["osm_signals_controlled_fraction"] == 1.0
    assert report["osm_signal_junctions"] == {"2": "2", "3": "3", "4": "4"}
    assert sorted(tl.get("id") for tl in net_root(net).iter("tlLogic")) == ["2", "3", "4"]


def test_signal_positions_around_an_intersection_count_as_its_signals(builds):
    """Tempe: seven signal nodes around one joined intersection share its program, the crossing
    signal 2239876816 upstream has its own; the three signals where a way is cut by the extract's
    edge are listed apart, not counted."""
    report, _ = builds["osm2streets_tempe_split.osm"]
    assert sorted(report["osm_signals_at_dead_ends"]) == ["2065989266", "2916726375", "41662587"]
    assert report["osm_signals"] == 9 and report["osm_signals_controlled"] == 9
    at = report["osm_signal_junctions"]
    assert at.pop("2239876816") == "2239876816"
    assert len(at) == 8 and len(set(at.values())) == 1
    assert next(iter(at.values())).startswith("cluster_")
    assert report["tls_programs"] == 2


def test_a_dropped_signal_is_reported_by_its_osm_id(tmp_path):
    """The crossing signal of the UK extract under the old ``--tls.discard-simple``: reported
    uncontrolled, with its id and why."""
    net = tmp_path / "old.net.xml"
    nc.run_netconvert(["--osm-files", str(UK), *nc.OSM_IMPORT_OPTIONS, "--tls.discard-simple",
                       "true", "--junctions.join-output", "j.xml", "--output-file", net.name],
                      cwd=tmp_path, what="uk")
    report = signal_control(scan_osm(UK).signals, net, tmp_path / "j.xml")
    assert sorted(report["osm_signals_uncontrolled"]) == ["2"]
    assert report["osm_signals_uncontrolled"]["2"].startswith("crossing=traffic_signals: ")
    assert "nearest signalised junction 3 at 2" in report["osm_signals_uncontrolled"]["2"]
    assert report["osm_signals_controlled_fraction"] == pytest.approx(2 / 3, abs=1e-4)


def test_signals_on_roads_the_build_drops_are_listed_apart(builds):
    """A signal on a service road (SUMO's type map opens it to no car) and one on a footway are
    not counted; the crossroads' signal is."""
    report, _ = builds[DETAILS.name]
    assert report["osm_signals_off_road"] == {"31": "service", "32": "footway"}
    assert report["osm_signals"] == 1 and report["osm_signal_junctions"] == {"2": "2"}
    programs = report["osm_comparison"]["tls_programs"]  # the bare import signals the driveway
    assert (programs["build"], programs["reference"], programs["reference_on_kept_roads"]) == \
        (1, 2, 1)
    assert {s.id: s.drivable_degree for s in scan_osm(DETAILS).signals} == {"2": 4, "31": 2,
                                                                            "32": 0}


def test_a_ramp_meter_is_a_traffic_light(builds):
    """Pasadena: the signal on a loop ramp (one way in, one out) keeps its traffic light."""
    report, net = builds["us_ca_pasadena_i210_flow_map.osm"]
    assert report["osm_signal_junctions"]["15336477"] == "15336477"
    junction = next(j for j in net_root(net).iter("junction") if j.get("id") == "15336477")
    assert junction.get("type") == "traffic_light"


# ---- nothing drivable lost ---------------------------------------------------------------------
@pytest.mark.parametrize("name", EXTRACTS)
def test_the_comparison_explains_every_dropped_road_type(builds, name):
    report, _ = builds[name]
    comparison = report["osm_comparison"]
    assert comparison["reference"].startswith("netconvert --osm-files")
    assert comparison["drivable_types_lost"] == []
    by_type = comparison["edges_by_type"]
    for kind, row in by_type.items():
        if row["osm_ways"] and row["edges"] == 0:
            assert kind in comparison["dropped_types"], kind
    km = comparison["km_open_to_cars"]
    assert km["build"] >= 0.95 * km["reference"]  # every drivable kilometre is still there
    for kind, row in by_type.items():
        if row["reference_km_open_to_cars"] > 0:
            assert row["km"] >= 0.9 * row["reference_km_open_to_cars"], kind


def test_dropped_types_have_their_reason(builds):
    dropped = builds["us_ca_pasadena_i210_flow_map.osm"][0]["osm_comparison"]["dropped_types"]
    assert set(dropped) == {"footway", "path", "service", "track"}
    assert "--remove-edges.by-type" in dropped["track"]
    assert "--keep-edges.by-vclass passenger" in dropped["footway"]
    assert "--keep-edges.by-vclass passenger" in dropped["service"]


# ---- OSM details -------------------------------------------------------------------------------
def test_maxspeed_in_mph_and_kmh(builds):
    root = net_root(builds[DETAILS.name][1])

    def speed(way: str, reverse: bool = False) -> float:
        lanes = [ln for e in edges_of_way(root, way, reverse) for ln in e.iter("lane")]
        assert lanes, way
        return float(lanes[0].get("speed"))

    assert speed("101") == pytest.approx(30 * MPH, abs=0.01)  # "30 mph"
    assert speed("102") == pytest.approx(50 * KMH, abs=0.01)  # "50" (km/h)
    assert speed("102", reverse=True) == pytest.approx(50 * KMH, abs=0.01)
    assert speed("103", reverse=True) == pytest.approx(35 * MPH, abs=0.01)
    assert speed("104") == pytest.approx(25 * MPH, abs=0.01)
    assert speed("202") == pytest.approx(40 * KMH, abs=0.01)  # "40" on a residential street
    assert speed("200") == pytest.approx(15 * MPH, abs=0.01)  # the roundabout


def test_lanes_forward_backward_and_oneway(builds):
    root = net_root(builds[DETAILS.name][1])

    def lanes(way: str, reverse: bool = False) -> list[int]:
        return [len(e.findall("lane")) for e in edges_of_way(root, way, reverse)]

    assert lanes("101") == [3] and lanes("101", reverse=True) == []  # oneway=yes, lanes=3
    assert lanes("102") == [2] and lanes("102", reverse=True) == [1]  # lanes:forward/backward
    assert lanes("103") == [] and lanes("103", reverse=True) == [1]  # oneway=-1: against the way
    reverse_103 = edges_of_way(root, "103", reverse=True)[0]
    assert (reverse_103.get("from"), reverse_103.get("to")) == ("2", "3")  # N→C drawn, C→N driven
    assert lanes("104") == [1] and lanes("104", reverse=True) == [1]  # two-way, lanes=2


def test_turn_lanes_decide_the_connections(builds):
    """turn:lanes = left|through|through;right on a 3-lane approach (OSM lists lanes left to
    right; SUMO's lane 0 is the rightmost)."""
    root = net_root(builds[DETAILS.name][1])
    dirs: dict[int, set[str]] = {}
    for c in root.iter("connection"):
        if c.get("from") == "101":
            dirs.setdefault(int(c.get("fromLane")), set()).add(c.get("dir"))
    assert dirs == {0: {"s", "r"}, 1: {"s"}, 2: {"l"}}


def test_the_roundabout_is_a_roundabout(builds):
    root = net_root(builds[DETAILS.name][1])
    rounds = root.findall("roundabout")
    assert len(rounds) == 1
    edges = rounds[0].get("edges").split()
    assert len(edges) == 4 and all(e.split("#")[0] == "200" for e in edges)
    assert sorted(rounds[0].get("nodes").split()) == ["100", "102", "104", "106"]
    # counter-clockwise (right-hand traffic): the ring's heading turns left all the way round
    by_id = {e.get("id"): e for e in root.iter("edge")}
    points = np.vstack([parse_shape(by_id[e].find("lane").get("shape")) for e in edges])
    p = points - points.mean(axis=0)
    q = np.roll(p, -1, axis=0)
    area = 0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))  # shoelace, closed ring
    assert area > 0  # positive signed area: counter-clockwise
    assert math.isclose(abs(area), math.pi * 22.0**2, rel_tol=0.35)


# ---- determinism and site builds ---------------------------------------------------------------
def test_plain_builds_are_deterministic(tmp_path):
    a = build_osm_extract(UK, "uk", tmp_path / "a")
    b = build_osm_extract(UK, "uk", tmp_path / "b")
    for name in ("uk.net.xml", "uk.sumocfg"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    drop = ("seconds",)
    assert {k: v for k, v in a.items() if k not in drop} == \
        {k: v for k, v in b.items() if k not in drop}
    assert not (tmp_path / "a" / "joined_junctions.xml").exists()
    assert not (tmp_path / "a" / "reference_import").exists()


def test_the_reference_import_runs_beside_the_build_and_cleans_up(tmp_path):
    plain = tmp_path / "input.osm"
    plain.write_bytes(UK.read_bytes())
    scan = scan_osm(plain)
    fidelity = OsmFidelity.prepare(plain, scan, tmp_path, what="uk")
    plain.unlink()  # as the build does once its own import is done: the reference has its link
    assert fidelity.reference.programs["tls_programs"] == 3
    assert not (tmp_path / "reference_import").exists()
    early = tmp_path / "early"
    early.mkdir()
    second = OsmFidelity.prepare(UK, scan, early, what="uk")
    second.close()  # a build that fails before its report stops the reference import
    assert not (early / "reference_import").exists()
    with pytest.raises(RuntimeError, match="stopped"):
        _ = second.reference


def test_site_import_keeps_its_options():
    assert "--no-turnarounds.tls" in nc.SITE_IMPORT_OPTIONS
    for gone in ("--tls.join", "--tls.discard-simple", "--no-turnarounds.tls"):
        assert gone not in nc.OSM_IMPORT_OPTIONS


@pytest.mark.slow
@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_site_builds_report_their_osm_fidelity(site, tmp_path):
    report = build_site(load_scenario(site), tmp_path / site).report
    assert report["osm_signals_controlled_fraction"] >= 0.98
    assert report["driving_side"] == "right"
    assert report["junctions_per_program_max"] <= 1
    assert report["osm_comparison"]["drivable_types_lost"] == []
    if site == "intersection_a":
        assert report["osm_signals"] == 4 and report["tls_programs"] == 1


def _staggered_t_junctions(path: Path, apart_m: float) -> Path:
    """Two signalised T junctions of two-lane roads ``apart_m`` apart on an east-west road (one
    side road north, one south), written as a small OSM file (hand-made geometry, Orlando)."""
    lat0, lon0 = 28.6, -81.2
    dlon = 1.0 / (111_320.0 * math.cos(math.radians(lat0)))  # degrees per metre east
    dlat = 1.0 / 110_574.0
    nodes = {1: (-200, 0), 2: (0, 0), 3: (apart_m, 0), 4: (apart_m + 200, 0), 5: (0, 150),
             6: (apart_m, -150)}
    xml = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6">']
    for nid, (x, y) in nodes.items():
        tag = '<tag k="highway" v="traffic_signals"/>' if nid in (2, 3) else ""
        xml.append(f'<node id="{nid}" lat="{lat0 + y * dlat:.8f}" lon="{lon0 + x * dlon:.8f}">'
                   f'{tag}</node>')
    for wid, refs in ((10, (1, 2, 3, 4)), (11, (5, 2)), (12, (3, 6))):
        nds = "".join(f'<nd ref="{r}"/>' for r in refs)
        xml.append(f'<way id="{wid}">{nds}<tag k="highway" v="secondary"/>'
                   '<tag k="lanes" v="2"/></way>')
    xml.append("</osm>")
    path.write_text("\n".join(xml), encoding="utf-8")
    return path


@pytest.mark.parametrize("apart_m,programs", [(22.0, 1), (26.0, 2)])
def test_the_junction_join_distance_as_documented(tmp_path, apart_m, programs):
    """docs/methods.md: signalised T junctions 22 m apart are one junction cluster (one program),
    26 m apart are two junctions with a program each; every signal is controlled either way."""
    osm = _staggered_t_junctions(tmp_path / "stagger.osm", apart_m)
    report = build_osm_extract(osm, "stagger", tmp_path / "out")
    logics = list(net_root(tmp_path / "out" / "stagger.net.xml").iter("tlLogic"))
    assert len(logics) == programs
    assert report["osm_signals_controlled_fraction"] == 1.0
