"""Topic names are spelled in one place: ``asd_mav/mcaplog/topics.py``. Any other string constant in the
product, the SITL, the benchmarks or the examples that names a log topic is a second definition (read with
``ast``; docstrings, which show usage, do not count)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from asd_mav.mcaplog import topics as T

REPO = Path(__file__).resolve().parents[1]
HOME = REPO / "asd_mav" / "mcaplog" / "topics.py"
TOPIC = re.compile(r"^/(controller|events|outcome|timesync|sitl/\w+|mavlink/(in|out)/\w*)$|^/mavlink/$")


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            ids.add(id(node.value))
    return ids


def _topic_literals(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    docs = _docstrings(tree)
    strings = [n for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    return [(n.lineno, n.value) for n in strings if id(n) not in docs and TOPIC.match(n.value)]


def test_every_topic_name_is_defined_only_in_topics_py() -> None:
    found = []
    for sub in ("asd_mav", "sitl_plant", "bench", "examples"):
        for path in sorted((REPO / sub).rglob("*.py")):
            if path == HOME:
                continue
            found += [f"{path.relative_to(REPO)}:{line}: {text!r}" for line, text in _topic_literals(path)]
    assert not found, "\n".join(found)


def test_the_pattern_finds_what_topics_py_defines() -> None:
    """The check is not vacuous: every topic topics.py defines matches the pattern, and topics.py is read."""
    names = [T.EVENTS, T.CONTROLLER, T.OUTCOME, T.SITL_TRUTH, T.SITL_STATS, T.SITL_APPLIED, T.IN_HIGHRES_IMU]
    assert all(TOPIC.match(n) for n in names)
    assert {v for _, v in _topic_literals(HOME)} >= {T.EVENTS, T.CONTROLLER, T.SITL_TRUTH}
