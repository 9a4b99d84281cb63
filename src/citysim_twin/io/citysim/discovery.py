"""Finding the files of a CitySim recording: trajectory segments and signal logs.

A recording folder is ``<Site>/Trajectories/<Name>-NN.csv`` (or ``.csv.gz`` / ``.parquet``)
with signal logs anywhere below ``<Site>/``; the scenario's file patterns say which names are
which. macOS resource forks (``._*``), ``*_located.csv`` and ``metadata.csv`` are never
trajectories. A ``SYNTHETIC.md`` next to the files marks generated (not recorded) data.
"""

from __future__ import annotations

import fnmatch
import logging
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.scenario import Scenario

SKIP_NAMES: tuple[str, ...] = ("._*", "*_located.csv", "metadata.csv")
"""Files in a trajectory folder that are never trajectories."""
SYNTHETIC_MARKER = "SYNTHETIC.md"
"""A file of this name in the site or trajectory folder marks synthetic data."""
log = logging.getLogger(__name__)
_SUFFIX_RANK = {".parquet": 0, ".csv": 1, ".gz": 2}
"""Which copy of one segment is read: Parquet first, then CSV, then gzipped CSV."""


_SEGMENT_NUMBER = re.compile(r"^(?P<name>.+)-(?P<number>\d{2})$")
"""``<Name>-NN``: a trajectory segment's name and two-digit number."""


@dataclass(frozen=True)
class Recording:
    """Files of one CitySim recording folder."""

    root: Path
    trajectory_files: tuple[Path, ...]
    signal_files: tuple[Path, ...]
    synthetic: bool

    def signal_for(self, trajectory_file: str | Path) -> Path | None:
        """The signal file of a trajectory segment: the one named ``<Name>-NN…``, else the one
        with the segment's ``-NN`` in its name (the release's ``IntersectionA-01…`` beside
        the older ``University@Alafaya-01.csv``), else the only one."""
        stem = segment_stem(Path(trajectory_file))
        matches = [s for s in self.signal_files if s.name.startswith(stem)]
        if len(matches) == 1:
            return matches[0]
        number = _SEGMENT_NUMBER.match(stem)
        if number and not matches:
            nn = re.compile(rf"-{number['number']}(?!\d)")
            matches = [s for s in self.signal_files if nn.search(s.name)]
            if len(matches) == 1:
                return matches[0]
        return self.signal_files[0] if len(self.signal_files) == 1 else None


def segment_stem(path: Path) -> str:
    """File name without its trajectory suffix (``.csv.gz``, ``.csv``, ``.parquet``)."""
    name = path.name
    for suffix in (".csv.gz", ".csv", ".parquet"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def is_synthetic(*folders: Path) -> bool:
    """Whether any of ``folders`` holds the :data:`SYNTHETIC_MARKER` file."""
    return any((d / SYNTHETIC_MARKER).is_file() for d in folders)


def _skipped(name: str) -> bool:
    return any(fnmatch.fnmatch(name, pat) for pat in SKIP_NAMES)


def _matching(folder: Path, patterns: Iterable[str], *, recursive: bool = False) -> list[Path]:
    if not folder.is_dir():
        return []
    patterns = tuple(patterns)
    files = folder.rglob("*") if recursive else folder.iterdir()
    return sorted(
        p for p in files
        if p.is_file() and not _skipped(p.name) and any(fnmatch.fnmatch(p.name, pat) for pat in patterns)
    )


def _is_signal(path: Path, scenario: Scenario) -> bool:
    return any(fnmatch.fnmatch(path.name, pat) for pat in scenario.signal_patterns)


def _dedupe_segments(files: list[Path]) -> list[Path]:
    """One file per segment: prefer .parquet, then .csv, then .csv.gz of the same stem."""
    best: dict[str, Path] = {}
    for f in files:
        stem = segment_stem(f)
        if stem not in best or _SUFFIX_RANK.get(f.suffix, 3) < _SUFFIX_RANK.get(best[stem].suffix, 3):
            best[stem] = f
    return sorted(best.values())


def check_one_name_per_segment(files: list[Path]) -> None:
    """Refuse a folder holding one segment number under two names (``IntersectionA-01.csv`` and
    the older release's ``University@Alafaya-01.csv``): both would be read, every vehicle twice."""
    names: dict[str, list[Path]] = {}
    for f in files:
        m = _SEGMENT_NUMBER.match(segment_stem(f))
        if m:
            names.setdefault(m["number"], []).append(f)
    clashes = {n: fs for n, fs in names.items() if len(fs) > 1}
    if clashes:
        number, both = min(clashes.items())
        raise UserInputError(
            f"{display_path(both[0].parent)}: segment {number} is there under {len(both)} names "
            f"({', '.join(f.name for f in both)}), e.g. two releases of the same video; keep one "
            "name per segment (moving the other release's files into another folder)")


_DATA_SUFFIXES = (".csv", ".csv.gz", ".parquet")
_warned: set[tuple[Path, str]] = set()
"""Files already named by :func:`_warn_unread` (a command looks a folder up several times)."""


def _warn_unread(folder: Path, read: list[Path], scenario: Scenario) -> None:
    """Warn once about each data-like file of the trajectory folder that is not read: a name
    the scenario's patterns miss (``IntersectionA-4.csv``, ``IntersectionA-04.CSV``) would
    otherwise drop its segment silently."""
    signal_patterns = tuple(scenario.signal_patterns)
    for p in sorted(folder.iterdir()):
        key = (p, p.name)
        if (key in _warned or not p.is_file() or p in read or _skipped(p.name)
                or not p.name.lower().endswith(_DATA_SUFFIXES)
                or any(fnmatch.fnmatch(p.name, pat) for pat in signal_patterns)
                or any(segment_stem(p) == segment_stem(f) for f in read)):  # another copy
            continue
        _warned.add(key)
        log.warning("%s: not read as a trajectory segment (its name matches none of %s)",
                    display_path(p), ", ".join(scenario.trajectory_patterns))


def find_recording(root: str | Path, scenario: Scenario) -> Recording:
    """Trajectory and signal files of a CitySim folder (``root``, ``root/<folder name>`` or the
    folder of trajectories itself), matched by the scenario's file patterns.

    Raises :class:`UserInputError` when no trajectory file is found.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserInputError(f"{display_path(root)}: not a folder")
    if root.name == "Trajectories":  # given the trajectory folder itself: the site is its parent
        root = root.parent
    candidates = [root] + [root / name for name in scenario.folder_names]
    for site_dir in candidates:
        for traj_dir in (site_dir / "Trajectories", site_dir):
            files = _matching(traj_dir, scenario.trajectory_patterns)
            files = [f for f in files if not _is_signal(f, scenario)]
            if files:
                files = _dedupe_segments(files)
                check_one_name_per_segment(files)
                _warn_unread(traj_dir, files, scenario)
                signals = [
                    s for s in _matching(site_dir, scenario.signal_patterns, recursive=True)
                    if s not in files
                ] if scenario.signal_patterns else []
                return Recording(site_dir, tuple(files), tuple(signals),
                                 is_synthetic(site_dir, traj_dir))
    patterns = ", ".join(scenario.trajectory_patterns)
    raise UserInputError(
        f"{display_path(root)}: no trajectory files ({patterns}) in it, in its Trajectories/ "
        f"folder or in a site folder named {', '.join(scenario.folder_names)}"
    )
