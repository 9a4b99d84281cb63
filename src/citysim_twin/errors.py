"""One small exception hierarchy. Every message names the file, row, column or lane at fault.

``UserInputError`` (and subclasses) are problems with what the user gave us: the CLI prints the
message and exits with code 2, without a traceback. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


class CitySimTwinError(Exception):
    """Base class of every error raised on purpose by citysim-twin."""


class UserInputError(CitySimTwinError):
    """Bad input from the user (file, option, scenario). CLI exit code 2."""

    exit_code = 2


class ScenarioError(UserInputError):
    """A scenario TOML file is missing, malformed or inconsistent."""


class ExternalToolError(CitySimTwinError):
    """A SUMO binary (netconvert, sumo, ...) failed. CLI exit code 3."""

    exit_code = 3


@dataclass(frozen=True)
class Problem:
    """One problem found while validating a file: where it is and what is wrong."""

    file: str
    message: str
    row: int | None = None  # 1-based data row (header excluded) when known
    column: str | None = None

    def __str__(self) -> str:
        where = self.file
        if self.row is not None:
            where += f", row {self.row}"
        if self.column is not None:
            where += f", column '{self.column}'"
        return f"{where}: {self.message}"


class DataValidationError(UserInputError):
    """All problems found in one or more input files, raised once (collect-then-raise)."""

    def __init__(self, problems: list[Problem], max_shown: int = 25):
        self.problems = list(problems)
        shown = [str(p) for p in self.problems[:max_shown]]
        more = len(self.problems) - len(shown)
        text = "\n  ".join(shown)
        if more > 0:
            text += f"\n  ... and {more} more problem(s)"
        super().__init__(f"{len(self.problems)} problem(s) in input data:\n  {text}")


def display_path(path: str | Path) -> str:
    """A path as shown in messages (as given; no resolution surprises)."""
    return str(path)
