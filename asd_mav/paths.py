"""Where the bundled configuration lives: ``configs/`` at the top of the source tree (editable install), or
``asd_mav/configs`` inside an installed wheel (``pyproject.toml`` maps the one onto the other)."""

from pathlib import Path

_INSTALLED = Path(__file__).resolve().parent / "configs"
CONFIG_DIR = _INSTALLED if _INSTALLED.is_dir() else Path(__file__).resolve().parents[1] / "configs"
