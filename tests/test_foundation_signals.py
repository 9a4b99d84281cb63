"""Signal-timing CSV: official layout, per-site formats, validation, write/read round trip."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.errors import DataValidationError
from citysim_twin.io.signals import SignalLog, read_signal_log, write_signal_log
from citysim_twin.scenario import SignalFormat, load_scenario

HEADER = "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n"


def _write(tmp_path, text, name="IntersectionA-01-signal.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_official_layout(tmp_path):
    path = _write(tmp_path, HEADER
                  + "0,30.0,r,r,r,g,r,r,r,g\n"
                  + "900,4.0,r,r,r,y,r,r,r,y\n"
                  + "1020,2.0333,r,r,r,r,r,r,r,r\n")
    log = read_signal_log(path, load_scenario("intersection_a").signal_format)
    assert log.start_frame.tolist() == [0, 900, 1020]
    assert log.start_frame.dtype == np.int64
    np.testing.assert_allclose(log.duration_s, [30.0, 4.0, 2.0333])
    assert log.movements == ("SBL", "SBT", "WBL", "WBT", "NBL", "NBT", "EBL", "EBT")
    assert log.states.shape == (3, 8)
    assert log.state_strings() == ["rrrgrrrg", "rrryrrry", "rrrrrrrr"]
    assert log.state_at(899).tolist() == list("rrrgrrrg")
    assert log.state_at(900)[3] == "y"
    assert log.state_at(np.array([0, 1000, 1080])).shape == (3, 8)
    with pytest.raises(ValueError, match="outside"):
        log.state_at(1082)
    with pytest.raises(ValueError, match="outside"):
        log.state_at(-1)


def test_string_layout_with_digit_codes(tmp_path):
    fmt = SignalFormat(layout="string", string_column="phase", states={"0": "r", "1": "y", "2": "g"})
    path = _write(tmp_path, "startFrame,eventDuration,phase\n0,10,00020002\n300,3,00010001\n")
    log = read_signal_log(path, fmt)
    assert log.state_strings() == ["rrrgrrrg", "rrryrrry"]


def test_renamed_columns(tmp_path):
    cols = ("A1", "A2", "B1", "B2", "B3", "C1", "C2-1", "C2-2")
    fmt = SignalFormat(columns=cols, states={"R": "r", "Y": "y", "G": "g"})
    path = _write(tmp_path, "startFrame,eventDuration," + ",".join(cols) + "\n"
                  + "10,1,R,R,G,G,R,R,R,R\n")
    log = read_signal_log(path, fmt)
    assert log.movements == fmt.movements  # canonical names stay the movement names
    assert log.state_strings() == ["rrggrrrr"]


def test_every_problem_is_reported_with_row_and_column(tmp_path):
    path = _write(tmp_path, HEADER
                  + "0,30,r,r,r,g,r,r,r,g\n"
                  + "900,-4,r,r,r,q,r,r,r,y\n"      # negative duration, bad state
                  + "x,2,r,r,r,r,r,r,r,r\n"         # bad start frame
                  + "1100,2,r,r,r,r,r,r,r,r\n")
    with pytest.raises(DataValidationError) as err:
        read_signal_log(path)
    text = str(err.value)
    assert f"{path}, row 2, column 'eventDuration'" in text
    assert f"{path}, row 2, column 'WBT': unknown signal state 'q'" in text
    assert f"{path}, row 3, column 'startFrame'" in text
    assert len(err.value.problems) == 3


def test_continuity_within_one_frame(tmp_path):
    ok = _write(tmp_path, HEADER + "0,10,r,r,r,g,r,r,r,g\n301,3,r,r,r,y,r,r,r,y\n", "ok.csv")
    assert len(read_signal_log(ok)) == 2
    bad = _write(tmp_path, HEADER + "0,10,r,r,r,g,r,r,r,g\n302,3,r,r,r,y,r,r,r,y\n"
                 + "350,3,r,r,r,r,r,r,r,r\n", "bad.csv")
    with pytest.raises(DataValidationError) as err:
        read_signal_log(bad)
    assert [(p.row, p.column) for p in err.value.problems] == [(2, "startFrame"), (3, "startFrame")]
    assert "ends at frame 300.00" in str(err.value)


def test_missing_and_unknown_columns(tmp_path):
    path = _write(tmp_path, "startFrame,duration,SBL,SBT,WBL,WBT,NBL,NBT,EBL\n0,1,r,r,r,r,r,r,r\n")
    with pytest.raises(DataValidationError) as err:
        read_signal_log(path)
    cols = sorted(p.column for p in err.value.problems)
    assert cols == ["EBT", "duration", "eventDuration"]
    assert "missing column" in str(err.value) and "unknown column" in str(err.value)


def test_wrong_string_length(tmp_path):
    fmt = SignalFormat(layout="string")
    path = _write(tmp_path, "startFrame,eventDuration,state\n0,1,rrgg\n")
    with pytest.raises(DataValidationError, match="row 1, column 'state'.*8 characters"):
        read_signal_log(path, fmt)


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    durations = rng.uniform(1.0, 40.0, 50).round(4)
    starts = np.concatenate([[120], 120 + np.cumsum(np.round(durations[:-1] * 30))]).astype(int)
    states = rng.choice(list("ryg"), size=(50, 8))
    states[:, [2, 3, 6, 7]] = rng.choice(list("ry"), size=(50, 4))  # E/W never green with N/S
    log = SignalLog(starts, durations, states=states)
    path = write_signal_log(tmp_path / "out" / "x-signal.csv", log)
    assert path.read_text().splitlines()[0] == HEADER.strip()
    back = read_signal_log(path)
    np.testing.assert_array_equal(back.start_frame, log.start_frame)
    np.testing.assert_array_equal(back.duration_s, log.duration_s)
    np.testing.assert_array_equal(back.states, log.states)
    # writing is deterministic
    assert write_signal_log(tmp_path / "again.csv", back).read_bytes() == path.read_bytes()


def test_write_refuses_invalid_log(tmp_path):
    log = SignalLog([0, 500], [10.0, 2.0], states=[list("rrrrrrrr"), list("rrrrrrrx")])
    with pytest.raises(DataValidationError) as err:
        write_signal_log(tmp_path / "bad.csv", log)
    assert {(p.row, p.column) for p in err.value.problems} == {(2, "EBT"), (2, "startFrame")}
    assert not (tmp_path / "bad.csv").exists()
