"""Signal readers: every format of tests/data/signals gives the same timeline as the truth, the
format is recognised from the file, and bad input is refused naming file, row and column."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from citysim_twin.errors import DataValidationError, ScenarioError, UserInputError
from citysim_twin.io.signals import (
    SignalLog,
    detect_signal_format,
    read_signal_log,
    read_signals,
    write_signal_log,
)
from citysim_twin.io.signals.timeline import Interval, Timeline
from citysim_twin.network.signal_plan import INTERSECTION_A_PLAN, dual_ring_log
from citysim_twin.paths import scenarios_dir
from citysim_twin.scenario import SignalFormat, load_scenario
from citysim_twin.scenario.load import parse_scenario
from citysim_twin.scenario.sections import NemaMapping

DATA = Path(__file__).parent / "data" / "signals"
TRUTH = json.loads((DATA / "actuated_truth.json").read_text())
ATSPM_FORMAT = SignalFormat(nema=NemaMapping(phases=TRUTH["nema_phases"],
                                             overlaps=TRUTH["nema_overlaps"], device="1042"))
HEADER = "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n"


@pytest.fixture(scope="module")
def truth() -> SignalLog:
    return read_signal_log(DATA / "actuated-citysim-signal.csv")


def _same(a: SignalLog, b: SignalLog) -> bool:
    return len(a) == len(b) and bool((a.start_frame == b.start_frame).all()
                                     and (a.states == b.states).all())


@pytest.mark.parametrize(("name", "fmt", "kind"), [
    ("atspm_actuated.csv", ATSPM_FORMAT, "atspm"),
    ("atspm_actuated.parquet", ATSPM_FORMAT, "atspm"),
    ("sind_traffic_lights.csv", SignalFormat(lights=TRUTH["sind_lights"]), "state_changes"),
    ("state_changes_generic.csv", SignalFormat(lights=TRUTH["generic_lights"]), "state_changes"),
])
def test_every_log_format_gives_the_true_timeline(truth, name, fmt, kind):
    assert detect_signal_format(DATA / name) == kind
    source = read_signals(DATA / name, fmt)
    assert source.signal_source == kind and not source.is_plan
    assert _same(source.log, truth)


def test_atspm_notes_count_what_was_ignored():
    notes = read_signals(DATA / "atspm_actuated.csv", ATSPM_FORMAT).notes
    assert notes["device"] == "1042"
    assert {"21", "22", "23", "81", "82", "131", "150", "151"} <= set(notes["ignored_codes"])
    assert notes["coordination_pattern_changes"] == 1
    assert notes["unused_phases"] == [7]  # EBL follows overlap A, not phase 7


def test_atspm_with_two_controllers_needs_a_device():
    with pytest.raises(DataValidationError, match="2 controllers.*device") as err:
        read_signals(DATA / "atspm_actuated.csv", SignalFormat(nema=NemaMapping(
            phases=TRUTH["nema_phases"], overlaps=TRUTH["nema_overlaps"])))
    assert err.value.problems[0].column == "SignalID"


def test_utdf_plan_is_the_dual_ring_plan():
    source = read_signals(DATA / "utdf_intersection_a.csv")
    assert source.format == "utdf" and source.is_plan
    plan = dual_ring_log(INTERSECTION_A_PLAN, 22)
    n = len(plan)
    assert _same(SignalLog(source.log.start_frame[:n], source.log.duration_s[:n],
                           states=source.log.states[:n]), plan)
    assert source.log.describe()["duration_s"] == pytest.approx(3600.0)
    assert source.notes["cycle_s"] == 160.0
    assert source.notes["phases"]["2"] == {"movement": "SBT", "min_green_s": 5.0,
                                           "yellow_s": 4.5, "all_red_s": 1.5, "split_s": 66.0}


def test_sumo_tllogic_through_a_link_mapping(tmp_path):
    links = {0: "SBL", 1: "SBT", 2: "SBT", 3: "WBL", 4: "WBT", 5: "NBL", 6: "NBT", 7: "EBL",
             8: "EBT", 9: "NBR"}
    xml = tmp_path / "plan.add.xml"
    xml.write_text('<additional><tlLogic id="J1" type="static" programID="p" offset="10">'
                   '<phase duration="30" state="rGGrrrGrrg"/><phase duration="4" state="ryyrrryrrg"/>'
                   '<phase duration="26" state="rrrrGrrrGg"/><phase duration="4" state="rrrryrrryg"/>'
                   "</tlLogic></additional>")
    assert detect_signal_format(xml) == "sumo"
    with pytest.raises(UserInputError, match="network's links"):
        read_signals(xml)
    log = read_signals(xml, movement_of_link=links, tls_id="J1").log
    assert log.describe()["duration_s"] == pytest.approx(3600.0)
    # offset 10 s: at t = 0 the program is 50 s into its 64 s cycle (third phase, E/W green)
    assert "".join(log.state_at(0)) == "rrrgrrrg"
    assert "".join(log.state_at(int(15 * 30))) == "rgrrrgrr"
    bad = tmp_path / "bad.add.xml"
    bad.write_text('<additional><tlLogic id="J1" programID="p"><phase duration="30" '
                   'state="rGrrrrGrrg"/></tlLogic></additional>')
    with pytest.raises(DataValidationError, match=r"row 1, column 'state\[\[1, 2\]\]'.*disagree"):
        read_signals(bad, movement_of_link=links, tls_id="J1")


def test_format_can_be_named(tmp_path):
    generic = DATA / "state_changes_generic.csv"
    renamed = tmp_path / "lights.txt"
    renamed.write_bytes(generic.read_bytes())
    source = read_signals(renamed, SignalFormat(lights=TRUTH["generic_lights"]),
                          format_name="state_changes")
    assert source.format == "state_changes"
    with pytest.raises(UserInputError, match="--signal-format 'bogus'"):
        read_signals(renamed, format_name="bogus")


# ---- bad input: file, row and column named ----------------------------------------------------
def _problems(exc: pytest.ExceptionInfo) -> set[tuple[int | None, str | None]]:
    return {(p.row, p.column) for p in exc.value.problems}


def test_citysim_header_only_and_absurd_duration(tmp_path):
    only = tmp_path / "only-header.csv"
    only.write_text(HEADER)
    with pytest.raises(DataValidationError, match="no signal event after the header"):
        read_signal_log(only)
    huge = tmp_path / "huge.csv"
    huge.write_text(HEADER + "0,999999999,r,r,r,r,r,r,r,r\n")
    with pytest.raises(DataValidationError, match="longer than the longest") as err:
        read_signal_log(huge)
    assert _problems(err) == {(1, "eventDuration")}


def test_citysim_conflicting_greens(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text(HEADER + "0,10,r,g,r,r,r,r,r,r\n300,10,r,g,r,g,r,r,r,r\n")
    with pytest.raises(DataValidationError, match="conflicting greens: SBT and WBT") as err:
        read_signal_log(path)
    assert _problems(err) == {(2, "WBT")}


def test_atspm_bad_codes_parameters_and_order(tmp_path):
    path = tmp_path / "events.csv"
    path.write_text("SignalID,Timestamp,EventCode,EventParam\n"
                    "7,2024-05-01 07:00:00.0,1,2\n"
                    "7,2024-05-01 07:00:01.0,300,2\n"
                    "7,2024-05-01 07:00:02.0,8,x\n"
                    "7,2024-05-01 07:00:01.5,8,2\n"
                    "7,not a time,10,2\n")
    with pytest.raises(DataValidationError) as err:
        read_signals(path)
    assert _problems(err) >= {(2, "EventCode"), (3, "EventParam"), (5, "Timestamp")}
    assert (4, "Timestamp") not in _problems(err)  # out of order is sorted, not refused


def test_atspm_phase_without_events_and_conflict(tmp_path):
    path = tmp_path / "events.csv"
    rows = ["Timestamp,EventCode,EventParam", "0.0,1,2"] + \
        [f"0.0,10,{p}" for p in (1, 3, 5, 6, 7, 8)] + ["1.0,1,4", "30.0,8,2"]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(DataValidationError, match="conflicting greens: SBT and WBT") as err:
        read_signals(path)
    assert err.value.problems[0].column == "EventParam (phase 4)"
    short = tmp_path / "short.csv"
    short.write_text("Timestamp,EventCode,EventParam\n0.0,1,2\n5.0,8,2\n")
    with pytest.raises(DataValidationError, match="movement NBL has no state") as err:
        read_signals(short)
    assert "EventParam (phase 1)" in {p.column for p in err.value.problems}


def test_state_changes_bad_state_and_missing_light(tmp_path):
    path = tmp_path / "lights.csv"
    path.write_text("time,light1,light2,light3,light4,light5,light6,light7,light8\n"
                    "0,red,red,red,red,red,red,red,red\n"
                    "5,red,purple,red,red,red,red,red,red\n"
                    "9,red,red,red,red,red,red,red,red\n")
    fmt = SignalFormat(lights=TRUTH["generic_lights"])
    with pytest.raises(DataValidationError, match="unknown signal state 'purple'") as err:
        read_signals(path, fmt)
    assert _problems(err) == {(2, "light2")}
    with pytest.raises(DataValidationError, match="missing light column") as err:
        read_signals(path)  # default: one column per movement name
    assert ("SBL" in {p.column for p in err.value.problems})


def test_utdf_bad_rings_and_cycle(tmp_path):
    text = (DATA / "utdf_intersection_a.csv").read_text()
    bad = tmp_path / "bad.csv"
    bad.write_text(text.replace("Cycle Length,1,160", "Cycle Length,1,150"))
    with pytest.raises(DataValidationError, match="Cycle Length 150 s but the rings") as err:
        read_signals(bad)
    line = text.splitlines().index("Cycle Length,1,160") + 1
    assert _problems(err) == {(line, "DATA")}
    rings = tmp_path / "rings.csv"
    rings.write_text(text.replace("MaxGreen,1,18,60", "MaxGreen,1,18,50"))
    with pytest.raises(DataValidationError, match="barrier 1: ring lengths differ"):
        read_signals(rings)
    short = tmp_path / "short.csv"
    short.write_text(text.replace("MinGreen,1,5,5", "MinGreen,1,5,70"))
    with pytest.raises(DataValidationError, match="phase 2 .SBT.: green 60 s .* below its "
                       "MinGreen 70") as err:
        read_signals(short)
    assert {p.column for p in err.value.problems} == {"D2"}


def test_confidence_column_round_trip_is_an_inferred_source(tmp_path):
    log = SignalLog([0, 300], [10.0, 5.0], states=[list("rgrrrgrr"), list("ryrrryrr")],
                    confidence=[0.9, 0.4])
    path = write_signal_log(tmp_path / "inferred-signal.csv", log)
    assert path.read_text().splitlines()[0].endswith(",confidence")
    back = read_signals(path)
    np.testing.assert_allclose(back.log.confidence, [0.9, 0.4])
    assert back.signal_source == "inferred"
    assert read_signals(DATA / "actuated-citysim-signal.csv").signal_source == "citysim"
    named = tmp_path / "IntersectionA-01-signal-inferred.csv"  # as `signals infer` names it
    named.write_text((DATA / "actuated-citysim-signal.csv").read_text())
    assert read_signals(named).signal_source == "inferred"
    path.write_text(path.read_text().replace(",0.4", ",1.7"))
    with pytest.raises(DataValidationError, match="not a confidence") as err:
        read_signals(path)
    assert _problems(err) == {(2, "confidence")}


def test_timeline_checks_continuity():
    tl = Timeline(("NBT",), {"NBT": [Interval(0, 10, "g", 1), Interval(12, 20, "r", 2)]}, "t.csv")
    problems = tl.problems()
    assert [(p.row, p.column) for p in problems] == [(2, "NBT")]
    assert "starts at 12.000 s but the previous one ends at 10.000 s" in problems[0].message


def test_scenario_mapping_is_checked_against_the_movements():
    raw = dict(load_scenario("intersection_a").raw)
    raw["signals"] = dict(raw["signals"], lights={"Traffic light 1": "XXL"},
                          nema={"phases": {"2": "NBX"}, "overlaps": {"17": "EBL"}})
    with pytest.raises(ScenarioError) as err:
        parse_scenario(scenarios_dir() / "intersection_a.toml", raw)
    text = str(err.value)
    assert "[signals] lights.Traffic light 1" in text and "'XXL'" in text
    assert "nema.phases.2" in text and "nema.overlaps.17" in text
    # custom movement names keep the (unused) NEMA defaults valid
    raw["signals"] = {"movements": list("abcdefgh"), "columns": list("abcdefgh")}
    assert parse_scenario(scenarios_dir() / "intersection_a.toml", raw).signal_format


def _shuffled(path: Path, out: Path, seed: int, duplicate: int | None = None) -> Path:
    """``path``'s data rows in a seeded random order (SYNTHETIC disorder), optionally with data
    row ``duplicate`` written twice; the header stays first."""
    header, *rows = path.read_text().splitlines()
    if duplicate is not None:
        rows.append(rows[duplicate])
    order = np.random.default_rng(seed).permutation(len(rows))
    out.write_text("\n".join([header, *(rows[i] for i in order)]) + "\n")
    return out


@pytest.mark.parametrize("seed", [1, 7])
def test_citysim_rows_out_of_order_are_sorted_and_said(truth, tmp_path, caplog, seed):
    path = _shuffled(DATA / "actuated-citysim-signal.csv", tmp_path / "shuffled-signal.csv", seed,
                     duplicate=3)
    with caplog.at_level("WARNING"):
        log = read_signal_log(path)
    assert _same(log, truth)
    assert "out of time order, sorted by time" in caplog.text
    assert "1 repeated signal event(s)" in caplog.text


def test_citysim_rows_at_one_start_with_other_states_name_both_rows(tmp_path):
    path = tmp_path / "tie-signal.csv"
    path.write_text(HEADER + "300,10,r,r,r,g,r,r,r,g\n0,10,r,g,r,r,r,g,r,r\n"
                    "300,10,r,r,r,y,r,r,r,g\n")
    with pytest.raises(DataValidationError, match="'g' in row 1 and 'y' in row 3") as err:
        read_signal_log(path)
    assert _problems(err) == {(3, "WBT")}
    longer = tmp_path / "tie-duration-signal.csv"
    longer.write_text(HEADER + "0,10,r,g,r,r,r,g,r,r\n0,12,r,g,r,r,r,g,r,r\n")
    with pytest.raises(DataValidationError, match="rows? 1 and .* row 2") as err:
        read_signal_log(longer)
    assert _problems(err) == {(2, "eventDuration")}


@pytest.mark.parametrize(("name", "fmt"), [
    ("atspm_actuated.csv", ATSPM_FORMAT),
    ("sind_traffic_lights.csv", SignalFormat(lights=TRUTH["sind_lights"])),
    ("state_changes_generic.csv", SignalFormat(lights=TRUTH["generic_lights"])),
])
@pytest.mark.parametrize("seed", [2, 5])
def test_event_logs_out_of_order_give_the_true_timeline(truth, tmp_path, caplog, name, fmt,
                                                        seed):
    """ATSPM records (ties at one tenth of a second: the shuffle reorders them too) and
    state-change rows in any order."""
    path = _shuffled(DATA / name, tmp_path / name, seed)
    with caplog.at_level("WARNING"):
        source = read_signals(path, fmt)
    assert _same(source.log, truth)
    assert "out of time order, sorted by time" in caplog.text


def test_atspm_parquet_out_of_order(truth, tmp_path):
    import pandas as pd
    table = pd.read_parquet(DATA / "atspm_actuated.parquet")
    table.sample(frac=1.0, random_state=3).to_parquet(tmp_path / "events.parquet")
    assert _same(read_signals(tmp_path / "events.parquet", ATSPM_FORMAT).log, truth)


def test_atspm_one_phase_two_states_at_one_instant_names_both_rows(tmp_path):
    rows = ["Timestamp,EventCode,EventParam"] + [f"0.0,10,{p}" for p in (1, 3, 4, 5, 7, 8)] + \
        ["0.0,1,6", "0.0,1,2", "5.0,8,2", "5.0,1,2", "9.0,8,6", "20.0,10,2"]
    path = tmp_path / "events.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(DataValidationError, match="'y' in row 9 and 'g' in row 10") as err:
        read_signals(path)
    assert _problems(err) == {(10, "EventParam (phase 2)")}
    ends = tmp_path / "ends.csv"  # an end of red clearance at a begin green: only an end mark
    ends.write_text("\n".join(rows[:9] + ["5.0,8,2", "8.0,10,2", "9.0,1,2", "9.0,11,2",
                                           "12.0,8,6", "20.0,10,2"]) + "\n")
    log = read_signals(ends).log
    sbt = log.movements.index("SBT")
    assert log.states[log.event_index(9.5 * log.fps), sbt] == "g"


def test_state_changes_one_light_two_states_at_one_time_names_both_rows(tmp_path):
    path = tmp_path / "lights.csv"
    path.write_text("time,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n5,r,r,r,g,r,r,r,g\n"
                    "0,r,g,r,r,r,g,r,r\n5,r,r,r,g,r,r,r,y\n9,r,r,r,r,r,r,r,r\n")
    with pytest.raises(DataValidationError, match="'g' in row 1 and 'y' in row 3") as err:
        read_signals(path)
    assert _problems(err) == {(3, "EBT")}


def test_utdf_records_in_any_order_give_the_same_plan(tmp_path):
    """UTDF records are keyed by RECORDNAME (no time order); shuffled they read the same."""
    lines = (DATA / "utdf_intersection_a.csv").read_text().splitlines()
    start = lines.index("RECORDNAME,INTID,D1,D2,D3,D4,D5,D6,D7,D8") + 1
    end = next((i for i in range(start, len(lines)) if not lines[i].strip()), len(lines))
    body = lines[start:end]
    lines[start:end] = [body[i] for i in np.random.default_rng(4).permutation(len(body))]
    path = tmp_path / "utdf.csv"
    path.write_text("\n".join(lines) + "\n")
    assert _same(read_signals(path).log, read_signals(DATA / "utdf_intersection_a.csv").log)


def test_citysim_conflict_in_an_unsorted_file_names_its_file_row(tmp_path):
    path = tmp_path / "conflict-signal.csv"
    path.write_text(HEADER + "900,30,r,g,r,g,r,g,r,r\n0,30,r,g,r,r,r,g,r,r\n")
    with pytest.raises(DataValidationError, match="conflicting greens") as err:
        read_signal_log(path)
    assert (1, "WBT") in _problems(err) and not any(r == 2 for r, _ in _problems(err))
