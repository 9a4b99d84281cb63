"""Duplicate (carId, frameNum) rows of a raw CitySim file: dropped by a documented rule, reported.

The released files are raw detector output, and the format note says they may repeat frames. On
rows sorted by (carId, frameNum), file order kept within a key (:func:`.convert._sorted_columns`):

* **exact duplicates** — the same carId and frameNum and every used value equal
  (:data:`~.columns.USED_COLUMNS`): the first file row is kept, the later ones are dropped;
* **conflicting duplicates** — the same carId and frameNum, some value different: the row kept is
  the one whose centre [ft] lies nearest to where the vehicle's neighbouring frames put it
  (linear interpolation between the vehicle's nearest earlier and later frames that are not
  conflicting themselves; the one neighbour when there is only one side; the first file row on a
  tie or with no neighbour). On fixtures with one copy displaced by 1–10 m and put before or
  after the true row at random, this keeps the true row in all 60 cases at each of two sites,
  where "keep the first" keeps it in about half
  (``tests/test_reader_duplicates.py::test_the_neighbour_rule_beats_keep_first``).

Both are warnings (one summary line naming the file, how many rows and the first rows, then up
to :data:`DUPLICATE_EXAMPLES` dropped rows with the row kept), counted in
:class:`~.report.FileReport` (``duplicates_exact``, ``duplicates_conflicting``: rows dropped);
``strict=True`` (``--strict``) refuses the file instead, like every warning.
"""

from __future__ import annotations

import numpy as np

from citysim_twin.errors import Problem
from citysim_twin.io.citysim.report import FileReport

DUPLICATE_EXAMPLES = 5
"""Dropped duplicate rows listed (with the row kept) after each summary line."""
CENTRE = ("carCenterXft", "carCenterYft")
"""The columns the neighbour rule measures distance with [ft]."""


def drop_duplicates(cols: dict[str, np.ndarray], rows: np.ndarray, source: str,
                    warnings: list[Problem], report: FileReport
                    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``cols`` (sorted by carId, frameNum, file order within a key) and their 0-based file
    ``rows`` without duplicate keys, by the rules of the module docstring; warnings appended,
    the counts set in ``report``. Returns the inputs themselves when no key repeats."""
    car, frame = cols["carId"], cols["frameNum"]
    repeat = (car[1:] == car[:-1]) & (frame[1:] == frame[:-1])
    if not repeat.any():
        return cols, rows
    later = np.flatnonzero(repeat) + 1  # rows repeating the key of the row before them
    group_start = _group_starts(repeat)
    first_of = group_start[later]  # the group's first (earliest file) row
    same_values = np.ones(len(later), bool)
    for a in cols.values():
        same_values &= a[later] == a[first_of]
    # a group is exact when every later row equals its first one
    conflicting = np.unique(first_of[~same_values])
    exact = same_values & ~np.isin(first_of, conflicting)
    exact_drop = later[exact]
    drop = np.zeros(len(car), bool)
    drop[exact_drop] = True
    _warn(source, warnings, "exact duplicate row(s) (same carId, frameNum and values)",
          rows, exact_drop, first_of[exact], car, frame,
          "dropped, the same as row {kept}")
    report.duplicates_exact = len(exact_drop)
    if len(conflicting):
        keep_of, dropped, off = _neighbour_choice(cols, group_start, conflicting)
        drop[dropped] = True
        kept_rows = keep_of[np.searchsorted(conflicting, group_start[dropped])]
        _warn(source, warnings, "conflicting duplicate row(s) (same carId and frameNum, other "
              "values; the row nearest the vehicle's neighbouring frames is kept)",
              rows, dropped, kept_rows, car, frame,
              "dropped ({off:.2f} ft from the neighbours' position), row {kept} kept", off)
        report.duplicates_conflicting = len(dropped)
    keep = ~drop
    return {name: a[keep] for name, a in cols.items()}, rows[keep]


def _group_starts(repeat: np.ndarray) -> np.ndarray:
    """Index of the first row of each row's run of equal keys (``repeat[i]``: row i + 1 has the
    key of row i)."""
    n = len(repeat) + 1
    start = np.r_[True, ~repeat]
    return np.maximum.accumulate(np.where(start, np.arange(n), 0))


def _neighbour_choice(cols: dict[str, np.ndarray], group_start: np.ndarray,
                      conflicting: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each conflicting group (its first row in ``conflicting``): the row kept, and every
    row dropped with its distance [ft] from the neighbours' position (see the module docstring).

    The neighbours are the vehicle's nearest frames before and after the group that are not
    conflicting themselves (a run of damaged frames does not vote for its own copies)."""
    car, frame = cols["carId"], cols["frameNum"]
    x, y = (cols[c] for c in CENTRE)
    n = len(car)
    starts = np.flatnonzero(np.r_[True, group_start[1:] != group_start[:-1]])
    size_all = np.diff(np.r_[starts, n])
    g = np.searchsorted(starts, conflicting)  # group index of each conflicting group
    clean = np.ones(len(starts), bool)
    clean[g] = False
    idx = np.arange(len(starts))
    prev = np.r_[-1, np.maximum.accumulate(np.where(clean, idx, -1))[:-1]][g]
    nxt = np.r_[np.minimum.accumulate(np.where(clean, idx, len(starts))[::-1])[::-1][1:],
                len(starts)][g]
    gcar = car[starts]
    has_before = (prev >= 0) & (gcar[np.maximum(prev, 0)] == gcar[g])
    has_after = (nxt < len(starts)) & (gcar[np.minimum(nxt, len(starts) - 1)] == gcar[g])
    before, after = starts[np.maximum(prev, 0)], starts[np.minimum(nxt, len(starts) - 1)]
    fb, fa = frame[before], frame[after]
    w = np.where(has_before & has_after, (frame[conflicting] - fb) / np.maximum(fa - fb, 1), 0.0)
    w = np.where(has_after & ~has_before, 1.0, w)
    px = x[before] + w * (x[after] - x[before])
    py = y[before] + w * (y[after] - y[before])
    anchored = has_before | has_after
    size = size_all[g]
    member = np.repeat(conflicting, size) + np.arange(size.sum()) - np.repeat(np.cumsum(size) - size, size)
    group = np.repeat(np.arange(len(conflicting)), size)
    off = np.where(np.repeat(anchored, size),
                   np.hypot(x[member] - np.repeat(px, size), y[member] - np.repeat(py, size)), 0.0)
    # the nearest member of each group; the first on a tie (lexsort is stable)
    order = np.lexsort((member, off, group))
    best = order[np.r_[0, np.cumsum(size)[:-1]]]
    keep_of = member[best]
    is_kept = np.zeros(len(member), bool)
    is_kept[best] = True
    return keep_of, member[~is_kept], off[~is_kept]


def _warn(source: str, warnings: list[Problem], what: str, rows: np.ndarray, dropped: np.ndarray,
          kept: np.ndarray, car: np.ndarray, frame: np.ndarray, detail: str,
          off: np.ndarray | None = None) -> None:
    """One summary warning for the ``dropped`` rows (sorted indices), then the first of them in
    file order, each with the row ``kept`` for it (``detail`` formats ``kept`` and ``off``)."""
    if len(dropped) == 0:
        return
    in_file = np.argsort(rows[dropped], kind="stable")
    first = in_file[:DUPLICATE_EXAMPLES]
    listed = ", ".join(str(int(rows[dropped[i]]) + 1) for i in first)
    warnings.append(Problem(source, f"{len(dropped)} {what} dropped; first at row(s) {listed}",
                            None, "frameNum"))
    for i in first:
        d = dropped[i]
        text = detail.format(kept=int(rows[kept[i]]) + 1,
                             off=0.0 if off is None else float(off[i]))
        warnings.append(Problem(source, f"carId {int(car[d])} frame {int(frame[d])}: {text}",
                                int(rows[d]) + 1, "frameNum"))
