"""``citysim-twin cosim SITE``: serve a lockstep SUMO co-simulation to one external client."""

from __future__ import annotations

import ipaddress
import socket
from pathlib import Path

DEFAULT_PORT = 8815
"""Not SUMO's TraCI default (8813), so CARLA's own bridge can run next to it."""


def register(sub) -> None:
    p = sub.add_parser(
        "cosim",
        help="run SUMO in lockstep with an external driving simulator (one TCP client)",
        description="Runs the site in SUMO (libsumo) and serves one client over the citysim-twin "
        "co-simulation protocol (docs/cosim_protocol.md). Poses are in the local frame of the "
        "exported USD/OpenDRIVE base map (or WGS84). Outputs: <out>/<site>/cosim/.",
    )
    p.add_argument("site", help="site name (see `citysim-twin sites`) or scenario .toml")
    p.add_argument(
        "--mode",
        choices=("exact", "model", "hybrid", "flows"),
        default="exact",
        help="background traffic: exact replay of the recording, model-driven (calibrated "
        "vTypes), hybrid, or synthetic fringe-to-fringe flows (default: exact)",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port (default {DEFAULT_PORT}; 0 = any free port)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default ./out)")
    p.add_argument("--data", type=Path, default=None, help="CitySim recording folder")
    p.add_argument("--net", type=Path, default=None, help="use this SUMO .net.xml instead")
    p.add_argument("--step-length", type=float, default=None, help="step [s] (default: the replay clock, 0.1 s)")
    p.add_argument("--begin", type=float, default=0.0, help="simulation start time [s]")
    p.add_argument("--seed", type=int, default=42, help="SUMO random seed")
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
    p.set_defaults(func=run)


def run(args) -> int:
    import logging

    from citysim_twin.console import echo
    from citysim_twin.cosim.run import CosimSettings, run_cosim
    from citysim_twin.cosim.server import ServerOptions
    from citysim_twin.errors import UserInputError
    from citysim_twin.scenario import load_scenario

    log = logging.getLogger("citysim_twin.cosim")
    try:
        address = ipaddress.ip_address(socket.gethostbyname(args.host))
    except (OSError, ValueError):
        raise UserInputError(f"--host {args.host!r} is not an IP address or known host") from None
    if not address.is_loopback:
        log.warning("binding %s: the co-simulation port is reachable from other hosts", args.host)
    if not 0 <= args.port <= 65535:
        raise UserInputError(f"--port {args.port} must be in 0..65535")
    for name in ("step_timeout", "accept_timeout"):
        if getattr(args, name) <= 0:
            raise UserInputError(f"--{name.replace('_', '-')} must be positive")
    if args.step_length is not None and not 0.001 <= args.step_length <= 10:
        raise UserInputError("--step-length must be in [0.001, 10] s")
    if not 1024 <= args.max_message_bytes <= 1 << 26:
        raise UserInputError("--max-message-bytes must be in [1024, 64 MiB]")
    if args.vtypes is not None and not args.vtypes.is_file():
        raise UserInputError(f"{args.vtypes}: vType file not found (--vtypes)")
    scenario = load_scenario(args.site)
    out_dir = args.out / scenario.name / "cosim"
    settings = CosimSettings(
        mode=args.mode,
        step_length=args.step_length,
        begin=args.begin,
        seed=args.seed,
        flow_veh_per_hour=args.flow_rate,
        net_file=args.net,
        data_dir=args.data,
        fcd=args.fcd,
        simulate_ids=args.simulate_ids,
        vtypes_file=args.vtypes,
    )
    options = ServerOptions(
        host=args.host,
        port=args.port,
        max_message_bytes=args.max_message_bytes,
        step_timeout_s=args.step_timeout,
        accept_timeout_s=args.accept_timeout,
        max_steps=args.max_steps,
    )

    def listening(host: str, port: int) -> None:
        echo(f"cosim: listening on {host}:{port} (site {scenario.name}, mode {args.mode})")
        import sys

        sys.stdout.flush()

    reason = run_cosim(scenario, out_dir, settings, options, on_listening=listening)
    echo(f"cosim: run ended ({reason}); outputs in {out_dir}")
    return 1 if reason == "server_error" else 0
