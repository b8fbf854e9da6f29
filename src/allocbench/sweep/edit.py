"""Editing a scenario's TOML dict: a small TOML writer (the cells are scenario dicts edited and
written back) and dotted key paths (`current.speed`, `thrusters.unit[2].max_thrust`)."""

from __future__ import annotations

import copy
import datetime as _dt
import json
import math
import re
from typing import Any, TypeGuard

_TOML_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _TOML_BARE.fullmatch(key) else _toml_string(key)


def _toml_string(s: str) -> str:
    return json.dumps(s).replace("\x7f", "\\u007f")  # JSON escapes are TOML basic-string escapes


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest exact round trip
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (_dt.datetime, _dt.date, _dt.time)):
        return v.isoformat()
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> TypeGuard[list[dict]]:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump_toml(data: dict) -> str:
    """TOML text of a dict as tomllib returns it: tomllib.loads(dump_toml(d)) == d."""
    lines: list[str] = []

    def table(d: dict, path: list[str]) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{_toml_key(str(k))} = {_toml_value(v)}")
        for k, v in d.items():
            sub = path + [_toml_key(str(k))]
            if isinstance(v, dict):
                lines.append(f"\n[{'.'.join(sub)}]")
                table(v, sub)
            elif _is_table_array(v):
                for item in v:
                    lines.append(f"\n[[{'.'.join(sub)}]]")
                    table(item, sub)

    table(data, [])
    return "\n".join(lines).lstrip("\n") + "\n"


# --------------------------------------------------------------------------------------------
# Dotted scenario keys: "current.speed", "allocation.options.admm.max_iterations",
# "thrusters.unit[2].max_thrust"

_SEGMENT = re.compile(r"(?P<name>[A-Za-z0-9_:+-]+)(?:\[(?P<index>\d+)\])?")


def parse_key(path: str) -> list[tuple[str, int | None]] | None:
    """[(name, index or None), ...] of a dotted key, or None when it is not one."""
    parts = []
    for seg in path.split("."):
        m = _SEGMENT.fullmatch(seg)
        if not m:
            return None
        parts.append((m["name"], None if m["index"] is None else int(m["index"])))
    return parts


def set_key(data: dict, path: str, value: Any) -> None:
    """Set a dotted key in a scenario dict (in place), creating missing tables."""
    parts = parse_key(path)
    if parts is None:
        raise KeyError(path)
    node = data
    for i, (name, index) in enumerate(parts):
        last = i == len(parts) - 1
        if index is not None:
            node = node[name][index]
            if last:
                raise KeyError(f"{path}: cannot replace a whole table")
        elif last:
            node[name] = copy.deepcopy(value)
        else:
            node = node.setdefault(name, {})


def _show(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return value
    return json.dumps(value)
