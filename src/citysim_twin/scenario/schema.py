"""One small schema mechanism: a TOML table becomes a frozen dataclass, keys and types checked.

A section is a frozen dataclass whose fields are declared with :func:`setting` (meaning, unit,
value check). :func:`read_table` turns a TOML table into that dataclass: an unknown key, a value
of the wrong type, a value out of range and a missing required key each become one line in a
:class:`Problems` collector, which raises once per file (:meth:`Problems.raise_if_any`) with
lines such as ``[frame] fps: expected a number > 0, got 0``. Keys inside a section are written as
dotted paths (``[synthesize] noise.dropped_row_rate``, ``[lanes] mainline[2]``).

Field types understood: ``str``, ``bool``, ``int``, ``float`` (an integer is taken as a number,
``true``/``false`` never is; numbers come back as ``float``), ``Literal[...]`` (one of fixed
strings), ``X | None`` (optional key, ``None`` when absent), ``tuple[T, ...]`` and
``tuple[T1, T2]`` (TOML arrays), ``dict[str, T]`` (TOML tables, in file order), a nested section
dataclass, and ``Any`` (left to the field's :class:`Check`). A section class may define
``validate(self) -> list[tuple[str, str]]`` for checks across keys ((key, message) pairs).
:func:`markdown_table` documents a section from the same declarations.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, Union, get_args, get_origin

from citysim_twin.errors import ScenarioError, display_path

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

SectionT = TypeVar("SectionT", bound="DataclassInstance")
"""A section dataclass type."""
REQUIRED: Any = dataclasses.MISSING
"""Default of a key that must be given."""

@dataclass(frozen=True)
class Check:
    """A test of a field's scalar values (each element of an array, each value of a table).

    ``text`` says what is expected after the type, e.g. ``"> 0"`` (``expected a number > 0``).
    """

    text: str
    test: Callable[[Any], bool]

    def __call__(self, value: Any) -> bool:
        try:
            return bool(self.test(value))
        except (TypeError, ValueError):
            return False


def greater_than(limit: float) -> Check:
    """A finite number > ``limit``."""
    return Check(f"> {limit:g}", lambda v: math.isfinite(v) and v > limit)


def at_least(limit: float) -> Check:
    """A finite number >= ``limit``."""
    return Check(f">= {limit:g}", lambda v: math.isfinite(v) and v >= limit)


def in_range(low: float, high: float, *, high_open: bool = False) -> Check:
    """A number in ``[low, high]`` (``[low, high)`` with ``high_open``)."""
    if high_open:
        return Check(f">= {low:g} and < {high:g}", lambda v: low <= v < high)
    return Check(f"in [{low:g}, {high:g}]", lambda v: low <= v <= high)


KeyRule = tuple[str, ...] | Check | None
"""Allowed keys of one level of a ``dict`` field: fixed names, a check on each name, or any."""

POSITIVE = greater_than(0)
NON_NEGATIVE = at_least(0)


def setting(
    default: Any = REQUIRED,
    *,
    doc: str,
    unit: str = "",
    check: Check | None = None,
    keys: tuple[KeyRule, ...] = (),
    default_text: str = "",
    default_from: str = "",
    toml: bool = True,
) -> Any:
    """A dataclass field that is one key of a TOML table.

    ``doc`` and ``unit`` document the key; ``check`` tests its scalar values; ``keys`` gives the
    allowed keys of each level of a ``dict`` field; ``default_text`` documents a default decided
    elsewhere (the field's own default is then ``None``); ``default_from`` names a sibling key
    whose value is the default; ``toml=False`` marks a field set by the program, not the file.
    A ``dict`` or ``list`` default is copied for each instance.
    """
    meta = {"doc": doc, "unit": unit, "check": check, "keys": keys, "default_text": default_text,
            "default_from": default_from, "toml": toml}
    if isinstance(default, (dict, list)):
        frozen_default = default
        return dataclasses.field(default_factory=lambda: _copy(frozen_default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


class Problems:
    """Every problem found in one file; :meth:`raise_if_any` raises them together, once."""

    def __init__(self, file: str | Path, what: str = "scenario") -> None:
        self.file = display_path(file)
        self.what = what
        self.lines: list[str] = []

    def add(self, section: str, key: str, message: str) -> None:
        """One problem: ``[section] key: message`` (``key`` may be empty)."""
        self.lines.append(f"[{section}] {key}: {message}" if key else f"[{section}] {message}")

    def __bool__(self) -> bool:
        return bool(self.lines)

    def raise_if_any(self) -> None:
        """Raise :class:`ScenarioError` naming the file and listing every problem."""
        if len(self.lines) == 1:
            raise ScenarioError(f"{self.file}: {self.lines[0]}")
        if self.lines:
            raise ScenarioError(f"{self.file}: invalid {self.what}, {len(self.lines)} problems:\n  "
                                + "\n  ".join(self.lines))


class _Failed:
    """Marker: the value was wrong and its problem has been recorded."""


FAILED = _Failed()


def read_table(cls: type[SectionT], table: Any, section: str, problems: Problems, *, prefix: str = "",
               given: dict[str, Any] | None = None) -> SectionT | None:
    """``table`` as a ``cls`` instance, or None when a required key is missing or wrong.

    Every problem goes to ``problems`` (a wrong optional key keeps its default so that later
    checks can still run). ``given`` sets the fields marked ``toml=False``.
    """
    if not isinstance(table, dict):
        problems.add(section, prefix, f"expected a table, got {toml_literal(table)}")
        return None
    fields = [f for f in dataclasses.fields(cls) if f.metadata.get("toml", True)]
    names = [f.name for f in fields]
    for key in table:
        if key not in names:
            problems.add(section, _join(prefix, key), f"unknown key (known: {', '.join(names)})")
    hints = _hints(cls)
    values: dict[str, Any] = dict(given or {})
    complete = True
    for f in fields:
        key = _join(prefix, f.name)
        required = f.default is REQUIRED and f.default_factory is REQUIRED
        if f.name not in table:
            if required:
                problems.add(section, key, "required key missing (expected "
                             f"{expected(hints[f.name], f.metadata.get('check'))})")
                complete = False
            continue
        value = _convert(table[f.name], hints[f.name], key, f.metadata.get("keys", ()),
                         f.metadata.get("check"), section, problems)
        if value is FAILED:
            complete = complete and not required
        else:
            values[f.name] = value
    for f in fields:
        source = f.metadata.get("default_from")
        if source and f.name not in values:
            values[f.name] = values.get(source, _default_of(cls, source))
    if not complete:
        return None
    instance = cls(**values)
    validate = getattr(instance, "validate", None)
    if callable(validate):
        for key, message in validate():
            problems.add(section, _join(prefix, key), message)
    return instance


def _default_of(cls: type[DataclassInstance], name: str) -> Any:
    return _field_default(next(f for f in dataclasses.fields(cls) if f.name == name))


def _field_default(f: dataclasses.Field) -> Any:
    """The default value of a field (a fresh copy when it has a factory)."""
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The resolved field types of a section class (annotations are strings here)."""
    return typing.get_type_hints(cls)


def _is_union(tp: Any) -> bool:
    return get_origin(tp) in (Union, types.UnionType)


def _convert(value: Any, tp: Any, key: str, keys: tuple[KeyRule, ...], check: Check | None,
             section: str, problems: Problems) -> Any:
    """``value`` converted to ``tp`` (tuples from arrays, floats from numbers), or FAILED."""

    def fail(text: str) -> _Failed:
        problems.add(section, key, f"expected {text}, got {toml_literal(value)}")
        return FAILED

    origin, args = get_origin(tp), get_args(tp)
    if _is_union(tp):
        options = [a for a in args if a is not type(None)]
        for option in options:
            if _shallow_match(value, option):
                return _convert(value, option, key, keys, check, section, problems)
        return fail(expected(tp, check))
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        table = read_table(tp, value, section, problems, prefix=key)
        return FAILED if table is None else table
    if origin is tuple:
        if not isinstance(value, list):
            return fail(expected(tp, check))
        fixed = not (len(args) == 2 and args[1] is Ellipsis)
        if fixed and len(value) != len(args):
            return fail(expected(tp, check))
        element_types = args if fixed else (args[0],) * len(value)
        items = [_convert(v, t, f"{key}[{i}]", (), check, section, problems)
                 for i, (v, t) in enumerate(zip(value, element_types))]
        return FAILED if any(i is FAILED for i in items) else tuple(items)
    if origin is dict:
        if not isinstance(value, dict):
            return fail(expected(tp, check))
        rule, inner = (keys[0] if keys else None), keys[1:]
        out: dict[str, Any] = {}
        failed = False
        for k, v in value.items():
            if isinstance(rule, tuple) and k not in rule:
                problems.add(section, f"{key}.{k}", f"unknown key (known: {', '.join(rule)})")
                failed = True
                continue
            if isinstance(rule, Check) and not rule(k):
                problems.add(section, f"{key}.{k}", f"the key must be {rule.text}")
                failed = True
                continue
            item = _convert(v, args[1], f"{key}.{k}", inner, check, section, problems)
            if item is FAILED:
                failed = True
            else:
                out[k] = item
        return FAILED if failed else out
    if origin is Literal:
        if any(type(value) is type(a) and value == a for a in args):
            return value
        return fail(describe(tp))
    if not _shallow_match(value, tp):
        return fail(expected(tp, check))
    converted = float(value) if tp is float else value
    if check is not None and not check(converted):
        return fail(expected(tp, check))
    return converted


def _shallow_match(value: Any, tp: Any) -> bool:
    """Whether ``value`` has the outer shape of ``tp`` (chooses the branch of a union)."""
    origin = get_origin(tp)
    if tp is Any:
        return True
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    if origin is Literal:
        return any(type(value) is type(a) and value == a for a in get_args(tp))
    if origin is tuple:
        return isinstance(value, list)
    if origin is dict or dataclasses.is_dataclass(tp):
        return isinstance(value, dict)
    return False


def expected(tp: Any, check: Check | None) -> str:
    """What a value of ``tp`` that passes ``check`` looks like, e.g. ``a number > 0``."""
    origin = get_origin(tp)
    if _is_union(tp):
        return " or ".join(expected(a, check) for a in get_args(tp) if a is not type(None))
    if check is None or origin is Literal:
        return describe(tp)
    if origin in (tuple, dict):
        return f"{describe(tp)}, each {check.text}"
    return f"{describe(tp)} {check.text}".strip()


_NAMES = {str: ("a string", "strings"), bool: ("true or false", "booleans"),
          int: ("an integer", "integers"), float: ("a number", "numbers")}


def describe(tp: Any, *, plural: bool = False) -> str:
    """What a value of ``tp`` looks like in TOML, e.g. ``a list of 2 numbers``."""
    origin, args = get_origin(tp), get_args(tp)
    if tp in _NAMES:
        return _NAMES[tp][plural]
    if tp is Any:
        return ""
    if _is_union(tp):
        return " or ".join(describe(a, plural=plural) for a in args if a is not type(None))
    if origin is Literal:
        names = [toml_literal(a) for a in args]
        return "one of " + ", ".join(names) if len(names) > 1 else names[0]
    if origin is tuple:
        lists = "lists" if plural else "a list"
        if len(args) == 2 and args[1] is Ellipsis:
            return f"{lists} of {describe(args[0], plural=True)}"
        if len(set(args)) == 1:
            return f"{lists} of {len(args)} {describe(args[0], plural=True)}"
        return f"{lists} [" + ", ".join(describe(a) for a in args) + "]"
    if origin is dict:
        inner = describe(args[1], plural=True)
        return ("tables" if plural else "a table") + (f" of {inner}" if inner else "")
    if dataclasses.is_dataclass(tp):
        return "tables" if plural else "a table"
    return getattr(tp, "__name__", str(tp))


# ---- documentation --------------------------------------------------------------------------
def toml_literal(value: Any) -> str:
    """``value`` written as in a TOML file (for the documented defaults)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float) and value.is_integer():
        return repr(value)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if isinstance(value, dict):
        if not value:
            return "{}"
        return "{ " + ", ".join(f"{k} = {toml_literal(v)}" for k, v in value.items()) + " }"
    return str(value)


def markdown_table(cls: type, section: str) -> list[str]:
    """Markdown lines documenting ``cls`` as ``[section]``: key, type, unit, default, meaning.

    A nested section dataclass gets its own table (``[section.key]``) after this one.
    """
    hints = _hints(cls)
    lines = [f"### `[{section}]`", ""]
    for paragraph in inspect.cleandoc(cls.__doc__ or "").split("\n\n"):
        lines += [" ".join(paragraph.split()).replace("``", "`"), ""]
    lines += ["| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
    nested: list[tuple[type, str]] = []
    for f in dataclasses.fields(cls):
        if not f.metadata.get("toml", True):
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            nested.append((tp, f"{section}.{f.name}"))
        lines.append("| " + " | ".join(_doc_row(f, tp, section)).replace("\n", " ") + " |")
    for tp, name in nested:
        lines += [""] + markdown_table(tp, name)
    return lines


def _doc_row(f: dataclasses.Field, tp: Any, section: str) -> list[str]:
    meta = f.metadata
    kind = expected(tp, meta.get("check"))
    key_rules = [r for r in meta.get("keys", ()) if r is not None]
    if key_rules:
        kind += "; keys: " + " / ".join(", ".join(r) if isinstance(r, tuple) else r.text
                                       for r in key_rules)
    if f.default is REQUIRED and f.default_factory is REQUIRED:
        default = "**required**"
    elif meta.get("default_text"):
        default = meta["default_text"]
    elif meta.get("default_from"):
        default = f"same as `{meta['default_from']}`"
    elif dataclasses.is_dataclass(tp):
        default = f"see `[{section}.{f.name}]`"
    else:
        value = _field_default(f)
        default = "none" if value is None else f"`{toml_literal(value)}`"
    return [f"`{f.name}`", kind.replace("|", "\\|"), meta.get("unit", ""), default,
            meta.get("doc", "")]


def record_unknown_sections(raw: dict[str, Any], known: Iterable[str], problems: Problems) -> None:
    """Record every top-level table of ``raw`` whose name is not in ``known``."""
    names = list(known)
    for name in raw:
        if name not in names:
            problems.add(name, "", f"unknown section (known: {', '.join(names)})")
