"""Where the conflict analysis gets its tracks: a recording folder, a track file, or the default
recording of a site (:func:`citysim_twin.recordings.resolve_recording`)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from citysim_twin.errors import UserInputError, display_path


def load_tracks(scenario, *, data: str | Path | None = None,
                tracks: str | Path | None = None) -> tuple[pd.DataFrame, str]:
    """Canonical tracks and a label naming where they came from.

    ``tracks``: a CitySim ``.csv``/``.csv.gz`` or a canonical/CitySim ``.parquet`` file;
    ``data``: a CitySim folder; neither: the site's default recording.
    """
    from citysim_twin.io.citysim import read_tracks

    if tracks is not None:
        path = Path(tracks)
        if not path.is_file():
            raise UserInputError(f"{display_path(path)}: track file not found (--tracks)")
        source = path
    else:
        from citysim_twin.recordings import resolve_recording

        source = resolve_recording(scenario, data)
    df, _ = read_tracks(source, scenario)
    return df, display_path(source)
