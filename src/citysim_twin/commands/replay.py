"""``citysim-twin replay SITE``: observed vehicles in SUMO (exact replay, model-driven, hybrid)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="replay observed traffic in SUMO (exact moveToXY replay or model-driven injection)",
        description="Map-match the recording onto the site's network and replay it through libsumo. "
        "Writes <out>/<site>/replay_tracks.parquet, replay_report.json (+ replay_vehicles.csv for "
        "model-driven vehicles, replay_fcd.xml with --fcd).",
    )
    p.add_argument("site", help="bundled site name or scenario .toml")
    p.add_argument("--mode", choices=["exact", "model"], default="exact",
                   help="exact: every vehicle moved to its observed pose each step; model: SUMO's "
                   "car-following/lane-change models drive the observed demand (default: exact)")
    p.add_argument("--data", metavar="PATH",
                   help="CitySim recording folder or trajectory file (default: the synthetic sample)")
    p.add_argument("--out", default="out", help="output folder (files go to <out>/<site>/)")
    p.add_argument("--network", metavar="DIR",
                   help="build/reuse the network in DIR instead of the per-user cache")
    p.add_argument("--simulate-ids", metavar="IDS",
                   help="hybrid: these vehicles are model-driven, the rest replayed exactly; "
                   "comma-separated car ids (or track ids), or a selector first:N, random:N[:SEED], "
                   "lane:K (first CitySim laneId)")
    p.add_argument("--vtypes", metavar="FILE",
                   help="vType additional file (e.g. calibrated <site>.vtypes.add.xml; one vType "
                   "per vehicle class) for model-driven vehicles")
    p.add_argument("--step-frames", type=int, default=3, metavar="N",
                   help="explicit resampling: one SUMO step every N frames (default 3 = 0.1 s at "
                   "30 fps; SUMO counts whole milliseconds so 1/30 s cannot be a step)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="replay only the first S seconds of each segment")
    p.add_argument("--max-match-distance", type=float, default=5.0, metavar="M",
                   help="samples farther than M metres from any lane are unmatched (default 5)")
    p.add_argument("--fcd", action="store_true", help="also write SUMO FCD output (replay_fcd.xml)")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui (needs a display)")
    p.add_argument("--compare", action="store_true",
                   help="model mode: compare observed and simulated conflicts (safety engineer's "
                   "code; only when available)")
    p.add_argument("--seed", type=int, default=42, help="SUMO random seed (default 42)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import os
    from pathlib import Path

    from citysim_twin.console import echo, progress_task
    from citysim_twin.errors import UserInputError
    from citysim_twin.replay.mapmatch import MatchOptions
    from citysim_twin.replay.run import ReplayOptions, replay_tracks, write_outputs
    from citysim_twin.replay.select import select_vehicles
    from citysim_twin.scenario import load_scenario

    if args.gui and not os.environ.get("DISPLAY"):
        raise UserInputError("--gui needs a display, but DISPLAY is not set")
    if args.compare and args.mode != "model" and not args.simulate_ids:
        raise UserInputError("--compare compares model-driven with observed behaviour: use --mode model")
    if args.vtypes and not Path(args.vtypes).is_file():
        raise UserInputError(f"{args.vtypes}: vType file not found (--vtypes)")
    scenario = load_scenario(args.site)
    from citysim_twin.replay.plan import step_length_s

    step_length_s(args.step_frames, scenario.fps)  # fail early on an impossible step
    from citysim_twin.io.citysim import read_tracks
    from citysim_twin.network import ensure_network
    from citysim_twin.recordings import resolve_recording

    built = ensure_network(scenario, args.network)
    source = resolve_recording(scenario, args.data)
    tracks, _read_report = read_tracks(source, scenario)
    if args.duration is not None:
        t0 = tracks.groupby("segment")["t"].transform("min")
        tracks = tracks[tracks["t"] - t0 <= args.duration].reset_index(drop=True)
    simulate = select_vehicles(tracks, args.simulate_ids) if args.simulate_ids else set()
    out_dir = Path(args.out) / scenario.name
    out_dir.mkdir(parents=True, exist_ok=True)
    import shutil
    import tempfile

    staged = Path(tempfile.mkdtemp(prefix=".replay.", suffix=".tmp", dir=out_dir))
    try:
        signals, segment_tls = _signal_programmes(source, scenario, built, staged)
        options = ReplayOptions(
            mode=args.mode,
            simulate_ids=simulate,
            step_frames=args.step_frames,
            vtypes_file=Path(args.vtypes) if args.vtypes else None,
            additional=[] if segment_tls else ([built.tls_file] if built.tls_file else []),
            segment_additional=segment_tls,
            fcd_file=staged / "replay_fcd.xml" if args.fcd else None,
            gui=args.gui,
            seed=args.seed,
            match=MatchOptions(max_distance_m=args.max_match_distance),
        )
        span = tracks.groupby("segment")["frame"].agg(lambda f: f.max() - f.min())
        total = int((span // args.step_frames + 1).sum()) if len(tracks) else None
        with progress_task(f"replay {scenario.name} ({args.mode})", total) as advance:
            outcome = replay_tracks(tracks, built.net_file, built.georef, options,
                                    fps=scenario.fps, advance=advance)
        outcome.report["site"] = scenario.name
        outcome.report["recording"] = str(source)
        outcome.report["network"] = str(built.net_file)
        outcome.report["signals"] = signals
        if args.compare:
            outcome.report["compare"] = _compare(tracks, outcome, scenario, args.step_frames)
        _add_lane_ids(outcome, scenario, built.georef)
        written = write_outputs(out_dir, outcome, staged=staged)
    finally:
        shutil.rmtree(staged, ignore_errors=True)
    rep = outcome.report
    if args.json:
        echo(json.dumps(rep, indent=2, sort_keys=True, default=str))
    else:
        echo(f"replay {scenario.name} ({rep['mode']}): {rep['vehicles_replayed']} of "
             f"{rep['vehicles_observed']} vehicles, {rep['vehicles_lost']} lost, "
             f"{rep['teleports']} teleports, {rep['sim_seconds']:.1f} s simulated in "
             f"{rep['wall_seconds']:.1f} s ({rep['realtime_factor']:.1f}x real time)")
        if rep.get("position_error_p99_m") is not None:
            echo(f"  position error p99 {rep['position_error_p99_m']:.2e} m, "
                 f"lane agreement {rep['lane_agreement']:.4f}")
        if rep.get("travel_time_mae_s") is not None:
            echo(f"  travel time MAE {rep['travel_time_mae_s']:.2f} s, speed RMSE "
                 f"{rep['speed_rmse_mps']:.2f} m/s")
        for path in written:
            echo(f"  wrote {path}")
    if "targets" in rep and not rep["targets"]["met"]:
        from citysim_twin.console import stderr

        stderr.print("exact-replay fidelity targets missed (see 'targets' in the report)")
        return 1
    return 0


def _signal_programmes(source, scenario, built, folder):
    """Per-segment tlLogic from the recording's own signal logs (else the network's programme)."""
    from citysim_twin.replay.signals import segment_signal_logs, write_tls_for_log

    logs = segment_signal_logs(source, scenario) if built.tls_file else []
    segment_tls, facts = {}, []
    for seg, log_path in enumerate(logs):
        if log_path is None:
            continue
        out = folder / f".segment{seg}.tls.add.xml"
        facts.append(write_tls_for_log(built.net_file, built.georef, scenario, log_path, out)
                     | {"segment": seg})
        segment_tls[seg] = [out]
    if segment_tls:
        return {"source": "recording signal logs", "programmes": facts}, segment_tls
    if built.tls_file:
        return {"source": "network programme (not this recording's log)",
                "file": str(built.tls_file)}, {}
    return {"source": "none"}, {}


def _add_lane_ids(outcome, scenario, georef) -> None:
    """CitySim lane polygon index (official rule) of every simulated box centre."""
    if scenario.lanes_path is None or outcome.tracks.empty:
        return
    from citysim_twin.io.lanes import lane_id_at, lane_polygons_cached

    polygons = lane_polygons_cached(scenario.lanes_path)
    X, Y = georef.site_to_px(outcome.tracks["x"].to_numpy(), outcome.tracks["y"].to_numpy())
    outcome.tracks["lane_id"] = lane_id_at(polygons, X, Y).astype("int32")


def _compare(observed, outcome, scenario, step_frames: int) -> dict:
    """Observed vs simulated conflicts through the conflicts part's ``safety.compare`` hook.

    Both sides on the same clock: the observation resampled to the replay's step grid.
    """
    try:
        from citysim_twin.safety import compare
    except (ImportError, AttributeError):
        return {"available": False, "note": "citysim_twin.safety offers no compare()"}
    from citysim_twin.replay.plan import resample_tracks

    report = compare(resample_tracks(observed, step_frames), outcome.tracks, scenario, n_boot=200)
    return {"available": True, "report": report}
