"""The prewarped Tustin band-pass ``Q2`` in closed form, and a realisation that can retune online.

``Q2(s) = (ω0/q) s / (s² + (ω0/q) s + ω0²)`` mapped by ``s = K (z − 1)/(z + 1)`` with ``K = ω0 / tan(ω0T/2)``
(prewarped at ω0, so ``Q2d(e^{jω0T}) = Q2(jω0) = 1``). With ``t = tan(ω0T/2)`` and ``a0 = 1 + t/q + t²``::

    b0 = (t/q)/a0,  b1 = 0,  b2 = −b0,  a1 = 2(t² − 1)/a0,  a2 = (1 − t/q + t²)/a0

(``Q2d(z) = (b0 + b1 z⁻¹ + b2 z⁻²)/(1 + a1 z⁻¹ + a2 z⁻²)``; zeros at z = ±1: no gain at DC or Nyquist).

:class:`ResonatorState` realises it in *coupled (normal) form*: the pole pair ``r e^{±jθ}`` gives
``A = r [[cos θ, −sin θ], [sin θ, cos θ]]``, output ``y = s₁ + b0 x``. ``‖A‖₂ = r < 1`` for every ω0, so the
state contracts whatever way ω0 moves (a sweep cannot pump energy into it), and the state is a phasor
(in-phase,
quadrature) that keeps its meaning when the coefficients change: retuning rotates it at the new rate
instead of
reinterpreting stored numbers, so the output has no jump beyond the change of the feedthrough ``b0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "BandpassCoefficients",
    "CoupledForm",
    "ResonatorState",
    "RotorSpeedTracker",
    "bandpass_coefficients",
    "coupled_form",
]


@dataclass(frozen=True, slots=True)
class BandpassCoefficients:
    """``(b0 + b1 z⁻¹ + b2 z⁻²)/(1 + a1 z⁻¹ + a2 z⁻²)``."""

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float


@dataclass(frozen=True, slots=True)
class CoupledForm:
    """Coupled-form matrices: ``s⁺ = A s + B x``, ``y = s₁ + D x``; A = [[ar, −ai], [ai, ar]]."""

    ar: float  # r cos θ
    ai: float  # r sin θ
    b1: float
    b2: float
    d: float


def _check(omega0_rad_s: float, dt_s: float, q: float) -> None:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt_s}")
    if not (math.isfinite(omega0_rad_s) and 0.0 < omega0_rad_s * dt_s < math.pi):
        raise ValueError(f"omega0_rad_s: must satisfy 0 < ω0·T < π (T = {dt_s} s), got {omega0_rad_s}")
    if not (math.isfinite(q) and q > 0.5):
        raise ValueError(f"q: must be > 0.5 (complex pole pair), got {q}")


def bandpass_coefficients(omega0_rad_s: float, dt_s: float, q: float) -> BandpassCoefficients:
    """Closed-form prewarped Tustin coefficients of ``Q2`` at centre ``omega0_rad_s`` (rad/s), period
    ``dt_s``."""
    _check(omega0_rad_s, dt_s, q)
    t = math.tan(0.5 * omega0_rad_s * dt_s)
    a0 = 1.0 + t / q + t * t
    b0 = (t / q) / a0
    return BandpassCoefficients(b0, 0.0, -b0, 2.0 * (t * t - 1.0) / a0, (1.0 - t / q + t * t) / a0)


def coupled_form(coef: BandpassCoefficients) -> CoupledForm:
    """Coupled-form realisation of a second-order section with a complex pole pair."""
    disc = 4.0 * coef.a2 - coef.a1 * coef.a1
    if not disc > 0.0:
        raise ValueError("coupled_form: the section has no complex pole pair (a1² ≥ 4 a2)")
    ar = -0.5 * coef.a1
    ai = 0.5 * math.sqrt(disc)
    n1 = coef.b1 - coef.b0 * coef.a1  # strictly proper part (n1 z + n2)/(z² + a1 z + a2)
    n2 = coef.b2 - coef.b0 * coef.a2
    return CoupledForm(ar, ai, n1, -(n2 + ar * n1) / ai, coef.b0)


class ResonatorState:
    """Runtime band-pass in coupled form; :meth:`retune` changes ω0 keeping the state (plain floats)."""

    __slots__ = ("_ai", "_ar", "_b1", "_b2", "_d", "_dt", "_q", "omega0_rad_s", "s1", "s2")

    def __init__(self, omega0_rad_s: float, dt_s: float, q: float) -> None:
        self._q = q
        self._dt = dt_s
        self.s1 = 0.0
        self.s2 = 0.0
        self.omega0_rad_s = omega0_rad_s
        self.retune(omega0_rad_s)

    def retune(self, omega0_rad_s: float) -> None:
        """Move the centre to ``omega0_rad_s`` (rad/s); the state (s1, s2) is kept as it is."""
        self.set_form(omega0_rad_s, self.form_at(omega0_rad_s))

    def form_at(self, omega0_rad_s: float) -> CoupledForm:
        """The coupled form this resonator (its period and q) has at centre ``omega0_rad_s`` (rad/s)."""
        return coupled_form(bandpass_coefficients(omega0_rad_s, self._dt, self._q))

    def set_form(self, omega0_rad_s: float, cf: CoupledForm) -> None:
        """:meth:`retune` with the form already computed (``form_at``, shared by resonators alike)."""
        self._ar, self._ai, self._b1, self._b2, self._d = cf.ar, cf.ai, cf.b1, cf.b2, cf.d
        self.omega0_rad_s = omega0_rad_s

    def output(self, x: float) -> float:
        """Output for input ``x`` at this sample (before :meth:`advance`)."""
        return self.s1 + self._d * x

    def advance(self, x: float) -> None:
        """Advance the state one sample with input ``x``."""
        s1, s2 = self.s1, self.s2
        self.s1 = self._ar * s1 - self._ai * s2 + self._b1 * x
        self.s2 = self._ai * s1 + self._ar * s2 + self._b2 * x

    def step(self, x: float) -> float:
        """Output for ``x``, then advance: one sample of ``Q2d`` (:meth:`output` and :meth:`advance` in one
        call: this runs per resonator and sample)."""
        s1, s2 = self.s1, self.s2
        self.s1 = self._ar * s1 - self._ai * s2 + self._b1 * x
        self.s2 = self._ai * s1 + self._ar * s2 + self._b2 * x
        return s1 + self._d * x

    def reset(self) -> None:
        self.s1 = 0.0
        self.s2 = 0.0


class RotorSpeedTracker:
    """The band-pass/notch centre from measured rotor speed: first-order low-pass, clamp, retune threshold.

    ``centre_rad_s`` is the centre the filters are tuned to; :meth:`update` returns True when it moved (then
    retune them). Until a valid (> 0) measurement arrives the centre stays at ``nominal_rad_s``; the first one
    initialises the low-pass (no lag from the nominal value).
    """

    __slots__ = ("_filt", "_hi", "_lo", "_nominal", "_tau", "_thr", "centre_rad_s")

    def __init__(
        self,
        nominal_rad_s: float,
        time_constant_s: float,
        lo_rad_s: float,
        hi_rad_s: float,
        threshold_rad_s: float,
    ) -> None:
        if not lo_rad_s <= nominal_rad_s <= hi_rad_s:
            raise ValueError(f"nominal_rad_s: {nominal_rad_s} outside [{lo_rad_s}, {hi_rad_s}]")
        self._nominal = nominal_rad_s
        self._tau = time_constant_s
        self._lo = lo_rad_s
        self._hi = hi_rad_s
        self._thr = threshold_rad_s
        self._filt: float | None = None
        self.centre_rad_s = nominal_rad_s

    def update(self, measured_rad_s: float | None, dt_s: float) -> bool:
        """Feed one measurement (None or ≤ 0: no telemetry); True if the centre moved."""
        if measured_rad_s is None or measured_rad_s <= 0.0:
            return False
        if self._filt is None:
            self._filt = measured_rad_s
        else:
            self._filt += dt_s / (self._tau + dt_s) * (measured_rad_s - self._filt)
        w = min(max(self._filt, self._lo), self._hi)
        if abs(w - self.centre_rad_s) > self._thr:
            self.centre_rad_s = w
            return True
        return False

    def reset(self) -> bool:
        """Forget the measurements; the centre goes back to nominal (True if it moved)."""
        self._filt = None
        moved = self.centre_rad_s != self._nominal
        self.centre_rad_s = self._nominal
        return moved
