"""Every command's ``--help`` renders (argparse expands ``%`` in help texts only when printing)."""

from __future__ import annotations

import argparse

import pytest

from citysim_twin.cli import build_parser


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    out: dict[str, argparse.ArgumentParser] = {}
    for action in actions:
        for name, sub in action.choices.items():
            out[name] = sub
            for inner, subsub in _subcommands(sub).items():
                out[f"{name} {inner}"] = subsub
    return out


def test_top_level_help_lists_every_command():
    parser = build_parser()
    text = parser.format_help()
    names = [n for n in _subcommands(parser) if " " not in n]
    assert len(names) >= 15
    missing = [n for n in names if n not in text]
    assert not missing, missing


@pytest.mark.parametrize("name", sorted(_subcommands(build_parser())))
def test_each_command_help_renders(name):
    sub = _subcommands(build_parser())[name]
    text = sub.format_help()
    assert text.startswith("usage: citysim-twin " + name)
