"""One co-simulation run: network + background traffic + engine + server, outputs on exit.

:func:`run_cosim` is what ``citysim-twin cosim`` calls: it resolves the site's network
(:func:`citysim_twin.network.ensure_network`, or a given ``.net.xml``), the background traffic
(``exact`` / ``model`` / ``hybrid`` from the replay engine, or synthetic ``flows``), starts SUMO,
binds the server (loopback by default) and serves one client until it leaves.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.cosim.demand import fringe_flows
from citysim_twin.cosim.engine import CosimEngine, EngineConfig, RouteFileBackground
from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.cosim.recorder import CosimRecorder
from citysim_twin.cosim.server import CosimServer, ServerOptions
from citysim_twin.errors import UserInputError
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
    georef: object


def resolve_network(scenario: Scenario, net_file: Path | None = None) -> SiteNetwork:
    """The site's built network (cached build), or ``net_file`` with the scenario georeference."""
    if net_file is not None:
        net_file = Path(net_file)
        if not net_file.is_file():
            raise UserInputError(f"{net_file}: network file not found")
        location = read_location(net_file)
        offset, proj = location.net_offset, location.proj
        if proj not in ("!", scenario.georef.proj4):
            log.warning("%s: projection %r differs from the site's %r; the frame follows the site",
                        net_file, proj, scenario.georef.proj4)
        return SiteNetwork(net_file, (), scenario.georef.with_net_offset(offset))
    try:
        from citysim_twin.network import ensure_network
    except ImportError:
        raise UserInputError(
            "the network builder is not available in this installation; pass --net FILE"
        ) from None
    built = ensure_network(scenario)
    additional = (Path(built.tls_file),) if built.tls_file else ()
    try:  # exactly the frame of the USD/OpenDRIVE export of this network
        from citysim_twin.export.frame import usd_frame

        georef, _description = usd_frame(built)
    except ImportError:
        georef = built.georef
    return SiteNetwork(Path(built.net_file), additional, georef)


def make_background(scenario: Scenario, network: SiteNetwork, settings: CosimSettings, out_dir: Path):
    """The background traffic source for ``settings.mode``."""
    if settings.mode == "flows":
        flows = fringe_flows(
            network.net_file, out_dir / FLOWS_FILE, veh_per_hour=settings.flow_veh_per_hour
        )
        return RouteFileBackground([flows])
    if settings.mode in REPLAY_MODES:
        from citysim_twin.cosim.replay import ReplayBackground

        return ReplayBackground.for_site(scenario, network, settings)
    raise UserInputError(f"unknown co-simulation mode {settings.mode!r}; choose from {MODES}")


def run_cosim(
    scenario: Scenario,
    out_dir: Path,
    settings: CosimSettings | None = None,
    options: ServerOptions | None = None,
    *,
    on_listening: Callable[[str, int], None] | None = None,
) -> str:
    """Serve one co-simulation client; returns the end reason. Outputs go to ``out_dir``."""
    settings = settings or CosimSettings()
    options = options or ServerOptions()
    out_dir = Path(out_dir)
    network = resolve_network(scenario, settings.net_file)
    out_dir.mkdir(parents=True, exist_ok=True)
    background = make_background(scenario, network, settings, out_dir)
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
        recorder = CosimRecorder(out_dir, frame, info | {"protocol": "citysim-twin-cosim/1"})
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
