"""A general design config: any controllable (A0, B) through the PI paper's procedure (``asd-mav design``).

Layout (``configs/designs/*.toml``; matrices are arrays of rows)::

    name = "F-16 lateral/directional model (PI paper, eq. (30))"
    A0 = [[...], ...]                  # n×n
    B = [[...], ...]                   # n×m (a single input is a column: [[0.0], [0.0], [1.0]])
    K = [[...], ...]                   # Step 1 by gains, n×m, A = A0 + B Kᵀ (gain_convention = "plus") or
                                       # A = A0 − B Kᵀ ("minus", the vibration paper's k)
    # eigenvalues = [-1.0, ...]        # ... or by poles: n real negative values (one of K, eigenvalues)
    output_eigenvalues = [-1.0, -2.0]  # optional: the m eigenvalues whose left eigenvectors make C
    epsilon_s = 0.2                    # Step 4: the low-pass Q = 1/(εs + 1), s; gives the PI gains (eq. (31))
    C = [[...], ...]                   # optional: an expected C (e.g. the paper's; columns up to scale and
                                       # sign): the report gives the largest difference after normalising

Shape, sign and controllability errors name the field (:class:`asd_mav.errors.ConfigError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asd_mav.configio import load_dataclass, read_toml
from asd_mav.design.config import GainConvention
from asd_mav.design.procedure import AsdDesign, FloatArray, check_pair, design
from asd_mav.errors import ConfigError
from asd_mav.paths import CONFIG_DIR

#: the bundled designs: the PI paper's scalar, SISO and F-16 examples
DESIGNS_DIR = CONFIG_DIR / "designs"

Matrix = tuple[tuple[float, ...], ...]


def _matrix(name: str, rows: Matrix, shape: tuple[int | None, int | None]) -> FloatArray:
    """``rows`` as an array of ``shape`` (None: any); a ragged or mis-shaped matrix names the field."""
    if not rows or not rows[0]:
        raise ConfigError(name, "must be a non-empty matrix (an array of rows)")
    width = len(rows[0])
    for i, r in enumerate(rows):
        if len(r) != width:
            raise ConfigError(f"{name}[{i}]", f"has {len(r)} elements, row 0 has {width}")
    want = (len(rows) if shape[0] is None else shape[0], width if shape[1] is None else shape[1])
    if (len(rows), width) != want:
        raise ConfigError(name, f"must be {want[0]}×{want[1]}, got {len(rows)}×{width}")
    return np.array(rows, dtype=float)


@dataclass(frozen=True, slots=True)
class DesignConfig:
    """One (A0, B) design (see the module docstring); validated on construction, controllability included."""

    A0: Matrix
    B: Matrix
    epsilon_s: float
    K: Matrix | None = None
    eigenvalues: tuple[float, ...] | None = None
    gain_convention: GainConvention = GainConvention.PLUS
    output_eigenvalues: tuple[float, ...] | None = None
    C: Matrix | None = None
    name: str = ""

    def __post_init__(self) -> None:
        a0 = _matrix("A0", self.A0, (None, len(self.A0)))
        n = a0.shape[0]
        b = _matrix("B", self.B, (n, None))
        m = b.shape[1]
        try:
            check_pair(a0, b)
        except ValueError as exc:
            head, _, rest = str(exc).partition(": ")
            if head == "(A0, B)":
                raise ConfigError("B", f"(A0, B) is {rest}") from None
            raise ConfigError(head if head in ("A0", "B") else "B", rest or str(exc)) from None
        if not (math.isfinite(self.epsilon_s) and self.epsilon_s > 0):
            raise ConfigError("epsilon_s", f"must be > 0, got {self.epsilon_s}")
        if (self.K is None) == (self.eigenvalues is None):
            raise ConfigError("K", "give exactly one of K or eigenvalues")
        if self.K is not None:
            _matrix("K", self.K, (n, m))
        if self.eigenvalues is not None:
            _negative("eigenvalues", self.eigenvalues, n)
        if self.output_eigenvalues is not None:
            _negative("output_eigenvalues", self.output_eigenvalues, m)
        if self.C is not None:
            c = _matrix("C", self.C, (n, m))
            if np.any(np.linalg.norm(c, axis=0) == 0):
                raise ConfigError("C", "has a zero column")

    @property
    def n(self) -> int:
        return len(self.A0)

    @property
    def m(self) -> int:
        return len(self.B[0])


def _negative(name: str, values: tuple[float, ...], count: int) -> None:
    if len(values) != count:
        raise ConfigError(name, f"must have {count} elements, got {len(values)}")
    if any(v >= 0 for v in values):
        raise ConfigError(name, f"must all be negative, got {list(values)}")


def run_design(cfg: DesignConfig) -> AsdDesign:
    """Steps 1–3 for ``cfg``; a procedure failure (placement, eigenspace) names the field it came from."""
    a0, b = np.array(cfg.A0, dtype=float), np.array(cfg.B, dtype=float)
    step1 = "K" if cfg.K is not None else "eigenvalues"
    try:
        if cfg.K is not None:
            k = np.array(cfg.K, dtype=float)
            if cfg.gain_convention is GainConvention.MINUS:
                k = -k
            return design(a0, b, K=k, output_eigenvalues=cfg.output_eigenvalues)
        return design(a0, b, eigenvalues=cfg.eigenvalues, output_eigenvalues=cfg.output_eigenvalues)
    except ValueError as exc:
        head, _, rest = str(exc).partition(": ")
        if head in ("K", "eigenvalues", "output_eigenvalues"):
            raise ConfigError(head, rest) from None
        raise ConfigError(step1, str(exc)) from None


def c_difference(d: AsdDesign, expected: Matrix) -> float:
    """Largest |C − C_expected| element after scaling each expected column to unit norm and to the computed
    column's sign (a left eigenvector is defined up to scale)."""
    e = np.array(expected, dtype=float)
    e = e / np.linalg.norm(e, axis=0)
    sign = np.sign(np.sum(e * d.C, axis=0))
    sign[sign == 0] = 1.0
    return float(np.max(np.abs(d.C - e * sign)))


def is_design_config(data: dict[str, object]) -> bool:
    """Whether a TOML table is a general (A0, B) design config rather than a controller config."""
    return "A0" in data


def load_design_config(path: str | Path) -> DesignConfig:
    """Load and validate a design TOML file; the design must succeed too (errors name the file and field)."""
    cfg = load_dataclass(DesignConfig, read_toml(path), str(path))
    try:
        run_design(cfg)
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.problem, str(path)) from None
    return cfg


def bundled_design(name: str) -> DesignConfig:
    """``configs/designs/<name>.toml`` (``scalar``, ``siso``, ``f16``)."""
    return load_design_config(DESIGNS_DIR / f"{name}.toml")
