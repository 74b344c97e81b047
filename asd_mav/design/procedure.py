"""The PI paper's ASD design procedure for a controllable pair (A0, B) (pure math, no I/O).

Convention (PI paper): ``A = A0 + B Kᵀ`` with ``K`` of shape n×m. The vibration paper writes
``A = A0 − b kᵀ``; pass ``K = −k`` (see :func:`gains_from_minus_convention`).

Step 1: pole placement for chosen real eigenvalues (or a given ``K``).
Step 2: ``C = [c_1 … c_m]`` of unit left eigenvectors of ``A`` (eigenvectors of ``Aᵀ``) for the first m
output eigenvalues, so that ``Cᵀ A = −Λ Cᵀ``. If ``det(Cᵀ B) = 0`` the paper goes back to Step 1 with a
repeated eigenvalue α; Theorem 1's proof only needs the *output* eigenvalues to equal α (with m independent
left eigenvectors), so the fallback places α with multiplicity m (feasible for ``place_poles`` because
m = rank B) and keeps the other chosen eigenvalues. All n equal to α is not diagonalisable for n > m.
Step 3: ``Λ = diag(λ_1 … λ_m)`` and ``G(s) = (sI + Λ)^-1 Cᵀ B``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.signal

FloatArray = npt.NDArray[np.float64]

#: relative tolerance for rank, eigenvalue and singularity decisions
_RTOL = 1e-9


@dataclass(frozen=True, slots=True)
class AsdDesign:
    """Result of the design procedure (arrays are read-only).

    K: n×m feedback gain (``A = A0 + B Kᵀ``); A: n×n closed-loop matrix; C: n×m output matrix of unit left
    eigenvectors; Lambda: m×m diagonal (positive λ_i, output eigenvalues −λ_i); CtB: m×m ``Cᵀ B``;
    eigenvalues: the n closed-loop eigenvalues (real, rad/s), output ones first; fallback_used: True when
    Step 2 had to fall back to a repeated output eigenvalue.
    """

    A0: FloatArray
    B: FloatArray
    K: FloatArray
    A: FloatArray
    C: FloatArray
    Lambda: FloatArray
    CtB: FloatArray
    eigenvalues: FloatArray
    fallback_used: bool = False

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        return int(self.B.shape[1])

    @property
    def lambdas(self) -> tuple[float, ...]:
        """The m positive λ_i (diagonal of Λ), 1/s."""
        return tuple(float(v) for v in np.diag(self.Lambda))

    def G(self, s: complex) -> npt.NDArray[np.complex128]:
        """``G(s) = (sI + Λ)^-1 Cᵀ B`` evaluated at one complex frequency s."""
        m = self.m
        return np.asarray(np.linalg.solve(s * np.eye(m) + self.Lambda, self.CtB.astype(complex)))

    def y(self, x: npt.ArrayLike) -> FloatArray:
        """The virtual output ``y = Cᵀ x``."""
        return np.asarray(self.C.T @ np.asarray(x, dtype=float))


def _as_matrix(value: npt.ArrayLike, name: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a numeric matrix") from None
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"{name}: must be a non-empty 2-D matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values")
    return arr


def controllability_rank(A0: FloatArray, B: FloatArray) -> int:
    """Numerical rank of ``[B, A0 B, …, A0^(n-1) B]`` (scaled, SVD-based)."""
    n = A0.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A0 @ blocks[-1])
    ctrb = np.hstack(blocks)
    # scale each column so that large powers of A0 do not dominate the rank decision
    norms = np.linalg.norm(ctrb, axis=0)
    norms[norms == 0.0] = 1.0
    sv = np.linalg.svd(ctrb / norms, compute_uv=False)
    return int(np.sum(sv > sv[0] * 1e-10)) if sv[0] > 0 else 0


def check_pair(A0: npt.ArrayLike, B: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Validate shapes, finiteness and controllability of (A0, B); return them as float arrays."""
    a0 = _as_matrix(A0, "A0")
    b = _as_matrix(B, "B")
    n = a0.shape[0]
    if a0.shape != (n, n):
        raise ValueError(f"A0: must be square, got shape {a0.shape}")
    if b.shape[0] != n:
        raise ValueError(f"B: must have {n} rows (as A0), got shape {b.shape}")
    m = b.shape[1]
    if m > n:
        raise ValueError(f"B: more inputs ({m}) than states ({n})")
    if np.linalg.matrix_rank(b) < m:
        raise ValueError("B: columns are linearly dependent (rank(B) < m)")
    r = controllability_rank(a0, b)
    if r < n:
        raise ValueError(f"(A0, B): not controllable (controllability matrix rank {r} < n = {n})")
    return a0, b


def gains_from_minus_convention(k: npt.ArrayLike) -> FloatArray:
    """Convert the vibration paper's gain k (``A = A0 − b kᵀ``) to the PI paper's K (``A = A0 + B Kᵀ``)."""
    return -_as_matrix(k, "k")


def place(A0: FloatArray, B: FloatArray, eigenvalues: npt.ArrayLike) -> FloatArray:
    """Step 1: K (n×m) such that ``A0 + B Kᵀ`` has the given real negative eigenvalues.

    m = 1 uses Ackermann's formula (any multiplicity); m > 1 uses scipy's ``place_poles`` (YT), which needs
    every multiplicity ≤ rank(B) = m.
    """
    n, m = B.shape
    eig = _check_eigenvalues(eigenvalues, n, "eigenvalues")
    values, counts = np.unique(np.round(eig, 12), return_counts=True)
    if m == 1 and np.any(counts > 1):
        # Ackermann: k_row = e_nᵀ ctrb^-1 φ(A0), A0 − b k_row has char. poly φ; K = −k_rowᵀ
        ctrb = np.hstack([np.linalg.matrix_power(A0, i) @ B for i in range(n)])
        coeffs = np.poly(eig)
        phi = np.zeros_like(A0)
        for c in coeffs:
            phi = phi @ A0 + c * np.eye(n)
        e_n = np.zeros((1, n))
        e_n[0, -1] = 1.0
        k_row = e_n @ np.linalg.solve(ctrb, phi)
        K = -k_row.T
    else:
        if np.any(counts > m):
            bad = float(values[np.argmax(counts)])
            raise ValueError(
                f"eigenvalues: {bad} repeated {int(counts.max())} times; with m = {m} inputs a real "
                f"eigenvalue may be repeated at most {m} times"
            )
        try:
            with warnings.catch_warnings():
                # YT's "convergence was not reached" is about the robustness optimisation, not the placement
                warnings.filterwarnings("ignore", message="Convergence was not reached", category=UserWarning)
                res = scipy.signal.place_poles(A0, B, eig, method="YT", maxiter=100)
        except ValueError as exc:
            raise ValueError(f"eigenvalues: pole placement failed ({exc})") from None
        K = -np.asarray(res.gain_matrix, dtype=float).T
    # computed eigenvalues of a placed A are only as accurate as their conditioning allows (closely spaced
    # single-input poles are sensitive); C and Λ are then taken from the actual A (see design())
    got = np.sort(np.linalg.eigvals(A0 + B @ K.T).real)
    if not np.allclose(got, np.sort(eig), rtol=0, atol=1e-3 * max(1.0, float(np.max(np.abs(eig))))):
        raise ValueError(f"eigenvalues: pole placement inaccurate (wanted {np.sort(eig)}, got {got})")
    return np.asarray(K, dtype=float)


def _check_eigenvalues(eigenvalues: npt.ArrayLike, count: int, name: str) -> FloatArray:
    arr = np.asarray(eigenvalues)
    if np.iscomplexobj(arr) and np.any(np.asarray(arr).imag != 0):
        raise ValueError(f"{name}: must be real (the procedure needs real eigenvalues), got {arr}")
    try:
        eig = np.asarray(arr.real if np.iscomplexobj(arr) else arr, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be real numbers") from None
    if eig.size != count:
        raise ValueError(f"{name}: need {count} values, got {eig.size}")
    if not np.all(np.isfinite(eig)):
        raise ValueError(f"{name}: contains non-finite values")
    if np.any(eig >= 0):
        raise ValueError(f"{name}: must all be negative, got {eig.tolist()}")
    return eig


def left_eigenvectors(A: FloatArray, eig_values: FloatArray) -> FloatArray:
    """Unit left eigenvectors of A (columns) for the listed eigenvalues (repeats take a basis of the space).

    A value that appears r times needs an r-dimensional left eigenspace; otherwise ValueError.
    Signs: each column is oriented so that its largest-magnitude component is positive.
    """
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    cols: list[FloatArray] = []
    done: set[float] = set()
    for lam in eig_values:
        key = float(lam)
        if key in done:
            continue
        done.add(key)
        r = int(np.sum(eig_values == lam))
        _, sv, vh = np.linalg.svd(A.T - lam * np.eye(n))
        small = sv[-r:]
        if np.any(small > 1e-6 * scale):
            raise ValueError(
                f"eigenvalue {lam}: A has no {r}-dimensional left eigenspace for it "
                f"(smallest singular values of Aᵀ − λI: {sv[-r:].tolist()})"
            )
        for v in vh[-r:]:
            v = v / np.linalg.norm(v)
            if v[np.argmax(np.abs(v))] < 0:
                v = -v
            cols.append(v)
    return np.column_stack(cols)


def design(
    A0: npt.ArrayLike,
    B: npt.ArrayLike,
    *,
    eigenvalues: npt.ArrayLike | None = None,
    K: npt.ArrayLike | None = None,
    output_eigenvalues: npt.ArrayLike | None = None,
) -> AsdDesign:
    """Run Steps 1-3 of the procedure.

    Give exactly one of ``eigenvalues`` (n real negative values; the first m become the output
    eigenvalues) or ``K`` (n×m, ``A = A0 + B Kᵀ``; the output eigenvalues default to the m slowest).
    ``output_eigenvalues`` overrides which m closed-loop eigenvalues define C. If ``det(CᵀB) = 0`` the
    procedure falls back (``fallback_used``): α = the first output eigenvalue, repeated m times on the
    outputs, the other eigenvalues kept, and K re-placed (a given K is then replaced).
    """
    a0, b = check_pair(A0, B)
    n, m = b.shape
    if (eigenvalues is None) == (K is None):
        raise ValueError("design: give exactly one of eigenvalues or K")
    fallback = False
    if K is not None:
        k = _as_matrix(K, "K")
        if k.shape != (n, m):
            raise ValueError(f"K: must have shape ({n}, {m}), got {k.shape}")
        A = a0 + b @ k.T
        raw = np.linalg.eigvals(A)
        if np.any(np.abs(raw.imag) > 1e-9 * max(1.0, float(np.max(np.abs(raw))))):
            raise ValueError(f"K: closed-loop eigenvalues are not all real: {np.round(raw, 6).tolist()}")
        eig_all = np.sort(raw.real)[::-1]  # slowest first
        if np.any(eig_all >= 0):
            raise ValueError(f"K: closed loop A0 + B Kᵀ is not stable, eigenvalues {eig_all.tolist()}")
        eig_all = _snap(eig_all)
        out = eig_all[:m] if output_eigenvalues is None else _match(eig_all, output_eigenvalues, m)
    else:
        assert eigenvalues is not None
        eig_all = _check_eigenvalues(eigenvalues, n, "eigenvalues")
        k = place(a0, b, eig_all)
        A = a0 + b @ k.T
        out = eig_all[:m] if output_eigenvalues is None else _match(eig_all, output_eigenvalues, m)
        eig_all, out = _actual(A, eig_all, out)
    C = left_eigenvectors(A, out)
    CtB = C.T @ b
    if _singular(CtB, C, b):
        # the paper: "if det(CᵀB) = 0, go to Step 1 and choose −λ_i = α" (a given K is replaced too)
        alpha = float(out[0])
        rest = [float(v) for v in eig_all]
        for v in out:
            rest.pop(int(np.argmin(np.abs(np.array(rest) - v))))
        rest = [v if abs(v - alpha) > 1e-6 * abs(alpha) else v * 1.5 for v in rest]
        eig_all = np.array([alpha] * m + rest)
        k = place(a0, b, eig_all)
        A = a0 + b @ k.T
        out = eig_all[:m]
        eig_all, out = _actual(A, eig_all, out)
        C = left_eigenvectors(A, out)
        CtB = C.T @ b
        fallback = True
        if _singular(CtB, C, b):  # cannot happen by Theorem 1 for a controllable pair
            raise ValueError("design: det(Cᵀ B) = 0 even with a repeated output eigenvalue")
    others = [float(v) for v in eig_all]
    for v in out:
        idx = int(np.argmin(np.abs(np.array(others) - v)))
        others.pop(idx)
    eig_sorted = np.concatenate([out, np.array(others)])
    return _freeze(
        AsdDesign(
            A0=a0,
            B=b,
            K=np.asarray(k, dtype=float),
            A=A,
            C=C,
            Lambda=np.diag(-np.asarray(out, dtype=float)),
            CtB=CtB,
            eigenvalues=eig_sorted,
            fallback_used=fallback,
        )
    )


def _actual(A: FloatArray, chosen: FloatArray, out: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Replace each simple chosen eigenvalue by the nearest computed eigenvalue of A (repeated ones, which
    need an eigenspace, keep the chosen value); returns (all, outputs)."""
    actual = np.linalg.eigvals(A).real
    values, counts = np.unique(chosen, return_counts=True)
    repeated = {float(v) for v, c in zip(values, counts, strict=True) if c > 1}

    def fix(v: float) -> float:
        return v if v in repeated else float(actual[int(np.argmin(np.abs(actual - v)))])

    return np.array([fix(float(v)) for v in chosen]), np.array([fix(float(v)) for v in out])


def _snap(eig: FloatArray) -> FloatArray:
    """Round eigenvalues that agree to 1e-7 (relative) onto one value so repeated ones group together."""
    out = eig.copy()
    for i in range(1, out.size):
        for j in range(i):
            if abs(out[i] - out[j]) <= 1e-7 * max(1.0, abs(out[j])):
                out[i] = out[j]
    return out


def _match(eig_all: FloatArray, wanted: npt.ArrayLike, m: int) -> FloatArray:
    w = _check_eigenvalues(wanted, m, "output_eigenvalues")
    out = []
    for v in w:
        idx = int(np.argmin(np.abs(eig_all - v)))
        # 1e-4: gains printed to a few digits (the paper's) place their poles only that closely
        if abs(eig_all[idx] - v) > 1e-4 * max(1.0, abs(v)):
            raise ValueError(f"output_eigenvalues: {v} is not a closed-loop eigenvalue ({eig_all.tolist()})")
        out.append(eig_all[idx])
    return np.array(out)


def _singular(CtB: FloatArray, C: FloatArray, B: FloatArray) -> bool:
    scale = float(np.linalg.norm(C, 2) * np.linalg.norm(B, 2))
    sv = np.linalg.svd(CtB, compute_uv=False)
    return bool(sv[-1] <= _RTOL * 1e3 * scale)


def _freeze(d: AsdDesign) -> AsdDesign:
    for name in ("A0", "B", "K", "A", "C", "Lambda", "CtB", "eigenvalues"):
        getattr(d, name).setflags(write=False)
    return d
