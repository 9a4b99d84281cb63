"""citysim-twin: reproducible SUMO digital twins from the CitySim drone trajectory dataset.

Layering (see README): ``io``, ``geo`` and ``tracks`` never import SUMO; ``network`` only runs
SUMO binaries; only ``sim`` (and what builds on it) imports libsumo.
"""

__version__ = "0.1.0"
