"""``citysim-twin info SITE|PATH``: summarise a site and any recording found.

SITE is a bundled site name (or a scenario .toml); its recording is ``--data DIR`` or the default
data (:func:`citysim_twin.pipeline.recordings.resolve_recording`). PATH is a CitySim folder or
trajectory file; its site comes from ``--site`` or is inferred from the names
(``IntersectionA-01.csv``, ``University@Alafaya/Trajectories/...``). The job:
:func:`citysim_twin.pipeline.info`.
"""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser("info", help="summarise a site and its recording (files, frames, scale, problems)")
    p.add_argument("target", metavar="SITE|PATH", action=opt.SiteArgument,
                   help="site name, scenario .toml, CitySim folder or file")
    opt.add_data(p, help="recording folder or file (default: the site's default data)",
                 metavar="DIR")
    p.add_argument("--site", help="site of PATH when it cannot be inferred from the file names")
    opt.add_json(p, help="machine-readable output (JSON)")
    opt.add_strict(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    job = pipeline.InfoJob(target=args.target, data=args.data, site=args.site, strict=args.strict)
    info = pipeline.info(job).report
    if args.json:
        echo_json(info)
        return 0
    for line in format_info(info):
        echo(line)
    return 0


def format_info(info: dict) -> list[str]:
    """Human-readable lines of an info summary."""
    s = info["site"]
    g = s["georeference"]
    lines = [
        (f"site        {s['name']} ({s['paper_name']}, CitySim folder {s['repo_name']}), "
         f"{s['kind']}{', signalised' if s['signalized'] else ''}"),
        f"frame       {s['frame_size_px'][0]}x{s['frame_size_px'][1]} px at {s['fps']:g} fps; "
        + (f"scale {s['px_per_m']:g} px/m{' (published)' if s['px_per_m_known'] else ''}"
           if isinstance(s["px_per_m"], (int, float))
           else f"scale fitted from data (estimate {g['px_per_m']:.4g} px/m)"),
        (f"lanes       {s['lane_polygons']} polygons ({s['lanes_file']})" if s["lanes_file"]
         else f"lanes       {s['lanes_source']} (no lane file; citysim-twin lanes infer)"),
        (f"georef      {'APPROXIMATE ' if g['approximate'] else ''}origin {g['origin_lat']:.6f}, "
         f"{g['origin_lon']:.6f}; image +X bearing {g['image_x_bearing_deg']:.1f} deg"),
    ]
    rec = info.get("recording")
    if rec is None:
        lines.append("recording   no recording (give --data DIR)")
        return lines
    if s.get("requires_data"):
        lines.append("data        the user's (the package ships no recording of this site)")
    lines += [
        f"recording   {rec['path']}{'  [SYNTHETIC]' if rec['synthetic'] else ''}"
        if not rec.get("source") else f"recording   {rec['source']} (converted: {rec['path']})",
        f"files       {len(rec['files'])}: " + ", ".join(Path(f["path"]).name for f in rec["files"]),
        (f"tracks      {rec['rows']} rows, {rec['vehicles']} vehicles, {rec['frames']} frames, "
         f"{rec['duration_s']:.1f} s"),
        f"lanes seen  {len(rec['lanes_seen'])}: {rec['lanes_seen']}",
        f"signals     {rec['signal_events']} events in {len(rec['signals'])} file(s)",
    ]
    rg = rec["georeference"]
    if rec["fitted_px_per_m"]:
        fit = rg.get("pixel_scale_fit") or {}
        lines.append(f"scale fit   {rec['fitted_px_per_m']:.4f} px/m (max residual "
                     f"{fit.get('max_m', float('nan')) * 1000:.2f} mm)")
    if "wgs84_fit" in rg:
        w = rg["wgs84_fit"]
        lines.append(f"WGS84 fit   {w['points']} points, rms {w['rms_m']:.3f} m, "
                     f"max {w['max_m']:.3f} m")
    else:
        lines.append("WGS84 fit   none (no usable Lat/Lon: missing, or not enough spread to fit; "
                     "see the warnings): approximate georeference")
    for f in rec["files"]:
        agree = f["lane_agreement"]
        lines.append(f"  {Path(f['path']).name}: frames {f['first_frame']}-{f['last_frame']}, "
                     f"{f['vehicles']} vehicles, {f['rows_kept']}/{f['rows']} rows kept, "
                     f"{f['gaps']} gaps, laneId agreement "
                     f"{'n/a' if agree is None else f'{agree:.1%}'}")
    lines += format_stats(rec.get("stats") or {})
    check = rec.get("lane_check")
    if check:
        dis = check["laneid_disagreement_fraction"]
        lines.append(f"lane check  {check['explained_fraction']:.1%} of rows inside a polygon; "
                     + ("no laneIds in the recording" if dis is None
                        else f"laneId disagreement {dis:.1%}")
                     + ("" if check["ok"] else "  ** WRONG POLYGONS? see the warnings **"))
        lines += [f"  {p}" for p in check["problems"]]
    lines.append(f"problems    {len(rec['problems'])}")
    lines += [f"  {p}" for p in rec["problems"][:20]]
    if len(rec["problems"]) > 20:
        lines.append(f"  ... and {len(rec['problems']) - 20} more (see --json)")
    return lines


def _dist(d: dict | None, fmt: str = "{:.2f}") -> str:
    if not d:
        return "n/a"
    return (f"mean {fmt.format(d['mean'])}, p5 {fmt.format(d['p5'])}, p50 "
            f"{fmt.format(d['p50'])}, p95 {fmt.format(d['p95'])}")


def format_stats(st: dict) -> list[str]:
    """Lines of the recording's figures (classes, speeds, flows, density, signal coverage)."""
    if not st or st.get("classes") is None:
        return []
    cls = st["classes"]
    flows = st["flows_veh_per_h"]
    dens = st["row_density"]
    lines = [
        "classes     " + ", ".join(f"{k} {v}" for k, v in cls["vehicles"].items())
        + f" ({cls['source']})",
        f"speed       {_dist(st['speed_mps'])} m/s",
        f"accel       {_dist(st['acceleration_mps2'])} m/s2",
        "flows       " + ", ".join(f"from {k} {v:.0f}" for k, v in flows["per_approach"].items())
        + f", total {flows['total']:.0f} veh/h",
    ]
    if flows.get("per_lane"):
        lines.append("  per lane  " + ", ".join(f"{k}: {v:.0f}" for k, v in
                                                flows["per_lane"].items()) + " veh/h")
    lines.append(f"rows        {dens['rows_per_s']:.1f} rows/s, "
                 f"{dens['rows_per_vehicle']['p50']:.0f} rows per vehicle (median), "
                 f"completeness {dens['completeness']:.1%} of frames")
    cov = st.get("signal_coverage")
    if cov is not None:
        lines.append(f"signal log  covers {cov['covered_s']:.1f} s of {cov['recording_s']:.1f} s"
                     + (f" ({cov['fraction']:.1%})" if cov["fraction"] is not None else ""))
    return lines
