"""Surrogate safety analysis: TTC / PET / DRAC with rotated boxes and centre points, conflict
events, reports, plots and observed-vs-simulated comparison — one implementation for every
canonical track table.

Modules: ``measures`` (pair kernels), ``pruning`` (sweep-and-prune, range expansion),
``ttc_scan`` (frame-by-frame TTC), ``pet`` (footprint PET), ``lanes`` (lane roles, lane changes),
``events`` (event records), ``analysis`` (the pipeline and its files), ``plots``,
``comparison``,
``sources`` (which tracks), ``scenes`` (small synthetic numpy scenes).

Entry points (imported lazily, so ``import citysim_twin.safety`` stays light):
:func:`analyse_conflicts`, :func:`write_conflict_outputs`, :class:`ConflictParams`,
:func:`compare_conflicts`, :func:`compare` (the same, returning the report dict).
"""

from __future__ import annotations

_LAZY = {
    "analyse_conflicts": "citysim_twin.safety.analysis",
    "write_conflict_outputs": "citysim_twin.safety.analysis",
    "ConflictParams": "citysim_twin.safety.analysis",
    "compare_conflicts": "citysim_twin.safety.comparison",
    "compare": "citysim_twin.safety.comparison",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'citysim_twin.safety' has no attribute {name!r}")
