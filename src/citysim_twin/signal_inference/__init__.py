"""Signal states inferred from trajectories, for sites without a signal log.

Evidence per vehicle (:mod:`.evidence`: movement, stop-line crossing, queue-head stops and
drive-off) on the stop lines of the incoming lanes (:mod:`.geometry`), greens per movement with
the conflict structure of protected movements (:mod:`.intervals`, :mod:`.movements`), one
CitySim interval log with a confidence table (:mod:`.timeline`), and its score against a known
program (:mod:`.scoring`). No SUMO here.
"""

from citysim_twin.signal_inference.geometry import StopLine, incoming_stop_lines
from citysim_twin.signal_inference.infer import SegmentInference, infer_segment
from citysim_twin.signal_inference.intervals import Green, InferenceSettings
from citysim_twin.signal_inference.scoring import Score, score
from citysim_twin.signal_inference.timeline import confidence_csv

__all__ = ["Green", "InferenceSettings", "Score", "SegmentInference", "StopLine",
           "confidence_csv", "incoming_stop_lines", "infer_segment", "score"]
