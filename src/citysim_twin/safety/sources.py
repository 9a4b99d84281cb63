"""Where the conflict analysis gets its tracks: a CitySim recording folder or a track file.

Which recording a site's analysis uses by default is the pipeline's choice
(:func:`citysim_twin.pipeline.recordings.resolve_recording`); this module only reads given paths.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.io.citysim import read_tracks


def load_tracks(scenario, *, data: str | Path | None = None,
                tracks: str | Path | None = None) -> tuple[pd.DataFrame, str]:
    """Canonical tracks and a label naming where they came from.

    ``tracks``: a CitySim ``.csv``/``.csv.gz`` or a canonical/CitySim ``.parquet`` file;
    ``data``: a CitySim folder (or file). One of the two is needed.
    """
    if tracks is not None:
        path = Path(tracks)
        if not path.is_file():
            raise UserInputError(f"{display_path(path)}: track file not found (--tracks)")
    elif data is not None:
        path = Path(data)
        if not path.exists():
            raise UserInputError(f"{display_path(path)}: recording folder or file not found (--data)")
    else:
        raise UserInputError("no tracks given: pass a recording folder (data=) or a track file "
                             "(tracks=)")
    df, _ = read_tracks(path, scenario)
    return df, display_path(path)
