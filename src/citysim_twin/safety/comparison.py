"""Observed vs simulated conflicts: the same analysis on both sides, then numbers — not a verdict.

:func:`compare_conflicts` (library) takes an observed and one or more simulated track tables;
:func:`compare` is the same returning the report dict (``replay --mode model --compare`` calls it
as ``citysim_twin.safety.compare(observed, simulated)``); :func:`compare_sources`
(``conflicts --compare A B``) also accepts folders written by ``citysim-twin conflicts``.
All produce:

* counts and rates [events/h] per event type, measure (TTC, PET), variant (box, centre) and
  threshold, with block-bootstrap 95 % confidence intervals (time blocks resampled with
  replacement, 1/20 of the shorter side, 5–60 s) and a CI for the difference of rates;
* two-sample Kolmogorov–Smirnov statistic/p-value and Wasserstein-1 distance [s] between the
  minTTC / minPET distributions, per type;
* heatmaps of both sides and their difference (rates per cell), distribution plots;
* ``comparison.json``, ``comparison.md`` and ``comparison.html`` (same content, plots linked).
"""

from __future__ import annotations

import html
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import (
    atomic_dir,
    atomic_write_bytes,
    atomic_write_text,
    write_json,
)
from citysim_twin.safety.analysis import (
    EVENTS_PARQUET,
    ConflictAnalysis,
    ConflictParams,
    analyse_conflicts,
    load_conflict_outputs,
)
from citysim_twin.safety.events import event_types
from citysim_twin.safety.grid import heat_grid
from citysim_twin.safety.plots import distribution_figure, figure_png, pyplot
from citysim_twin.safety.sources import load_tracks
from citysim_twin.scenario import load_scenario

log = logging.getLogger(__name__)

DEFAULT_PARAMS = ConflictParams()
"""Thresholds and grids of a comparison when none are given (frozen: safe to share)."""

MEASURES = (("ttc", "box"), ("ttc", "centre"), ("pet", "box"), ("pet", "centre"))


@dataclass
class Side:
    """One side of a comparison: its events, observed duration [s] and where it came from."""

    label: str
    events: pd.DataFrame
    duration_s: float
    source: str
    synthetic: bool
    runs: int = 1
    run_durations_s: list[float] = field(default_factory=list)
    extent: tuple | None = None  # observed tracks' bounds (xmin, xmax, ymin, ymax) [m]

    @classmethod
    def from_analyses(cls, label: str, analyses: list[ConflictAnalysis]) -> Side:
        parts = []
        for run, a in enumerate(analyses):
            parts.append(a.events.assign(run=run))
        durations = [float(a.report["tracks"]["duration_s"]) for a in analyses]
        return cls(label, pd.concat(parts, ignore_index=True), float(sum(durations)),
                   "; ".join(str(a.report.get("source")) for a in analyses),
                   any(a.report.get("synthetic") for a in analyses), len(analyses), durations)

    @classmethod
    def from_outputs(cls, label: str, folder: Path) -> Side:
        events, report = load_conflict_outputs(folder)
        dur = float(report.get("tracks", {}).get("duration_s", 0.0))
        extent = report.get("extent_m")
        return cls(label, events.assign(run=0), dur, str(folder),
                   bool(report.get("synthetic")), 1, [dur], tuple(extent) if extent else None)


@dataclass
class ComparisonResult:
    """What a comparison produced: the report dict and the files written (if any)."""

    report: dict
    paths: dict[str, Path]

    def summary_text(self) -> str:
        r = self.report
        lines = [f"{r['site']}: {r['observed']['label']} ({r['observed']['events']} events, "
                 f"{r['observed']['duration_s']:.0f} s) vs {r['simulated']['label']} "
                 f"({r['simulated']['events']} events, {r['simulated']['duration_s']:.0f} s)"]
        for row in r["counts"]:
            if row["event_type"] != "all" or row["variant"] != "box":
                continue
            o, s = row["observed"], row["simulated"]
            lines.append(f"  {row['measure'].upper()} < {row['threshold_s']:g} s (box): "
                         f"{o['rate_per_h']:.1f} [{o['ci95'][0]:.1f}, {o['ci95'][1]:.1f}] vs "
                         f"{s['rate_per_h']:.1f} [{s['ci95'][0]:.1f}, {s['ci95'][1]:.1f}] /h")
        return "\n".join(lines)


def event_time(events: pd.DataFrame) -> np.ndarray:
    """One time [s] per event: of its minimum box TTC, else its box PET, else its start."""
    out = np.full(len(events), np.nan)
    for col in ("t_start", "t_pet_box", "t_min_ttc_box"):
        if col in events:
            v = events[col].to_numpy(np.float64)
            out = np.where(np.isfinite(v), v, out)
    return np.nan_to_num(out, nan=0.0)


def _indicator_matrix(events: pd.DataFrame, types, params: ConflictParams):
    """(n_events, K) 0/1 matrix of (type, measure, variant, threshold) memberships + row keys."""
    keys, cols = [], []
    etype = events["event_type"].to_numpy() if len(events) else np.zeros(0, object)
    for t in ("all", *types):
        in_type = np.ones(len(events), bool) if t == "all" else etype == t
        for measure, variant in MEASURES:
            col = f"min_{measure}_{variant}"
            v = events[col].to_numpy(np.float64) if col in events else np.full(len(events), np.inf)
            for thr in (params.ttc_thresholds_s if measure == "ttc" else params.pet_thresholds_s):
                keys.append((t, measure, variant, float(thr)))
                cols.append(in_type & (v < thr))
    return keys, (np.column_stack(cols).astype(np.float64) if cols else np.zeros((0, 0)))


def _block_counts(side: Side, matrix: np.ndarray, block_s: float) -> np.ndarray:
    """(n_blocks, K) event counts per time block (run, segment, ⌊t / block_s⌋) of the side.

    Blocks without events are zero rows; their number follows from the side's duration.
    """
    ev = side.events
    n_total = sum(max(1, int(np.ceil(d / block_s))) for d in (side.run_durations_s
                                                              or [side.duration_s]))
    if len(ev) == 0:
        return np.zeros((n_total, matrix.shape[1]))
    key = np.c_[ev["run"].to_numpy(np.int64), ev["segment"].to_numpy(np.int64),
                (event_time(ev) // block_s).astype(np.int64)]
    _, block = np.unique(key, axis=0, return_inverse=True)
    block = block.ravel()
    out = np.zeros((max(n_total, int(block.max()) + 1), matrix.shape[1]))
    np.add.at(out, block, matrix)
    return out


def _bootstrap(blocks: np.ndarray, hours: float, n_boot: int, rng) -> np.ndarray:
    """(n_boot, K) resampled rates [events/h]: blocks drawn with replacement."""
    n = blocks.shape[0]
    weights = rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot).astype(np.float64)
    return weights @ blocks / max(hours, 1e-9)


def _distance_stats(a: np.ndarray, b: np.ndarray, cap: float) -> dict:
    from scipy.stats import ks_2samp, wasserstein_distance  # noqa: PLC0415 (scipy: ~0.4-0.7 s: CLI start-up)

    a = a[np.isfinite(a) & (a <= cap)]
    b = b[np.isfinite(b) & (b <= cap)]
    if len(a) == 0 or len(b) == 0:
        return {"n_observed": int(len(a)), "n_simulated": int(len(b)), "ks_statistic": None,
                "ks_pvalue": None, "wasserstein_s": None}
    ks = ks_2samp(a, b)
    return {"n_observed": int(len(a)), "n_simulated": int(len(b)),
            "ks_statistic": float(ks.statistic), "ks_pvalue": float(ks.pvalue),
            "wasserstein_s": float(wasserstein_distance(a, b))}


def compare_events(observed: Side, simulated: Side, *, site: str, kind: str,
                   params: ConflictParams = DEFAULT_PARAMS, n_boot: int = 1000, seed: int = 0,
                   block_s: float | None = None) -> dict:
    """The comparison report (a JSON-ready dict) of two sides' events.

    ``block_s``: bootstrap block length [s]; default: 1/20 of the shorter side, within 5–60 s.
    """
    types = event_types(kind)
    if block_s is None:
        shorter = min(observed.duration_s, simulated.duration_s)
        block_s = float(np.clip(shorter / 20.0, 5.0, 60.0))
    rng = np.random.default_rng(seed)
    keys, m_obs = _indicator_matrix(observed.events, types, params)
    _, m_sim = _indicator_matrix(simulated.events, types, params)
    h_obs, h_sim = observed.duration_s / 3600.0, simulated.duration_s / 3600.0
    b_obs = _block_counts(observed, m_obs, block_s)
    b_sim = _block_counts(simulated, m_sim, block_s)
    r_obs = _bootstrap(b_obs, h_obs, n_boot, rng)
    r_sim = _bootstrap(b_sim, h_sim, n_boot, rng)
    counts = []
    for k, (t, measure, variant, thr) in enumerate(keys):
        row = {"event_type": t, "measure": measure, "variant": variant, "threshold_s": thr}
        for name, m, hours, boot in (("observed", m_obs, h_obs, r_obs),
                                     ("simulated", m_sim, h_sim, r_sim)):
            n = int(m[:, k].sum()) if m.size else 0
            row[name] = {"count": n, "rate_per_h": n / max(hours, 1e-9),
                         "ci95": [float(np.percentile(boot[:, k], 2.5)),
                                  float(np.percentile(boot[:, k], 97.5))]}
        diff = r_sim[:, k] - r_obs[:, k]
        row["rate_difference_per_h"] = {
            "value": row["simulated"]["rate_per_h"] - row["observed"]["rate_per_h"],
            "ci95": [float(np.percentile(diff, 2.5)), float(np.percentile(diff, 97.5))]}
        counts.append(row)
    distances = []
    for t in ("all", *types):
        eo = observed.events if t == "all" else observed.events[observed.events["event_type"] == t]
        es = simulated.events if t == "all" else \
            simulated.events[simulated.events["event_type"] == t]
        for measure, variant in MEASURES:
            col = f"min_{measure}_{variant}"
            cap = max(params.ttc_thresholds_s if measure == "ttc" else params.pet_thresholds_s)
            distances.append({"event_type": t, "measure": measure, "variant": variant} |
                             _distance_stats(eo[col].to_numpy(np.float64),
                                             es[col].to_numpy(np.float64), cap))
    mix = {}
    for name, side in (("observed", observed), ("simulated", simulated)):
        total = max(len(side.events), 1)
        mix[name] = {t: float((side.events["event_type"] == t).sum() / total) for t in types}
    return {
        "site": site,
        "kind": kind,
        "observed": {"label": observed.label, "source": observed.source,
                     "synthetic": observed.synthetic, "events": int(len(observed.events)),
                     "duration_s": observed.duration_s, "runs": observed.runs},
        "simulated": {"label": simulated.label, "source": simulated.source,
                      "synthetic": simulated.synthetic, "events": int(len(simulated.events)),
                      "duration_s": simulated.duration_s, "runs": simulated.runs},
        "counts": counts,
        "distances": distances,
        "type_mix": mix,
        "bootstrap": {"resamples": n_boot, "seed": seed, "block_s": block_s,
                      "blocks": {"observed": int(b_obs.shape[0]),
                                 "simulated": int(b_sim.shape[0])},
                      "method": "time blocks resampled with replacement, per side"},
        "note": "numbers, not a verdict: published SSAM-vs-crash validation is weak "
                "(rank correlation 0.46 at 83 intersections)",
    }


# ---- plots ----------------------------------------------------------------------------------

def _extent(*frames: pd.DataFrame) -> tuple[float, float, float, float]:
    xs = np.concatenate([f[c].to_numpy(np.float64) for f in frames for c in ("x", "x_pet")
                         if c in f] or [np.zeros(1)])
    ys = np.concatenate([f[c].to_numpy(np.float64) for f in frames for c in ("y", "y_pet")
                         if c in f] or [np.zeros(1)])
    xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
    if len(xs) == 0:
        return (0.0, 10.0, 0.0, 10.0)
    return (float(xs.min()) - 5, float(xs.max()) + 5, float(ys.min()) - 5, float(ys.max()) + 5)


def _heat_difference_png(observed: Side, simulated: Side, measure: str, thr: float, extent,
                         cell_m: float, site: str) -> bytes:
    plt = pyplot()
    xcol, ycol = ("x", "y") if measure == "ttc" else ("x_pet", "y_pet")
    grids = []
    for side in (observed, simulated):
        ev = side.events[side.events[f"min_{measure}_box"] < thr]
        hours = max(side.duration_s / 3600.0, 1e-9)
        grids.append(heat_grid(ev[xcol], ev[ycol], extent, cell_m) / hours)
    diff = grids[1] - grids[0]
    fig, axes = plt.subplots(1, 3, figsize=(17, 5))
    vmax = max(float(max(g.max() for g in grids)), 1e-9)
    for ax, grid, side in zip(axes[:2], grids, (observed, simulated)):
        im = ax.imshow(np.ma.masked_where(grid == 0, grid), origin="lower", extent=extent,
                       cmap="hot_r", vmin=0, vmax=vmax, interpolation="nearest")
        ax.set_title(f"{side.label}{' (SYNTHETIC)' if side.synthetic else ''}")
        fig.colorbar(im, ax=ax, shrink=0.8, label="events / h per cell")
    dmax = max(float(np.abs(diff).max()), 1e-9)
    im = axes[2].imshow(diff, origin="lower", extent=extent, cmap="RdBu_r", vmin=-dmax,
                        vmax=dmax, interpolation="nearest")
    axes[2].set_title(f"{simulated.label} − {observed.label}")
    fig.colorbar(im, ax=axes[2], shrink=0.8, label="Δ events / h per cell")
    for ax in axes:
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.suptitle(f"{site}: box-based {measure.upper()} < {thr:g} s, {cell_m:g} m cells")
    return figure_png(fig)


def _distribution_png(observed: Side, simulated: Side, col: str, types, cap: float, thresholds,
                      title: str) -> bytes:
    groups = {}
    for t in types:
        o = observed.events.loc[observed.events["event_type"] == t, col].to_numpy(np.float64)
        s = simulated.events.loc[simulated.events["event_type"] == t, col].to_numpy(np.float64)
        groups[t] = {observed.label: o, simulated.label: s}
    return figure_png(distribution_figure(groups, thresholds, cap, col, title))


def _write_plots(folder: Path, observed: Side, simulated: Side, site: str, kind: str,
                 params: ConflictParams, report_extent=None) -> dict[str, str]:
    types = event_types(kind)
    extent = tuple(report_extent) if report_extent else _extent(observed.events,
                                                                   simulated.events)
    cell = params.heat_cell_m * 2
    files = {}
    mid_ttc = params.ttc_thresholds_s[len(params.ttc_thresholds_s) // 2]
    mid_pet = params.pet_thresholds_s[len(params.pet_thresholds_s) // 2]
    for measure, thr in (("ttc", mid_ttc), ("pet", mid_pet)):
        name = f"heatmap_difference_{measure}.png"
        atomic_write_bytes(folder / name, _heat_difference_png(
            observed, simulated, measure, thr, extent, cell, site))
        files[f"heatmap_difference_{measure}"] = name
    for col, thresholds in (("min_ttc_box", params.ttc_thresholds_s),
                            ("min_pet_box", params.pet_thresholds_s)):
        name = f"dist_{col}.png"
        atomic_write_bytes(folder / name, _distribution_png(
            observed, simulated, col, types, max(thresholds), thresholds,
            f"{site}: {col} per event"))
        files[f"dist_{col}"] = name
    return files


# ---- Markdown / HTML ------------------------------------------------------------------------

def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _tables(report: dict) -> list[tuple[str, list[str], list[list[str]]]]:
    count_rows = []
    for r in report["counts"]:
        o, s, d = r["observed"], r["simulated"], r["rate_difference_per_h"]
        count_rows.append([
            r["event_type"], r["measure"].upper(), r["variant"], f"< {r['threshold_s']:g} s",
            f"{o['count']}", f"{o['rate_per_h']:.1f} [{o['ci95'][0]:.1f}, {o['ci95'][1]:.1f}]",
            f"{s['count']}", f"{s['rate_per_h']:.1f} [{s['ci95'][0]:.1f}, {s['ci95'][1]:.1f}]",
            f"{d['value']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"])
    dist_rows = [[r["event_type"], r["measure"].upper(), r["variant"], _fmt(r["n_observed"]),
                  _fmt(r["n_simulated"]), _fmt(r["ks_statistic"]), _fmt(r["ks_pvalue"]),
                  _fmt(r["wasserstein_s"])] for r in report["distances"]]
    mix = report["type_mix"]
    mix_rows = [[t, f"{mix['observed'][t]:.2f}", f"{mix['simulated'][t]:.2f}"]
                for t in mix["observed"]]
    return [
        ("Counts and rates (events/h, 95 % block-bootstrap CI)",
         ["type", "measure", "variant", "threshold", "obs n", "obs rate", "sim n", "sim rate",
          "sim − obs"], count_rows),
        ("Distribution distances (minimum per event, values ≤ the largest threshold)",
         ["type", "measure", "variant", "obs n", "sim n", "KS D", "KS p", "Wasserstein [s]"],
         dist_rows),
        ("Mix of conflict types (share of events)", ["type", "observed", "simulated"], mix_rows),
    ]


def _header_lines(report: dict) -> list[str]:
    o, s = report["observed"], report["simulated"]
    syn = lambda side: " — SYNTHETIC" if side["synthetic"] else ""  # noqa: E731
    return [
        f"Observed: {o['label']} ({o['source']}){syn(o)}: {o['events']} events in "
        f"{o['duration_s']:.0f} s ({o['runs']} run(s)).",
        f"Simulated: {s['label']} ({s['source']}){syn(s)}: {s['events']} events in "
        f"{s['duration_s']:.0f} s ({s['runs']} run(s)).",
        f"Bootstrap: {report['bootstrap']['resamples']} resamples of "
        f"{report['bootstrap']['block_s']:g} s blocks ({report['bootstrap']['blocks']['observed']}"
        f" observed, {report['bootstrap']['blocks']['simulated']} simulated), seed "
        f"{report['bootstrap']['seed']}"
        + ("; fewer than 10 blocks on a side: the CIs are rough." if min(
            report["bootstrap"]["blocks"].values()) < 10 else "."),
        f"Note: {report['note']}.",
    ]


def render_markdown(report: dict, images: dict[str, str]) -> str:
    lines = [f"# Conflict comparison: {report['site']}", ""]
    lines += [f"- {h}" for h in _header_lines(report)] + [""]
    for title, head, rows in _tables(report):
        lines += [f"## {title}", "", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        lines.append("")
    lines += ["## Plots", ""] + [f"![{k}]({v})" for k, v in sorted(images.items())] + [""]
    return "\n".join(lines)


def render_html(report: dict, images: dict[str, str]) -> str:
    e = html.escape
    parts = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'>",
             f"<title>Conflict comparison: {e(report['site'])}</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}"
             "img{max-width:100%}</style></head><body>",
             f"<h1>Conflict comparison: {e(report['site'])}</h1><ul>"]
    parts += [f"<li>{e(h)}</li>" for h in _header_lines(report)] + ["</ul>"]
    for title, head, rows in _tables(report):
        parts.append(f"<h2>{e(title)}</h2><table><tr>"
                     + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr>")
        parts += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows]
        parts.append("</table>")
    parts.append("<h2>Plots</h2>")
    parts += [f"<p><img src='{e(v)}' alt='{e(k)}'></p>" for k, v in sorted(images.items())]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_comparison(folder: str | Path, report: dict, observed: Side, simulated: Side,
                     params: ConflictParams) -> dict[str, Path]:
    """comparison.json/.md/.html and the plots, built in a temp folder then moved into place."""
    folder = Path(folder)
    with atomic_dir(folder) as tmp:
        images = _write_plots(tmp, observed, simulated, report["site"], report["kind"], params,
                              report.get("common_extent_m"))
        report = report | {"files": images}
        write_json(tmp / "comparison.json", report)
        atomic_write_text(tmp / "comparison.md", render_markdown(report, images))
        atomic_write_text(tmp / "comparison.html", render_html(report, images))
    return {"json": folder / "comparison.json", "markdown": folder / "comparison.md",
            "html": folder / "comparison.html"} | {k: folder / v for k, v in images.items()}


# ---- entry points ---------------------------------------------------------------------------

def crop_tracks(tracks: pd.DataFrame, extent) -> pd.DataFrame:
    """Rows inside ``extent`` (xmin, xmax, ymin, ymax) [m]: the observed camera's field of view."""
    xmin, xmax, ymin, ymax = extent
    x, y = tracks["x"].to_numpy(), tracks["y"].to_numpy()
    out = tracks[(x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)]
    out.attrs.update(tracks.attrs)
    return out


def crop_events(events: pd.DataFrame, extent) -> pd.DataFrame:
    """Events whose location lies inside ``extent`` [m]."""
    xmin, xmax, ymin, ymax = extent
    x = events["x"].fillna(events.get("x_pet")).to_numpy(np.float64)
    y = events["y"].fillna(events.get("y_pet")).to_numpy(np.float64)
    return events[(x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)]


TimeWindows = dict[int, tuple[float, float]]
"""Per segment: the first and last time [s] of the observed tracks."""


def time_windows(tracks: pd.DataFrame) -> TimeWindows:
    """Each segment's observed time span [s] (the camera's recording time)."""
    if tracks.empty:
        return {}
    span = tracks.groupby("segment", sort=True)["t"].agg(["min", "max"])
    return {int(k): (float(a), float(b)) for k, (a, b) in span.iterrows()}


def crop_time(tracks: pd.DataFrame, windows: TimeWindows) -> pd.DataFrame:
    """Rows within their segment's observed window: a model-driven replay runs on after the
    recording's end until its vehicles leave (and may hold queues there), which would lengthen
    the simulated side's duration and add events nobody observed. Segments without a window
    are kept whole."""
    if not windows or tracks.empty:
        return tracks
    seg = tracks["segment"].to_numpy()
    t = tracks["t"].to_numpy()
    keep = np.ones(len(tracks), bool)
    for k, (lo, hi) in windows.items():
        mine = seg == k
        keep[mine] = (t[mine] >= lo - 1e-6) & (t[mine] <= hi + 1e-6)
    if keep.all():
        return tracks
    out = tracks[keep]
    out.attrs.update(tracks.attrs)
    return out


def _analysed_side(label: str, tables: list[pd.DataFrame], scenario, params,
                   extent=None, windows: TimeWindows | None = None) -> tuple[Side, tuple]:
    analyses = []
    for i, t in enumerate(tables):
        if windows:
            t = crop_time(t, windows)
        if extent is not None:
            t = crop_tracks(t, extent)
        analyses.append(analyse_conflicts(t, scenario, params,
                                          label=label if len(tables) == 1 else f"{label} {i}"))
    return Side.from_analyses(label, analyses), tuple(analyses[0].report["extent_m"])


def compare_conflicts(observed_tracks: pd.DataFrame, simulated_tracks, scenario,
                      params: ConflictParams = DEFAULT_PARAMS, *, out_dir=None,
                      n_boot: int = 1000, seed: int = 0,
                      labels: tuple[str, str] = ("observed", "simulated")) -> ComparisonResult:
    """Analyse observed and simulated tracks with the same code and compare the conflicts.

    ``simulated_tracks``: one canonical table or a list of them (several seeds; their blocks
    are pooled for the CIs). Simulated tracks are cropped to the observed tracks' extent (the
    camera's field of view) and, per segment, to their time span (:func:`crop_time`) first.
    Writes the report files into ``out_dir`` when given.
    """
    sims = simulated_tracks if isinstance(simulated_tracks, (list, tuple)) else [simulated_tracks]
    obs, extent = _analysed_side(labels[0], [observed_tracks], scenario, params)
    sim, _ = _analysed_side(labels[1], list(sims), scenario, params, extent,
                            time_windows(observed_tracks))
    return _finish(obs, sim, scenario, params, out_dir, n_boot, seed, extent)


def _finish(obs: Side, sim: Side, scenario, params, out_dir, n_boot, seed,
            extent) -> ComparisonResult:
    report = compare_events(obs, sim, site=scenario.name, kind=scenario.kind, params=params,
                            n_boot=n_boot, seed=seed)
    report["common_extent_m"] = list(extent) if extent is not None else None
    paths = write_comparison(out_dir, report, obs, sim, params) if out_dir is not None else {}
    return ComparisonResult(report, paths)


def _side(source: str | Path, label: str, scenario, params: ConflictParams,
          extent=None, windows: TimeWindows | None = None
          ) -> tuple[Side, tuple | None, TimeWindows]:
    """A comparison side from a conflicts output folder or from tracks (cropped to ``extent``
    and the time ``windows``), and the time windows of its tracks (none for a folder)."""
    path = Path(source)
    if path.is_dir() and (path / EVENTS_PARQUET).is_file():
        side = Side.from_outputs(label, path)
        if extent is not None:
            side.events = crop_events(side.events, extent)
        return side, side.extent, {}
    if not path.exists():
        raise UserInputError(f"{path}: not found (--compare expects track files, recording "
                             "folders or conflicts output folders)")
    if path.is_dir():
        tracks, where = load_tracks(scenario, data=path)
    else:
        tracks, where = load_tracks(scenario, tracks=path)
    return (*_analysed_side(label, [tracks], scenario, params, extent, windows),
            time_windows(tracks))


def compare_sources(a: str | Path, b: str | Path, scenario, params: ConflictParams,
                    out_dir: str | Path, *, n_boot: int = 1000, seed: int = 0) -> ComparisonResult:
    """``conflicts --compare A B``: A observed, B simulated (files or folders, see module doc).

    B is restricted to A's extent (its tracks, or for an output folder its events' locations)
    and, when A is tracks, to A's time span per segment.
    """
    obs, extent, windows = _side(a, f"A: {Path(a).name}", scenario, params)
    sim, _, _ = _side(b, f"B: {Path(b).name}", scenario, params, extent, windows)
    return _finish(obs, sim, scenario, params, out_dir, n_boot, seed, extent)


def compare(observed_tracks: pd.DataFrame, simulated_tracks, scenario=None, *,
            out_dir=None, **kwargs) -> dict:
    """:func:`compare_conflicts` returning the report dict (with ``files`` when written).

    ``scenario`` defaults to the observed table's site (``attrs['site']``, set by the readers).
    """
    if scenario is None:
        site = observed_tracks.attrs.get("site")
        if not site:
            raise UserInputError("compare: the observed tracks do not name their site "
                                 "(attrs['site']); pass scenario=")
        scenario = load_scenario(site)
    result = compare_conflicts(observed_tracks, simulated_tracks, scenario,
                               out_dir=out_dir, **kwargs)
    report = dict(result.report)
    if result.paths:
        report["files"] = {k: str(v) for k, v in sorted(result.paths.items())}
    return report
