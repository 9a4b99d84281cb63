"""Regenerate the SYNTHETIC signal log of intersection_a (official CitySim signal CSV format).

    python tools/make_synthetic_signal_log.py

24 cycles of the fixed-time dual-ring plan citysim_twin.network.signal_plan.INTERSECTION_A_PLAN
(cycle 160 s -> 64 min, covering a 60-minute recording) into
networks/intersection_a/signals/IntersectionA-synthetic-signal.csv. Deterministic.
"""

from __future__ import annotations

import sys

from citysim_twin.io.signals import write_signal_log
from citysim_twin.network.signal_plan import INTERSECTION_A_PLAN, dual_ring_log
from citysim_twin.paths import networks_dir

CYCLES = 24


def main() -> int:
    path = networks_dir() / "intersection_a" / "signals" / "IntersectionA-synthetic-signal.csv"
    log = dual_ring_log(INTERSECTION_A_PLAN, CYCLES, source="SYNTHETIC")
    write_signal_log(path, log)
    sys.stdout.write(f"wrote {path}: {len(log)} events, {log.describe()['duration_s']:.0f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
