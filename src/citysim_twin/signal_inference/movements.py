"""Movement names and which movements may be green together (NEMA conventions, no site data).

A movement is ``<approach><turn>``: approach NB/EB/SB/WB (compass direction of travel), turn
``L``/``T``/``R``. Two movements are *compatible* (may share a green) when they come from the
same approach, or from opposite approaches and both are lefts or both throughs (the dual-ring
concurrency of protected lefts); every pair across the two roads conflicts. Right turns are
*permissive* (they may go on red after yielding), so their crossings say nothing about a green.
"""

from __future__ import annotations

OPPOSITE = {"NB": "SB", "SB": "NB", "EB": "WB", "WB": "EB"}
AXIS = {"NB": "NS", "SB": "NS", "EB": "EW", "WB": "EW"}


def approach_of(movement: str) -> str:
    return movement[:2]


def turn_of(movement: str) -> str:
    return movement[2:]


def is_permissive(movement: str) -> bool:
    """Right turns (``..R``) and names that are not ``<approach><L|T>``."""
    return approach_of(movement) not in AXIS or turn_of(movement) not in ("L", "T")


def conflicting(a: str, b: str) -> bool:
    """True when ``a`` and ``b`` (protected lefts / throughs) cannot be green together."""
    if a == b or is_permissive(a) or is_permissive(b):
        return False
    pa, pb = approach_of(a), approach_of(b)
    if AXIS[pa] != AXIS[pb]:
        return True
    if pa == pb:
        return False
    return turn_of(a) != turn_of(b)
