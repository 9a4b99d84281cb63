"""Signal plans: the synthetic dual-ring log and the representative fixed-time plan."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.io.signals import format_signal_csv, read_signal_log
from citysim_twin.network.signal_plan import (
    INTERSECTION_A_PLAN,
    DualRingPlan,
    RingPhase,
    dual_ring_log,
    representative_plan,
)
from citysim_twin.network.tls import sumo_step_ms
from citysim_twin.paths import networks_dir
from citysim_twin.scenario import load_scenario

BUNDLED = networks_dir() / "intersection_a" / "signals" / "IntersectionA-synthetic-signal.csv"


def test_bundled_log_is_the_regenerated_synthetic_plan_and_covers_an_hour():
    log = read_signal_log(BUNDLED, load_scenario("intersection_a").signal_format)
    assert log.describe()["duration_s"] >= 3600.0
    regenerated = dual_ring_log(INTERSECTION_A_PLAN, 24)
    assert format_signal_csv(regenerated) == BUNDLED.read_text(encoding="utf-8")


def test_dual_ring_log_never_greens_conflicting_movements():
    log = dual_ring_log(INTERSECTION_A_PLAN, 2)
    col = {m: i for i, m in enumerate(log.movements)}
    conflicts = [("NBL", "SBT"), ("SBL", "NBT"), ("EBL", "WBT"), ("WBL", "EBT"),
                 ("NBT", "EBT"), ("NBT", "WBT"), ("SBT", "EBT"), ("NBL", "EBL")]
    for a, b in conflicts:
        both = (log.states[:, col[a]] != "r") & (log.states[:, col[b]] != "r")
        assert not both.any(), (a, b)
    assert INTERSECTION_A_PLAN.cycle_s == 160.0


def test_plan_with_unequal_barriers_is_refused():
    bad = DualRingPlan(
        ring1=(RingPhase("NBL", 20), RingPhase("SBT", 60), RingPhase("EBL", 20),
               RingPhase("WBT", 40)),
        ring2=(RingPhase("SBL", 20), RingPhase("NBT", 50), RingPhase("WBL", 20),
               RingPhase("EBT", 40)))
    with pytest.raises(ValueError, match="barrier"):
        bad.validate()


def test_representative_plan_recovers_cycle_and_splits():
    plan = representative_plan(dual_ring_log(INTERSECTION_A_PLAN, 5))
    assert plan.cycle_s == pytest.approx(160.0)
    splits = plan.splits_s()
    # green + yellow = split - all-red
    assert splits["NBL"] == pytest.approx(24.0 - 1.5)
    assert splits["EBT"] == pytest.approx(53.0 - 1.5)
    # every cycle of the log is whole (the piece before the first barrier crossing repeats a
    # complete cycle exactly), so all five count
    assert plan.cycles_used == 5


def test_sumo_step_is_whole_milliseconds():
    assert sumo_step_ms(1 / 30) == 33
    assert sumo_step_ms(0.1) == 100
    assert np.isclose(sumo_step_ms(0.5), 500)
