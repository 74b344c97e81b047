"""The package import graph has no cycle: between the subpackages of asd_mav, and between its modules.

Every import counts, also those inside functions (a lazy import defers a cycle, it does not remove it). The
graph is read with ``ast`` from the source, so the test needs nothing imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "asd_mav"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in ROOT.rglob("*.py")}


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    """The asd_mav modules ``path`` imports (``from pkg import mod`` resolves to ``pkg.mod`` when it is a
    module)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "asd_mav")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "asd_mav":
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in known else mod)
    out.discard(name)
    return {m for m in out if m in known}


def _graph(level: int | None) -> dict[str, set[str]]:
    """Module graph (``level=None``) or the graph of ``asd_mav.X`` subpackages (``level=2``), self-loops
    removed. The package root and its top-level modules stay their own nodes."""
    mods = _modules()
    known = set(mods)
    g: dict[str, set[str]] = {}
    for name, path in mods.items():
        src = name if level is None else ".".join(name.split(".")[:level])
        found = _imports(path, name, known)
        targets = {t if level is None else ".".join(t.split(".")[:level]) for t in found}
        g.setdefault(src, set()).update(t for t in targets if t != src)
    return g


def _cycle(g: dict[str, set[str]]) -> list[str]:
    """One cycle of ``g`` as a path (first node repeated at the end), or [] (iterative DFS)."""
    colour: dict[str, int] = {}
    for start in sorted(g):
        if colour.get(start):
            continue
        stack: list[tuple[str, list[str]]] = [(start, sorted(g.get(start, ())))]
        path = [start]
        colour[start] = 1
        while stack:
            node, todo = stack[-1]
            if not todo:
                colour[node] = 2
                stack.pop()
                path.pop()
                continue
            nxt = todo.pop()
            if colour.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if not colour.get(nxt):
                colour[nxt] = 1
                path.append(nxt)
                stack.append((nxt, sorted(g.get(nxt, ()))))
    return []


def test_cycle_finder_finds_a_planted_cycle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_sees_real_imports() -> None:
    g = _graph(2)
    assert "asd_mav.design" in g["asd_mav.control"]  # the controllers are built from designs
    assert "asd_mav.evaluate" in g["asd_mav.reproduce"]  # the SITL reproductions fly the evaluation


def test_no_cycle_between_subpackages() -> None:
    cycle = _cycle(_graph(2))
    assert not cycle, "subpackage import cycle: " + " → ".join(cycle)


#: module pairs that import each other today, lazily: the MCAP reader and its parallel reader (the workers
#: reuse the record parser, the reader hands big files to the workers)
KNOWN_MUTUAL: frozenset[tuple[str, str]] = frozenset({("asd_mav.mcaplog.parallel", "asd_mav.mcaplog.reader")})


def test_no_cycle_between_modules() -> None:
    g = _graph(None)
    for a, b in KNOWN_MUTUAL:
        assert b in g[a] and a in g[b], f"{a} and {b} no longer import each other (update KNOWN_MUTUAL)"
        g[a].discard(b)
    cycle = _cycle(g)
    assert not cycle, "module import cycle: " + " → ".join(cycle)


#: the README's layers, top first: a package imports only from its own layer or those above it
LAYERS: tuple[tuple[str, ...], ...] = (
    ("asd_mav", "errors", "paths", "timebase", "mav", "configio", "signing"),
    ("mcaplog",),
    ("design",),
    ("control",),
    ("link",),
    ("companion",),
    ("analysis",),
    ("testing",),
    ("evaluate", "reproduce", "sweep"),
    ("cli", "commands"),
)


def test_each_layer_imports_only_those_above_it() -> None:
    def pkg(n: str) -> str:
        return "asd_mav" if n == "asd_mav" else f"asd_mav.{n}"

    rank = {pkg(n): i for i, names in enumerate(LAYERS) for n in names}
    g = _graph(2)
    assert set(g) == set(rank), set(g) ^ set(rank)  # every package has a layer
    wrong = [(a, b) for a, deps in g.items() for b in deps if rank[b] > rank[a]]
    assert not wrong, wrong
