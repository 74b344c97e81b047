"""6-DOF quadrotor: rigid body, four first-order rotors, lift harmonics, payload, disturbance, ground.

No sockets and no clocks: time advances only by ``step()``, one fixed physics period at a time.

Equations (body FRD, world NED, SI units):

- rotors: ϖ̇_i = (ϖ_cmd,i − ϖ_i)/t_m, integrated exactly over a step (ZOH):
  ϖ += (1 − e^{−dt/t_m})(ϖ_cmd − ϖ);
  rotor angle θ_i += ϖ_i dt.
- lift f_i = C_T ϖ_i² + Σ_k A_i^k sin(k θ_i + φ_i^k) (vibration paper eq. (5), at the rotor angle so the
  fluctuation moves with the rotor speed); reaction torque s_i C_M ϖ_i² about body z (no fluctuation:
  Remark 1).
- torque about the composite CoM c: τ = Σ_i (p_i − c) × (0, 0, −f_i) + reaction + disturbance.
- Euler: J ω̇ = τ − ω × Jω (full 3x3 J, with payload by the parallel-axis theorem).
- attitude q̇ = ½ q ⊗ (0, ω); translation v̇ = g e_z + R(q)(0, 0, −F/m).
- integration: semi-implicit Euler (rates first, then attitude and position with the new rates/velocity);
  quaternion renormalised every step.
- ground at z = 0 (NED, down positive): the vehicle rests level there (yaw kept) until the thrust exceeds its
  weight, and comes to rest on touching it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sitl_plant.dynamics.config import AirframeConfig, PayloadConfig, RotorHarmonic
from sitl_plant.dynamics.mixer import rotor_geometry

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class MassProperties:
    """Composite mass, centre of mass (body FRD, m, from the airframe's CoM) and 3x3 inertia about it."""

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[tuple[float, float, float], ...]


def mass_properties(airframe: AirframeConfig, payload: PayloadConfig) -> MassProperties:
    """Airframe plus payload, both moved to the composite CoM by the parallel-axis theorem."""
    m0, mp = airframe.mass_kg, payload.mass_kg
    m = m0 + mp
    o = payload.offset_m
    c = (mp * o[0] / m, mp * o[1] / m, mp * o[2] / m)
    d0 = (-c[0], -c[1], -c[2])
    dp = (o[0] - c[0], o[1] - c[1], o[2] - c[2])

    def shift(mass: float, d: tuple[float, float, float], i: int, j: int) -> float:
        dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        return mass * ((dd if i == j else 0.0) - d[i] * d[j])

    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            own = (airframe.inertia_kg_m2[i] + payload.inertia_kg_m2[i]) if i == j else 0.0
            row.append(own + shift(m0, d0, i, j) + shift(mp, dp, i, j))
        rows.append((row[0], row[1], row[2]))
    return MassProperties(m, c, tuple(rows))


def _inv3(a: tuple[tuple[float, float, float], ...]) -> tuple[tuple[float, float, float], ...]:
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a02 * a21 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a10 * c01 + a20 * c02
    if det <= 0.0:
        raise ValueError("inertia matrix is not positive definite")
    return (
        (c00 / det, c01 / det, c02 / det),
        ((a12 * a20 - a10 * a22) / det, (a00 * a22 - a02 * a20) / det, (a02 * a10 - a00 * a12) / det),
        ((a10 * a21 - a11 * a20) / det, (a01 * a20 - a00 * a21) / det, (a00 * a11 - a01 * a10) / det),
    )


@dataclass(frozen=True, slots=True)
class PlantState:
    """A snapshot of the true state at ``t_ns`` (simulated ns since boot)."""

    t_ns: int
    quat_wxyz: tuple[float, float, float, float]  # body FRD → world NED
    rate_rad_s: tuple[float, float, float]  # body FRD
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    rotor_speed_rad_s: tuple[float, float, float, float]
    rotor_angle_rad: tuple[float, float, float, float]  # wrapped to [0, 2π)
    harmonic_torque_nm: tuple[float, float, float]  # torque of the lift fluctuation, body FRD
    disturbance_torque_nm: tuple[float, float, float]
    specific_force_m_s2: tuple[float, float, float]  # body FRD, what an ideal accelerometer at the CoM reads
    grounded: bool


@dataclass(frozen=True, slots=True)
class InitialState:
    """Where the plant starts (default: at rest on the ground, level, rotors stopped)."""

    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_speed_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


#: the plant's state: the attributes :meth:`Quadrotor.reset` sets (``reconfigure`` keeps them)
_STATE = (
    "steps",
    "qw",
    "qx",
    "qy",
    "qz",
    "p",
    "q",
    "r",
    "px",
    "py",
    "pz",
    "vx",
    "vy",
    "vz",
    "w",
    "w_cmd",
    "theta",
    "harm_torque",
    "grounded",
    "specific_force",
)


class Quadrotor:
    """The plant. ``set_rotor_commands`` then ``step`` once per physics period; ``state()`` for a snapshot.

    Plug-in parts come through the constructor with do-nothing defaults: no harmonics (empty), no payload
    (zero mass), no disturbance torque (zero).
    """

    def __init__(
        self,
        airframe: AirframeConfig,
        *,
        physics_hz: int = 2000,
        harmonics: Sequence[RotorHarmonic] = (),
        payload: PayloadConfig = PayloadConfig(),  # noqa: B008 - frozen, immutable
        disturbance_torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0),
        initial: InitialState = InitialState(),
    ) -> None:
        if physics_hz <= 0 or 1_000_000 % physics_hz != 0:
            raise ValueError(f"physics_hz must divide 1e6 (integer µs step), got {physics_hz}")
        self.airframe = airframe
        self.payload = payload
        self.physics_hz = physics_hz
        self.dt_us = 1_000_000 // physics_hz
        self.dt_ns = self.dt_us * 1000
        self.dt_s = self.dt_us * 1e-6
        self.mass = mass_properties(airframe, payload)
        self._m = self.mass.mass_kg
        self._J = self.mass.inertia_kg_m2
        self._Ji = _inv3(self._J)
        geo = rotor_geometry(airframe)
        cx, cy, _ = self.mass.com_m
        # torque per unit lift of rotor i about the composite CoM: (-(y_i - cy), (x_i - cx))
        self._tx = tuple(-(y - cy) for y in geo.y_m)
        self._ty = tuple(x - cx for x in geo.x_m)
        self._cm = tuple(s * airframe.torque_to_thrust_m * airframe.thrust_coeff_n_s2 for s in geo.yaw_sign)
        self._ct = airframe.thrust_coeff_n_s2
        self._g = airframe.gravity_m_s2
        self._w_min = airframe.rotor_speed_min_rad_s
        self._w_max = airframe.rotor_speed_max_rad_s
        self._alpha = 1.0 - math.exp(-self.dt_s / airframe.motor_time_constant_s)
        self._harm = bool(harmonics)
        self._harm_by_rotor = tuple(
            tuple((float(h.order), h.amplitude_n, h.phase_rad) for h in harmonics if h.rotor == i)
            for i in (1, 2, 3, 4)
        )
        self.harmonics = tuple(harmonics)
        self.disturbance_torque_nm = disturbance_torque_nm
        self._dist = disturbance_torque_nm
        self.reset(initial)

    def reset(self, initial: InitialState = InitialState()) -> None:
        """Back to ``initial`` at t = 0."""
        self.steps = 0
        self.qw, self.qx, self.qy, self.qz = initial.quat_wxyz
        self.p, self.q, self.r = initial.rate_rad_s
        self.px, self.py, self.pz = initial.pos_ned_m
        self.vx, self.vy, self.vz = initial.vel_ned_m_s
        self.w = list(initial.rotor_speed_rad_s)
        self.w_cmd = list(initial.rotor_speed_rad_s)
        self.theta = [0.0, 0.0, 0.0, 0.0]
        self.harm_torque = (0.0, 0.0, 0.0)
        self.grounded = self.pz >= 0.0 and self.vz >= 0.0
        if self.grounded:
            self._settle()
        self.specific_force = (0.0, 0.0, -self._g) if self.grounded else (0.0, 0.0, 0.0)

    def reconfigure(
        self, airframe: AirframeConfig, payload: PayloadConfig, harmonics: Sequence[RotorHarmonic]
    ) -> None:
        """Take the mass properties, rotor geometry and harmonics of a new configuration, keeping the state
        (what :meth:`reset` sets: attitude, rates, position, velocity, rotor speeds and angles, time): every
        other attribute comes from a plant built with the new configuration."""
        fresh = Quadrotor(
            airframe,
            physics_hz=self.physics_hz,
            harmonics=harmonics,
            payload=payload,
            disturbance_torque_nm=self.disturbance_torque_nm,
        )
        state = {k: getattr(self, k) for k in _STATE}
        vars(self).update(vars(fresh))
        vars(self).update(state)

    @property
    def t_ns(self) -> int:
        """Simulated time, ns since boot."""
        return self.steps * self.dt_ns

    @property
    def t_us(self) -> int:
        """Simulated time, µs since boot."""
        return self.steps * self.dt_us

    def set_rotor_commands(self, w1: float, w2: float, w3: float, w4: float) -> None:
        """Commanded rotor speeds, rad/s; clipped to the rotor limits."""
        lo, hi = self._w_min, self._w_max
        self.w_cmd = [lo if w < lo else hi if w > hi else w for w in (w1, w2, w3, w4)]

    def _settle(self) -> None:
        """Rest on the ground: level, yaw kept, no motion."""
        yaw = math.atan2(2.0 * (self.qw * self.qz + self.qx * self.qy), 1.0 - 2.0 * (self.qy**2 + self.qz**2))
        self.qw, self.qx, self.qy, self.qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        self.p = self.q = self.r = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.pz = 0.0

    def step(self) -> None:
        """Advance one physics period."""
        self.step_n(1)

    def step_n(self, n: int) -> None:
        """Advance ``n`` physics periods with the rotor commands held (bit-identical to ``n`` × ``step()``).

        The state lives in locals for the whole batch: attribute traffic is what costs in CPython.
        """
        if n <= 0:
            return
        dt = self.dt_s
        h = 0.5 * dt
        alpha = self._alpha
        wc0, wc1, wc2, wc3 = self.w_cmd
        w0, w1, w2, w3 = self.w
        t0, t1, t2, t3 = self.theta
        ct = self._ct
        tx0, tx1, tx2, tx3 = self._tx
        ty0, ty1, ty2, ty3 = self._ty
        cm0, cm1, cm2, cm3 = self._cm
        dx, dy, dz = self._dist
        harm = self._harm
        h0, h1, h2, h3 = self._harm_by_rotor
        m = self._m
        g = self._g
        mg = m * g
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self._J
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._Ji
        diag = j01 == 0.0 and j02 == 0.0 and j12 == 0.0 and j10 == 0.0 and j20 == 0.0 and j21 == 0.0
        jzy, jxz, jyx = j22 - j11, j00 - j22, j11 - j00
        dtix, dtiy, dtiz = dt / j00, dt / j11, dt / j22
        p, q, r = self.p, self.q, self.r
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        px, py, pz = self.px, self.py, self.pz
        vx, vy, vz = self.vx, self.vy, self.vz
        grounded = self.grounded
        hx = hy = 0.0
        sf = self.specific_force
        sin = math.sin
        sqrt = math.sqrt
        for _ in range(n):
            # rotors (exact first-order step) and rotor angles
            w0 += alpha * (wc0 - w0)
            w1 += alpha * (wc1 - w1)
            w2 += alpha * (wc2 - w2)
            w3 += alpha * (wc3 - w3)
            t0 += w0 * dt
            t1 += w1 * dt
            t2 += w2 * dt
            t3 += w3 * dt
            if t0 >= TWO_PI:
                t0 -= TWO_PI
            if t1 >= TWO_PI:
                t1 -= TWO_PI
            if t2 >= TWO_PI:
                t2 -= TWO_PI
            if t3 >= TWO_PI:
                t3 -= TWO_PI
            s0, s1, s2, s3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
            f0, f1, f2, f3 = ct * s0, ct * s1, ct * s2, ct * s3
            if harm:
                d0 = d1 = d2 = d3 = 0.0
                for k, a, ph in h0:
                    d0 += a * sin(k * t0 + ph)
                for k, a, ph in h1:
                    d1 += a * sin(k * t1 + ph)
                for k, a, ph in h2:
                    d2 += a * sin(k * t2 + ph)
                for k, a, ph in h3:
                    d3 += a * sin(k * t3 + ph)
                f0 += d0
                f1 += d1
                f2 += d2
                f3 += d3
                hx = tx0 * d0 + tx1 * d1 + tx2 * d2 + tx3 * d3
                hy = ty0 * d0 + ty1 * d1 + ty2 * d2 + ty3 * d3
            thrust = f0 + f1 + f2 + f3
            if grounded:
                if thrust <= mg:
                    sf = (0.0, 0.0, -g)
                    continue
                grounded = False
            tx = tx0 * f0 + tx1 * f1 + tx2 * f2 + tx3 * f3 + dx
            ty = ty0 * f0 + ty1 * f1 + ty2 * f2 + ty3 * f3 + dy
            tz = cm0 * s0 + cm1 * s1 + cm2 * s2 + cm3 * s3 + dz
            # Euler's equations with the gyroscopic term: J ω̇ = τ − ω × Jω
            if diag:  # principal axes (no lateral payload offset): the same equations, fewer operations
                p += dtix * (tx - q * r * jzy)
                q += dtiy * (ty - r * p * jxz)
                r += dtiz * (tz - p * q * jyx)
            else:
                hxb = j00 * p + j01 * q + j02 * r
                hyb = j10 * p + j11 * q + j12 * r
                hzb = j20 * p + j21 * q + j22 * r
                mx = tx - (q * hzb - r * hyb)
                my = ty - (r * hxb - p * hzb)
                mz = tz - (p * hyb - q * hxb)
                p += dt * (i00 * mx + i01 * my + i02 * mz)
                q += dt * (i10 * mx + i11 * my + i12 * mz)
                r += dt * (i20 * mx + i21 * my + i22 * mz)
            # attitude: q ⊗ (0, ω), renormalised
            nw = qw + h * (-qx * p - qy * q - qz * r)
            nx = qx + h * (qw * p + qy * r - qz * q)
            ny = qy + h * (qw * q + qz * p - qx * r)
            nz = qz + h * (qw * r + qx * q - qy * p)
            nn = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            qw, qx, qy, qz = nw * nn, nx * nn, ny * nn, nz * nn
            # translation: body -z thrust rotated to NED, plus gravity
            a_b = -thrust / m
            sf = (0.0, 0.0, a_b)
            vx += dt * (a_b * 2.0 * (qx * qz + qw * qy))
            vy += dt * (a_b * 2.0 * (qy * qz - qw * qx))
            vz += dt * (g + a_b * (1.0 - 2.0 * (qx * qx + qy * qy)))
            px += dt * vx
            py += dt * vy
            pz += dt * vz
            if pz >= 0.0 and vz >= 0.0:  # touchdown: rest level, yaw kept
                grounded = True
                yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
                p = q = r = 0.0
                vx = vy = vz = 0.0
                pz = 0.0
                sf = (0.0, 0.0, -g)
        self.steps += n
        self.w = [w0, w1, w2, w3]
        self.theta = [t0, t1, t2, t3]
        self.harm_torque = (hx, hy, 0.0)
        self.specific_force = sf
        self.grounded = grounded
        self.p, self.q, self.r = p, q, r
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.px, self.py, self.pz = px, py, pz
        self.vx, self.vy, self.vz = vx, vy, vz

    def state(self) -> PlantState:
        """A frozen snapshot of the true state now."""
        th = self.theta
        return PlantState(
            t_ns=self.t_ns,
            quat_wxyz=(self.qw, self.qx, self.qy, self.qz),
            rate_rad_s=(self.p, self.q, self.r),
            pos_ned_m=(self.px, self.py, self.pz),
            vel_ned_m_s=(self.vx, self.vy, self.vz),
            rotor_speed_rad_s=(self.w[0], self.w[1], self.w[2], self.w[3]),
            rotor_angle_rad=(th[0], th[1], th[2], th[3]),
            harmonic_torque_nm=self.harm_torque,
            disturbance_torque_nm=self._dist,
            specific_force_m_s2=self.specific_force,
            grounded=self.grounded,
        )
