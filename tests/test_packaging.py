"""The wheel carries every package and the bundled configs, and an installed copy finds them (not only the
editable install the README uses)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _listed() -> list[str]:
    return list(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])


def test_every_source_package_is_listed_and_importable() -> None:
    found = sorted(
        ".".join(d.relative_to(ROOT).parts)
        for top in ("asd_mav", "sitl_plant")
        for d in [ROOT / top, *(ROOT / top).rglob("*")]
        if d.is_dir() and "__pycache__" not in d.parts and any(d.glob("*.py"))
    )
    for name in found:
        assert (ROOT / name.replace(".", "/") / "__init__.py").is_file(), name
    configs = sorted(
        "asd_mav.configs" + "".join(f".{p}" for p in d.relative_to(ROOT / "configs").parts)
        for d in [ROOT / "configs", *(ROOT / "configs").rglob("*")]
        if d.is_dir()
    )
    assert sorted(_listed()) == sorted(found + configs)


@pytest.mark.slow
def test_installed_wheel_finds_its_configs(tmp_path: Path) -> None:
    src = tmp_path / "src"  # a copy: building in place would leave build/ and *.egg-info in the tree
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".*", "logs", "build", "*.egg-info", "__pycache__", "out", "*.mcap"))  # fmt: skip
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels),
         str(src)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    (wheel,) = wheels.glob("asd_mav-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    cfg_dir = ROOT / "configs"
    shipped = {p.relative_to(cfg_dir).as_posix() for p in cfg_dir.rglob("*") if p.is_file()}
    assert shipped and {f"asd_mav/configs/{n}" for n in shipped} <= names
    assert "asd_mav/companion/app.py" in names and "sitl_plant/autopilot/autopilot.py" in names
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q", "--target", str(target),
         str(wheel)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    probe = (
        "import asd_mav, sitl_plant.config as sc\n"
        "from asd_mav.paths import CONFIG_DIR\n"
        "from asd_mav.companion.setup import make_plan\n"
        "from asd_mav.control import load_controller_config\n"
        "plan = make_plan(controller='tracked')\n"
        "cfg = load_controller_config(CONFIG_DIR / 'vibration.toml')\n"
        "air = sc.load_sitl_config(CONFIG_DIR / 'airframes' / 'vibration_paper_w500.toml')\n"
        "from asd_mav.evaluate.grid import VIBRATION_CONFIG\n"
        "print(asd_mav.__file__, CONFIG_DIR, plan.controller_path, cfg.tracked.spread_rad_s,"
        " VIBRATION_CONFIG, sep='\\n')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path, env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        check=True, capture_output=True, text=True, timeout=120,
    ).stdout.split("\n")  # fmt: skip
    module, config_dir, controller_path, spread, evaluate_config = out[:5]
    assert module.startswith(str(target))
    assert config_dir == str(target / "asd_mav" / "configs")
    assert controller_path.startswith(config_dir)
    assert evaluate_config.startswith(config_dir)  # every module finds the configs through asd_mav.paths
    assert float(spread) == 0.75
