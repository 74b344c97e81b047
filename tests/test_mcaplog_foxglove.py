"""The Foxglove layout in configs/ is well formed and plots fields that the logs really have."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from asd_mav.mcaplog.reader import load_topics
from asd_mav.testing.synthetic import SyntheticFlight, write_synthetic_session

LAYOUT = Path(__file__).resolve().parents[1] / "configs" / "foxglove_layout.json"
PATH_RE = re.compile(
    r"^(?P<topic>/[A-Za-z0-9_/]+)"
    r'(?:\{(?P<filter>[A-Za-z_]+)=="(?P<value>[a-z_]+)"\})?'
    r"\.(?P<field>[A-Za-z_][A-Za-z0-9_]*)(?:\[(?P<index>\d+)\])?$"
)


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"} and node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return _leaves(node["first"]) + _leaves(node["second"])


@pytest.fixture(scope="module")
def schemas(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """Channel schemas of a companion log and a SITL log written with the declared topics."""
    d = tmp_path_factory.mktemp("fox")
    f = SyntheticFlight(duration_s=0.2)
    out: dict[str, dict[str, Any]] = {}
    for side in ("companion", "sitl"):
        data = load_topics(write_synthetic_session(d / f"{side}.mcap", f, side=side), [])
        out.update({t: dict(c.schema) for t, c in data.channels.items()})
    return out


def test_layout_structure_and_panels() -> None:
    doc = json.loads(LAYOUT.read_text())
    assert set(doc) >= {"configById", "layout", "globalVariables", "playbackConfig"}
    leaves = _leaves(doc["layout"])
    assert sorted(leaves) == sorted(
        doc["configById"]
    )  # every panel placed once, every placed panel configured
    kinds = {p.split("!")[0] for p in leaves}
    assert kinds == {"Plot", "RawMessages"}
    titles = " ".join(c.get("title", "") for c in doc["configById"].values())
    for key in ("Attitude vs reference", "Body rates", "y, d_l, u", "Rotor speeds", "latency"):
        assert key.lower() in titles.lower(), key


def test_every_plot_path_names_a_logged_field(schemas: dict[str, dict[str, Any]]) -> None:
    doc = json.loads(LAYOUT.read_text())
    n = 0
    for pid, cfg in doc["configById"].items():
        if not pid.startswith("Plot!"):
            assert cfg["topicPath"] in schemas
            continue
        for p in cfg["paths"]:
            m = PATH_RE.match(p["value"])
            assert m, p["value"]
            props = schemas[m["topic"]]["properties"]
            prop = props[m["field"]]
            if m["topic"].startswith("/mavlink/in/"):  # received input: plotted only where it was accepted
                assert (m["filter"], m["value"]) == ("_verdict", "accepted"), p["value"]
                assert m["filter"] in props, p["value"]
            if m["index"] is not None:
                assert prop["type"] == "array" and _numeric(prop["items"]), p["value"]
            else:
                assert _numeric(prop), p["value"]
            assert p["timestampMethod"] == "receiveTime" and p["enabled"] is True
            n += 1
    assert n >= 30


def _numeric(prop: dict[str, Any]) -> bool:
    """A number or integer field (nullable numbers are ``["number", "null"]``)."""
    types = prop.get("type")
    return bool({"number", "integer"} & set(types if isinstance(types, list) else [types]))
