"""Signal replay check: step SUMO (libsumo) at the data rate and compare every link's state
with the signal log at every step. Run in its own process (``python -m citysim_twin.network.tls_check``),
because libsumo holds one simulation per process; :func:`check_in_subprocess` does that for the
build.

Clock: SUMO counts whole milliseconds, so the data rate 1/30 s runs as 33 ms steps; SUMO time is
true time (frame k at k/30 s falls inside a step). A switch inside a step takes effect at the
step's start (SUMO runs the events of ``[t, t + dt)`` at ``t``), which the expected state follows.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

from citysim_twin.errors import ExternalToolError
from citysim_twin.sumo import session


def expected_event(bounds_ms: np.ndarray, step_start_ms: np.ndarray, step_ms: int) -> np.ndarray:
    """Index of the logged event SUMO should show during each step.

    SUMO executes a phase switch that falls inside a step ``[t, t + dt)`` at the step's start, so
    the state shown during the step is the one in force at its last millisecond; −1 outside
    the log."""
    t = step_start_ms + step_ms - 1
    idx = np.searchsorted(bounds_ms, t, side="right") - 1
    return np.where((idx >= 0) & (t < bounds_ms[-1]), idx, -1)


def run_check(net_file: str, tls_file: str, log_states: list[str], bounds_ms: list[int],
              tls_id: str, step_s: float) -> dict:
    """Step SUMO over the whole log and count the steps where the signal's state differs from
    the logged state (one SUMO state string per event, ``bounds_ms`` the event boundaries)."""
    bounds = np.asarray(bounds_ms, np.int64)
    args = session.sumo_args(net_file, additional=[tls_file], step_length=step_s,
                             begin=0.0, extra=["--no-internal-links", "false"])
    mismatches, steps, first = 0, 0, None
    with session.simulation(args) as sumo:
        step_ms = round(sumo.simulation.getDeltaT() * 1000)
        n_steps = int((bounds[-1] - step_ms) // step_ms) + 1
        events = expected_event(bounds, np.arange(n_steps, dtype=np.int64) * step_ms, step_ms)
        for k, event in enumerate(events.tolist()):
            sumo.simulationStep()
            if event < 0:
                continue
            steps += 1
            got = sumo.trafficlight.getRedYellowGreenState(tls_id)
            if got != log_states[event]:
                mismatches += 1
                if first is None:
                    first = {"time_s": k * step_ms / 1000, "event": event,
                             "expected": log_states[event], "got": got}
    return {"steps": steps, "mismatch_steps": mismatches, "first_mismatch": first,
            "step_s": step_ms / 1000}


def check_in_subprocess(net_file, tls_file, log_states, bounds_ms, tls_id, step_s,
                        timeout_s: float = 600) -> dict:
    """:func:`run_check` in a fresh Python process (keeps libsumo out of the caller)."""
    payload = json.dumps({"net_file": str(net_file), "tls_file": str(tls_file),
                          "log_states": list(log_states), "bounds_ms": [int(b) for b in bounds_ms],
                          "tls_id": tls_id, "step_s": step_s})
    proc = subprocess.run([sys.executable, "-m", "citysim_twin.network.tls_check", "--stdin"],
                          input=payload, check=False, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise ExternalToolError(f"signal replay check failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--stdin", action="store_true", help="read the job as JSON from stdin")
    parser.parse_args(argv)
    job = json.loads(sys.stdin.read())
    result = run_check(**job)
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
