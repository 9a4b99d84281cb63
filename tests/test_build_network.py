"""End-to-end network builds with the real netconvert/sumo: targets, determinism, signals,
coverage of real OSM extracts, bad input (clear errors, nothing half-written)."""

from __future__ import annotations

import gzip
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from citysim_twin.cli import main
from citysim_twin.errors import DataValidationError, UserInputError
from citysim_twin.export.osm_buildings import read_buildings
from citysim_twin.network import build_osm_extract, build_site, ensure_network
from citysim_twin.network.tls_check import check_in_subprocess
from citysim_twin.scenario import load_scenario

OSM_DIR = Path(__file__).parent / "data" / "osm"
REPORT_KEYS = {"edges", "junctions", "tls", "lanes_matched_fraction", "lane_offset_mean_m",
               "lane_offset_p95_m", "lane_offset_mean_m_before", "width_error_mean_m",
               "signal_mismatch_steps", "seconds"}


@pytest.fixture(scope="module")
def built_a(tmp_path_factory):
    return build_site(load_scenario("intersection_a"), tmp_path_factory.mktemp("a") / "ia")


@pytest.mark.slow
def test_intersection_a_meets_the_targets_and_replays_the_log(built_a):
    r = built_a.report
    assert REPORT_KEYS <= set(r)
    assert r["tls"] == 1 and r["edges"] > 8
    assert r["lanes_matched_fraction"] >= 0.95
    assert r["lane_offset_mean_m"] <= 0.3 and r["lane_offset_p95_m"] <= 0.75
    assert r["width_error_mean_m"] <= 0.3
    assert r["lane_offset_mean_m_before"] > r["lane_offset_mean_m"]
    assert r["signal_mismatch_steps"] == 0
    assert r["signal_check"]["steps"] >= 60 * 60 * 30
    # every movement column drives at least one link; rights are permissive
    moves = r["signal_mapping"]["movements"]
    for m in ("SBL", "SBT", "WBL", "WBT", "NBL", "NBT", "EBL", "EBT"):
        assert moves.get(m), m
    assert r["fixed_time_plan"]["cycle_s"] == pytest.approx(160.0)
    folder = built_a.folder
    for name in ("intersection_a.net.xml", "intersection_a.tls.add.xml", "intersection_a.sumocfg",
                 "build_report.json", "provenance.json"):
        assert (folder / name).is_file(), name
    prov = json.loads((folder / "provenance.json").read_text())
    assert set(prov["inputs"]) == {"osm", "signal_log", "lanes", "scenario"}
    assert "--proj" in prov["netconvert_options"]
    assert built_a.georef.net_offset != (0.0, 0.0)


@pytest.mark.slow
def test_sumocfg_loads_and_runs_in_sumo(built_a):
    proc = subprocess.run([shutil.which("sumo"), "-c", str(built_a.sumocfg), "--end", "30",
                           "--no-step-log"], check=False, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.slow
def test_the_replay_check_detects_a_wrong_program(built_a, tmp_path):
    from citysim_twin.io.signals import read_signal_log
    from citysim_twin.network.netxml import read_net
    from citysim_twin.network.tls import event_bounds_ms, log_phases, map_links

    scenario = load_scenario("intersection_a")
    log = read_signal_log(scenario.resolve(scenario.section("build")["signal_log"]),
                          scenario.signal_format)
    mapping = map_links(read_net(built_a.net_file), log.movements, scenario.section("build"))
    states = [s for s, _ in log_phases(log, mapping)]
    bounds = event_bounds_ms(log)[:21]
    good = check_in_subprocess(built_a.net_file, built_a.tls_file, states[:20], bounds,
                               mapping.tls_id, 1 / 30)
    assert good["mismatch_steps"] == 0 and good["steps"] > 1000
    # lengthen the first phase by 0.1 s: every later boundary moves
    text = built_a.tls_file.read_text()
    first = text.index('duration="') + len('duration="')
    end = text.index('"', first)
    bad = tmp_path / "bad.tls.add.xml"
    bad.write_text(text[:first] + f"{float(text[first:end]) + 0.1:.3f}" + text[end:])
    broken = check_in_subprocess(built_a.net_file, bad, states[:20], bounds, mapping.tls_id,
                                 1 / 30)
    assert broken["mismatch_steps"] >= 3 * 19  # 3 steps at each of 19 moved boundaries


@pytest.mark.slow
def test_a_log_starting_late_is_replayed_from_its_first_frame(built_a, tmp_path):
    scenario = load_scenario("intersection_a")
    src = scenario.resolve(scenario.section("build")["signal_log"])
    lines = src.read_text().splitlines()
    shifted = [lines[0]] + [f"{int(ln.split(',', 1)[0]) + 907},{ln.split(',', 1)[1]}"
                            for ln in lines[1:40]]
    log = tmp_path / "late-signal.csv"
    log.write_text("\n".join(shifted) + "\n")
    r = build_site(scenario, tmp_path / "late", signal_log=log).report
    assert r["signal_program"]["start_s"] == pytest.approx(907 / 30, abs=1e-3)
    assert r["signal_mismatch_steps"] == 0
    assert r["signal_check_model_step"]["mismatch_steps"] <= 2 * 39  # 0.1 s steps: frame rounding


@pytest.mark.slow
def test_builds_are_deterministic(built_a, tmp_path):
    again = build_site(load_scenario("intersection_a"), tmp_path / "again")
    for name in ("intersection_a.net.xml", "intersection_a.tls.add.xml",
                 "intersection_a.fixed_time.add.xml", "intersection_a.sumocfg"):
        assert (again.folder / name).read_bytes() == (built_a.folder / name).read_bytes(), name


@pytest.mark.slow
def test_expressway_a_meets_the_targets(tmp_path):
    r = build_site(load_scenario("expressway_a"), tmp_path / "ea").report
    assert r["lanes_matched_fraction"] >= 0.95
    assert r["lane_offset_mean_m"] <= 0.3 and r["lane_offset_p95_m"] <= 0.75
    assert r["width_error_mean_m"] <= 0.3
    assert r["tls"] == 0 and r["signal_mismatch_steps"] is None


@pytest.mark.slow
@pytest.mark.parametrize("site", ["freeway_b", "freeway_c"])
def test_freeways_build_from_polygons_alone(site, tmp_path):
    built = build_site(load_scenario(site), tmp_path / site)
    assert built.report["lanes_matched_fraction"] >= 0.9
    assert built.report["edges"] >= 2
    assert (built.folder / "build" / f"{site}.edg.xml").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("osm", sorted(p.name for p in OSM_DIR.glob("*.osm*")))
def test_real_osm_extracts_build_with_signals(osm, tmp_path):
    report = build_osm_extract(OSM_DIR / osm, "x", tmp_path / "x")
    assert report["tls"] > 0 and report["edges"] > 0


@pytest.mark.slow
def test_ensure_network_reuses_an_up_to_date_cached_build():
    first = ensure_network("intersection_a")
    stamp = first.net_file.stat().st_mtime_ns
    second = ensure_network("intersection_a")
    assert second.net_file == first.net_file
    assert second.net_file.stat().st_mtime_ns == stamp
    assert second.georef.net_offset == first.georef.net_offset


# ---- bad input: clear errors, nothing half-written -------------------------------------------
def _untouched(out: Path) -> bool:
    return not out.exists() or not any(p.name.endswith(".net.xml") for p in out.rglob("*"))


def test_osm_not_covering_the_site_is_refused(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(UserInputError, match="does not cover"):
        build_site(load_scenario("intersection_a"), out / "ia",
                   osm=OSM_DIR / "osm2streets_tempe_split.osm")
    assert _untouched(out)
    assert not list(out.glob(".*tmp")) if out.exists() else True


def test_pbf_is_refused_with_a_clear_message(tmp_path, capsys):
    pbf = tmp_path / "x.osm.pbf"
    pbf.write_bytes(b"\x00")
    code = main(["build", "--osm", str(pbf), "--name", "x", "--out", str(tmp_path / "out")])
    assert code == 2
    assert ".osm.pbf is not supported" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def _signal_csv(tmp_path, header, rows):
    path = tmp_path / "signal.csv"
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_signal_log_with_unknown_column_or_gap_is_refused(tmp_path):
    scenario = load_scenario("intersection_a")
    bad_col = _signal_csv(tmp_path, "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT,XBL",
                          ["0,10.0,g,r,r,r,g,r,r,r,r"])
    out = tmp_path / "out" / "ia"
    with pytest.raises(DataValidationError, match="XBL"):
        build_site(scenario, out, signal_log=bad_col)
    assert _untouched(out)
    gap = _signal_csv(tmp_path, "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT",
                      ["0,10.0,g,r,r,r,g,r,r,r", "600,10.0,r,g,r,r,r,g,r,r"])
    with pytest.raises(DataValidationError, match="row 2"):
        build_site(scenario, out, signal_log=gap)
    assert _untouched(out)


def test_polygons_outside_the_frame_are_refused(tmp_path):
    scenario = load_scenario("intersection_a")
    from citysim_twin.io.lanes import load_lane_polygons

    polys = load_lane_polygons(scenario.lanes_path)
    moved = np.empty(len(polys), dtype=object)
    for i, p in enumerate(polys):
        moved[i] = (p + (5000.0 if i == 7 else 0.0)).astype(np.int32).reshape(-1, 1, 2)
    lanes = tmp_path / "lanes.npy"
    np.save(lanes, moved, allow_pickle=True)
    text = scenario.path.read_text()
    text = text.replace('file = "../networks/citysim_lanes/University@AlafayaLanes.npy"',
                        f'file = "{lanes}"')
    root = scenario.path.parent
    text = text.replace('"../networks/', f'"{root.parent}/networks/')
    toml = tmp_path / "intersection_a.toml"
    toml.write_text(text)
    out = tmp_path / "out" / "ia"
    with pytest.raises(UserInputError, match="lane 7"):
        build_site(load_scenario(toml), out)
    assert _untouched(out)


@pytest.mark.slow
def test_cli_build_writes_the_contract_files(tmp_path, capsys):
    code = main(["build", "expressway_a", "--out", str(tmp_path)])
    assert code == 0
    folder = tmp_path / "expressway_a"
    report = json.loads((folder / "build_report.json").read_text())
    assert REPORT_KEYS <= set(report)
    assert "lanes_matched_fraction" in capsys.readouterr().out


@pytest.mark.slow
def test_wrong_lane_count_in_the_extract_is_patched_with_a_pocket(tmp_path):
    import re

    src = Path(load_scenario("intersection_a").section("build")["osm"])
    text = (load_scenario("intersection_a").path.parent / src).read_text()
    i = text.index('<tag k="lanes" v="6"/>')
    j, k = text.rindex("<way ", 0, i), text.index("</way>", i)
    way = re.sub(r'\s*<tag k="turn:lanes" v="[^"]*"/>', "",
                 text[j:k].replace('<tag k="lanes" v="6"/>', '<tag k="lanes" v="4"/>'))
    wrong = tmp_path / "wrong.osm"
    wrong.write_text(text[:j] + way + text[k:])
    r = build_site(load_scenario("intersection_a"), tmp_path / "ia", osm=wrong).report
    changes = r["lane_patch"]["lane_count_changes"]
    assert changes and changes[0]["mapped_lanes"] == 4 and changes[-1]["measured_lanes"] == 6
    assert any(len(c["pocket_splits"]) > 1 for c in changes)  # 4 lanes upstream, 6 in the frame
    assert r["lanes_matched_fraction"] >= 0.95 and r["lane_offset_mean_m"] <= 0.3
    assert r["signal_mismatch_steps"] == 0


@pytest.mark.slow
def test_movement_mapping_overrides_and_right_turn_policy(built_a):
    from citysim_twin.network.netxml import read_net
    from citysim_twin.network.tls import link_states, map_links

    movements = ("SBL", "SBT", "WBL", "WBT", "NBL", "NBT", "EBL", "EBT")
    built = map_links(read_net(built_a.net_file), movements, {})
    # geometry: NB lefts come from the same edge as NB throughs
    assert built_a.report["signal_mapping"]["movements"]["NBL"] == sorted(
        i for i, m in built.movement_of_link.items() if m == "NBL")
    # the right-turn policy on the imported net: the built one turns right in its own channels
    net = read_net(built_a.folder / "build" / "intersection_a.imported.net.xml")
    base = map_links(net, movements, {})
    nbr = [i for i, m in base.movement_of_link.items() if m == "NBR"]
    assert nbr, "the NB approach has a right turn"
    over = map_links(net, movements, {"signal_links": {"NBT": nbr}})
    assert all(over.movement_of_link[i] == "NBT" for i in nbr)
    assert over.describe()["overridden_links"] == nbr
    row_green = np.array(["r", "r", "r", "r", "r", "g", "r", "r"])  # only NBT green
    row_red = np.array(["r", "g", "r", "r", "r", "r", "r", "r"])    # NBT red
    permissive = link_states(base, movements, row_red)
    assert all(permissive[i] == "g" for i in nbr)
    follow = map_links(net, movements, {"rights": "with_through"})
    assert all(link_states(follow, movements, row_red)[i] == "r" for i in nbr)
    assert all(link_states(follow, movements, row_green)[i] == "g" for i in nbr)
    with pytest.raises(UserInputError, match="does not exist"):
        map_links(net, movements, {"signal_links": {"NBL": [999]}})
    with pytest.raises(UserInputError, match="rights"):
        map_links(net, movements, {"rights": "always"})


def test_the_committed_reconstructions_are_what_the_tool_writes():
    from citysim_twin.network.reconstruction import reconstruction_xml

    for site in ("intersection_a", "expressway_a"):
        text, path = reconstruction_xml(site)
        assert path.read_text(encoding="utf-8") == text, site
        assert "RECONSTRUCTION" in text


def test_intersection_without_a_map_asks_for_an_extract(tmp_path):
    with pytest.raises(UserInputError, match="--osm"):
        build_site(load_scenario("intersection_b"), tmp_path / "ib")
    assert not (tmp_path / "ib").exists()


def _drive_every_movement(built, tmp_path, begin_gap_s=20, veh_per_hour=None):
    """Trips from every edge entering the network to every edge leaving it that it connects to;
    returns (trips, inserted, finished, teleports) from sumo's own statistics."""
    from citysim_twin.network.netxml import read_net

    net = read_net(built.net_file)
    targets = set(net.edge_nodes.values())
    froms = {n for n, _ in targets}
    tos = {n for _, n in targets}
    sources = sorted(e for e, (a, _) in net.edge_nodes.items() if a not in tos)
    sinks = sorted(e for e, (_, b) in net.edge_nodes.items() if b not in froms)
    import sumolib

    graph = sumolib.net.readNet(str(built.net_file))
    pairs = [(a, b) for a in sources for b in sinks
             if graph.getShortestPath(graph.getEdge(a), graph.getEdge(b))[0] is not None]
    trips = [f'    <trip id="t{k}" depart="{k * begin_gap_s}" from="{a}" to="{b}"/>'
             for k, (a, b) in enumerate(pairs)]
    if veh_per_hour is not None:  # 30 min of flows on every connection instead of single trips
        trips = [f'    <flow id="f{k}" begin="0" end="1800" vehsPerHour="{veh_per_hour}" '
                 f'from="{a}" to="{b}" departLane="best" departSpeed="max"/>'
                 for k, (a, b) in enumerate(pairs)]
    rou = tmp_path / "trips.rou.xml"
    rou.write_text("<routes>\n" + "\n".join(trips) + "\n</routes>\n")
    stats = tmp_path / "stats.xml"
    add = [str(built.tls_file)] if built.tls_file else []
    cmd = [shutil.which("sumo"), "-n", str(built.net_file), "-r", str(rou),
           "--statistic-output", str(stats), "--no-step-log",
           "--end", str(max(len(trips) * begin_gap_s, 1800) + 900)]
    if add:
        cmd += ["-a", ",".join(add)]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    from lxml import etree
    root = etree.parse(str(stats)).getroot()
    veh = root.find("vehicles")
    tele = root.find("teleports")
    running = int(veh.get("running")) + int(veh.get("waiting"))
    return len(trips), int(veh.get("inserted")), int(veh.get("inserted")) - running, \
        int(tele.get("total"))


@pytest.mark.slow
def test_every_entry_reaches_every_exit_without_teleports(built_a, tmp_path):
    trips, inserted, finished, teleports = _drive_every_movement(built_a, tmp_path)
    assert trips == 12  # 4 approaches x 3 other legs (no U-turns at the signal)
    assert inserted == trips and finished == trips and teleports == 0


@pytest.mark.slow
def test_the_signalised_junction_clears_heavy_traffic(built_a, tmp_path):
    # 12 movements x 250 veh/h for 30 min under the logged signal program
    _, inserted, finished, teleports = _drive_every_movement(built_a, tmp_path, veh_per_hour=250)
    assert inserted == 12 * 125 and finished == inserted and teleports == 0


@pytest.mark.slow
def test_expressway_weaves_are_drivable(tmp_path):
    built = build_site(load_scenario("expressway_a"), tmp_path / "ea")
    trips, inserted, finished, teleports = _drive_every_movement(built, tmp_path, 10)
    assert trips == 8  # per direction: main line and on-ramp to main line and off-ramp
    assert inserted == trips and finished == trips and teleports == 0


@pytest.mark.slow
@pytest.mark.parametrize(("site", "routes"), [("freeway_b", 2), ("freeway_c", 4)])
def test_freeways_are_drivable(site, routes, tmp_path):
    built = build_site(load_scenario(site), tmp_path / site)
    trips, inserted, finished, teleports = _drive_every_movement(built, tmp_path, 10)
    assert trips == routes
    assert inserted == trips and finished == trips and teleports == 0


@pytest.mark.slow
def test_cli_plain_build_of_any_extract(tmp_path, capsys):
    osm = OSM_DIR / "osmnx_West-Oakland.osm.bz2"
    assert main(["build", "--osm", str(osm), "--name", "oakland", "--out", str(tmp_path)]) == 0
    folder = tmp_path / "oakland"
    report = json.loads((folder / "build_report.json").read_text())
    assert report["tls"] > 0 and (folder / "oakland.net.xml").is_file()
    assert "+proj=tmerc" in report["proj4"]
    assert main(["build", "--osm", str(osm), "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_movements_come_from_the_leg_their_name_says(built_a):
    from citysim_twin.network.netxml import read_net

    net = read_net(built_a.net_file)
    lanes = {ln.id: ln for ln in net.lanes}
    ends = {link.link_index: lanes[f"{link.from_edge}_{link.from_lane}"].shape[-1]
            for link in net.links}
    centre = np.mean(list(ends.values()), axis=0)
    expected_side = {"NB": (1, -1), "SB": (1, 1), "EB": (0, -1), "WB": (0, 1)}
    mapping = built_a.report["signal_mapping"]["movements"]
    for movement, links in mapping.items():
        axis, sign = expected_side[movement[:2]]
        for i in links:
            offset = ends[i] - centre
            # northbound traffic arrives from the south (below the centre in net y), etc.
            assert sign * offset[axis] > 5.0, (movement, i, offset)
            assert abs(offset[axis]) > abs(offset[1 - axis]), (movement, i, offset)


def test_building_footprints_reader_checks_coordinates_and_bombs(tmp_path, monkeypatch):
    """The buildings reader (export --osm-buildings) streams through the bounded decompression
    and refuses a node outside WGS84, naming the file (exit 2, not a ValueError)."""
    ring = "".join(f'<nd ref="{i}"/>' for i in (1, 2, 3, 1))
    osm = ('<osm version="0.6"><node id="1" lat="28.0" lon="-81.0"/>'
           '<node id="2" lat="28.0001" lon="-81.0"/><node id="3" lat="28.0" lon="-81.0001"/>'
           f'<way id="9">{ring}<tag k="building" v="yes"/></way></osm>')
    good = tmp_path / "b.osm.gz"
    good.write_bytes(gzip.compress(osm.encode()))
    assert [b.osm_id for b in read_buildings(good)] == ["way/9"]
    bad = tmp_path / "bad.osm"
    bad.write_text(osm.replace('lat="28.0001"', 'lat="1e308"'))
    with pytest.raises(UserInputError, match=r"bad\.osm.*node 2.*lat"):
        read_buildings(bad)
    monkeypatch.setenv("CITYSIM_TWIN_MAX_DECOMPRESSED_BYTES", "100")
    with pytest.raises(UserInputError, match=r"b\.osm\.gz.*decompression bomb"):
        read_buildings(good)
