"""Discrete ASD design whose band-pass follows the rotor speed and survives actuator lag and loop delay.

Per axis, measurement ``m = [φ rad, p rad/s]`` (error to the reference), inner state feedback and output
as in the
vibration paper: ``τ = J (u − kᵀm)``, ``y = cᵀm``. What changes:

* **Primary system with the known lag and delay.** The paper's ``G = cᵀb/(s + λ)`` ignores the propeller lag
  ``1/(t_p s + 1)``, the hold and the computation delay. Here the primary system is the *discrete* map
  ``M(z): u → y`` of the sampled inner loop (ZOH plant with the lag, ``delay_samples`` of delay, feedback
  ``−kᵀm`` on the model's own states). ``d_l = y − M u`` is then exactly the disturbance seen at ``y``, and
  with ``u = −F d_l`` the loop is ``y = (1 − M F) d_l``: its poles are those of the plant loop, ``M`` and
  ``F``,
  fixed whatever ``F`` does at ϖ (internal-model structure). Stability does not hinge on a phase balance at ϖ.
* **Which output is cancelled.** ``y = cᵀ[φ, p]`` holds only *body* states: at ϖ ≫ λ, ``y ≈ p (1 +
c₁/(c₂jϖ))``,
  so ``y = 0`` at ϖ means body rate and angle have no component at ϖ. (Putting the lag into the output,
  PI-paper
  style ``x = [φ, p, L]``, would make ``y`` at 500 rad/s mostly the modelled actuator torque ``L``; cancelling
  that leaves the body shaking.)
* **Setpoint steps do not ring the band-pass.** The band-pass branch reads ``d_p = p − M_p u`` (body rate
  minus the model's), not ``d_l``: an angle-reference step jumps ``y`` but not ``p``. At ϖ the disturbance
  part of ``y`` is ``ρ d_p`` with ``ρ = c₁/(jϖ) + c₂``, so the gain target is multiplied by ρ.
* **F = F1 + Σ F2,h.** ``F1`` is the paper's low-pass branch ``G⁻¹Q1 = (s + λ)/(cᵀb (εs + 1))`` (Tustin):
  integral action, as the original controller. ``F2,h = Q2(z; hϖ)·(α_h + β_h z⁻¹)`` per harmonic h, with the
  prewarped band-pass ``Q2`` of :mod:`asd_mav.design.tracking` (zeros at DC and Nyquist, so it leaves the low
  frequencies and the noise floor alone) and (α, β) solved so that ``1 − M F = 0`` exactly at every
  ``e^{jhϖT}``:
  the complex gain ``1/M − F1`` at ϖ carries the lag's and delay's magnitude and phase.

:meth:`TrackedAxisDesign.resonator_gains` does that solve for any ϖ (closed form for one harmonic, a
2n×2n real
solve otherwise); the runtime controller calls it as the measured rotor speed moves.
:meth:`TrackedAxisDesign.lti`
freezes the controller at one ϖ as a :class:`~asd_mav.design.sampled.DiscreteLti` for :mod:`sampled` analysis.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, replace

import numpy as np

from asd_mav.design.sampled import AxisPlant, DiscreteLti, _zoh, harmonic_response, plant_matrices
from asd_mav.design.tracking import bandpass_coefficients, coupled_form

__all__ = ["TrackedAxisDesign", "TrackedAxisParams", "design_tracked_axis"]


@dataclass(frozen=True, slots=True)
class TrackedAxisParams:
    """Design parameters of one axis (units in the names; gains in the paper's normalised units).

    ``k_state_feedback`` (1/s², 1/s) and ``c_output``: inner state feedback and the left eigenvector of
    ``A0 − b kᵀ`` for −λ. The vibration paper uses k = [80, 18] (poles −8, −10), c = [10, 1] (λ = 8),
    fine with t_p = 0.01. With the Qball's 1/15 s actuator that inner loop rings (−4.7 ± 14j, modulus
    margin 0.41; a 20 % inertia error destabilises it at 650 rad/s), so the defaults are k = [15, 8]
    (poles −3, −5), c = [5, 1] (λ = 3): at T = 2 ms with one sample of delay the slowest mode decays at
    ≥ 1.70 /s under ±20 % lag or inertia error and delay 0 or 1 over ϖ = 350..650 rad/s, modulus margin
    0.47..0.88 (docs/controllers.md).
    ``lag_s`` and ``delay_samples`` are the model's actuator lag and computation delay. ``harmonics`` lists
    the multiples of ϖ to cancel ((1,) or (1, 2)); an empty tuple gives the plain low-pass controller on the
    exact primary system (used for yaw).
    ``spread_rad_s`` > 0 cancels at h(ϖ ± spread) instead of hϖ alone: a notch that stays deep when the
    two rotors of an axis turn a few rad/s apart (they do while they hold a steady torque), at the cost of a
    second band-pass per harmonic.
    """

    inertia_kg_m2: float = 0.03
    lag_s: float = 1.0 / 15.0
    delay_samples: int = 1
    k_state_feedback: tuple[float, float] = (15.0, 8.0)
    c_output: tuple[float, float] = (5.0, 1.0)
    epsilon_s: float = 0.5
    q: float = 20.0
    harmonics: tuple[int, ...] = (1,)
    spread_rad_s: float = 0.0
    hold_correction: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.inertia_kg_m2) and self.inertia_kg_m2 > 0.0):
            raise ValueError(f"inertia_kg_m2: must be > 0, got {self.inertia_kg_m2}")
        if not (math.isfinite(self.lag_s) and self.lag_s >= 0.0):
            raise ValueError(f"lag_s: must be >= 0, got {self.lag_s}")
        if not 0 <= self.delay_samples <= 3:
            raise ValueError(f"delay_samples: must be 0..3, got {self.delay_samples}")
        if not (math.isfinite(self.epsilon_s) and self.epsilon_s > 0.0):
            raise ValueError(f"epsilon_s: must be > 0, got {self.epsilon_s}")
        if not (math.isfinite(self.q) and self.q > 0.5):
            raise ValueError(f"q: must be > 0.5, got {self.q}")
        if any(h < 1 for h in self.harmonics) or len(set(self.harmonics)) != len(self.harmonics):
            raise ValueError(f"harmonics: must be distinct integers >= 1, got {self.harmonics}")
        if not (math.isfinite(self.spread_rad_s) and self.spread_rad_s >= 0.0):
            raise ValueError(f"spread_rad_s: must be >= 0, got {self.spread_rad_s}")
        if self.c_output[1] == 0.0:
            raise ValueError("c_output: cᵀb = c[1] must not be 0")
        lam = self.output_pole_per_s
        a = np.array([[0.0, 1.0], [-self.k_state_feedback[0], -self.k_state_feedback[1]]])
        c = np.array(self.c_output)
        if not np.allclose(c @ a, -lam * c, rtol=1e-9, atol=1e-9):
            raise ValueError("c_output: must be a left eigenvector of A0 − b kᵀ (cᵀA = −λ cᵀ)")
        if lam <= 0.0:
            raise ValueError(f"c_output: its eigenvalue −λ must be negative, got λ = {lam}")

    @property
    def output_pole_per_s(self) -> float:
        """λ with cᵀ(A0 − b kᵀ) = −λ cᵀ (1/s)."""
        return self.k_state_feedback[0] * self.c_output[1] / self.c_output[0]


def _poly_eval(coeffs: tuple[float, ...], z: complex) -> complex:
    acc = 0j
    for c in coeffs:
        acc = acc * z + c
    return acc


@dataclass(frozen=True, slots=True)
class TrackedAxisDesign:
    """Everything the runtime needs for one axis at loop period ``dt_s`` (plain tuples for the hot loop)."""

    params: TrackedAxisParams
    dt_s: float
    model_a: tuple[tuple[float, ...], ...]  # primary system M: xm⁺ = A xm + B u, y_p = C xm
    model_b: tuple[float, ...]
    model_c: tuple[float, ...]
    model_c_rate: tuple[float, ...]  # p_p = C_rate xm: the model's body rate (input of the band-pass branch)
    model_num: tuple[float, ...]  # M(z) = num/den, descending powers of z
    model_den: tuple[float, ...]
    f1_num: tuple[float, float]  # F1(z) = (n0 + n1 z⁻¹)/(1 + d1 z⁻¹)
    f1_d1: float
    # hold correction κ(ω) on a grid: (ω rad/s, Re κ, Im κ); empty = none (κ = 1)
    correction: tuple[tuple[float, float, float], ...] = ()

    def correction_at(self, omega_rad_s: float) -> complex:
        """κ(ω), linearly interpolated (1 outside the table or without one)."""
        tab = self.correction
        if not tab or not tab[0][0] <= omega_rad_s <= tab[-1][0]:
            return 1.0 + 0j
        lo, hi = 0, len(tab) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if tab[mid][0] <= omega_rad_s:
                lo = mid
            else:
                hi = mid
        w0, r0, i0 = tab[lo]
        w1, r1, i1 = tab[hi]
        f = 0.0 if w1 == w0 else (omega_rad_s - w0) / (w1 - w0)
        return complex(r0 + f * (r1 - r0), i0 + f * (i1 - i0))

    def model_response(self, omega_rad_s: float) -> complex:
        """``M(e^{jωT})`` (y per unit u)."""
        z = cmath.exp(1j * omega_rad_s * self.dt_s)
        return _poly_eval(self.model_num, z) / _poly_eval(self.model_den, z)

    def f1_response(self, omega_rad_s: float) -> complex:
        zi = cmath.exp(-1j * omega_rad_s * self.dt_s)
        return (self.f1_num[0] + self.f1_num[1] * zi) / (1.0 + self.f1_d1 * zi)

    def cancel_frequencies(
        self, omega0_rad_s: float, half_width_rad_s: float | None = None
    ) -> tuple[float, ...]:
        """Frequencies (rad/s) where ``1 − M F = 0``: each harmonic hϖ, or h(ϖ ± w) for a half-width w > 0.

        ``half_width_rad_s`` defaults to ``params.spread_rad_s`` (the analysis may pass another).
        Frequencies at or above 0.95 of Nyquist are dropped (that harmonic is not cancelled).
        """
        s = self.params.spread_rad_s if half_width_rad_s is None else half_width_rad_s
        out: list[float] = []
        for h in self.params.harmonics:
            w = h * omega0_rad_s
            pts = (w,) if s == 0.0 else (w - h * s, w + h * s)
            if all(0.0 < v * self.dt_s < 0.95 * math.pi for v in pts):
                out.extend(pts)
        return tuple(out)

    def resonator_gains(
        self,
        omega0_rad_s: float,
        target_scale: complex | None = None,
        half_width_rad_s: float | None = None,
        advance_s: float = 0.0,
    ) -> tuple[tuple[float, float], ...]:
        """(α_i, β_i) of the band-pass centred on each cancel frequency so that ``1 − M F = 0`` there.

        Each target is multiplied by the hold correction κ(ω) (or by ``target_scale`` when given), and by
        ``e^{jω·advance_s}``: the band-pass branch's command leads by ``advance_s`` (s) at ω, for a plant that
        applies it ``advance_s`` later than the model assumes (exact for the tone at ω).
        """
        ws = self.cancel_frequencies(omega0_rad_s, half_width_rad_s)
        if not ws:
            return ()
        t = self.dt_s
        # the band-pass branch reads d_p = p − M_p u; at ω the disturbance part of y is ρ(ω) d_p with
        # ρ = c₁/(jω) + c₂ (φ̇ = p), so F2(ω) = ρ (1/M − F1) makes 1 − M (F1 + F2/ρ) = 0 there
        c1, c2 = self.params.c_output
        targets = [
            (c1 / (1j * w) + c2)
            * (1.0 / self.model_response(w) - self.f1_response(w))
            * (self.correction_at(w) if target_scale is None else target_scale)
            * (cmath.exp(1j * w * advance_s) if advance_s else 1.0)
            for w in ws
        ]
        if len(ws) == 1:
            wt = ws[0] * t
            g = targets[0]  # Q2(e^{jϖT}) = 1 exactly (prewarped), so α + β e^{−jϖT} = g
            beta = -g.imag / math.sin(wt)
            return ((g.real - beta * math.cos(wt), beta),)
        n = len(ws)
        coefs = [bandpass_coefficients(w, t, self.params.q) for w in ws]
        # rows (Re, Im) of Σ_j (α_j + β_j z_i⁻¹) Q2_j(z_i) = target_i, built as lists (numpy item assignment
        # costs more than the solve: this runs at every retune)
        rows: list[list[float]] = []
        rhs: list[float] = []
        for i, wi in enumerate(ws):
            zi = cmath.exp(-1j * wi * t)  # z⁻¹
            re: list[float] = []
            im: list[float] = []
            for cf in coefs:
                qv = (cf.b0 + cf.b1 * zi + cf.b2 * zi * zi) / (1.0 + cf.a1 * zi + cf.a2 * zi * zi)
                qz = qv * zi
                re += (qv.real, qz.real)
                im += (qv.imag, qz.imag)
            rows += (re, im)
            rhs += (targets[i].real, targets[i].imag)
        sol = np.linalg.solve(np.array(rows), np.array(rhs)).tolist()
        return tuple((sol[2 * j], sol[2 * j + 1]) for j in range(n))

    def lti(
        self,
        omega0_rad_s: float,
        target_scale: complex | None = None,
        half_width_rad_s: float | None = None,
        advance_s: float = 0.0,
    ) -> DiscreteLti:
        """The controller frozen at ϖ (and notch half-width): m = [φ, p] → τ N·m, for
        :func:`asd_mav.design.sampled.analyse_loop`.

        ``advance_s``: the band-pass branch of the torque leads by that much at each cancel frequency (see
        :meth:`resonator_gains`) while the model is driven by the command it was designed for, as the runtime
        controller does for a measured delay beyond the designed one.
        State: [model (n_m), F1 (1), per harmonic (s1, s2, yq_prev)].
        """
        p = self.params
        am = np.array(self.model_a)
        bm = np.array(self.model_b).reshape(-1, 1)
        cm = np.array(self.model_c).reshape(1, -1)
        nm = am.shape[0]
        ws = self.cancel_frequencies(omega0_rad_s, half_width_rad_s)
        gains = self.resonator_gains(omega0_rad_s, target_scale, half_width_rad_s)
        gains_out = gains
        if advance_s:
            gains_out = self.resonator_gains(omega0_rad_s, target_scale, half_width_rad_s, advance_s)
        n = nm + 1 + 3 * len(ws)
        cvec = np.array([[p.c_output[0], p.c_output[1]]])
        # d_l = y − y_p = cvec m − cm xm  → as a row over [state | m]
        dl_x = np.zeros((1, n))
        dl_x[0, :nm] = -cm[0]
        dl_m = cvec.copy()
        # d_p = p − C_rate xm: the band-pass branch's input (reference steps in the angle do not reach it)
        dp_x = np.zeros((1, n))
        dp_x[0, :nm] = -np.array(self.model_c_rate)
        dp_m = np.array([[0.0, 1.0]])
        # F1: xf⁺ = −d1 xf + d_l ; u1 = n0 d_l + (n1 − n0 d1) xf
        n0, n1 = self.f1_num
        d1 = self.f1_d1
        u_x = np.zeros((1, n))  # u = −(F1 + ΣF2) d_l, accumulate +F first then negate
        u_m = np.zeros((1, 2))
        u_x += n0 * dl_x
        u_x[0, nm] += n1 - n0 * d1
        u_m += n0 * dl_m
        o_x, o_m = u_x.copy(), u_m.copy()  # the same sum with the advanced gains: the torque sent
        a = np.zeros((n, n))
        b = np.zeros((n, 2))
        a[nm, :] += dl_x[0]
        a[nm, nm] += -d1
        b[nm, :] += dl_m[0]
        for i, (w, (alpha, beta), (alpha_o, beta_o)) in enumerate(zip(ws, gains, gains_out, strict=True)):
            cf = coupled_form(bandpass_coefficients(w, self.dt_s, p.q))
            i1, i2, i3 = nm + 1 + 3 * i, nm + 2 + 3 * i, nm + 3 + 3 * i
            # yq = s1 + D d_l ; out = α yq + β yq_prev
            yq_x = cf.d * dp_x.copy()
            yq_x[0, i1] += 1.0
            yq_m = cf.d * dp_m
            u_x += alpha * yq_x
            u_x[0, i3] += beta
            u_m += alpha * yq_m
            o_x += alpha_o * yq_x
            o_x[0, i3] += beta_o
            o_m += alpha_o * yq_m
            a[i1, i1] += cf.ar
            a[i1, i2] += -cf.ai
            a[i2, i1] += cf.ai
            a[i2, i2] += cf.ar
            a[i1, :] += cf.b1 * dp_x[0]
            a[i2, :] += cf.b2 * dp_x[0]
            b[i1, :] += cf.b1 * dp_m[0]
            b[i2, :] += cf.b2 * dp_m[0]
            a[i3, :] += yq_x[0]
            b[i3, :] += yq_m[0]
        u_x, u_m, o_x, o_m = -u_x, -u_m, -o_x, -o_m
        # the model is driven by u (linear analysis: no saturation)
        a[:nm, :] += bm @ u_x
        a[:nm, :nm] += am
        b[:nm, :] += bm @ u_m
        kvec = np.array([[p.k_state_feedback[0], p.k_state_feedback[1]]])
        j = p.inertia_kg_m2
        return DiscreteLti(a, b, j * o_x, j * (o_m - kvec), self.dt_s)


def _primary_system(
    params: TrackedAxisParams, dt_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Discrete u → y of the sampled inner loop (ZOH plant with lag, delay line, −kᵀm on model states)."""
    ct = plant_matrices(AxisPlant(params.inertia_kg_m2, params.lag_s))
    phi, gam = _zoh(ct.a, ct.b_torque, dt_s)
    npl = phi.shape[0]
    nd = params.delay_samples
    j = params.inertia_kg_m2
    kvec = np.array([[params.k_state_feedback[0], params.k_state_feedback[1]]])
    fb = -j * kvec @ ct.c_meas  # τ_cmd = J u + fb x_plant
    n = npl + nd
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    a[:npl, :npl] = phi
    if nd == 0:
        a[:npl, :npl] += gam @ fb
        b[:npl] = gam * j
    else:
        a[:npl, npl + nd - 1 : npl + nd] = gam
        a[npl, :npl] = fb[0]
        b[npl, 0] = j
        for i in range(1, nd):
            a[npl + i, npl + i - 1] = 1.0
    c = np.zeros((1, n))
    c[0, :npl] = np.array(params.c_output) @ ct.c_meas
    c_rate = np.zeros((1, n))
    c_rate[0, :npl] = ct.c_meas[1]
    return a, b, c, c_rate


def design_tracked_axis(params: TrackedAxisParams, dt_s: float) -> TrackedAxisDesign:
    """Build the primary system M(z) and the F1 branch at loop period ``dt_s`` (s)."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt_s}")
    a, b, c, c_rate = _primary_system(params, dt_s)
    # M(z) = C (zI − A)⁻¹ B as polynomials: den = det(zI − A), num = det(zI − A + B C) − det(zI − A)
    den = np.poly(a)
    num = np.poly(a - b @ c) - den
    lam = params.output_pole_per_s
    cb = params.c_output[1]
    k2 = 2.0 / dt_s
    eps = params.epsilon_s
    lead = (k2 + lam, lam - k2)  # (s + λ) → (…)z + (…), over (z + 1)
    lag = (eps * k2 + 1.0, 1.0 - eps * k2)
    f1_num = (lead[0] / (cb * lag[0]), lead[1] / (cb * lag[0]))
    des = TrackedAxisDesign(
        params=params,
        dt_s=dt_s,
        model_a=tuple(tuple(float(v) for v in row) for row in a),
        model_b=tuple(float(v) for v in b[:, 0]),
        model_c=tuple(float(v) for v in c[0]),
        model_c_rate=tuple(float(v) for v in c_rate[0]),
        model_num=tuple(float(v) for v in num),
        model_den=tuple(float(v) for v in den),
        f1_num=f1_num,
        f1_d1=lag[1] / lag[0],
    )
    if not (params.hold_correction and params.harmonics):
        return des
    return replace(des, correction=_hold_correction_table(des))


def _hold_correction_table(
    des: TrackedAxisDesign, step_rad_s: float = 50.0
) -> tuple[tuple[float, float, float], ...]:
    """κ(ω) so that the *continuous* body-rate fundamental at ω is zero, not only its samples.

    With the exact primary system the continuous fundamental is affine in the band-pass gain at ω (the plant
    sets the coefficients), so two evaluations of :func:`harmonic_response` on the model plant give the root.
    """
    p = des.params
    single = replace(des, params=replace(p, harmonics=(1,), spread_rad_s=0.0), correction=())
    plant = AxisPlant(p.inertia_kg_m2, p.lag_s)
    top = 0.95 * math.pi / des.dt_s
    rows = []
    w = 50.0
    while w <= top:
        h1 = harmonic_response(plant, single.lti(w, 1.0 + 0j), w, p.delay_samples).rate_phasor
        h2 = harmonic_response(plant, single.lti(w, 1.01 + 0j), w, p.delay_samples).rate_phasor
        kappa = 1.0 - 0.01 * h1 / (h2 - h1) if h2 != h1 else 1.0 + 0j
        rows.append((w, kappa.real, kappa.imag))
        w += step_rad_s
    return tuple(rows)
