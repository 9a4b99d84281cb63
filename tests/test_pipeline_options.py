"""Shared CLI options are spelled the same on every command, and commands stay thin."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import citysim_twin
from citysim_twin.cli import build_parser

COMMANDS_DIR = Path(citysim_twin.__file__).parent / "commands"


@pytest.mark.parametrize("command", ["replay", "export", "cosim"])
@pytest.mark.parametrize("spelling", ["--network", "--net"])
def test_network_has_both_spellings(command, spelling):
    args = build_parser().parse_args([command, "intersection_a", spelling, "somewhere"])
    assert str(args.network) == "somewhere"


@pytest.mark.parametrize("argv", [["-v", "sites"], ["sites", "-v"], ["-vv", "info", "x"],
                                  ["info", "x", "-v", "-v"]])
def test_verbosity_before_or_after_the_command(argv):
    args = build_parser().parse_args(argv)
    assert args.verbose == argv.count("-v") + 2 * argv.count("-vv") and not args.quiet


def test_quiet_after_the_command():
    args = build_parser().parse_args(["replay", "intersection_a", "-q"])
    assert args.quiet and args.verbose == 0


@pytest.mark.parametrize("command,options", [
    ("build", ["--out", "--json", "--data"]),
    ("replay", ["--out", "--json", "--data", "--seed"]),
    ("conflicts", ["--out", "--json", "--data", "--seed"]),
    ("calibrate", ["--out", "--data", "--seed"]),
    ("export", ["--out", "--json"]),
    ("cosim", ["--out", "--data", "--seed"]),
    ("info", ["--json", "--data", "--strict"]),
    ("synthesize", ["--out", "--json", "--seed"]),
])
def test_shared_options_exist(command, options):
    sub = build_parser()._subparsers._group_actions[0]
    spelled = {s for a in sub.choices[command]._actions for s in a.option_strings}
    assert set(options) <= spelled


def test_commands_call_the_pipeline_only():
    """argparse → job → one pipeline call → printing: no feature imports, no local imports."""
    for path in sorted(COMMANDS_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef):
                assert not any(isinstance(n, (ast.Import, ast.ImportFrom)) for n in ast.walk(node)), \
                    f"{path.name}:{node.lineno}: import inside {node.name}()"
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("citysim_twin."):
                allowed = ("citysim_twin.pipeline", "citysim_twin.commands", "citysim_twin.console",
                           "citysim_twin.fileio")
                assert node.module.startswith(allowed), f"{path.name}: imports {node.module}"


def test_no_import_error_seams_in_the_hallway():
    src = Path(citysim_twin.__file__).parent
    files = [src / "cli.py", *COMMANDS_DIR.glob("*.py"), *(src / "pipeline").glob("*.py"),
             src / "cosim" / "run.py", src / "cosim" / "replay.py"]
    for path in files:
        text = path.read_text(encoding="utf-8")
        assert "except ImportError" not in text and "except (ImportError" not in text, path
        assert "only when available" not in text, path
