"""Reversible escaping of arbitrary ids (SUMO, OSM) into valid USD prim names.

SUMO ids such as ``-12#0`` or ``:J3_0_0`` are not valid USD identifiers and
``Tf.MakeValidIdentifier`` is lossy (``a#b`` and ``a-b`` both become ``a_b``). The escape here is
a bijection onto a subset of identifiers:

* ``[A-Za-z0-9]`` stay as they are (a leading digit is escaped);
* ``_`` becomes ``__``;
* any other character becomes ``_x`` + 2 hex digits (code point < 256), ``_u`` + 4 or ``_U`` + 6;
* the empty string becomes ``_e``.

The original id is always kept on the prim as an attribute as well (``sumo:id`` / ``osm:id``).
"""

from __future__ import annotations

import re

_SAFE = re.compile(r"[A-Za-z0-9]")


def escape_prim_name(text: str) -> str:
    """Valid USD prim name that :func:`unescape_prim_name` turns back into ``text``."""
    if text == "":
        return "_e"
    out = []
    for i, ch in enumerate(text):
        if ch == "_":
            out.append("__")
        elif _SAFE.fullmatch(ch) and not (i == 0 and ch.isdigit()) and ch.isascii():
            out.append(ch)
        else:
            code = ord(ch)
            if code < 0x100:
                out.append(f"_x{code:02x}")
            elif code < 0x10000:
                out.append(f"_u{code:04x}")
            else:
                out.append(f"_U{code:06x}")
    return "".join(out)


def unescape_prim_name(name: str) -> str:
    """Inverse of :func:`escape_prim_name`; raises ``ValueError`` on a name it did not make."""
    if name == "_e":
        return ""
    out = []
    i = 0
    widths = {"x": 2, "u": 4, "U": 6}
    while i < len(name):
        ch = name[i]
        if ch != "_":
            out.append(ch)
            i += 1
            continue
        if i + 1 >= len(name):
            raise ValueError(f"not an escaped prim name: {name!r}")
        kind = name[i + 1]
        if kind == "_":
            out.append("_")
            i += 2
        elif kind in widths:
            digits = name[i + 2 : i + 2 + widths[kind]]
            if len(digits) != widths[kind]:
                raise ValueError(f"not an escaped prim name: {name!r}")
            out.append(chr(int(digits, 16)))
            i += 2 + widths[kind]
        else:
            raise ValueError(f"not an escaped prim name: {name!r}")
    return "".join(out)
