"""Do a site's lane polygons belong to this recording? Two figures, one warning, ``--strict`` stops.

A recording read with a site's lane polygons (``[lanes] file``) is checked on two figures:

- ``explained_fraction``: the share of rows whose box centre lies inside some polygon (the
  official test, :func:`citysim_twin.io.lanes.lane_id_at`, on the centre pixel); below
  :data:`MIN_EXPLAINED` (90 %) the polygons do not describe where these vehicles drive;
- ``laneid_disagreement_fraction``: the share of rows whose file ``laneId`` differs from the
  polygon test (the reader's per-file agreement, pooled by rows); above
  :data:`MAX_DISAGREEMENT` (10 %) the recording was labelled with other polygons. Skipped when
  the recording carries no laneIds (every laneId −1, as in a user's own conversion).

Either failure logs one warning with the figure; with ``strict`` it raises
:class:`~citysim_twin.errors.DataValidationError` (exit 2). A job that reads a recording calls
:func:`check_lane_polygons` once after the read (``info`` does; see ``docs/sites.md``).
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem
from citysim_twin.io.citysim import ReadReport
from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

MIN_EXPLAINED = 0.90
"""Least share of rows whose centre is inside some lane polygon."""
MAX_DISAGREEMENT = 0.10
"""Largest share of rows whose laneId differs from the polygon test."""
CHECK_SAMPLE = 200_000
"""Rows (evenly strided) tested against the polygons."""


def lane_polygon_check(scenario: Scenario, tracks: pd.DataFrame, read: ReadReport
                       ) -> dict | None:
    """The two figures and the problems found (None without a lane file or rows)."""
    if scenario.lanes_path is None or tracks.empty:
        return None
    polygons = site_lane_polygons(scenario)
    step = max(1, len(tracks) // CHECK_SAMPLE)
    sample = tracks.iloc[::step]
    X, Y = read.georef.site_to_px(sample["x"].to_numpy(), sample["y"].to_numpy())
    inside = lane_id_at(polygons, X, Y) >= 0
    explained = float(inside.mean())
    lane_file = tracks["lane_id"].to_numpy()
    has_lane_ids = bool((lane_file >= 0).any())
    rows = [f.rows_kept for f in read.files if f.lane_agreement is not None]
    agree = [f.lane_agreement for f in read.files if f.lane_agreement is not None]
    disagreement = (float(1.0 - np.average(agree, weights=rows))
                    if has_lane_ids and agree and sum(rows) > 0 else None)
    where = f"{scenario.lanes_path.name} ({len(polygons)} polygons of site {scenario.name})"
    problems = []
    if explained < MIN_EXPLAINED:
        problems.append(
            f"the lane polygons {where} explain only {explained:.1%} of the recording's rows "
            f"(rows whose centre is inside some polygon; expected >= {MIN_EXPLAINED:.0%}): "
            "are they this site's polygons? (check --site or [lanes] file)")
    if disagreement is not None and disagreement > MAX_DISAGREEMENT:
        problems.append(
            f"the recording's laneIds disagree with the polygon test of {where} on "
            f"{disagreement:.1%} of rows (expected <= {MAX_DISAGREEMENT:.0%}): the recording "
            "was labelled with other polygons")
    return {
        "lanes_file": str(scenario.lanes_path),
        "polygons": len(polygons),
        "rows_tested": int(len(sample)),
        "explained_fraction": explained,
        "laneid_disagreement_fraction": disagreement,
        "recording_has_lane_ids": has_lane_ids,
        "min_explained": MIN_EXPLAINED,
        "max_disagreement": MAX_DISAGREEMENT,
        "ok": not problems,
        "problems": problems,
    }


def check_lane_polygons(scenario: Scenario, tracks: pd.DataFrame, read: ReadReport, *,
                        strict: bool = False) -> dict | None:
    """:func:`lane_polygon_check`, its problems logged as warnings (raised with ``strict``)."""
    result = lane_polygon_check(scenario, tracks, read)
    if result is None or result["ok"]:
        return result
    if strict:
        raise DataValidationError([Problem(read.source, p, column="laneId")
                                   for p in result["problems"]])
    for p in result["problems"]:
        log.warning("%s: %s", read.source, p)
    return result
