"""A TOML writer for the subset the bench writes (tomllib reads only; no writer is installed).

Supports str, bool, int, float, lists of those, nested tables and arrays of tables; enough to
round-trip the shipped configs after the bench changed a few keys (tested with tomllib).
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping


def _scalar(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{where}: TOML has no {v!r} literal the configs accept")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_scalar(x, where) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_scalar(x, where)}" for k, x in v.items()) + " }"
    raise ValueError(f"{where}: cannot write {type(v).__name__} to TOML")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _body(doc: Mapping[str, Any], path: str, lines: list[str]) -> None:
    subs = []
    for k, v in doc.items():
        if isinstance(v, Mapping) or _is_table_array(v):
            subs.append((k, v))
        else:
            lines.append(f"{_key(k)} = {_scalar(v, path + k)}")
    for k, v in subs:
        name = f"{path}{_key(k)}"
        if isinstance(v, Mapping):
            lines.append(f"\n[{name}]")
            _body(v, name + ".", lines)
        else:
            for item in v:
                lines.append(f"\n[[{name}]]")
                _body(item, name + ".", lines)


def dumps(doc: Mapping[str, Any]) -> str:
    lines: list[str] = []
    _body(doc, "", lines)
    return "\n".join(lines).lstrip("\n") + "\n"
