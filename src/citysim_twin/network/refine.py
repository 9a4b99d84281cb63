"""Lane refinement: match CitySim lane polygons to SUMO lanes, patch lanes, re-run netconvert."""

from __future__ import annotations

from pathlib import Path


def refine_network(net_path: Path, work: Path, site, scenario, settings, georef, report) -> Path:
    """Placeholder until refinement lands: the imported net unchanged."""
    for key in ("lanes_matched_fraction", "lane_offset_mean_m", "lane_offset_p95_m",
                "lane_offset_mean_m_before", "width_error_mean_m"):
        report.setdefault(key, None)
    return net_path
