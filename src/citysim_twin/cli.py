"""Command-line interface: thin. Parse options, call the pipeline, print a summary, exit codes.

Exit codes: 0 success, 1 a check failed (a target was missed) or an unexpected error (one line
naming the command and the exception; ``-v`` shows the traceback), 2 bad user input (message, no
traceback; also an ``OSError`` of the user's files and folders: not found, permission denied, is
a directory, read-only, disk full), 3 an external tool (SUMO) failed, 130 interrupted.
Each subcommand lives in ``citysim_twin.commands.<name>`` and provides ``register(subparsers)``;
options they share are defined once in :mod:`citysim_twin.commands.options`.
"""

from __future__ import annotations

import argparse
import errno
import logging
import sys
import traceback

from rich.markup import escape

from citysim_twin import __version__
from citysim_twin.commands import (
    build,
    calibrate,
    conflicts,
    convert,
    cosim,
    export,
    info,
    lanes,
    plot,
    replay,
    report,
    signals,
    site,
    sites,
    sweep,
    synthesize,
)
from citysim_twin.commands.options import add_verbosity
from citysim_twin.console import setup_logging, stderr
from citysim_twin.errors import CitySimTwinError

log = logging.getLogger("citysim_twin")

COMMANDS = (sites, info, build, synthesize, replay, conflicts, calibrate, export, cosim,
            plot, report, signals, lanes, sweep, site, convert)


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


USER_OS_ERRNOS = frozenset({
    errno.ENOENT, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR, errno.EEXIST,
    errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.ENAMETOOLONG, errno.ELOOP,
})
"""``OSError`` numbers that are about the user's files and folders (exit 2, not a bug)."""


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(-1 if args.quiet else args.verbose)
    try:
        result = args.func(args)
        return int(result or 0)
    except CitySimTwinError as exc:
        code = getattr(exc, "exit_code", 2)
        _error(str(exc))
        return code
    except KeyboardInterrupt:
        stderr.print("interrupted: outputs completed so far are kept; none is left half-written",
                     highlight=False)
        return 130
    except OSError as exc:
        if exc.errno not in USER_OS_ERRNOS:
            return _unexpected(args, exc)
        _error(os_error_message(exc))
        return 2
    except Exception as exc:  # the last line of defence: one line, never a bare traceback
        return _unexpected(args, exc)


def os_error_message(exc: OSError) -> str:
    """``path: reason`` of an ``OSError`` (both paths of a rename; the reason alone without)."""
    reason = exc.strerror or str(exc)
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    where = " -> ".join(str(p) for p in paths)
    return f"{where}: {reason}" if where else reason


def _error(message: str) -> None:
    stderr.print(f"[bold red]error:[/] {escape(message)}", markup=True, highlight=False)


def _unexpected(args: argparse.Namespace, exc: BaseException) -> int:
    """One line naming the command and the exception (the traceback with ``-v``); exit 1."""
    verbose = getattr(args, "verbose", 0) > 0
    if verbose:
        traceback.print_exception(exc, file=sys.stderr)
    text = " ".join(str(exc).split()) or (
        "out of memory" if isinstance(exc, MemoryError) else "(no message)")
    hint = "" if verbose else " (run with -v for the traceback)"
    _error(f"unexpected error in `citysim-twin {args.command}`: {type(exc).__name__}: {text}"
           f"{hint}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
