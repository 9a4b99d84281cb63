"""``--simulate-ids`` parsing: which observed vehicles a hybrid replay hands to SUMO's models.

Tokens (comma-separated, combined by union): an integer car id (matches ``car_id`` in any
segment) or track id (``segment·10⁷ + car_id``); ``first:N`` — the N vehicles seen first;
``random:N[:SEED]`` — N vehicles drawn reproducibly; ``lane:K`` — vehicles whose first sample
lies in CitySim lane polygon K.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError


def select_vehicles(tracks: pd.DataFrame, spec: str) -> set[int]:
    """Track ids selected by ``spec`` (see module docstring); unknown ids are an input error."""
    first = tracks.sort_values(["t", "track_id"], kind="stable").drop_duplicates("track_id")
    all_ids = np.sort(tracks["track_id"].unique())
    chosen: set[int] = set()
    for raw in spec.split(","):
        tok = raw.strip()
        if not tok:
            continue
        name, _, arg = tok.partition(":")
        try:
            if tok.lstrip("-").isdigit():
                v = int(tok)
                hit = tracks.loc[(tracks["track_id"] == v) | (tracks["car_id"] == v), "track_id"]
                if hit.empty:
                    raise UserInputError(f"--simulate-ids: vehicle {v} is not in the recording")
                chosen |= set(int(x) for x in hit.unique())
            elif name == "first":
                chosen |= set(int(x) for x in first["track_id"].head(int(arg)))
            elif name == "random":
                n, _, seed = arg.partition(":")
                rng = np.random.default_rng(int(seed) if seed else 0)
                k = min(int(n), len(all_ids))
                chosen |= set(int(x) for x in rng.choice(all_ids, size=k, replace=False))
            elif name == "lane":
                chosen |= set(int(x) for x in first.loc[first["lane_id"] == int(arg), "track_id"])
            else:
                raise ValueError(tok)
        except ValueError:
            raise UserInputError(
                f"--simulate-ids: cannot read '{tok}' (use ids, first:N, random:N[:SEED], lane:K)"
            ) from None
    if not chosen:
        raise UserInputError(f"--simulate-ids '{spec}' selects no vehicle")
    return chosen
