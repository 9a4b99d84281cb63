"""One libsumo simulation per process: start, step, close — with the options this project needs.

libsumo is not thread-safe and holds one simulation per process; parallel work uses processes
(spawn). This module is the single place that assembles SUMO command lines for libsumo.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import sumolib

from citysim_twin.errors import ExternalToolError

log = logging.getLogger(__name__)

_active: dict[str, bool] = {"running": False}


def sumo_binary(gui: bool = False) -> str:
    """Path of the ``sumo`` (or ``sumo-gui``) binary shipped by the eclipse-sumo wheel."""
    return sumolib.checkBinary("sumo-gui" if gui else "sumo")


def sumo_args(
    net_file: str | Path,
    *,
    additional: Sequence[str | Path] = (),
    route_files: Sequence[str | Path] = (),
    step_length: float = 1.0 / 30.0,
    begin: float = 0.0,
    seed: int = 42,
    extra: Sequence[str] = (),
) -> list[str]:
    """SUMO command-line options (without the binary) for a deterministic, quiet run.

    ``step_length`` [s] must match the data clock (CitySim: 1/30 s).
    """
    args = [
        "-n", str(net_file),
        "--step-length", repr(float(step_length)),
        "--begin", repr(float(begin)),
        "--seed", str(int(seed)),
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--duration-log.disable", "true",
        "--collision.action", "warn",
        "--time-to-teleport", "-1",
    ]
    if additional:
        args += ["-a", ",".join(str(a) for a in additional)]
    if route_files:
        args += ["-r", ",".join(str(r) for r in route_files)]
    return args + list(extra)


BACKEND_ENV = "CITYSIM_TWIN_SUMO_BACKEND"
"""Set to ``traci`` to run the ``sumo`` binary through TraCI instead of libsumo (same results,
slower; ``benchmarks/bench_replay.py`` times the pipeline this way). Unset: libsumo."""


def start(args: Sequence[str], *, gui: bool = False) -> ModuleType:
    """Start the process's simulation; returns the ``libsumo`` module (or ``traci`` for GUI, or
    when :data:`BACKEND_ENV` says ``traci``)."""
    if gui or os.environ.get(BACKEND_ENV, "libsumo") == "traci":
        import traci as backend  # noqa: PLC0415 (traci: loads SUMO's client)
    else:
        import libsumo as backend  # noqa: PLC0415 (libsumo: loads SUMO itself)
    if _active["running"]:
        backend.close()
    try:
        backend.start([sumo_binary(gui)] + list(args))
    except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
        raise ExternalToolError(f"SUMO failed to start with {' '.join(args)}: {exc}") from None
    _active["running"] = True
    log.debug("SUMO started: %s", " ".join(args))
    return backend


def close(backend: ModuleType | None = None) -> None:
    """Close the process's simulation if one is running."""
    if not _active["running"]:
        return
    if backend is None:
        import libsumo  # noqa: PLC0415 (libsumo: loads SUMO itself)

        backend = libsumo
    try:
        backend.close()
    finally:
        _active["running"] = False


@contextmanager
def simulation(args: Sequence[str], *, gui: bool = False) -> Iterator[ModuleType]:
    """Context manager: ``with simulation(sumo_args(net)) as sumo: sumo.simulationStep()``."""
    backend = start(args, gui=gui)
    try:
        yield backend
    finally:
        close(backend)
