"""Background traffic for co-simulation from the site's recording, via the replay engine.

``exact``: every matched vehicle replayed with moveToXY on its full route; ``model``: every vehicle
inserted at its observed entry and driven by SUMO's car-following model (calibrated vTypes when the
network carries them); ``hybrid``: exact vehicles with their observed speed so model-driven ones
react (``--simulate-ids`` picks the model-driven ones; ``--vtypes`` loads calibrated vTypes).
The replay engine (:class:`citysim_twin.replay.engine.ReplayEngine`) is *attached* to the
co-simulation's SUMO and does one data step per simulation step (its step includes
``simulationStep``), so egos and replayed vehicles share one clock. When the recording ends,
SUMO keeps running (model-driven vehicles finish their trips; no new replayed vehicles).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from citysim_twin.replay.engine import ReplayEngine
from citysim_twin.replay.mapmatch import LaneIndex, match_tracks
from citysim_twin.replay.plan import build_plan, resample_tracks
from citysim_twin.replay.select import select_vehicles

log = logging.getLogger(__name__)

STEP_FRAMES = 3
"""Data frames per SUMO step: 3 at 30 fps = 0.1 s (SUMO keeps whole milliseconds)."""


@dataclass
class ReplayBackground:
    """Adapter: a :class:`ReplayEngine` as a co-simulation :class:`Background`."""

    replay: ReplayEngine
    name: str = "exact"
    additional: tuple = ()  # extra SUMO additional files (calibrated vTypes)
    synthetic: bool = False  # the recording is synthetic (labelled so in outputs)
    source: str = ""

    @property
    def step_length(self) -> float:
        return float(self.replay.plan.step_length)

    @property
    def begin(self) -> float:
        return float(self.replay.begin_time)

    def sumo_options(self) -> list[str]:
        return []

    def after_start(self, sumo) -> None:
        self.replay.attach(sumo)

    def before_step(self, sumo, time_s: float) -> None:
        return None

    def advance(self, sumo) -> None:
        """One step: the replay's data step while it lasts, then plain SUMO steps."""
        if self.replay.done:
            sumo.simulationStep()
        else:
            self.replay.step()

    @classmethod
    def for_tracks(cls, tracks: pd.DataFrame, network, settings, *, fps: float,
                   source: str = "") -> ReplayBackground:
        """Plan the first segment of a recording's canonical ``tracks`` on ``network`` (a
        :class:`citysim_twin.cosim.run.SiteNetwork`) for ``settings.mode``."""
        synthetic = bool(tracks.attrs.get("synthetic", False))
        first = tracks["segment"].min()
        tracks = tracks[tracks["segment"] == first].reset_index(drop=True)
        tracks = resample_tracks(tracks, STEP_FRAMES)
        index = LaneIndex.from_net(network.net_file)
        matches, _match_report = match_tracks(tracks, network.georef, index)
        mode = settings.mode
        model_ids: set[int] = set()
        if mode == "hybrid":
            model_ids = hybrid_selection(tracks, settings.simulate_ids)
        plan = build_plan(
            tracks, matches, index, network.georef, fps=fps, step_frames=STEP_FRAMES,
            model_ids=model_ids, all_model=(mode == "model"),
        )
        vtypes = (Path(settings.vtypes_file),) if settings.vtypes_file else ()
        replay = ReplayEngine(plan, network.net_file, network.georef,
                              additional=network.additional + vtypes, seed=settings.seed)
        log.info("replay background: %d vehicles (%s, %d model-driven) from %s",
                 len(plan.vehicles), mode, len(model_ids) if mode == "hybrid" else
                 (len(plan.vehicles) if mode == "model" else 0), source)
        return cls(replay, name=mode, additional=vtypes, synthetic=synthetic, source=source)


def hybrid_selection(tracks, spec: str | None) -> set[int]:
    """Model-driven track ids of a hybrid run: ``spec`` as ``citysim-twin replay --simulate-ids``
    (e.g. ``first:20``, ``random:50:1``), default every second vehicle by track id."""
    if spec:
        return select_vehicles(tracks, spec)
    return set(sorted(int(t) for t in tracks["track_id"].unique())[1::2])
