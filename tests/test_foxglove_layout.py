"""The shipped Foxglove layout is the generated one, and every path in it resolves.

A path resolves when its topic is one the bridge publishes and its field (and index) exists in
the JSON schema the bridge advertises for that topic, so Foxglove's panels will not come up empty.
"""

from __future__ import annotations

import json
import re
from typing import Any, Iterator

from dashboards.foxglove_bridge import topic_for
from dashboards.foxglove_layout import SHIPPED, layout_json
from exo_rt.telemetry.recorder import json_schema
from exo_rt.telemetry.schema import BINARY_KEYS
from exo_rt.telemetry.testing import exo7_layout

PATH = re.compile(r"^(?P<topic>/exo/[^/]+/[a-z]+)(?:\.(?P<field>[a-z_]+)(?:\[(?P<i>\d+)\])?)?$")


def paths(node: Any) -> Iterator[str]:
    if isinstance(node, dict):
        for k, v in node.items():
            if k in ("value", "topicPath") and isinstance(v, str):
                yield v
            else:
                yield from paths(v)
    elif isinstance(node, list):
        for v in node:
            yield from paths(v)


def test_shipped_layout_is_generated() -> None:
    assert SHIPPED.read_text(encoding="utf-8") == layout_json("exo7"), \
        "dashboards/layouts/exo7.json is stale: run python -m dashboards.foxglove_layout"


def test_every_layout_path_resolves_against_the_bridge_schemas() -> None:
    doc = json.loads(SHIPPED.read_text(encoding="utf-8"))
    assert doc["version"] == 1
    topics = {topic_for("exo7", k): k for k in BINARY_KEYS}
    found = list(paths(doc))
    assert len(found) >= 20
    for p in found:
        m = PATH.match(p)
        assert m, f"{p!r} is not /exo/<device>/<key>[.field[index]]"
        key = topics.get(m["topic"])
        assert key is not None, f"{p!r}: the bridge publishes no such topic"
        if m["field"] is None:
            continue
        prop = json_schema(key, exo7_layout())["properties"].get(m["field"])
        assert prop is not None, f"{p!r}: {key} has no field {m['field']!r}"
        if m["i"] is not None:
            assert prop["type"] == "array" and int(m["i"]) < prop["maxItems"], p
        else:
            assert prop.get("type") != "array", f"{p!r}: an array plotted without an index"


def test_layout_for_another_device_names_its_topics() -> None:
    text = layout_json("exo7-virtual")
    assert "/exo/exo7-virtual/state.q[1]" in text and "/exo/exo7/" not in text
