"""Site figures from any recording (matplotlib, PNG): trajectory map, speed heatmap, space-time
diagrams with signal states, flow–density points (Edie), turning counts, class mix, observed vs
simulated — and the site's HTML landing page collecting every run's report (:mod:`.site_report`).

No SUMO here: networks are read as XML (:mod:`citysim_twin.network.netxml`); the measures are
numpy (:mod:`.measures`), the drawing is :mod:`.figures`, the selection and files :mod:`.draw`.
"""

from citysim_twin.plots.draw import FIGURES, PLOTS_DIR, REPORT_JSON, PlotOutcome, write_plots
from citysim_twin.plots.figures import Drawn, SignalSegment, SiteData
from citysim_twin.plots.style import FigureSource

__all__ = ["FIGURES", "PLOTS_DIR", "REPORT_JSON", "Drawn", "FigureSource", "PlotOutcome",
           "SignalSegment", "SiteData", "write_plots"]
