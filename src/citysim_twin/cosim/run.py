"""One co-simulation run: network + background traffic + engine + server, outputs on exit.

:func:`run_cosim` serves one client on a given :class:`SiteNetwork` with a background traffic
source (:func:`make_background`: ``exact`` / ``model`` / ``hybrid`` from the replay engine on the
tracks it is given, or synthetic ``flows``): it starts SUMO, binds the server (loopback by
default) and serves until the client leaves. Which network and which recording is the pipeline's
choice (:func:`citysim_twin.pipeline.cosim`); :func:`resolve_network` is the plain default.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from citysim_twin.cosim.demand import fringe_flows
from citysim_twin.cosim.engine import Background, CosimEngine, EngineConfig, RouteFileBackground
from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.cosim.recorder import CosimRecorder
from citysim_twin.cosim.replay import ReplayBackground
from citysim_twin.cosim.server import CosimServer, ServerOptions
from citysim_twin.errors import UserInputError
from citysim_twin.export.frame import usd_frame
from citysim_twin.geo import Georeference
from citysim_twin.network import BuiltNetwork, ensure_network
from citysim_twin.network.netxml import read_location
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

REPLAY_MODES = ("exact", "model", "hybrid")
MODES = REPLAY_MODES + ("flows",)
FLOWS_FILE = "background_flows.rou.xml"
DEFAULT_STEP_S = 0.1
"""SUMO keeps time in whole ms, so the 30 fps data clock is resampled to 3 frames = 0.1 s."""


@dataclass(frozen=True)
class CosimSettings:
    """Run settings: background ``mode``, clock ``step_length`` [s] (None = data clock), ``seed``,
    ``flow_veh_per_hour`` for ``flows``, optional ``net_file`` override, ``fcd`` output,
    ``simulate_ids`` (hybrid selection) and ``vtypes_file`` (calibrated vTypes) for replay."""

    mode: str = "exact"
    step_length: float | None = None
    begin: float = 0.0
    seed: int = 42
    flow_veh_per_hour: float = 2400.0
    net_file: Path | None = None
    data_dir: Path | None = None
    fcd: bool = False
    simulate_ids: str | None = None
    vtypes_file: Path | None = None


@dataclass(frozen=True)
class SiteNetwork:
    """The network SUMO runs on, and its georeference (net_offset set)."""

    net_file: Path
    additional: tuple[Path, ...]
    georef: Georeference


def network_from_file(scenario: Scenario, net_file: Path,
                      georef: Georeference | None = None) -> SiteNetwork:
    """A given ``.net.xml`` with ``georef`` (default the scenario's) and the net's offset."""
    net_file = Path(net_file)
    if not net_file.is_file():
        raise UserInputError(f"{net_file}: network file not found")
    georef = georef or scenario.georef
    location = read_location(net_file)
    offset, proj = location.net_offset, location.proj
    if proj not in ("!", georef.proj4):
        log.warning("%s: projection %r differs from the site's %r; the frame follows the site",
                    net_file, proj, georef.proj4)
    return SiteNetwork(net_file, (), georef.with_net_offset(offset))


def built_site_network(built: BuiltNetwork) -> SiteNetwork:
    """A built network in exactly the frame of its USD/OpenDRIVE export, with its signals."""
    additional = (Path(built.tls_file),) if built.tls_file else ()
    georef, _description = usd_frame(built)
    return SiteNetwork(Path(built.net_file), additional, georef)


def resolve_network(scenario: Scenario, net_file: Path | None = None) -> SiteNetwork:
    """The site's built network (cached build), or ``net_file`` with the scenario georeference."""
    if net_file is not None:
        return network_from_file(scenario, net_file)
    return built_site_network(ensure_network(scenario))


def make_background(scenario: Scenario, network: SiteNetwork, settings: CosimSettings,
                    out_dir: Path, tracks: pd.DataFrame | None = None,
                    source: str = "") -> Background:
    """The background traffic source for ``settings.mode`` (replay modes need ``tracks``: the
    recording's canonical tracks, read from ``source``)."""
    if settings.mode == "flows":
        flows = fringe_flows(
            network.net_file, out_dir / FLOWS_FILE, veh_per_hour=settings.flow_veh_per_hour
        )
        return RouteFileBackground([flows])
    if settings.mode in REPLAY_MODES:
        if tracks is None:
            raise UserInputError(f"--mode {settings.mode} replays a recording: no tracks given")
        return ReplayBackground.for_tracks(tracks, network, settings, fps=scenario.fps,
                                           source=source)
    raise UserInputError(f"unknown co-simulation mode {settings.mode!r}; choose from {MODES}")


def run_cosim(
    scenario: Scenario,
    out_dir: Path,
    settings: CosimSettings | None = None,
    options: ServerOptions | None = None,
    *,
    network: SiteNetwork | None = None,
    tracks: pd.DataFrame | None = None,
    source: str = "",
    report_extra: dict | None = None,
    on_listening: Callable[[str, int], None] | None = None,
) -> str:
    """Serve one co-simulation client; returns the end reason. Outputs go to ``out_dir``.

    ``network`` default :func:`resolve_network`; ``tracks`` (from ``source``) feed the replay
    modes; ``report_extra`` keys go into ``cosim_report.json``.
    """
    settings = settings or CosimSettings()
    options = options or ServerOptions()
    out_dir = Path(out_dir)
    network = network or resolve_network(scenario, settings.net_file)
    out_dir.mkdir(parents=True, exist_ok=True)
    background = make_background(scenario, network, settings, out_dir, tracks, source)
    data_step = getattr(background, "step_length", None)
    if data_step and settings.step_length and abs(settings.step_length - data_step) > 1e-9:
        raise UserInputError(
            f"--step-length {settings.step_length} s: replayed traffic runs on the data clock "
            f"({data_step} s); leave --step-length out or use --mode flows"
        )
    step_length = settings.step_length or data_step
    step_length = float(step_length or DEFAULT_STEP_S)
    config = EngineConfig(
        net_file=network.net_file,
        additional=network.additional + tuple(getattr(background, "additional", ())),
        background=background,
        step_length=step_length,
        begin=getattr(background, "begin", settings.begin),
        seed=settings.seed,
        fcd_file=(out_dir / "fcd.xml") if settings.fcd else None,
    )
    frame = CosimFrame(network.georef)
    info = {
        "site": scenario.name,
        "mode": settings.mode,
        "background": background.name,
        "background_synthetic": bool(getattr(background, "synthetic", False)),
        "background_source": Path(str(getattr(background, "source", ""))).name,
        "step_length": step_length,
        "seed": settings.seed,
        "net_file": network.net_file.name,
    }
    engine = CosimEngine(config)
    engine.start()
    try:
        recorder = CosimRecorder(out_dir, frame, info | {"protocol": "citysim-twin-cosim/1"}
                                 | (report_extra or {}))
        server = CosimServer(engine, frame, recorder, options, info=info)
        try:
            host, port = server.bind()
        except OSError as exc:
            raise UserInputError(f"cannot serve on {options.host}:{options.port}: {exc}") from None
        if on_listening is not None:
            on_listening(host, port)
        return server.serve()
    finally:
        engine.close()
