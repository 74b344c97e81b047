"""SITL physics against analytic results: hover, torque step, parallel axis, motor lag, harmonics spectrum."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sitl_plant.config import load_sitl_config
from sitl_plant.dynamics import (
    AirframeConfig,
    Configuration,
    InitialState,
    Mixer,
    PayloadConfig,
    Quadrotor,
    RotorHarmonic,
    mass_properties,
    mixer_matrix,
)
from sitl_plant.dynamics.rotation import euler_to_quat, quat_to_euler

AF = AirframeConfig()
W_HOVER = AF.hover_rotor_speed_rad_s


def airborne(w: float, **kw: Any) -> Quadrotor:
    plant = Quadrotor(
        AF, initial=InitialState(pos_ned_m=(0.0, 0.0, -100.0), rotor_speed_rad_s=(w,) * 4), **kw
    )
    plant.set_rotor_commands(w, w, w, w)
    return plant


def test_hover_equilibrium_mg_equals_4_ct_w2() -> None:
    assert_allclose(W_HOVER, 500.0, rtol=1e-12)
    assert_allclose(4 * AF.thrust_coeff_n_s2 * W_HOVER**2, AF.mass_kg * AF.gravity_m_s2, rtol=1e-12)
    plant = airborne(W_HOVER)
    for _ in range(2000):
        plant.step()
    s = plant.state()
    assert_allclose(s.vel_ned_m_s, (0.0, 0.0, 0.0), atol=1e-9)
    assert_allclose(s.pos_ned_m, (0.0, 0.0, -100.0), atol=1e-9)
    assert_allclose(s.specific_force_m_s2, (0.0, 0.0, -AF.gravity_m_s2), rtol=1e-12)
    assert_allclose(s.rate_rad_s, (0.0, 0.0, 0.0), atol=1e-15)


def test_hover_with_payload_needs_sqrt_mass_ratio() -> None:
    payload = PayloadConfig(mass_kg=0.145)
    w = W_HOVER * math.sqrt((AF.mass_kg + 0.145) / AF.mass_kg)
    plant = airborne(w, payload=payload)
    for _ in range(2000):
        plant.step()
    assert_allclose(plant.vz, 0.0, atol=1e-9)
    # the bare hover speed now sinks at (F/m - g)
    plant = airborne(W_HOVER, payload=payload)
    for _ in range(2000):
        plant.step()
    a = AF.gravity_m_s2 - AF.mass_kg * AF.gravity_m_s2 / (AF.mass_kg + 0.145)
    assert_allclose(plant.vz, a * 1.0, rtol=1e-9)


@pytest.mark.parametrize(
    "payload",
    [
        PayloadConfig(),
        PayloadConfig(mass_kg=0.145, offset_m=(0.05, -0.03, 0.08), inertia_kg_m2=(1e-4, 2e-4, 3e-4)),
    ],
)
def test_body_torque_step_gives_j_inverse_tau(payload: PayloadConfig) -> None:
    tau = (0.02, -0.015, 0.004)
    mp = mass_properties(AF, payload)
    w = W_HOVER * math.sqrt(mp.mass_kg / AF.mass_kg)
    plant = airborne(w, payload=payload, disturbance_torque_nm=tau)
    if payload.mass_kg > 0:
        # the offset CoM also makes the rotor lifts a torque: cancel it so only tau acts
        cx, cy, _ = mp.com_m
        thrust = 4 * AF.thrust_coeff_n_s2 * w * w
        tau_total = np.array(tau) + np.array([cy * thrust, -cx * thrust, 0.0])
    else:
        tau_total = np.array(tau)
    n = 20  # 10 ms: rates stay small, so ω × Jω is negligible
    for _ in range(n):
        plant.step()
    expected = np.linalg.solve(np.array(mp.inertia_kg_m2), tau_total) * n * plant.dt_s
    assert_allclose(plant.state().rate_rad_s, expected, rtol=1e-4)


def test_parallel_axis_theorem() -> None:
    o = np.array([0.05, -0.03, 0.08])
    p = PayloadConfig(mass_kg=0.145, offset_m=(0.05, -0.03, 0.08), inertia_kg_m2=(1e-4, 2e-4, 3e-4))
    mp = mass_properties(AF, p)
    m0, m1 = AF.mass_kg, 0.145
    c = m1 * o / (m0 + m1)
    assert_allclose(mp.com_m, c, rtol=1e-12)

    def steiner(m: float, d: np.ndarray) -> np.ndarray:
        return m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))

    expected = np.diag(AF.inertia_kg_m2) + np.diag(p.inertia_kg_m2) + steiner(m0, -c) + steiner(m1, o - c)
    assert_allclose(np.array(mp.inertia_kg_m2), expected, rtol=1e-12, atol=1e-15)
    # a point mass on the z axis adds m0 m1/(m0+m1) d² to Jx and Jy, nothing to Jz
    mp_z = mass_properties(AF, PayloadConfig(mass_kg=0.145, offset_m=(0.0, 0.0, 0.1)))
    red = m0 * m1 / (m0 + m1) * 0.01
    assert_allclose(
        np.diag(mp_z.inertia_kg_m2), np.array(AF.inertia_kg_m2) + np.array([red, red, 0.0]), rtol=1e-12
    )


def test_motor_step_response_time_constant() -> None:
    plant = airborne(400.0)
    plant.set_rotor_commands(500.0, 500.0, 500.0, 500.0)
    tm = AF.motor_time_constant_s
    t, w = [0.0], [400.0]
    for _ in range(int(0.5 / plant.dt_s)):
        plant.step()
        t.append(plant.t_ns * 1e-9)
        w.append(plant.w[0])
    t_arr, w_arr = np.array(t), np.array(w)
    assert_allclose(w_arr, 500.0 - 100.0 * np.exp(-t_arr / tm), rtol=1e-12)
    t63 = t_arr[np.argmax(w_arr >= 400.0 + 100.0 * (1 - math.exp(-1)))]
    assert abs(t63 - tm) <= plant.dt_s
    # speed limits
    plant.set_rotor_commands(2000.0, -5.0, 900.0, 0.0)
    assert plant.w_cmd == [900.0, 0.0, 900.0, 0.0]


def _amplitude_at(x: np.ndarray, t: np.ndarray, w: float) -> float:
    """Least-squares amplitude of a sinusoid at w in x (with an offset and a trend)."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), t])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return float(math.hypot(coef[0], coef[1]))


def _peak_frequency(x: np.ndarray, dt: float, lo: float) -> float:
    x = (x - np.polyval(np.polyfit(np.arange(len(x)), x, 1), np.arange(len(x)))) * np.hanning(len(x))
    spec = np.abs(np.fft.rfft(x, 8 * len(x)))
    freqs = 2 * np.pi * np.fft.rfftfreq(8 * len(x), dt)
    spec[freqs < lo] = 0.0
    return float(freqs[np.argmax(spec)])


@pytest.mark.parametrize("w", [500.0, 450.0])
def test_open_loop_rate_spectrum_peaks_at_k_times_rotor_speed(w: float) -> None:
    a1, a2 = 0.1, 0.05
    harm = [
        RotorHarmonic(2, 1, a1, 0.0),
        RotorHarmonic(4, 1, a1, math.pi),
        RotorHarmonic(1, 2, a2, 0.3),
        RotorHarmonic(3, 2, a2, 0.3 + math.pi),
    ]
    plant = airborne(w, harmonics=harm)
    n = int(2.0 / plant.dt_s)
    p, q = np.empty(n), np.empty(n)
    t = np.empty(n)
    for i in range(n):
        plant.step()
        t[i] = plant.t_ns * 1e-9
        p[i], q[i] = plant.p, plant.q
    r, jx, jy = AF.arm_length_m, AF.inertia_kg_m2[0], AF.inertia_kg_m2[1]

    def discrete(x: float) -> float:  # a sampled sinusoid summed at step dt: gain (x/2)/sin(x/2), x = ω dt
        return (x / 2) / math.sin(x / 2)

    dt = plant.dt_s
    # roll: rotors 2 and 4 beat at ϖ: τx = -2 r A1 sin(θ); rate amplitude 2 r A1 / (Jx ϖ)
    assert_allclose(_amplitude_at(p, t, w), 2 * r * a1 / (jx * w) * discrete(w * dt), rtol=2e-3)
    # pitch: rotors 1 and 3 at 2ϖ
    assert_allclose(_amplitude_at(q, t, 2 * w), 2 * r * a2 / (jy * 2 * w) * discrete(2 * w * dt), rtol=2e-3)
    assert_allclose(_peak_frequency(p, plant.dt_s, 100.0), w, rtol=0.005)
    assert_allclose(_peak_frequency(q, plant.dt_s, 100.0), 2 * w, rtol=0.005)
    # nothing at the other rotor speed
    other = 950.0 if w == 450.0 else 470.0
    assert _amplitude_at(p, t, other) < 0.05 * 2 * r * a1 / (jx * w)


def test_no_harmonics_is_the_empty_list() -> None:
    plant = airborne(W_HOVER)
    for _ in range(200):
        plant.step()
    assert plant.state().harmonic_torque_nm == (0.0, 0.0, 0.0)
    assert_allclose(plant.state().rate_rad_s, (0.0, 0.0, 0.0), atol=0.0)


def test_ground_rest_lift_off_and_landing() -> None:
    plant = Quadrotor(AF)
    for _ in range(1000):
        plant.step()
    s = plant.state()
    assert s.grounded and s.pos_ned_m == (0.0, 0.0, 0.0)
    assert_allclose(s.specific_force_m_s2, (0.0, 0.0, -AF.gravity_m_s2), rtol=1e-12)
    w_up = W_HOVER * 1.1
    plant.set_rotor_commands(w_up, w_up, w_up, w_up)
    for _ in range(2000):
        plant.step()
    assert not plant.grounded and plant.pz < -0.1
    plant.set_rotor_commands(0.0, 0.0, 0.0, 0.0)
    for _ in range(10000):
        plant.step()
        if plant.grounded:
            break
    s = plant.state()
    assert s.grounded
    assert_allclose(s.vel_ned_m_s, (0.0, 0.0, 0.0), atol=0.0)
    assert_allclose(s.pos_ned_m[2], 0.0, atol=0.0)


def test_constant_yaw_rate_integrates_the_quaternion() -> None:
    plant = Quadrotor(AF, initial=InitialState(pos_ned_m=(0, 0, -100), rate_rad_s=(0.0, 0.0, 0.7)))
    w = W_HOVER
    plant.w = [w] * 4
    plant.set_rotor_commands(w, w, w, w)
    for _ in range(1000):
        plant.step()
    roll, pitch, yaw = quat_to_euler(*plant.state().quat_wxyz)
    assert_allclose((roll, pitch, yaw), (0.0, 0.0, 0.7 * 0.5), atol=1e-9)


def test_torque_free_tumble_conserves_momentum_and_energy() -> None:
    af = AirframeConfig(inertia_kg_m2=(0.03, 0.05, 0.04))
    plant = Quadrotor(af, initial=InitialState(pos_ned_m=(0, 0, -1e6), rate_rad_s=(1.0, 0.2, 0.5)))
    j = np.array(af.inertia_kg_m2)

    def invariants() -> tuple[float, float]:
        w = np.array([plant.p, plant.q, plant.r])
        return float(np.linalg.norm(j * w)), float(0.5 * w @ (j * w))

    h0, e0 = invariants()
    for _ in range(2000):
        plant.step()
    h1, e1 = invariants()
    assert_allclose((h1, e1), (h0, e0), rtol=2e-3)
    assert abs(plant.q - 0.2) > 1e-3  # the gyroscopic term really moved the intermediate axis


@pytest.mark.parametrize("configuration", [Configuration.PLUS, Configuration.X])
def test_mixer_round_trip_and_saturation(configuration: Configuration) -> None:
    af = AirframeConfig(configuration=configuration)
    h = mixer_matrix(af)
    if configuration is Configuration.PLUS:
        r, k = af.arm_length_m, af.torque_to_thrust_m
        eq3 = np.array([[1, 1, 1, 1], [0, -r, 0, r], [r, 0, -r, 0], [k, -k, k, -k]], dtype=float)
        assert_allclose(h, eq3, rtol=0, atol=1e-15)
    mixer = Mixer(af)
    wrench = (14.0, 0.3, -0.2, 0.05)
    cmd = mixer.mix(*wrench)
    assert not cmd.saturated
    f = af.thrust_coeff_n_s2 * np.array(cmd.rotor_speed_rad_s) ** 2
    assert_allclose(h @ f, wrench, rtol=1e-9, atol=1e-12)
    big = mixer.mix(60.0, 5.0, 0.0, 0.0)
    assert big.saturated
    assert max(big.rotor_speed_rad_s) <= af.rotor_speed_max_rad_s + 1e-9
    assert min(big.rotor_speed_rad_s) >= 0.0


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-3.0, 3.0),
    st.floats(-1.5, 1.5),
    st.floats(-3.0, 3.0),
)
def test_euler_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = euler_to_quat(roll, pitch, yaw)
    assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-12)
    assert_allclose(quat_to_euler(*q), (roll, pitch, yaw), atol=1e-9)


def test_airframe_files_match_the_agreement(tmp_path: object) -> None:
    q = load_sitl_config("configs/airframes/qball_x4.toml")
    a = q.airframe
    assert_allclose(
        (a.mass_kg, *a.inertia_kg_m2, a.arm_length_m, a.torque_to_thrust_m, a.rotor_speed_max_rad_s),
        (1.4, 0.03, 0.03, 0.04, 0.2, 0.016, 900.0),
        rtol=1e-12,
    )
    assert_allclose(a.thrust_coeff_n_s2, 1.4 * 9.80665 / (4 * 500.0**2), rtol=1e-12)
    assert_allclose(a.motor_time_constant_s, 1 / 15, rtol=1e-9)
    assert a.configuration is Configuration.PLUS and q.harmonics == ()
    s = q.actuator
    assert (s.roll_torque_max_nm, s.pitch_torque_max_nm, s.yaw_torque_max_nm, s.thrust_max_n) == (
        1,
        1,
        0.2,
        40,
    )
    v = load_sitl_config("configs/airframes/vibration.toml")
    assert v.airframe.motor_time_constant_s == 0.01
    assert [h.amplitude_n for h in v.harmonics] == [0.1] * 4
    assert_allclose(v.airframe.hover_rotor_speed_rad_s, 500.0, rtol=1e-12)


def test_bad_config_values_name_the_field(tmp_path: pytest.TempPathFactory) -> None:
    from asd_mav.errors import ConfigError

    path = tmp_path / "bad.toml"  # type: ignore[operator]
    path.write_text("[airframe]\nmass_kg = -1.0\n")
    with pytest.raises(ConfigError, match=r"bad.toml: airframe.mass_kg"):
        load_sitl_config(path)
    path.write_text("[[harmonics]]\nrotor = 5\norder = 1\namplitude_n = 0.1\n")
    with pytest.raises(ConfigError, match=r"harmonics\[0\].rotor"):
        load_sitl_config(path)
    with pytest.raises(ValueError, match="physics_hz"):
        Quadrotor(AF, physics_hz=3000)


def _trajectory(plant: Quadrotor, steps: int) -> list[tuple[float, ...]]:
    out = []
    for k in range(steps):
        w = W_HOVER * (1.02 + 0.01 * math.sin(k / 50))
        plant.set_rotor_commands(w, 0.99 * w, w, 1.01 * w)
        plant.step()
        s = plant.state()
        out.append((*s.quat_wxyz, *s.rate_rad_s, *s.pos_ned_m, *s.vel_ned_m_s, *s.rotor_speed_rad_s))
    return out


def test_reconfigure_takes_the_new_constants_and_keeps_the_state() -> None:
    """A plant reconfigured flies exactly as one built with that configuration (bit for bit), and one
    reconfigured mid-flight to its own configuration flies on as if nothing happened."""
    heavy = PayloadConfig(mass_kg=0.3, offset_m=(0.02, -0.01, 0.0))
    harm = tuple(RotorHarmonic(i, 1, 0.4, i * 0.5) for i in (1, 2, 3, 4))
    af2 = AirframeConfig(inertia_kg_m2=(0.02, 0.025, 0.04))
    changed = Quadrotor(AF)
    changed.reconfigure(af2, heavy, harm)
    built = Quadrotor(af2, payload=heavy, harmonics=harm)
    assert _trajectory(changed, 400) == _trajectory(built, 400)
    assert changed.mass == built.mass
    a, b = airborne(W_HOVER), airborne(W_HOVER)
    _trajectory(a, 300), _trajectory(b, 300)
    a.reconfigure(a.airframe, a.payload, a.harmonics)
    assert a.t_us == b.t_us == 300 * a.dt_us
    assert _trajectory(a, 300) == _trajectory(b, 300)
