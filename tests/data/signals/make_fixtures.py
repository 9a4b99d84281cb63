"""Write the signal fixtures of this folder (run from the repository root:
``python tests/data/signals/make_fixtures.py``). Everything here is SYNTHETIC, written from the
formats' public descriptions (see README.md); no third-party file is copied.

The source of truth is one ACTUATED dual-ring operation of intersection_a's phases over 600 s:
each cycle's major and minor through greens vary (both rings alike, so the barrier holds), the
log starts with a controller start-up (4 s major-street yellow, 2 s all-red) and ends mid-cycle.
``actuated_truth.json`` records the true cycle lengths.
"""

from __future__ import annotations

import json
from dataclasses import replace
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.io.signals import SignalLog, write_signal_log
from citysim_twin.network.signal_plan import INTERSECTION_A_PLAN, RingPhase, dual_ring_log

HERE = Path(__file__).resolve().parent
FPS = 30.0
SPAN_S = 600.0
STARTUP = (("yyrryyrr", 4.0), ("rrrrrrrr", 2.0))
# the fixture controller's NEMA numbering (not the default): directions swapped, EBL by overlap A
NEMA = {"2": "NBT", "6": "SBT", "1": "SBL", "5": "NBL", "4": "EBT", "8": "WBT", "3": "WBL",
        "7": "EBL"}
OVERLAPS = {"1": "EBL"}
SIND_LIGHTS = {"Traffic light 1": "NBT", "Traffic light 2": "NBL", "Traffic light 3": "SBT",
               "Traffic light 4": "SBL", "Traffic light 5": "EBT", "Traffic light 6": "EBL",
               "Traffic light 7": "WBT", "Traffic light 8": "WBL"}
START = datetime(2024, 5, 1, 7, 0, 0)


def actuated_log(seed: int = 17, span_s: float = SPAN_S) -> tuple[SignalLog, list[float]]:
    """The actuated log (start-up, then cycles until ``span_s``) and the true cycle lengths."""
    rng = np.random.default_rng(seed)
    base = INTERSECTION_A_PLAN
    rows: list[tuple[str, float]] = list(STARTUP)
    cycles: list[float] = []
    t = sum(d for _, d in STARTUP)
    while t < span_s:
        major, minor = rng.uniform(-12, 12), rng.uniform(-10, 10)
        major, minor = round(major * 2) / 2, round(minor * 2) / 2
        r1, r2 = list(base.ring1), list(base.ring2)
        r1[1] = RingPhase(r1[1].movement, r1[1].split_s + major)
        r2[1] = RingPhase(r2[1].movement, r2[1].split_s + major)
        r1[3] = RingPhase(r1[3].movement, r1[3].split_s + minor)
        r2[3] = RingPhase(r2[3].movement, r2[3].split_s + minor)
        plan = replace(base, ring1=tuple(r1), ring2=tuple(r2))
        one = dual_ring_log(plan, 1)
        rows += list(zip(one.state_strings(), one.duration_s.tolist(), strict=True))
        cycles.append(plan.cycle_s)
        t += plan.cycle_s
    # cut at span_s (ends mid-cycle)
    out, t = [], 0.0
    for state, d in rows:
        if t >= span_s:
            break
        out.append((state, min(d, span_s - t)))
        t += d
    frames = np.round(np.cumsum([0.0] + [d for _, d in out]) * FPS).astype(np.int64)
    states = np.array([list(s) for s, _ in out])
    log = SignalLog(frames[:-1], np.diff(frames) / FPS, states=states, fps=FPS,
                    source="SYNTHETIC actuated dual ring")
    complete = cycles[:-1]  # the last cycle is cut by span_s
    return log, complete


def _changes(log: SignalLog) -> list[tuple[float, str, str]]:
    """(time [s], movement, new state) of every change, in time order (t = 0 included)."""
    out = []
    for j, m in enumerate(log.movements):
        col = log.states[:, j]
        for i in range(len(col)):
            if i == 0 or col[i] != col[i - 1]:
                out.append((float(log.start_frame[i] / FPS), m, str(col[i])))
    return sorted(out, key=lambda c: (c[0], c[1]))


def atspm_events(log: SignalLog, seed: int = 5) -> pd.DataFrame:
    """ATSPM hi-res events of the log: phase/overlap state codes (Indiana enumeration) plus
    detector, pedestrian and coordination events, for controller 1042 and a second one."""
    rng = np.random.default_rng(seed)
    phase_of = {m: int(k) for k, m in NEMA.items()}
    overlap_of = {m: int(k) for k, m in OVERLAPS.items()}
    events: list[tuple[float, str, int, int]] = [(0.0, "1042", 131, 3)]
    for t, m, state in _changes(log):
        if t == 0.0 and state == "r":
            continue  # a phase red at the start: its first event tells
        if m in overlap_of:
            code = {"g": 61, "y": 63, "r": 64}[state]
            events.append((t, "1042", code, overlap_of[m]))
            # the phase behind the overlap logs too (ignored: the overlap drives EBL)
            events.append((t, "1042", {"g": 1, "y": 8, "r": 10}[state], phase_of[m]))
        else:
            events.append((t, "1042", {"g": 1, "y": 8, "r": 10}[state], phase_of[m]))
            if state == "r" and t > 0:
                events.append((t + 1.5, "1042", 11, phase_of[m]))
    for t in np.sort(rng.uniform(0, SPAN_S - 1, 120)).round(1):
        det = int(rng.integers(1, 17))
        events += [(float(t), "1042", 82, det), (float(t) + 0.3, "1042", 81, det)]
    for t in (30.0, 190.0, 350.0):
        events += [(t, "1042", 21, 2), (t + 7.0, "1042", 22, 2), (t + 20.0, "1042", 23, 2)]
    for t in (6.0, 150.0, 320.0, 480.0):
        events += [(t, "1042", 150, 1), (t + 60.0, "1042", 151, 2)]
    events += [(float(t), "1043", 1, 2) for t in (0.0, 50.0, 100.0)]
    events.sort(key=lambda e: (e[0], e[1] != "1042"))
    end = SPAN_S
    events = [e for e in events if e[0] < end] + [(end, "1042", 150, 1)]
    stamps = [(START + timedelta(seconds=e[0])).strftime("%Y-%m-%d %H:%M:%S.%f")[:-5]
              for e in events]
    return pd.DataFrame({"SignalID": [e[1] for e in events], "Timestamp": stamps,
                         "EventCode": [e[2] for e in events], "EventParam": [e[3] for e in events]})


def state_change_rows(log: SignalLog, lights: dict[str, str]) -> tuple[list[float], list[list[str]]]:
    """(time [s], state per light) at every change of any light, plus a final row at the end."""
    col = {m: j for j, m in enumerate(log.movements)}
    times, rows = [], []
    for i in range(len(log)):
        times.append(float(log.start_frame[i] / FPS))
        rows.append([log.states[i, col[m]] for m in lights.values()])
    times.append(float(log.end_frame[-1] / FPS))
    rows.append(rows[-1])
    return times, rows


def utdf_text() -> str:
    """A UTDF combined file with intersection_a's plan (default NEMA numbering)."""
    plan = INTERSECTION_A_PLAN
    phases = {1: plan.ring1[0], 2: plan.ring1[1], 3: plan.ring1[2], 4: plan.ring1[3],
              5: plan.ring2[0], 6: plan.ring2[1], 7: plan.ring2[2], 8: plan.ring2[3]}
    brp = {1: 111, 2: 112, 3: 211, 4: 212, 5: 121, 6: 122, 7: 221, 8: 222}
    cols = ",".join(f"D{n}" for n in phases)

    def row(name: str, values) -> str:
        return f"{name},1," + ",".join(str(v) for v in values)

    lines = ["[Network]", "Network Settings", "RECORDNAME,DATA", "UTDFVERSION,8",
             "Metric,1", "", "[Timeplans]", "Timing Plan Settings", "RECORDNAME,INTID,DATA",
             "Control Type,1,0", f"Cycle Length,1,{plan.cycle_s:g}", "Lock Timings,1,0",
             "Referenced To,1,0", "Reference Phase,1,2", "Offset,1,0", "Master,1,0", "",
             "[Phases]", "Phasing Data", f"RECORDNAME,INTID,{cols}",
             row("BRP", [brp[n] for n in phases]),
             row("MinGreen", [5] * 8),
             row("MaxGreen", [f"{p.split_s - plan.yellow_s - plan.all_red_s:g}"
                              for p in phases.values()]),
             row("VehExt", [3] * 8),
             row("Yellow", [plan.yellow_s] * 8), row("AllRed", [plan.all_red_s] * 8),
             row("Recall", [0, 3, 0, 0, 0, 3, 0, 0]), ""]
    return "\n".join(lines)


def main() -> None:
    log, cycles = actuated_log()
    write_signal_log(HERE / "actuated-citysim-signal.csv", log)
    events = atspm_events(log)
    events.to_csv(HERE / "atspm_actuated.csv", index=False)
    events.to_parquet(HERE / "atspm_actuated.parquet", index=False)
    times, rows = state_change_rows(log, SIND_LIGHTS)
    code = {"r": "0", "g": "1", "y": "3"}
    sind = pd.DataFrame({"RawFrameID": np.round(np.array(times) * 10).astype(int),
                         "timestamp(ms)": np.round(np.array(times) * 1000).astype(int)})
    for k, name in enumerate(SIND_LIGHTS):
        sind[name] = [code[r[k]] for r in rows]
    sind.to_csv(HERE / "sind_traffic_lights.csv", index=False)
    generic = {f"light{k + 1}": m for k, m in enumerate(log.movements)}
    times, rows = state_change_rows(log, generic)
    word = {"r": "red", "g": "green", "y": "yellow"}
    lines = ["time," + ",".join(generic)] + [
        f"{t:.3f}," + ",".join(word[s] for s in r) for t, r in zip(times, rows, strict=True)]
    (HERE / "state_changes_generic.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (HERE / "utdf_intersection_a.csv").write_text(utdf_text(), encoding="utf-8")
    truth = {"cycle_lengths_s": cycles, "median_cycle_s": float(np.median(cycles)),
             "startup_s": sum(d for _, d in STARTUP), "span_s": SPAN_S, "nema_phases": NEMA,
             "nema_overlaps": OVERLAPS, "sind_lights": SIND_LIGHTS,
             "generic_lights": generic}
    (HERE / "actuated_truth.json").write_text(json.dumps(truth, indent=1) + "\n",
                                              encoding="utf-8")


if __name__ == "__main__":
    main()
