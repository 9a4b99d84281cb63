"""``citysim-twin cosim SITE``: serve a lockstep SUMO co-simulation to one external client."""

from __future__ import annotations

import sys
from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.console import echo
from citysim_twin.pipeline.cosim import DEFAULT_PORT


def register(sub) -> None:
    p = sub.add_parser(
        "cosim",
        help="run SUMO in lockstep with an external driving simulator (one TCP client)",
        description="Runs the site in SUMO (libsumo) and serves one client over the citysim-twin "
        "co-simulation protocol (docs/cosim_protocol.md). Poses are in the local frame of the "
        "exported USD/OpenDRIVE base map (or WGS84). Outputs: <out>/<site>/cosim/.",
    )
    opt.add_site(p, help="site name (see `citysim-twin sites`), scenario .toml, or the NAME of a "
                 "plain `build --osm FILE --name NAME` in --out (flows)")
    p.add_argument(
        "--mode",
        choices=("exact", "model", "hybrid", "flows"),
        default="exact",
        help="background traffic: exact replay of the recording, model-driven (calibrated "
        "vTypes), hybrid, or synthetic fringe-to-fringe flows (default: exact)",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port (default {DEFAULT_PORT}; 0 = any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind, IPv4 or IPv6 (default loopback only)")
    p.add_argument("--token", default=None,
                   help="shared secret a client must send in hello (default: "
                   "$CITYSIM_TWIN_COSIM_TOKEN, else a random one, logged and written to "
                   "<out>/<site>/cosim/token)")
    opt.add_out(p, help="output folder (default ./out)")
    opt.add_data(p, help="CitySim recording folder", type=Path, default=None)
    opt.add_network(p, help="run on this network: a SUMO .net.xml or a `citysim-twin build` "
                    "folder, in its own projection and offset (default: the build in "
                    "<out>/<site>/ of a site without lane polygons, else the cache build)",
                    type=Path, default=None, metavar="NET|DIR")
    p.add_argument("--step-length", type=float, default=None,
                   help="step [s] (default: the replay clock, 0.1 s)")
    p.add_argument("--begin", type=float, default=0.0, help="simulation start time [s]")
    opt.add_seed(p, 42, "SUMO random seed")
    p.add_argument("--flow-rate", type=float, default=2400.0, help="--mode flows demand [veh/h]")
    p.add_argument("--step-timeout", type=float, default=30.0,
                   help="end the run when the client is silent this long [s]")
    p.add_argument("--accept-timeout", type=float, default=3600.0,
                   help="give up when no client connects within this time [s]")
    p.add_argument("--max-message-bytes", type=int, default=1 << 20, help="bound on one message")
    p.add_argument("--max-steps", type=int, default=None, help="end after this many steps")
    p.add_argument("--simulate-ids", metavar="IDS", default=None,
                   help="hybrid: model-driven vehicles, as in `replay --simulate-ids` "
                   "(default every second vehicle)")
    p.add_argument("--vtypes", type=Path, default=None,
                   help="calibrated vType additional file for model/hybrid traffic")
    p.add_argument("--fcd", action="store_true", help="also write SUMO's fcd.xml of every vehicle")
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    job = pipeline.CosimJob(
        site=args.site, out=Path(args.out), data=args.data, network=args.network,
        mode=args.mode, step_length=args.step_length, begin=args.begin, seed=args.seed,
        flow_rate=args.flow_rate, simulate_ids=args.simulate_ids, vtypes=args.vtypes,
        fcd=args.fcd, host=args.host, port=args.port, step_timeout=args.step_timeout,
        accept_timeout=args.accept_timeout, max_message_bytes=args.max_message_bytes,
        max_steps=args.max_steps, token=args.token,
    )

    def listening(host: str, port: int, site: str) -> None:
        where = f"[{host}]" if ":" in host else host
        echo(f"cosim: listening on {where}:{port} (site {site}, mode {args.mode})")
        sys.stdout.flush()

    result = pipeline.cosim(job, on_listening=listening)
    echo(f"cosim: run ended ({result.end_reason}); outputs in {result.folder}")
    return 1 if result.end_reason == "server_error" else 0
