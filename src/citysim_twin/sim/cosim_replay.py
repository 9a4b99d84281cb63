"""Background traffic for co-simulation from the site's recording, via the replay engine.

``exact``: every matched vehicle replayed with moveToXY on its full route; ``model``: every vehicle
inserted at its observed entry and driven by SUMO's car-following model (calibrated vTypes when the
network carries them); ``hybrid``: exact vehicles with their observed speed so model-driven ones
react. The replay engine (:class:`citysim_twin.sim.replay.ReplayEngine`) is *attached* to the
co-simulation's SUMO and does one data step per simulation step (its step includes
``simulationStep``), so egos and replayed vehicles share one clock. When the recording ends,
SUMO keeps running (model-driven vehicles finish their trips; no new replayed vehicles).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from citysim_twin.errors import UserInputError

log = logging.getLogger(__name__)


@dataclass
class ReplayBackground:
    """Adapter: a :class:`ReplayEngine` as a co-simulation :class:`Background`."""

    replay: object  # citysim_twin.sim.replay.ReplayEngine
    name: str = "exact"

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
    def for_site(cls, scenario, network, settings) -> "ReplayBackground":
        """Plan the site's recording (first segment) on ``network`` for ``settings.mode``."""
        try:
            from citysim_twin.io.citysim import read_tracks
            from citysim_twin.mapmatch import LaneIndex, match_tracks
            from citysim_twin.recordings import resolve_recording
            from citysim_twin.sim.replay import ReplayEngine
            from citysim_twin.sim.replay_plan import build_plan
        except ImportError as exc:
            raise UserInputError(
                f"replayed background traffic needs the replay part ({exc}); use --mode flows"
            ) from None
        source = resolve_recording(scenario, settings.data_dir)
        tracks, _report = read_tracks(source, scenario)
        first = tracks["segment"].min()
        tracks = tracks[tracks["segment"] == first].reset_index(drop=True)
        index = LaneIndex.from_net(network.net_file)
        matches, _match_report = match_tracks(tracks, network.georef, index)
        mode = settings.mode
        all_tids = set(int(t) for t in tracks["track_id"].unique())
        model_ids = all_tids if mode == "model" else set()
        if mode == "hybrid":  # every second vehicle model-driven, deterministic
            model_ids = set(sorted(all_tids)[1::2])
        plan = build_plan(
            tracks, matches, index, network.georef, fps=scenario.fps,
            model_ids=model_ids, all_model=(mode == "model"),
        )  # fmt: skip
        replay = ReplayEngine(plan, network.net_file, network.georef,
                              additional=network.additional, seed=settings.seed)  # fmt: skip
        log.info("replay background: %d vehicles (%s) from %s", len(plan.vehicles), mode, source)
        return cls(replay, name=mode)
