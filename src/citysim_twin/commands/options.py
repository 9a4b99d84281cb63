"""CLI options shared by the subcommands, defined once so they are spelled the same everywhere.

``site``, ``--out``, ``--json``, ``--data``, ``--format`` (and ``--recording``), ``--network``
(alias ``--net``), ``--strict``, ``--seed`` and ``-v``/``-q`` (accepted before or after the subcommand).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from citysim_twin.console import echo
from citysim_twin.fileio import to_jsonable
from citysim_twin.pipeline.datasets import FORMATS, RECORDING_HELP, split_reference
from citysim_twin.pipeline.site_path import site_and_data as site_and_data

Options = argparse._ActionsContainer
"""A parser, argument group or mutually exclusive group (anything with ``add_argument``)."""

SITE_HELP = "site name (see `citysim-twin sites`) or a scenario .toml"


def qualified(value: Any, fmt: str | None) -> Any:
    """``FORMAT:PATH`` for an existing recording path (not a ``.toml``) when a dataset format is
    given; anything else as it is (see :func:`citysim_twin.pipeline.datasets.split_reference`)."""
    if fmt is None or not isinstance(value, str) or value.lower().startswith(f"{fmt}:"):
        return value
    path = split_reference(value)[1]
    return f"{fmt}:{value}" if path.exists() and path.suffix != ".toml" else value


def with_recording(value: Any, recording: str | None) -> Any:
    """``PATH#ID`` for an existing recording path (not a ``.toml``) when ``--recording ID`` is
    given (:func:`citysim_twin.pipeline.datasets.parse_reference`); anything else as it is."""
    if recording is None or not isinstance(value, str) or value.endswith(f"#{recording}"):
        return value
    path = split_reference(value)[1]
    return f"{value}#{recording}" if path.exists() and path.suffix != ".toml" else value


class SiteArgument(argparse.Action):
    """Stores SITE (or the PATH of ``info``); after ``--format NAME``, a recording path as
    ``NAME:PATH``."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, with_recording(
            qualified(values, getattr(namespace, "format", None)),
            getattr(namespace, "recording", None)))


class FormatOption(argparse.Action):
    """``--format NAME``: stored, and applied to a SITE/PATH/--data recording path given before
    it (one given after it is qualified by :class:`SiteArgument` / ``--data``)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
        for dest in ("site", "target", "data", "source"):
            if isinstance(getattr(namespace, dest, None), str):
                setattr(namespace, dest, qualified(getattr(namespace, dest), values))


class RecordingOption(argparse.Action):
    """``--recording ID``: stored, and applied to a SITE/PATH/--data recording path given before
    it (one given after it: :class:`SiteArgument`)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
        for dest in ("site", "target", "data", "source"):
            if isinstance(getattr(namespace, dest, None), str):
                setattr(namespace, dest, with_recording(getattr(namespace, dest), values))


def add_site(p: Options, help: str = SITE_HELP, **kwargs: Any) -> None:
    """The positional SITE (a dataset recording folder too: see ``--format``)."""
    kwargs.setdefault("action", SiteArgument)
    p.add_argument("site", help=help, **kwargs)


def add_out(p: Options, default: str | None = "out",
            help: str = "output folder (files go to <out>/<site>/)") -> None:
    """``--out DIR``: output root."""
    p.add_argument("--out", default=default, help=help)


def add_json(p: Options, help: str = "print the report as JSON") -> None:
    """``--json``: the job's report on stdout instead of the summary."""
    p.add_argument("--json", action="store_true", help=help)


def echo_json(obj: Any, *, sort_keys: bool = True) -> None:
    """What ``--json`` prints: the report as indented JSON on stdout (numpy values, paths)."""
    echo(json.dumps(to_jsonable(obj), indent=2, sort_keys=sort_keys, default=str))


def add_data(p: Options, help: str = "CitySim recording folder or trajectory "
             "file (default: the site's synthetic sample)", **kwargs: Any) -> None:
    """``--data PATH``: the recording; and ``--format NAME`` (:func:`add_format`)."""
    kwargs.setdefault("metavar", "PATH")
    if kwargs.get("type") is None:
        kwargs.setdefault("action", SiteArgument)
    p.add_argument("--data", help=help, **kwargs)
    add_format(p)


def add_format(p: Options, **kwargs: Any) -> None:
    """``--format NAME``: the dataset of a recording folder (default: recognised from its files;
    :data:`citysim_twin.io.datasets.FORMATS`, through the pipeline)."""
    kwargs.setdefault("help", "dataset of the recording: " + ", ".join(FORMATS)
                      + " (default: recognised from the files)")
    kwargs.setdefault("action", FormatOption)
    p.add_argument("--format", choices=tuple(FORMATS), type=str.lower, metavar="NAME", **kwargs)
    p.add_argument("--recording", action=RecordingOption, metavar="ID",
                   help="one recording of a dataset folder or file holding several ("
                   + RECORDING_HELP + ")")


def add_network(p: Options, help: str, **kwargs: Any) -> None:
    """``--network`` (canonical) or ``--net`` (kept: the README and users use it)."""
    p.add_argument("--network", "--net", dest="network", help=help, **kwargs)


def add_strict(p: Options) -> None:
    """``--strict``: data warnings are errors."""
    p.add_argument("--strict", action="store_true", help="treat data warnings as errors")


def add_seed(p: Options, default: int, help: str) -> None:
    """``--seed N``."""
    p.add_argument("--seed", type=int, default=default, help=help)


def add_verbosity(p: Options, *, top_level: bool = False) -> None:
    """``-v``/``--verbose`` (repeatable) and ``-q``/``--quiet``.

    On subcommands their defaults are suppressed, so that ``citysim-twin -v replay ...`` is not
    reset by the subcommand's own (absent) flag.
    """
    count_default: Any = 0 if top_level else argparse.SUPPRESS
    quiet_default: Any = False if top_level else argparse.SUPPRESS
    group = p.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="count", default=count_default,
                       help="more logging")
    group.add_argument("-q", "--quiet", action="store_true", default=quiet_default,
                       help="warnings only, no progress")


def path_or_none(value: str | None) -> Path | None:
    """An optional path option as a Path."""
    return None if value is None else Path(value)
