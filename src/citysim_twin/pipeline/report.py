"""The ``report`` job: the site folder's landing page, ``<out>/<site>/report.html``, collecting
every run found there (:mod:`citysim_twin.plots.site_report`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from citysim_twin.errors import display_path
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.plots.site_report import REPORT_HTML, Run, write_site_report


@dataclass(frozen=True)
class ReportJob:
    """``out``: the output root whose ``<site>/`` folder is collected; ``embed``: inline the
    images (one self-contained file) instead of linking them."""

    site: str
    out: Path = Path("out")
    embed: bool = False


@dataclass
class ReportResult(JobResult):
    """``report``: the runs found (kind, report file, images, files); ``runs`` the same as
    :class:`~citysim_twin.plots.site_report.Run`; ``page`` the HTML file written."""

    runs: list[Run] = field(default_factory=list)
    page: Path = field(default_factory=Path)


def report(job: ReportJob) -> ReportResult:
    """Write ``<out>/<site>/report.html``; see :class:`ReportJob`."""
    scenario = load_site(job.site)
    folder = site_folder(job.out, scenario.name)
    page, runs = write_site_report(scenario.name, folder, embed=job.embed)
    summary = {
        "site": scenario.name, "folder": display_path(folder), "page": REPORT_HTML,
        "embedded_images": job.embed,
        "runs": [{"kind": r.kind, "report": str(r.path.relative_to(folder)),
                  "synthetic": r.synthetic, "images": len(r.images), "files": len(r.files)}
                 for r in runs],
    }
    return ReportResult(summary, {"html": page}, runs=runs, page=page)
