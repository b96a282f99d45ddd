"""Parameter schemas: frozen dataclasses whose fields carry their documentation and allowed values.

A schema is a frozen dataclass whose fields are made with :func:`param`. :func:`build` checks a table
(a scenario's ``[task]``, a controller's ``[controllers.<name>]``) against it: an unknown key, a wrong
type or a value out of range is a :class:`ParamsError` naming the key, the value and what is allowed.
:func:`schema_rows` lists the fields for the documentation (``docs/scenarios.md``).

The scenario's own tables (:mod:`balance_harness.trial.scenario`) and the controllers' parameter tables
(:mod:`balance_harness.controllers.registry`) use the same checks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, get_args, get_origin, get_type_hints


class ParamsError(ValueError):
    """A parameter is unknown, of the wrong type, or out of range (the message names all three)."""


def param(
    default: Any,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    choices: tuple[Any, ...] | None = None,
    length: int | None = None,
    context: bool = False,
    may_be_empty: bool = False,
) -> Any:
    """A schema field with its documentation and allowed values.

    Args:
        default: the default value (a list is copied for every instance).
        doc: meaning, with the unit in brackets (``"posture gain [1/s²]"``).
        lo: lowest allowed value (with ``hi``; inclusive unless ``lo_open``).
        hi: highest allowed value (inclusive).
        lo_open: ``lo`` itself is not allowed.
        choices: the allowed values (strings).
        length: a list field's required length.
        context: not a table key: the value comes from elsewhere (e.g. the control period of the
            scenario); :func:`build` refuses it in a table and :func:`schema_rows` leaves it out.
        may_be_empty: a list field may be empty.
    """
    meta = {"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "length": length}
    meta["context"] = context
    meta["may_be_empty"] = may_be_empty
    if isinstance(default, list):
        items = list(default)
        return dataclasses.field(default_factory=lambda: list(items), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def check_value(key: str, value: Any, typ: Any, meta: Mapping[str, Any]) -> Any:
    """Check one value against its field type and metadata; return it normalized (an int to a float).

    Raises:
        ParamsError: the value has the wrong type, is out of range, or not among the choices.
    """
    if dataclasses.is_dataclass(typ):  # a sub-table of its own schema
        if not isinstance(value, Mapping):
            raise ParamsError(f"{key} = {value!r}: expected a table [{key}]")
        return build(typ, value, key + ".")  # type: ignore[arg-type]
    origin = get_origin(typ)
    if origin is list:
        (inner,) = get_args(typ)
        if not isinstance(value, list):
            raise ParamsError(f"{key} = {value!r}: expected a list of {inner.__name__}")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ParamsError(f"{key} = {value!r}: expected exactly {n} values ({meta.get('doc', '')})")
        if not value and not meta.get("may_be_empty"):
            raise ParamsError(f"{key} = {value!r}: expected a non-empty list")
        return [check_value(f"{key}[{i}]", v, inner, meta) for i, v in enumerate(value)]
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamsError(f"{key} = {value!r}: expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise ParamsError(f"{key} = {value!r}: expected a finite number")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamsError(f"{key} = {value!r}: expected an integer")
    elif typ is str:
        if not isinstance(value, str):
            raise ParamsError(f"{key} = {value!r}: expected a string")
    elif typ is bool:
        if not isinstance(value, bool):
            raise ParamsError(f"{key} = {value!r}: expected true or false")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        lo_open = meta.get("lo_open", False)
        if value < lo or value > hi or (lo_open and value == lo):
            br = "(" if lo_open else "["
            raise ParamsError(f"{key} = {value!r} is out of range: allowed {br}{lo}, {hi}] ({meta['doc']})")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ParamsError(f"{key} = {value!r}: allowed values are {', '.join(map(repr, choices))}")
    return value


_BARE_KEY = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")


def toml_key(key: str) -> str:
    """A key as TOML writes it: bare when it can be, else quoted (``classic``, ``"pd_controller:make"``)."""
    if key and set(key) <= _BARE_KEY:
        return key
    return '"' + key.replace("\\", "\\\\").replace('"', '\\"') + '"'


def table_fields(cls: type) -> dict[str, dataclasses.Field[Any]]:
    """The fields of a schema that a table may set (those not marked ``context``), by name."""
    return {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("context")}


def build(cls: type, data: Mapping[str, Any], prefix: str = "", **context: Any) -> Any:
    """Check a table against a schema and return the schema's instance.

    Args:
        cls: the schema (a dataclass whose fields come from :func:`param`).
        data: the table (missing keys take their defaults).
        prefix: the table's key prefix in messages (``"controllers.classic."``).
        **context: values of the ``context`` fields.

    Raises:
        ParamsError: an unknown key (the message lists the allowed ones), a bad type or value.
    """
    if not isinstance(data, Mapping):
        where = prefix[:-1] if prefix else "table"
        raise ParamsError(f"{where} = {data!r}: expected a table")
    hints = get_type_hints(cls)
    fields = table_fields(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"[{prefix[:-1]}]" if prefix else "top level"
        allowed = ", ".join(sorted(fields)) or "none"
        raise ParamsError(f"unknown key '{prefix}{unknown[0]}' ({where}); allowed keys: {allowed}")
    kwargs = {
        name: check_value(prefix + name, val, hints[name], fields[name].metadata)
        for name, val in data.items()
    }
    return cls(**kwargs, **context)


def to_table(obj: Any) -> dict[str, Any]:
    """A schema instance as a plain table: its non-``context`` fields, sub-tables as tables.

    The table is TOML- and JSON-serializable.
    """
    out = {}
    for name in table_fields(type(obj)):
        value = getattr(obj, name)
        out[name] = to_table(value) if dataclasses.is_dataclass(value) else value
    return out


def default_of(f: dataclasses.Field[Any]) -> Any:
    """A field's default value."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def allowed_text(meta: Mapping[str, Any]) -> str:
    """What a field allows, as text (``(0.0, 2.0]``, ``paper, exact``, ``any``)."""
    if meta.get("choices"):
        return ", ".join(map(str, meta["choices"]))
    if meta.get("lo") is not None:
        return f"{'(' if meta.get('lo_open') else '['}{meta['lo']}, {meta['hi']}]"
    return "any"


def schema_rows(cls: type, prefix: str = "") -> list[tuple[str, Any, str, str]]:
    """``(key, default, allowed, meaning)`` of each table field of a schema, in declaration order.

    A sub-table's fields follow its own, with its name as their prefix (``solver.max_iter``).
    """
    hints = get_type_hints(cls)
    rows: list[tuple[str, Any, str, str]] = []
    for f in table_fields(cls).values():
        if dataclasses.is_dataclass(hints[f.name]):
            rows.extend(schema_rows(hints[f.name], f"{prefix}{f.name}."))
        else:
            rows.append(
                (prefix + f.name, default_of(f), allowed_text(f.metadata), str(f.metadata.get("doc", "")))
            )
    return rows
