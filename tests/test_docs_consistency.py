"""The docs name only what exists: CLI flags, controller kinds, scenarios, subpackage modules.

Modelled on python-control's docstring test: a README that names a flag, a scenario or a module that the code
does not have fails here, so the docs cannot drift from the code unnoticed.
"""

from __future__ import annotations

import argparse
import importlib
import re
from pathlib import Path

import pytest

from asd_mav.cli import COMPANION, SUBCOMMANDS
from asd_mav.control.factory import KINDS
from asd_mav.paths import CONFIG_DIR
from sitl_plant.cli import build_parser as sitl_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PACKAGE_READMES = sorted([*ROOT.glob("asd_mav/*/README.md"), *ROOT.glob("sitl_plant/*/README.md")])
SPAN = re.compile(r"`([^`\n]+)`")
FLAG = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


def _flags(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")}


def _parser_for(module_name: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    importlib.import_module(module_name).add_arguments(p)
    return p


PARSERS: dict[str, set[str]] = {
    "asd-mav": _flags(_parser_for(COMPANION[0])),
    **{f"asd-mav {name}": _flags(_parser_for(mod)) for name, (mod, _) in SUBCOMMANDS.items()},
    "sitl-plant": _flags(sitl_parser()),
}
BENCH_FLAGS: dict[str, set[str]] = {
    f"bench/{p.name}": set(re.findall(r"[\"'](--[a-z][a-z0-9-]*)[\"']", p.read_text(encoding="utf-8")))
    for p in sorted((ROOT / "bench").glob("*.py"))
}
#: flags of other tools the docs quote (pytest, duplicates, MAVProxy, dask worker)
FOREIGN = {
    "--strict-markers", "--change", "--base", "--master", "--console", "--out", "--nthreads", "--nworkers"
}
ALL_FLAGS = set().union(*PARSERS.values(), *BENCH_FLAGS.values()) | {"--help", "--version"}


def _command_of(span: str) -> str | None:
    """The command a code span runs (``asd-mav sim``, ``sitl-plant``, ``bench/X.py``...), or None."""
    words = span.replace(".venv/bin/", "").split()
    for i, w in enumerate(words):
        if w in BENCH_FLAGS:
            return w
        if w == "sitl-plant":
            return "sitl-plant"
        if w == "asd-mav":
            nxt = words[i + 1] if i + 1 < len(words) else ""
            return f"asd-mav {nxt}" if f"asd-mav {nxt}" in PARSERS else "asd-mav"
    return None


def _spans(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    blocks = re.findall(r"```(?:bash|sh|text)?\n(.*?)```", text, flags=re.S)
    lines = [ln for b in blocks for ln in b.splitlines() if "asd-mav" in ln or "sitl-plant" in ln]
    return SPAN.findall(re.sub(r"```.*?```", "", text, flags=re.S)) + lines


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_flag_a_command_line_names_exists_on_that_command(doc: Path) -> None:
    wrong = []
    for span in _spans(doc):
        cmd = _command_of(span)
        if cmd is None:
            continue
        for flag in FLAG.findall(span):
            known = BENCH_FLAGS[cmd] if cmd in BENCH_FLAGS else PARSERS[cmd]
            if flag not in known and flag not in ("--help", "--version"):
                wrong.append(f"{cmd}: {flag} (in `{span.strip()}`)")
    assert not wrong, f"{doc.name} names flags the command does not have: {wrong}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_flag_named_anywhere_exists_on_some_command(doc: Path) -> None:
    text = doc.read_text(encoding="utf-8")
    missing = sorted(set(FLAG.findall(text)) - ALL_FLAGS - FOREIGN)
    assert not missing, f"{doc.name} names flags no command has: {missing}"


def test_controller_kinds_and_scenarios_named_in_the_docs_exist() -> None:
    scenarios = {p.stem for p in (CONFIG_DIR / "scenarios").glob("*.toml")}
    assert {"hover", "roll_step", "vib_w500"} <= scenarios
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for m in re.finditer(r"--controller ([a-z0-9_|\\]+)", text):
        named = {k for k in re.split(r"\\?\|", m.group(1)) if k}
        assert named <= set(KINDS), f"README names controller kinds {named - set(KINDS)} that do not exist"
    for m in re.finditer(r"--scenario ([a-z0-9_|\\.]+)", text):
        named = {k for k in re.split(r"\\?\|", m.group(1)) if k and k != "..." and k != "NAME"}
        assert named <= scenarios, f"README names scenarios {named - scenarios} that do not exist"


@pytest.mark.parametrize("readme", PACKAGE_READMES, ids=lambda p: f"{p.parent.parent.name}/{p.parent.name}")
def test_each_subpackage_readme_names_modules_that_exist(readme: Path) -> None:
    here = readme.parent
    named = set(re.findall(r"`([a-z_][a-z0-9_]*\.py)`", readme.read_text(encoding="utf-8")))
    present = {p.name for p in here.glob("*.py")}
    elsewhere = {p.name for p in ROOT.glob("*/*/*.py")} | {p.name for p in ROOT.glob("*/*.py")}
    missing = sorted(n for n in named if n not in present and n not in elsewhere)
    assert not missing, f"{readme.relative_to(ROOT)} names modules that do not exist: {missing}"
    assert named & present or not named, f"{readme.relative_to(ROOT)} names none of its own modules"
