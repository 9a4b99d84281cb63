"""Command-line interface: thin. Parse options, call the pipeline, print a summary, exit codes.

Exit codes: 0 success, 1 a check failed (a target was missed), 2 bad user input (message, no
traceback), 3 an external tool (SUMO) failed, 130 interrupted.
Each subcommand lives in ``citysim_twin.commands.<name>`` and provides ``register(subparsers)``;
options they share are defined once in :mod:`citysim_twin.commands.options`.
"""

from __future__ import annotations

import argparse
import logging
import sys

from rich.markup import escape

from citysim_twin import __version__
from citysim_twin.commands import (
    build,
    calibrate,
    conflicts,
    cosim,
    export,
    info,
    plot,
    replay,
    report,
    sites,
    synthesize,
)
from citysim_twin.commands.options import add_verbosity
from citysim_twin.console import setup_logging, stderr
from citysim_twin.errors import CitySimTwinError

log = logging.getLogger("citysim_twin")

COMMANDS = (sites, info, build, synthesize, replay, conflicts, calibrate, export, cosim,
            plot, report)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="citysim-twin",
        description="SUMO digital twins from the CitySim drone trajectory dataset.",
    )
    parser.add_argument("--version", action="version", version=f"citysim-twin {__version__}")
    add_verbosity(parser, top_level=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(-1 if args.quiet else args.verbose)
    try:
        result = args.func(args)
        return int(result or 0)
    except CitySimTwinError as exc:
        code = getattr(exc, "exit_code", 2)
        stderr.print(f"[bold red]error:[/] {escape(str(exc))}", markup=True, highlight=False)
        return code
    except KeyboardInterrupt:
        stderr.print("interrupted: outputs completed so far are kept; none is left half-written",
                     highlight=False)
        return 130


if __name__ == "__main__":
    sys.exit(main())
