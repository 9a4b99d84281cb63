"""Signal replay check: step SUMO (libsumo) once per data frame and compare every link's state
with the signal log. Run in its own process (``python -m citysim_twin.sim.tls_check``), because
libsumo holds one simulation per process; :func:`check_in_subprocess` does that for the build.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from citysim_twin.errors import ExternalToolError


def run_check(net_file: str, tls_file: str, log_states: list[str], log_steps: list[int],
              tls_id: str, step_s: float, start_step: int = 0) -> dict:
    """Step SUMO for the whole log; count steps where the tls state differs from the expected
    link states. ``log_states`` one SUMO state string per logged event, ``log_steps`` its length
    in steps; the log starts at step ``start_step``.

    The state compared for frame k is the one SUMO applies during the step from k to k+1 (SUMO
    runs signal switches at the start of a step; after the step it reports that state)."""
    from citysim_twin.sim import session

    args = session.sumo_args(net_file, additional=[tls_file], step_length=step_s,
                             extra=["--no-internal-links", "false"])
    expected = np.repeat(np.arange(len(log_states)), log_steps)
    mismatches, first = 0, None
    with session.simulation(args) as sumo:
        for _ in range(start_step):
            sumo.simulationStep()
        for k, event in enumerate(expected):
            sumo.simulationStep()
            got = sumo.trafficlight.getRedYellowGreenState(tls_id)
            if got != log_states[event]:
                mismatches += 1
                if first is None:
                    first = {"step": k, "time_s": sumo.simulation.getTime(), "event": int(event),
                             "expected": log_states[event], "got": got}
        delta_t = sumo.simulation.getDeltaT()
    return {"steps": int(len(expected)), "mismatch_steps": mismatches, "first_mismatch": first,
            "step_s": delta_t}


def check_in_subprocess(net_file, tls_file, log_states, log_steps, tls_id, step_s,
                        start_step=0, timeout_s: float = 600) -> dict:
    """:func:`run_check` in a fresh Python process (keeps libsumo out of the caller)."""
    payload = json.dumps({"net_file": str(net_file), "tls_file": str(tls_file),
                          "log_states": list(log_states), "log_steps": [int(s) for s in log_steps],
                          "tls_id": tls_id, "step_s": step_s, "start_step": int(start_step)})
    proc = subprocess.run([sys.executable, "-m", "citysim_twin.sim.tls_check", "--stdin"],
                          input=payload, capture_output=True, text=True, timeout=timeout_s)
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
