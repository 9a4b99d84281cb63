"""Former home of "which recording?": now :mod:`citysim_twin.pipeline.recordings` (kept importable).

Resolving a recording may synthesize one and build a network, so it is orchestration and lives in
the pipeline; this alias keeps ``from citysim_twin.recordings import resolve_recording`` working.
"""

from citysim_twin.pipeline.recordings import (
    is_standard_sample,
    resolve_recording,
    standard_options,
    standard_sample_dir,
)

__all__ = ["is_standard_sample", "resolve_recording", "standard_options", "standard_sample_dir"]
