"""A site folder's landing page: one static ``report.html`` collecting every run found there.

A *run* is a JSON report a job wrote into ``<out>/<site>/`` or a sub-folder of it
(``build_report.json``, ``replay_report.json``, ``conflicts_report.json``,
``calibration_report.json``, ``export_report.json``, ``sweep_report.json``,
``plot_report.json``, ``cosim/cosim_report.json``, ``compare/comparison.json`` and any other
``*_report.json``). Each gets a section: its key figures (a table), its plots (the PNGs its
report names plus its kind's usual ones) and links to its files. Links are relative to the page,
so the folder can be moved or zipped; with ``embed`` the images are inlined as data URIs and the
page is one file. Plain HTML and CSS: no server, no script; every text is escaped.
"""

from __future__ import annotations

import base64
import html
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.fileio import atomic_write_text

log = logging.getLogger(__name__)

REPORT_HTML = "report.html"
MAX_DEPTH = 3
"""Sub-folder depth searched for reports below the site folder."""
MAX_IMAGES_PER_RUN = 16
"""Images shown per run (the others are linked)."""
MAX_KEY_FIGURES = 24
SKIP_DIRS = {"build", "Trajectories", "Signals", "ground_truth", "__pycache__"}
"""Sub-folders that hold inputs or intermediates, never a run's report."""
KEY_FIGURES: dict[str, tuple[str, ...]] = {
    "build": ("site", "georeference.source", "lanes", "signals", "netconvert", "seconds"),
    "replay": ("mode", "recording", "vehicles_observed", "vehicles_replayed", "vehicles_lost",
               "teleports", "position_error_p99_m", "lane_agreement", "within_target_share",
               "realtime_factor", "wall_seconds", "synthetic_input"),
    "conflicts": ("source", "synthetic", "events", "tracks.vehicles", "tracks.duration_s",
                  "counts.ttc.box", "counts.pet.box", "overlaps"),
    "calibration": ("model", "backend", "recording", "synthetic", "pairs_used", "nrmse_train",
                    "nrmse_val", "params", "fit_seconds"),
    "export": ("validation_errors", "prims", "meshes", "triangles", "bytes", "seconds"),
    "plot": ("source", "synthetic", "kind", "rows", "vehicles", "skipped", "seconds"),
    "cosim": ("mode", "steps", "egos", "seconds"),
}
"""Preferred key figures (dotted paths) per kind of run; others fall back to every scalar."""
KIND_FILES: dict[str, tuple[str, ...]] = {
    "build": ("*.net.xml", "*.tls.add.xml", "*.fixed_time.add.xml", "*.sumocfg", "provenance.json"),
    "replay": ("replay_*",),
    "conflicts": ("conflict_events.*", "heatmap_*.png", "dist_min_*.png"),
    "calibration": ("calibration_pairs.csv", "*.vtypes.add.xml", "calibration_plots/*.png"),
    "export": ("*.usdc", "*.usda", "*.xodr", "*.glb", "*_traffic.usdc"),
    "plot": ("plots/*",),
}
"""Files a run of each kind writes next to its report (globs relative to its folder)."""
STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em;
max-width:1200px;color:#222}
h1{margin-bottom:.2em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ddd;padding:.25em .6em;
text-align:left;vertical-align:top;font-size:.9em}th{background:#f4f4f4}
.synthetic{background:#fff3cd;border:1px solid #e0c36a;padding:.5em 1em;font-weight:bold}
.figs{display:flex;flex-wrap:wrap;gap:1em}.figs figure{margin:0;max-width:560px}
.figs img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.8em;color:#555}
code{font-size:.85em}ul.files{columns:2;font-size:.9em}
"""


@dataclass
class Run:
    """One run found in the site folder: ``kind`` (``replay``…), its report ``path`` and
    content, the ``images`` and ``files`` that belong to it (paths)."""

    kind: str
    path: Path
    report: dict
    images: list[Path] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)

    @property
    def synthetic(self) -> bool:
        """True when the report says its input was synthetic (``synthetic``,
        ``synthetic_input`` or ``tracks.synthetic``)."""
        rep = self.report
        tracks = rep.get("tracks")
        nested = bool(tracks.get("synthetic")) if isinstance(tracks, dict) else False
        return bool(rep.get("synthetic") or rep.get("synthetic_input") or nested)


def run_kind(path: Path) -> str:
    """``replay`` for ``replay_report.json``, ``comparison`` for ``comparison.json``."""
    stem = path.name.removesuffix(".json")
    return stem.removesuffix("_report")


def find_report_files(site_folder: Path) -> list[Path]:
    """Every run's JSON report under ``site_folder`` (depth ≤ :data:`MAX_DEPTH`), sorted."""

    def walk(folder: Path, depth: int) -> Iterator[Path]:
        for entry in sorted(folder.iterdir()):
            if entry.name.startswith("."):
                continue
            if entry.is_dir() and depth < MAX_DEPTH and entry.name not in SKIP_DIRS:
                yield from walk(entry, depth + 1)
            elif entry.is_file() and (entry.name.endswith("_report.json")
                                      or entry.name == "comparison.json"):
                yield entry

    return list(walk(site_folder, 0))


def _strings(value: object) -> Iterator[str]:
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)


def _referenced(folder: Path, report: dict) -> list[Path]:
    """Files in ``folder`` (or below) that the report names by a relative path or a name."""
    out = []
    for text in _strings(report):
        if len(text) > 300 or "\n" in text or not text or text.startswith(("/", "..")):
            continue
        candidate = folder / text
        try:
            if candidate.is_file() and folder in candidate.resolve().parents:
                out.append(candidate)
        except OSError:
            continue
    return out


def collect_runs(site_folder: Path) -> list[Run]:
    """Read every run's report and gather its images and files."""
    runs = []
    for path in find_report_files(site_folder):
        try:
            report = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            log.warning("%s: skipped, not a readable JSON report (%s)", display_path(path), exc)
            continue
        if not isinstance(report, dict):
            continue
        kind = run_kind(path)
        folder = path.parent
        owned = _referenced(folder, report)
        for pattern in KIND_FILES.get(kind, ()):
            owned += sorted(p for p in folder.glob(pattern) if p.is_file())
        if folder != site_folder and kind not in KIND_FILES:
            owned += sorted(p for p in folder.iterdir() if p.is_file() and p != path
                            and not p.name.startswith("."))
        owned = list(dict.fromkeys(owned))
        images = [p for p in owned if p.suffix.lower() == ".png"]
        files = [path] + [p for p in owned if p.suffix.lower() != ".png"]
        runs.append(Run(kind, path, report, images, files))
    return runs


def _lookup(report: dict, dotted: str) -> object:
    value: object = report
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


def _scalars(value: object, prefix: str, depth: int, max_depth: int = 2
             ) -> Iterator[tuple[str, object]]:
    """Scalar leaves of ``value`` down to ``max_depth`` levels (a dict with a ``value`` key
    counts as that value: fitted parameters with their uncertainty)."""
    if isinstance(value, dict) and "value" in value and prefix:
        yield prefix, value["value"]
    elif isinstance(value, dict) and depth < max_depth:
        for k, v in value.items():
            yield from _scalars(v, f"{prefix}.{k}" if prefix else str(k), depth + 1, max_depth)
    elif isinstance(value, (str, int, float, bool)) or value is None:
        yield prefix, value


def key_figures(run: Run) -> list[tuple[str, object]]:
    """(name, value) rows of the run's key figures (its kind's list — a table expanded into its
    scalars —, else every scalar of the report)."""
    rows: list[tuple[str, object]] = []
    for key in KEY_FIGURES.get(run.kind, ()):
        value = _lookup(run.report, key)
        if isinstance(value, dict) and value:
            rows += list(_scalars(value, key, 0, max_depth=3))
        elif value is not None:
            rows.append((key, value))
    if len(rows) < 3:
        rows += [(k, v) for k, v in _scalars(run.report, "", 0) if k not in dict(rows)]
    return rows[:MAX_KEY_FIGURES]


def _value_text(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (dict, list)):
        text = json.dumps(value, sort_keys=True, default=str)
        return text if len(text) <= 240 else text[:237] + "…"
    return str(value)


def _href(target: Path, page_folder: Path) -> str:
    """URL of ``target`` relative to the page (each path part percent-escaped)."""
    rel = target.relative_to(page_folder)
    return "/".join(quote(part) for part in rel.parts)


def _image_src(image: Path, page_folder: Path, embed: bool) -> str:
    if embed:
        return "data:image/png;base64," + base64.b64encode(image.read_bytes()).decode("ascii")
    return _href(image, page_folder)


def render(site: str, site_folder: Path, runs: list[Run], *, embed: bool = False) -> str:
    """The page's HTML text."""
    e = html.escape
    synthetic = any(r.synthetic for r in runs)
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{e(site)} — citysim-twin report</title>", f"<style>{STYLE}</style>",
           "</head><body>", f"<h1>{e(site)}</h1>",
           f"<p>Every run found in <code>{e(display_path(site_folder))}</code>: "
           f"{len(runs)} report(s).</p>"]
    if synthetic:
        out.append('<p class="synthetic">SYNTHETIC data: at least one run below used a '
                   "synthetic recording (simulated in SUMO, not drone data).</p>")
    out.append("<table><tr><th>run</th><th>report</th><th>plots</th><th>files</th></tr>")
    for i, run in enumerate(runs):
        out.append(f'<tr><td><a href="#run{i}">{e(run.kind)}</a>'
                   f"{' (SYNTHETIC)' if run.synthetic else ''}</td>"
                   f'<td><a href="{e(_href(run.path, site_folder))}">'
                   f"{e(str(run.path.relative_to(site_folder)))}</a></td>"
                   f"<td>{len(run.images)}</td><td>{len(run.files)}</td></tr>")
    out.append("</table>")
    for i, run in enumerate(runs):
        rel = run.path.relative_to(site_folder)
        out.append(f'<h2 id="run{i}">{e(run.kind)} <small><code>{e(str(rel))}</code></small>'
                   "</h2>")
        if run.synthetic:
            out.append('<p class="synthetic">SYNTHETIC</p>')
        out.append("<table><tr><th>key figure</th><th>value</th></tr>")
        out += [f"<tr><td>{e(k)}</td><td>{e(_value_text(v))}</td></tr>"
                for k, v in key_figures(run)]
        out.append("</table>")
        if run.images:
            out.append('<div class="figs">')
            for image in run.images[:MAX_IMAGES_PER_RUN]:
                name = str(image.relative_to(site_folder))
                out.append(f'<figure><a href="{e(_href(image, site_folder))}">'
                           f'<img src="{e(_image_src(image, site_folder, embed))}" '
                           f'alt="{e(name)}"></a><figcaption>{e(name)}</figcaption></figure>')
            out.append("</div>")
            more = run.images[MAX_IMAGES_PER_RUN:]
            if more:
                out.append(f"<p>{len(more)} more plot(s): "
                           + ", ".join(f'<a href="{e(_href(p, site_folder))}">{e(p.name)}</a>'
                                       for p in more) + "</p>")
        out.append('<ul class="files">')
        out += [f'<li><a href="{e(_href(p, site_folder))}">'
                f"{e(str(p.relative_to(site_folder)))}</a></li>" for p in run.files]
        out.append("</ul>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_site_report(site: str, site_folder: str | Path, *, embed: bool = False
                      ) -> tuple[Path, list[Run]]:
    """Collect the runs of ``site_folder`` and write its ``report.html`` atomically."""
    folder = Path(site_folder)
    if not folder.is_dir():
        raise UserInputError(f"{display_path(folder)}: no such site folder; run a command "
                             f"(e.g. `citysim-twin plot {site}`) with the same --out first")
    runs = collect_runs(folder)
    if not runs:
        raise UserInputError(f"{display_path(folder)}: no run reports (*_report.json) found; "
                             f"run e.g. `citysim-twin plot {site}` with the same --out first")
    path = atomic_write_text(folder / REPORT_HTML, render(site, folder, runs, embed=embed))
    return path, runs
