"""Running SUMO's ``netconvert``: binary lookup, the option sets this project uses, errors.

The network layer only runs SUMO binaries (no libsumo). Options are chosen for signalised
arterials and freeways (see docs: osmBuild defaults plus turn lanes, junction joining, signal
guessing, ramp guessing, original names) with a local transverse Mercator projection centred on
the site. Outputs are made byte-deterministic by dropping the header comment netconvert writes
(it holds the date and the absolute paths of the run).
"""

from __future__ import annotations

import logging
import re
import subprocess
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import sumolib

from citysim_twin.errors import ExternalToolError

log = logging.getLogger(__name__)

OSM_IMPORT_OPTIONS: tuple[str, ...] = (
    "--geometry.remove", "true",
    "--ramps.guess", "true",
    "--junctions.join", "true",
    "--roundabouts.guess", "true",
    "--tls.guess-signals", "true",
    "--tls.default-type", "static",
    "--osm.turn-lanes", "true",
    "--keep-edges.by-vclass", "passenger",
    "--remove-edges.by-type", "highway.track,highway.services,highway.unsurfaced,highway.path",
    "--remove-edges.isolated", "true",
    "--junctions.corner-detail", "5",
    "--output.street-names", "true",
    "--output.original-names", "true",
)
"""netconvert options for an OSM import (projection and files are added per call).

Every OSM signal is kept: no ``--tls.discard-simple`` (it drops the signal of a mid-block
crossing or a ramp meter, a node with one road through it) and no ``--tls.join`` (it merges the
programs of signals up to 20 m apart into one, across separate intersections). Signals share a
program only when their nodes are one junction: ``--junctions.join`` (nodes within
``--junctions.join-dist``, 10 m by default) and ``--tls.guess-signals`` (signal nodes within
``--tls.guess-signals.dist``, 25 m, around an intersection are its signal positions)."""

SITE_IMPORT_OPTIONS: tuple[str, ...] = ("--no-turnarounds.tls", "true")
"""Added for CitySim site builds: no U-turn links at the signal the log drives (the log has no
U-turn movement). Plain OSM builds keep netconvert's default: at a signal where the only way on
is classed a turnaround (a ramp meter at a hairpin), the option would leave a dead end."""

DRIVING_SIDE_OPTIONS = {"left": ("--lefthand", "true"), "right": ()}
"""netconvert options per driving side (right-hand traffic is netconvert's default)."""

BARE_OSM_OPTIONS: tuple[str, ...] = ("--tls.guess-signals", "true", "--junctions.join", "true")
"""The reference import a build is compared with (``osm_comparison``): netconvert's OSM defaults
plus signal guessing and junction joining."""

COMMON_OPTIONS: tuple[str, ...] = (
    "--no-warnings", "false",
    "--xml-validation", "never",
)

_HEADER = re.compile(rb"<!-- generated on .*?-->\s*", re.DOTALL)


@lru_cache(maxsize=1)
def netconvert_binary() -> str:
    """Path of the ``netconvert`` binary from the eclipse-sumo wheel."""
    return sumolib.checkBinary("netconvert")


@lru_cache(maxsize=1)
def sumo_version() -> str:
    """``Eclipse SUMO netconvert Version x.y.z`` as reported by the binary."""
    out = subprocess.run([netconvert_binary(), "--version"], check=False, capture_output=True, text=True)
    return out.stdout.splitlines()[0].strip() if out.stdout else "unknown"


def run_netconvert(args: Sequence[str], *, cwd: str | Path, what: str) -> str:
    """Run netconvert with ``args`` in ``cwd``; return its log (stderr+stdout).

    Raises :class:`ExternalToolError` naming ``what`` and quoting netconvert's error lines.
    """
    cmd = [netconvert_binary(), *COMMON_OPTIONS, *args]
    log.debug("netconvert %s", " ".join(args))
    proc = subprocess.run(cmd, cwd=str(cwd), check=False, capture_output=True, text=True)
    return check_log(proc.returncode, (proc.stderr or "") + (proc.stdout or ""), what)


class BackgroundNetconvert:
    """netconvert with ``args`` started in ``cwd`` in the background (its log in ``cwd``);
    :meth:`wait` returns the log or raises like :func:`run_netconvert`; :meth:`stop` ends it."""

    def __init__(self, args: Sequence[str], *, cwd: str | Path, what: str):
        self.what = what
        self.log_path = Path(cwd) / "netconvert.log"
        log.debug("netconvert (background) %s", " ".join(args))
        with open(self.log_path, "wb") as out:
            self.proc = subprocess.Popen([netconvert_binary(), *COMMON_OPTIONS, *args],
                                         cwd=str(cwd), stdout=out, stderr=subprocess.STDOUT)

    def wait(self) -> str:
        code = self.proc.wait()
        return check_log(code, self.log_path.read_text(encoding="utf-8", errors="replace"),
                         self.what)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def check_log(returncode: int, text: str, what: str) -> str:
    """``text`` (a netconvert log) when ``returncode`` is 0, else :class:`ExternalToolError`
    naming ``what`` with netconvert's error lines."""
    if returncode != 0:
        errors = [ln for ln in text.splitlines() if ln.startswith("Error")] or text.splitlines()[-5:]
        raise ExternalToolError(f"netconvert failed on {what}:\n  " + "\n  ".join(errors))
    warnings = [ln for ln in text.splitlines() if ln.startswith("Warning")]
    if warnings:
        log.debug("netconvert %s: %d warnings, first: %s", what, len(warnings), warnings[0])
    return text


def make_deterministic(path: str | Path) -> None:
    """Drop the 'generated on <date>' header comment (date, absolute paths) from a SUMO file."""
    path = Path(path)
    data = path.read_bytes()
    cleaned = _HEADER.sub(b"", data, count=1)
    if cleaned != data:
        path.write_bytes(cleaned)


def warnings_of(log_text: str) -> list[str]:
    """Warning lines of a netconvert log."""
    return [ln for ln in log_text.splitlines() if ln.startswith("Warning")]
