"""Single-axis sampled-loop simulation in simulated time: a runtime controller against the continuous plant.

The plant is :class:`asd_mav.design.sampled.AxisPlant` (``[φ, p, λ]``) driven by the held torque command
(ZOH, ``delay_samples`` late) and the vibration paper's disturbance ``d = A sin(ϖ t) + d0`` (rad/s²). The
disturbance is a state of the integrated system (a rotating phasor), so each substep is exact (matrix
exponential) and the sinusoid is not held. ``ϖ(t)`` may vary (piecewise constant per substep, continuous
phase). The true body rate is recorded at ``substeps`` per controller period (the SITL's truth rate).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from asd_mav.control.makeup import HoldMakeUp, step_over_hold
from asd_mav.control.types import AttitudeController, AttitudeSample
from asd_mav.design.sampled import AxisPlant, plant_matrices

__all__ = ["AxisRun", "Disturbance", "lockin_amplitude", "run_axis"]


@dataclass(frozen=True, slots=True)
class Disturbance:
    """``d(t) = amplitude · sin(∫ϖ dt) + constant`` rad/s²; ``omega_rad_s`` constant or a function of t
    (s)."""

    amplitude_rad_s2: float = 0.1
    constant_rad_s2: float = 0.2
    omega_rad_s: float | Callable[[float], float] = 500.0

    def omega_at(self, t_s: float) -> float:
        w = self.omega_rad_s
        return float(w(t_s)) if callable(w) else float(w)


@dataclass(frozen=True, slots=True)
class AxisRun:
    """Recorded run: times (s) at the truth rate, true angle (rad), rate (rad/s), applied torque (N·m),
    disturbance frequency (rad/s); controller-rate command torque and saturation flags."""

    t_s: np.ndarray
    angle_rad: np.ndarray
    rate_rad_s: np.ndarray
    torque_nm: np.ndarray
    omega_rad_s: np.ndarray
    cmd_t_s: np.ndarray
    cmd_torque_nm: np.ndarray
    saturated: np.ndarray


def _augmented(plant: AxisPlant, omega: float, h: float) -> np.ndarray:
    ct = plant_matrices(plant)
    n = ct.a.shape[0]
    # state [x (n), g1 = sin, g2 = cos, c = 1 (constant), τ (held input)]
    big = np.zeros((n + 4, n + 4))
    big[:n, :n] = ct.a
    big[:n, n] = ct.b_dist[:, 0]  # A sin: amplitude folded into g
    big[:n, n + 2] = ct.b_dist[:, 0]  # constant: folded into c
    big[n, n + 1] = omega
    big[n + 1, n] = -omega
    big[:n, n + 3] = ct.b_torque[:, 0]
    return scipy.linalg.expm(big * h)


def run_axis(
    plant: AxisPlant,
    controller: AttitudeController,
    *,
    dt_s: float,
    duration_s: float,
    disturbance: Disturbance,
    axis: int = 0,
    delay_samples: int | Callable[[int], int] = 0,
    substeps: int = 2,
    rotor_speed: Callable[[float], float | None] | None = None,
    initial_angle_rad: float = 0.0,
    report_delay: bool = False,
    stalled: Callable[[int], bool] | None = None,
    makeup: HoldMakeUp | None = None,
) -> AxisRun:
    """Fly one axis (``axis`` 0 roll, 1 pitch) for ``duration_s`` of simulated time.

    ``rotor_speed(t)`` is what the controller is told (default: the disturbance frequency, i.e. perfect
    telemetry of the rotor speed that makes the vibration). The other axes see zero error.
    ``delay_samples``: periods from a sample to the plant applying its command, fixed or per step k
    (``delay_samples(k)`` in 0..3: the command of step k takes effect at step k + d(k), and the plant holds
    the newest command that has taken effect, as an autopilot takes the newest setpoint a link delivers).
    ``report_delay``: each sample tells the controller the delay its command will have
    (``AttitudeSample.delay_s`` = d(k)·T), as a companion measuring the sample's age and its own hold would.
    ``stalled(k)``: the controller is not asked at step k (a companion that stalled: the plant holds what
    it has); the next step answered covers the gap, stepped over on its held measurement as the companion
    steps over conflated samples (:func:`asd_mav.control.makeup.step_over_hold`), and ``makeup`` (if given)
    returns what the hold gave the body, as the companion does, and tells the controller how often holds come
    (``AttitudeSample.held_share``).
    """
    ct = plant_matrices(plant)
    n = ct.a.shape[0]
    h = dt_s / substeps
    steps = round(duration_s / dt_s)
    x = np.zeros(n + 4)
    x[0] = initial_angle_rad
    x[n + 1] = disturbance.amplitude_rad_s2  # g2 = A cos(0): g1 = A sin(ϖt)
    x[n + 2] = disturbance.constant_rad_s2
    cache: dict[float, np.ndarray] = {}
    delay_at = delay_samples if callable(delay_samples) else (lambda _k, d=delay_samples: d)
    in_flight: list[tuple[int, int, float]] = []  # commands on their way: (effect step, step, torque)
    held_k, tau = -1, 0.0  # the command the plant holds: its step, its torque
    tel = rotor_speed if rotor_speed is not None else disturbance.omega_at
    m = steps * substeps
    out_t = np.empty(m)
    out_phi = np.empty(m)
    out_p = np.empty(m)
    out_tau = np.empty(m)
    out_w = np.empty(m)
    cmd_t = np.empty(steps)
    cmd_tau = np.empty(steps)
    sat = np.zeros(steps, dtype=bool)
    controller.reset()
    if makeup is not None:
        makeup.reset()
    zero3 = (0.0, 0.0, 0.0)
    sent = zero3  # the torques of the last command sent
    gap = 0  # periods since it, beyond one
    idx = 0
    for k in range(steps):
        t = k * dt_s
        e = [0.0, 0.0, 0.0]
        r = [0.0, 0.0, 0.0]
        e[axis] = float(x[0])
        r[axis] = float(x[1])
        d_k = delay_at(k)
        if not 0 <= d_k <= 3:
            raise ValueError(f"delay_samples: must be 0..3, got {d_k} at step {k}")
        rep = d_k * dt_s if report_delay else None
        cmd_t[k] = t
        if k > 0 and stalled is not None and stalled(k):
            gap += 1
            cmd_tau[k] = sent[axis]
        else:
            sample = AttitudeSample(
                t,
                (gap + 1) * dt_s,
                (e[0], e[1], e[2]),
                (r[0], r[1], r[2]),
                tel(t),
                delay_s=rep,
                held_share=0.0 if makeup is None else makeup.held_share,
            )
            cmd, between = step_over_hold(controller, sample, dt_s)
            if makeup is not None:
                cmd = makeup.apply(cmd, dt_s, t + d_k * dt_s, between)
            gap = 0
            sent = cmd.torque_nm if cmd.torque_nm is not None else zero3
            tau_cmd = float(sent[axis])
            cmd_tau[k] = tau_cmd
            sat[k] = cmd.saturated[axis]
            in_flight.append((k + d_k, k, tau_cmd))
        for item in [c for c in in_flight if c[0] <= k]:
            in_flight.remove(item)
            if item[1] > held_k:
                held_k, tau = item[1], item[2]
        x[n + 3] = tau
        for j in range(substeps):
            ts = t + j * h
            w = round(disturbance.omega_at(ts + 0.5 * h) * 20.0) / 20.0  # 0.05 rad/s: expm cache
            e_m = cache.get(w)
            if e_m is None:
                e_m = _augmented(plant, w, h)
                if len(cache) > 4096:
                    cache.clear()
                cache[w] = e_m
            out_t[idx] = ts
            out_phi[idx] = x[0]
            out_p[idx] = x[1]
            out_tau[idx] = x[2] if n == 3 else tau
            out_w[idx] = w
            idx += 1
            x = e_m @ x
        if not math.isfinite(float(x[1])) or abs(float(x[1])) > 1e6:
            raise FloatingPointError(f"run_axis: the loop diverged at t = {t:.3f} s")
    return AxisRun(out_t, out_phi, out_p, out_tau, out_w, cmd_t, cmd_tau, sat)


def lockin_amplitude(
    t_s: np.ndarray, signal: np.ndarray, omega_rad_s: float, t0_s: float, t1_s: float
) -> float:
    """Amplitude of the component at ``omega_rad_s`` over [t0, t1) (an integer number of periods is used)."""
    period = 2.0 * math.pi / omega_rad_s
    t1 = t0_s + math.floor((t1_s - t0_s) / period) * period
    sel = (t_s >= t0_s) & (t_s < t1)
    tt = t_s[sel]
    ss = signal[sel] - np.mean(signal[sel])
    z = np.exp(-1j * omega_rad_s * tt)
    return float(2.0 * abs(np.sum(ss * z)) / len(tt))
