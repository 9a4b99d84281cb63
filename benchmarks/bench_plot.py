"""Benchmark: every site figure of a big recording, against plain matplotlib of every point.

Reads a recording once (not timed; its read time is reported), then times, alternating via
:mod:`harness`:

* ``package`` — :func:`citysim_twin.plots.draw.draw` of every figure (trajectory map, speed
  heatmap, space-time diagrams, flow–density, turning counts, class mix) to PNG bytes: rasters
  (``np.bincount`` → ``imshow``) for the maps, decimated ``LineCollection`` s for the space-time
  diagrams;
* ``package_maps_spacetime`` — only the three figures the baseline also draws;
* ``baseline`` — the same three drawn the plain way a user would: ``ax.scatter`` of every row for
  the trajectory map and for the speed map (colour = speed), and for each lane's space-time panel
  ``ax.scatter(t, station, c=speed)`` of every row, each saved to PNG.

Target: ``package`` ≤ 30 s (median) on 60 minutes of intersection_a (≈ 5.5 M rows), and the
ratio ``baseline/package_maps_spacetime`` ≥ 3. Make the recording once with
``citysim-twin synthesize intersection_a --minutes 60 --out /tmp/sixty`` (about 4 min) and run
``python benchmarks/bench_plot.py --data /tmp/sixty/intersection_a [--repeats N]``. Without
``--data`` the site's 10-minute sample is used (the absolute target is then not judged).
Prints one JSON object; exit code 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import math
import sys
import time

import numpy as np
from harness import Bench

from citysim_twin import pipeline
from citysim_twin.plots.draw import draw
from citysim_twin.plots.figures import SiteData, space_time_figures, speed_heatmap, trajectory_map
from citysim_twin.plots.style import FigureSource, pyplot

plot_job = sys.modules["citysim_twin.pipeline.plot"]
TARGET_ALL_FIGURES_S = 30.0
SITE = "intersection_a"


def site_data(data: str | None) -> tuple[SiteData, float]:
    """The figures' inputs (network lanes included) and the recording's read time [s]."""
    scenario = plot_job.load_scenario(SITE)
    t0 = time.perf_counter()
    recording = pipeline.read_recording(scenario, data)
    read_s = time.perf_counter() - t0
    net_lanes, _ = plot_job.network_lanes(scenario, recording)
    sd = SiteData(
        tracks=recording.tracks,
        source=FigureSource(scenario.name, recording.label, recording.read.synthetic),
        georef=recording.georef, kind=scenario.kind,
        outlines=plot_job.lane_outlines(scenario, recording), roles=plot_job.lane_roles(scenario),
        extent=plot_job.frame_extent(scenario, recording),
        centre=plot_job.junction_centre(scenario, recording), net_lanes=net_lanes,
        signals=plot_job.signal_segments(scenario, recording))
    return sd, read_s


def fresh(data: SiteData) -> SiteData:
    """A copy without the cached lane axes, rows and turning movements (each side pays them)."""
    return dataclasses.replace(data)


def baseline(data: SiteData) -> None:
    """Plain matplotlib: one marker per row in every figure."""
    plt = pyplot()
    tracks = data.tracks
    x, y, v = (tracks[c].to_numpy() for c in ("x", "y", "speed"))
    for colour in (None, v * 3.6):
        fig, ax = plt.subplots(figsize=(7.5, 5.0))
        ax.scatter(x, y, s=0.1, c=colour, cmap="turbo" if colour is not None else None)
        ax.set_aspect("equal")
        fig.savefig(io.BytesIO(), format="png", dpi=100)
        plt.close(fig)
    time_s = data.time
    lanes = data.flow_lanes()
    ncols = 3
    fig, axes = plt.subplots(math.ceil(len(lanes) / ncols), ncols, squeeze=False,
                             figsize=(14.0, 2.6 * math.ceil(len(lanes) / ncols)))
    lane_of = tracks["lane_id"].to_numpy()
    for ax, lane in zip(axes.flat, lanes, strict=False):
        rows = np.flatnonzero(lane_of == lane)
        station = data.axes[lane].station(x[rows], y[rows])
        ax.scatter(time_s[rows], station, s=0.1, c=v[rows] * 3.6, cmap="turbo")
    fig.savefig(io.BytesIO(), format="png", dpi=100)
    plt.close(fig)


def package_same_figures(data: SiteData) -> None:
    trajectory_map(data)
    speed_heatmap(data)
    space_time_figures(data)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", help="recording folder (default: the site's sample)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    data, read_s = site_data(args.data)
    rows = len(data.tracks)
    per_figure: dict[str, float] = {}

    def package() -> None:
        _drawn, _skipped, seconds = draw(fresh(data))
        per_figure.update(seconds)

    big = rows >= 4_000_000
    bench = Bench("plot", target={"baseline/package_maps_spacetime": 3.0})
    times = bench.alternate({"package": package,
                             "package_maps_spacetime": lambda: package_same_figures(fresh(data)),
                             "baseline": lambda: baseline(fresh(data))}, repeats=args.repeats)
    results = {"figures": bench.result(times, reference="package_maps_spacetime")}
    median_all = float(np.median(times["package"]))
    absolute = {"package_median_s": median_all, "maximum_s": TARGET_ALL_FIGURES_S,
                "judged": big, "met": (median_all <= TARGET_ALL_FIGURES_S) or not big}
    code = bench.print(results, extra={
        "recording": data.source.label, "rows": rows,
        "vehicles": int(data.tracks["track_id"].nunique()), "read_s": read_s,
        "seconds_per_figure_last_round": per_figure, "all_figures_target": absolute})
    return code or (0 if absolute["met"] else 1)


if __name__ == "__main__":
    sys.exit(main())
