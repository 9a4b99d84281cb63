"""Unit conversion constants and the CitySim clock — the only home of these numbers."""

FT_TO_M = 0.3048
"""metres per international foot"""
M_TO_FT = 1.0 / FT_TO_M

MPH_TO_MS = 0.44704
"""metres per second per mile per hour"""
MS_TO_MPH = 1.0 / MPH_TO_MS

CITYSIM_FPS = 30.0
"""CitySim video frame rate [frames/s]; t = frameNum / 30"""
CITYSIM_DT = 1.0 / CITYSIM_FPS
"""CitySim frame period [s]"""
