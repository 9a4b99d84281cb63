"""Replaying observed tracks in SUMO: map matching, plan, engine, run, metrics, ground truth.

``mapmatch`` (tracks → lane sequences on the net), ``plan`` (per-vehicle schedules), ``engine``
(the libsumo loop, given a session by :mod:`citysim_twin.sumo.session`), ``run`` (one replay end to
end with its outputs), ``metrics`` (fidelity report), ``select``/``signals`` (what is replayed and
the recorded signal program), ``groundtruth`` (SUMO-driven synthetic truth for tests).
"""
