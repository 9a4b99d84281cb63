"""Cycle detection and the programs derived from a log: an ACTUATED 600 s log (start-up, then
cycles of varying length, cut mid-cycle) must give its true cycle, not one 600 s "cycle"."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from citysim_twin.io.signals import SignalLog, read_signal_log
from citysim_twin.network.signal_plan import (
    INTERSECTION_A_PLAN,
    dominant_period_s,
    dual_ring_log,
    find_cycles,
    log_figures,
    representative_plan,
)
from citysim_twin.network.tls import actuated_phases, passage_time_s

DATA = Path(__file__).parent / "data" / "signals"
TRUTH = json.loads((DATA / "actuated_truth.json").read_text())


@pytest.fixture(scope="module")
def actuated() -> SignalLog:
    return read_signal_log(DATA / "actuated-citysim-signal.csv")


def test_actuated_600s_log_is_not_one_600s_cycle(actuated):
    strings = actuated.state_strings()
    # the failure of the old rule (cut where the first state recurs): the start-up state never
    # recurs, so the whole log was one cycle
    assert strings[0] not in strings[1:]
    assert actuated.duration_s.sum() == pytest.approx(600.0)
    cycles = find_cycles(actuated)
    assert cycles.method == "barrier"
    found = [float(actuated.duration_s[list(r)].sum()) for r in cycles.ranges()]
    assert found == pytest.approx(TRUTH["cycle_lengths_s"])  # true: 161.5, 159, 150.5 s
    plan = representative_plan(actuated)
    assert plan.cycle_s == pytest.approx(TRUTH["median_cycle_s"], abs=1.0)
    assert plan.detection["dropped_start_s"] == pytest.approx(TRUTH["startup_s"])
    assert plan.detection["dropped_end_s"] > 0  # the cut last cycle


def test_log_figures_report_cycle_split_and_lost_time_spread(actuated):
    figures = log_figures(actuated)
    cycle = figures["cycle_s"]
    assert cycle["n"] == 3
    assert cycle["median"] == pytest.approx(159.0)
    assert cycle["std"] == pytest.approx(float(np.std(TRUTH["cycle_lengths_s"])))
    assert figures["split_s"]["NBL"]["std"] == pytest.approx(0.0)  # lefts fixed
    assert figures["split_s"]["SBT"]["std"] > 3.0  # major through actuated
    # lost time (no movement green): at each of the two barriers, both rings' yellow (4.5 s)
    # and the all-red (1.5 s), plus the 3 s where the left-turn yellows meet; same every cycle
    assert figures["lost_time_s"]["median"] == pytest.approx(15.0)
    assert figures["lost_time_s"]["std"] == pytest.approx(0.0)
    assert representative_plan(actuated).lost_time_s() == pytest.approx(15.0)


def test_log_starting_mid_cycle_drops_the_partial_cycle():
    log = dual_ring_log(INTERSECTION_A_PLAN, 6)
    cut = int(np.searchsorted(log.start_frame, 70 * 30))  # from the event after 70 s
    part = SignalLog(log.start_frame[cut:], log.duration_s[cut:], states=log.states[cut:])
    plan = representative_plan(part)
    assert plan.cycle_s == pytest.approx(160.0)
    assert plan.cycles_used == 5  # the partial first cycle dropped, the whole last one kept
    assert plan.splits_s()["EBT"] == pytest.approx(53.0 - 1.5)


def test_autocorrelation_when_movements_are_not_named_by_approach():
    log = dual_ring_log(INTERSECTION_A_PLAN, 5)
    names = tuple(f"m{k}" for k in range(8))
    anon = SignalLog(log.start_frame, log.duration_s, names, log.states)
    assert dominant_period_s(anon) == pytest.approx(160.0)
    cycles = find_cycles(anon)
    assert cycles.method == "autocorrelation"
    assert representative_plan(anon).cycle_s == pytest.approx(160.0)


def test_actuated_program_spans_the_observed_greens(actuated):
    plan = representative_plan(actuated)
    phases = actuated_phases(plan)
    assert len(phases) == len(plan.intervals)
    for (state, duration, lo, hi), seen in zip(phases, plan.members, strict=True):
        assert lo <= duration <= hi
        if "g" in state and "y" not in state:
            assert (lo, hi) == (pytest.approx(min(seen)), pytest.approx(max(seen)))
        else:
            assert lo == hi == duration
    assert sum(p[3] for p in phases) > sum(p[2] for p in phases)  # actuated range
    passage, how = passage_time_s(plan)
    assert 1.0 <= passage <= 5.0 and how
