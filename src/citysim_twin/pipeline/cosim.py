"""The ``cosim`` job: one lockstep SUMO co-simulation served to one external client.

Recipe: check the options → read the recording (replay modes) → the network
(:func:`citysim_twin.pipeline.georef.job_network`: a given ``.net.xml`` or build folder, the
build in ``<out>/<site>/``, or the cache build in the recording's fitted frame) in the net's own
projection and offset → :func:`citysim_twin.cosim.run.run_cosim` until the client leaves. The
site may be a bundled name, a scenario ``.toml`` or the name of a plain OSM build in ``<out>/``
(or any name with ``--network``: flows only).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.cosim.access import is_loopback, resolve_token, write_token_file
from citysim_twin.cosim.recorder import EGO_TRACKS_FILE, REPORT_FILE, TIMING_FILE
from citysim_twin.cosim.run import (
    REPLAY_MODES,
    CosimSettings,
    built_site_network,
    run_cosim,
)
from citysim_twin.cosim.server import ServerOptions
from citysim_twin.errors import UserInputError
from citysim_twin.pipeline.common import JobResult, load_site_or_net, needs_scenario, site_folder
from citysim_twin.pipeline.georef import job_network, read_recording

log = logging.getLogger(__name__)

DEFAULT_PORT = 8815
"""Not SUMO's TraCI default (8813), so CARLA's own bridge can run next to it."""


@dataclass(frozen=True)
class CosimJob:
    """What ``citysim-twin cosim`` takes (see its ``--help``): background ``mode`` (exact, model,
    hybrid, flows), the recording ``data``, a ``network`` (.net.xml) override, the clock
    (``step_length`` [s], ``begin`` [s]), ``seed``, ``flow_rate`` [veh/h], hybrid
    ``simulate_ids``, ``vtypes``, ``fcd``; the server (``host``, ``port``, timeouts [s],
    ``max_message_bytes``, ``max_steps``, the client ``token``: None = ``CITYSIM_TWIN_COSIM_TOKEN``
    or a new random one). Outputs: ``out/<site>/cosim/`` (also the ``token`` file, mode 0600)."""

    site: str
    out: Path = Path("out")
    data: Path | None = None
    network: Path | None = None
    # the engine's defaults, stated once in CosimSettings
    mode: str = CosimSettings.mode
    step_length: float | None = CosimSettings.step_length
    begin: float = CosimSettings.begin
    seed: int = CosimSettings.seed
    flow_rate: float = CosimSettings.flow_veh_per_hour
    simulate_ids: str | None = CosimSettings.simulate_ids
    vtypes: Path | None = CosimSettings.vtypes_file
    fcd: bool = CosimSettings.fcd
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    step_timeout: float = 30.0
    accept_timeout: float = 3600.0
    max_message_bytes: int = 1 << 20
    max_steps: int | None = None
    token: str | None = None

    def check(self) -> None:
        """Refuse bad options (messages name the CLI option); warn on a non-loopback bind."""
        if not is_loopback(self.host):  # IPv4, IPv6 (``::1``) or a host name
            log.warning("binding %s: the co-simulation port is reachable from other hosts", self.host)
        if not 0 <= self.port <= 65535:
            raise UserInputError(f"--port {self.port} must be in 0..65535")
        for name in ("step_timeout", "accept_timeout"):
            if getattr(self, name) <= 0:
                raise UserInputError(f"--{name.replace('_', '-')} must be positive")
        if self.step_length is not None and not 0.001 <= self.step_length <= 10:
            raise UserInputError("--step-length must be in [0.001, 10] s")
        if not 1024 <= self.max_message_bytes <= 1 << 26:
            raise UserInputError("--max-message-bytes must be in [1024, 64 MiB]")
        if self.vtypes is not None and not Path(self.vtypes).is_file():
            raise UserInputError(f"{self.vtypes}: vType file not found (--vtypes)")


@dataclass
class CosimResult(JobResult):
    """``report`` = ``cosim_report.json`` (empty if the run ended before writing it);
    ``end_reason`` as the server gave it; ``folder`` the output folder."""

    end_reason: str = ""
    folder: Path = Path()


def cosim(job: CosimJob,
          on_listening: Callable[[str, int, str], None] | None = None) -> CosimResult:
    """Run the co-simulation until its client leaves; ``on_listening(host, port, site name)`` is
    called once the server is bound (clients may connect from then on)."""
    job.check()
    scenario = load_site_or_net(job.site, job.out, job.network)
    out_dir = site_folder(job.out, scenario.name) / "cosim"
    settings = CosimSettings(
        mode=job.mode, step_length=job.step_length, begin=job.begin, seed=job.seed,
        flow_veh_per_hour=job.flow_rate, net_file=job.network, data_dir=job.data, fcd=job.fcd,
        simulate_ids=job.simulate_ids, vtypes_file=job.vtypes,
    )
    token, origin = resolve_token(job.token)
    options = ServerOptions(
        host=job.host, port=job.port, max_message_bytes=job.max_message_bytes,
        step_timeout_s=job.step_timeout, accept_timeout_s=job.accept_timeout,
        max_steps=job.max_steps, token=token,
    )
    if job.mode in REPLAY_MODES:
        needs_scenario(scenario, f"cosim --mode {job.mode} (a replayed recording)")
    recording = read_recording(scenario, job.data) if job.mode in REPLAY_MODES else None
    framed = job_network(scenario, recording, network=job.network, out=job.out)
    network, entry = built_site_network(framed.built), framed.entry
    log.info("cosim %s (%s): %s (%s georeference, projection %s)", scenario.name, job.mode,
             network.net_file, entry["source"], network.georef.proj4)
    token_file = write_token_file(out_dir, token)
    if origin == "generated":  # printed once; a token the user chose is not echoed
        log.info("cosim client token: %s (also in %s; clients send it in hello)", token,
                 token_file)
    else:
        log.info("cosim client token from %s (also in %s)", origin, token_file)
    reason = run_cosim(
        scenario, out_dir, settings, options, network=network,
        tracks=recording.tracks if recording else None,
        source=str(recording.path) if recording else "",
        report_extra={"georeference": entry},
        on_listening=(None if on_listening is None else
                      lambda host, port: on_listening(host, port, scenario.name)),
    )
    report_path = out_dir / REPORT_FILE
    report = json.loads(report_path.read_text(encoding="utf-8")) if report_path.is_file() else {}
    outputs = {name: out_dir / name for name in (EGO_TRACKS_FILE, REPORT_FILE, TIMING_FILE)
               if (out_dir / name).is_file()}
    return CosimResult(report, outputs, end_reason=reason, folder=out_dir)
