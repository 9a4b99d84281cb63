"""Surrogate safety analysis: TTC / PET / DRAC with rotated boxes and centre points, conflict
events, reports, plots and observed-vs-simulated comparison — one implementation for every
canonical track table.

Modules: ``measures`` (pair kernels), ``pruning`` (sweep-and-prune, range expansion),
``ttc_scan`` (frame-by-frame TTC), ``pet`` (footprint PET), ``lanes`` (lane roles, lane changes),
``events`` (event records, event types), ``grid`` (the heat grid of the maps), ``analysis`` (the
pipeline and its files), ``plots``, ``comparison``, ``sources`` (which tracks), ``scenes`` (small
synthetic numpy scenes).

Entry points:
:func:`analyse_conflicts`, :func:`write_conflict_outputs`, :class:`ConflictParams`,
:func:`compare_conflicts`, :func:`compare` (the same, returning the report dict).
"""

from __future__ import annotations

from citysim_twin.safety.analysis import ConflictParams, analyse_conflicts, write_conflict_outputs
from citysim_twin.safety.comparison import compare, compare_conflicts

__all__ = ["ConflictParams", "analyse_conflicts", "compare", "compare_conflicts", "write_conflict_outputs"]
