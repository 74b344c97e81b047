"""Q filters, eq. (42), prewarped Tustin (Fig. 6), observer vs transfer form (design level), config errors."""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest

from asd_mav.design.config import load_controller_config
from asd_mav.design.discretize import (
    DiscreteMethod,
    discretize,
    discretize_observer,
    fig6_data,
    freqresp,
    prewarped_tustin_scale,
    q2_at_omega0,
    tustin_substitute,
)
from asd_mav.design.filters import (
    FilterSpec,
    observer_form,
    one_minus_q_tf,
    pi_gains,
    q_polys,
    simulate_observer_form,
    transfer_form,
)
from asd_mav.design.procedure import design
from asd_mav.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
GRID = (0.006, 0.004, 0.002, 0.001)
IMPROVED = FilterSpec(epsilon_s=1.0, omega0_rad_s=500.0, q=100.0)
ORIGINAL = FilterSpec(epsilon_s=1.0)
F16_A0 = [
    [-0.322, 0.064, 0.0364, -0.9917],
    [0.0, 0.0, 1.0, 0.0393],
    [-30.649, 0.0, -3.6784, 0.6646],
    [8.5395, 0.0, -0.0254, -0.4764],
]
F16_B = [[0.0, 0.0], [0.0, 0.0], [-0.7331, 0.1315], [-0.0319, -0.0620]]


def test_eq42_one_minus_q() -> None:
    """eq. (42): 1 − Q = 1 − (1/(s+1) + 5s/(s² + 5s + 250000)) for ε = 1, ω0 = 500, q = 100."""
    g0 = one_minus_q_tf(IMPROVED)
    for s in (0.3j, 1.0 + 2.0j, 480.0j, 500.0j, 2000.0j):
        ref = 1.0 - (1.0 / (s + 1.0) + 5.0 * s / (s * s + 5.0 * s + 250000.0))
        np.testing.assert_allclose(complex(np.squeeze(g0(s))), ref, rtol=1e-12, atol=1e-15)
    _num, den = q_polys(IMPROVED)
    np.testing.assert_allclose(den, np.polymul([1.0, 1.0], [1.0, 5.0, 250000.0]), rtol=1e-15, atol=0)


def test_improved_filter_is_tens_of_db_below_original_at_omega0() -> None:
    """|1 − Q(jω0)|: original (Q1 only) ≈ 0 dB, improved ≈ −54 dB; off-centre (470 rad/s) almost no gain."""
    w0 = 500.0
    orig = abs(complex(np.squeeze(one_minus_q_tf(ORIGINAL)(1j * w0))))
    impr = abs(complex(np.squeeze(one_minus_q_tf(IMPROVED)(1j * w0))))
    gain_db = 20 * math.log10(orig / impr)
    assert gain_db > 40.0
    np.testing.assert_allclose(impr, 1.0 / abs(1.0 + 1j * w0), rtol=1e-9, atol=0)  # = |Q1(jω0)|
    off = abs(complex(np.squeeze(one_minus_q_tf(IMPROVED)(1j * 470.0))))
    assert 20 * math.log10(orig / off) < 1.0


@pytest.mark.parametrize("period", GRID)
def test_prewarped_q2_is_exact_at_omega0_and_plain_tustin_is_not(period: float) -> None:
    """Discrete Q2(e^{jω0T}) = 1 (unit gain, zero phase) with prewarping, for every T0 of the grid."""
    pre = q2_at_omega0(IMPROVED, period, DiscreteMethod.TUSTIN_PREWARP)
    np.testing.assert_allclose(pre, 1.0 + 0.0j, rtol=0, atol=1e-9)
    plain = q2_at_omega0(IMPROVED, period, DiscreteMethod.TUSTIN)
    assert abs(plain - 1.0) > 0.05


@pytest.mark.parametrize("period", GRID)
def test_python_control_prewarp_matches_the_bilinear_map(period: float) -> None:
    """python-control's prewarped Tustin equals s = (ω0/tan(ω0T/2))(z−1)/(z+1) applied by hand (1e-9)."""
    w0 = 500.0
    bw = w0 / 100.0
    zn, zd = tustin_substitute([bw, 0.0], [1.0, bw, w0 * w0], prewarped_tustin_scale(w0, period))
    d = discretize(control.tf([bw, 0.0], [1.0, bw, w0 * w0]), period, DiscreteMethod.TUSTIN_PREWARP, w0)
    num = np.squeeze(d.num[0][0]) / d.den[0][0][0]
    den = np.squeeze(d.den[0][0]) / d.den[0][0][0]
    np.testing.assert_allclose(num, zn, rtol=0, atol=1e-9)
    np.testing.assert_allclose(den, zd, rtol=0, atol=1e-9)
    # and plain Tustin is the same map with scale 2/T
    zn2, zd2 = tustin_substitute([bw, 0.0], [1.0, bw, w0 * w0], 2.0 / period)
    d2 = discretize(control.tf([bw, 0.0], [1.0, bw, w0 * w0]), period, DiscreteMethod.TUSTIN)
    np.testing.assert_allclose(np.squeeze(d2.den[0][0]) / d2.den[0][0][0], zd2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.squeeze(d2.num[0][0]) / d2.den[0][0][0], zn2, rtol=0, atol=1e-9)


def test_fig6_data_prewarped_notch_stays_at_omega0() -> None:
    """Fig. 6: the prewarped 1 − Q keeps its notch depth at ω0 for every T0; plain Tustin loses it."""
    data = fig6_data(IMPROVED, GRID, omegas_rad_s=[1.0, 500.0])
    cont = abs(data.continuous[1])
    for i, _t in enumerate(GRID):
        np.testing.assert_allclose(abs(data.prewarped[i][1]), cont, rtol=0.15, atol=0)
        assert abs(data.tustin[i][1]) > 10 * cont
    # plain Tustin of the continuous value at low frequency is close for the small periods
    np.testing.assert_allclose(abs(data.tustin[-1][0]), abs(data.continuous[0]), rtol=1e-3, atol=0)


def test_freqresp_continuous_and_discrete() -> None:
    g = control.tf([1.0], [1.0, 1.0])
    np.testing.assert_allclose(freqresp(g, [2.0])[0], 1.0 / (1.0 + 2.0j), rtol=1e-12, atol=0)
    gd = control.sample_system(g, 0.01, method="tustin")
    z = np.exp(2.0j * 0.01)
    np.testing.assert_allclose(
        freqresp(gd, [2.0])[0], 0.01 * (z + 1) / ((2 + 0.01) * z - (2 - 0.01)), rtol=1e-9, atol=0
    )


@pytest.mark.parametrize("method", [DiscreteMethod.TUSTIN, DiscreteMethod.TUSTIN_PREWARP])
def test_observer_form_equals_transfer_form_mimo(method: DiscreteMethod) -> None:
    """F-16 (m = 2, Λ ≠ αI) with Q1 + Q2: the discrete observer form equals the discrete transfer form."""
    d = design(F16_A0, F16_B, eigenvalues=[-1.0, -2.0, -3.0, -4.0])
    spec = FilterSpec(epsilon_s=0.2, omega0_rad_s=300.0, q=50.0)
    period = 0.002
    warp = 300.0 if method is DiscreteMethod.TUSTIN_PREWARP else None
    obs = discretize_observer(observer_form(d, spec), period, method, warp)
    law = discretize(transfer_form(d, spec), period, method, warp)
    rng = np.random.default_rng(7)
    y = rng.normal(size=(400, 2))
    u_obs = simulate_observer_form(obs, y)
    u_tf = np.asarray(control.forced_response(law, T=np.arange(400) * period, U=y.T).outputs).T
    np.testing.assert_allclose(u_obs, u_tf, rtol=0, atol=1e-9 * float(np.max(np.abs(u_tf))))
    assert float(np.max(np.abs(u_tf))) > 1.0


def test_continuous_transfer_form_is_the_pi_law() -> None:
    """With Q1 the continuous transfer form is u = −(kp + ki/s) y (eq. (31))."""
    d = design(F16_A0, F16_B, eigenvalues=[-1.0, -2.0, -3.0, -4.0])
    g = pi_gains(d, 0.2)
    law = transfer_form(d, FilterSpec(0.2))
    s = 0.4 + 2.0j
    np.testing.assert_allclose(law(s), -(g.kp + g.ki / s), rtol=1e-9, atol=0)


def test_filter_spec_validation() -> None:
    for kwargs, field in (
        ({"epsilon_s": 0.0}, "epsilon_s"),
        ({"epsilon_s": 1.0, "q": 0.0}, "q"),
        ({"epsilon_s": 1.0, "omega0_rad_s": -5.0}, "omega0_rad_s"),
        ({"epsilon_s": 1.0, "harmonics": (0,)}, "harmonics"),
    ):
        with pytest.raises(ConfigError, match=field):
            FilterSpec(**kwargs)  # type: ignore[arg-type]
    two = FilterSpec(1.0, 500.0, 100.0, (1, 2))
    assert two.bandpass_frequencies_rad_s == (500.0, 1000.0)
    q = complex(np.squeeze(control.tf(*q_polys(two))(1000.0j)))
    s = 1000.0j  # the second band-pass is exactly 1 at 2ω0
    ref = 1.0 / (s + 1.0) + 5.0 * s / (s * s + 5.0 * s + 250000.0) + 10.0 * s / (s * s + 10.0 * s + 1e6)
    np.testing.assert_allclose(q, ref, rtol=1e-9, atol=0)
    np.testing.assert_allclose(10.0 * s / (s * s + 10.0 * s + 1e6), 1.0, rtol=1e-12, atol=0)


def test_configs_load_and_match_the_papers() -> None:
    q = load_controller_config(ROOT / "configs" / "qball_x4.toml")
    assert q.filter.epsilon_s == 0.2 and q.airframe.inertia_kg_m2 == (0.03, 0.03, 0.04)
    v = load_controller_config(ROOT / "configs" / "vibration.toml")
    assert v.filter.epsilon_s == 1.0 and v.discrete.analysis_periods_s == GRID


QBALL = (ROOT / "configs" / "qball_x4.toml").read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("epsilon_s = 0.2", "epsilon_s = 0.0", "filter.epsilon_s"),
        ("epsilon_s = 0.2", "epsilon_s = -1.0", "filter.epsilon_s"),
        ("q = 100.0", "q = 0.0", "filter.q"),
        ("omega0_rad_s = 500.0", "omega0_rad_s = 1600.0", "filter.omega0_rad_s"),
        ("analysis_periods_s = [0.006, 0.004, 0.002, 0.001]", "analysis_periods_s = [0.007]", "omega0_rad_s"),
        ('method = "tustin"', 'method = "tustin"\nloop_period_s = 0.002', "discrete.loop_period_s"),
        ("epsilon_s = 0.2", "", "filter.epsilon_s"),
        ("inertia_kg_m2 = [0.03, 0.03, 0.04]", "inertia_kg_m2 = [0.03, 0.03]", "airframe.inertia_kg_m2"),
        ("gains = [-3.0, -4.2, -0.26666666666666666]", "gains = [-3.0, -4.2]", "actuator_design.gains"),
        ("gains = [-3.0, -4.2, -0.26666666666666666]", "gains = [3.0, -4.2, -0.3]", "actuator_design"),
        ('model = "actuator_lag"', 'model = "banana"', "actuator_design.model"),
        ("bandwidth_rad_s = 15.0", "bandwidth_rad_s = -15.0", "actuator_design.bandwidth_rad_s"),
        ("eigenvalues = [-3.0, -17.0]", "eigenvalues = [-3.0, 17.0]", "rates_design.eigenvalues"),
    ],
)
def test_config_errors_name_field_and_file(tmp_path: Path, old: str, new: str, field: str) -> None:
    assert old in QBALL
    path = tmp_path / "bad.toml"
    path.write_text(QBALL.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_controller_config(path)
    msg = str(info.value)
    assert str(path) in msg
    assert field in msg


def test_the_flown_loop_period_is_checked_against_the_band_pass() -> None:
    """The period the companion flies (not a second copy in the controller file) must put Nyquist above ω0:
    at 0.007 s (π/T = 449 rad/s < 500) bandpass and tracked are refused naming the period; pi has no
    band-pass and builds."""
    from asd_mav.control import ControlLimits, OutputMode, build_controller

    cfg = load_controller_config(ROOT / "configs" / "qball_x4.toml")
    for kind in ("bandpass", "tracked"):
        with pytest.raises(ConfigError, match=r"loop_period_s.*Nyquist"):
            build_controller(
                cfg, kind=kind, output=OutputMode.ACTUATOR, loop_period_s=0.007, limits=ControlLimits()
            )
    lim = ControlLimits()
    ctl = build_controller(cfg, kind="pi", output=OutputMode.ACTUATOR, loop_period_s=0.007, limits=lim)
    assert ctl.period_s == 0.007  # type: ignore[attr-defined]


def test_observer_form_with_clipping_does_not_wind_up() -> None:
    """Clipped u, y = 1 for 3 s then y = −0.3: the observer form (primary model fed the applied u) leaves the
    negative limit at once; the transfer form's integrator, clipped at its output, is wound up and stays."""
    d = design([[0, 1, 0], [0, 0, 1], [0, 0, -15]], [0, 0, 15], K=[-3.0, -4.2, -4.0 / 15.0])
    spec = FilterSpec(epsilon_s=0.2)
    period, limit = 0.002, 2.0
    obs = discretize_observer(observer_form(d, spec), period, DiscreteMethod.TUSTIN)
    y = np.concatenate([np.full(1500, 1.0), np.full(500, -0.3)]).reshape(-1, 1)
    u_obs = simulate_observer_form(obs, y, u_limit=limit).ravel()
    assert np.all(u_obs[:1500] <= -limit + 1e-12)  # saturated while y = 1
    assert np.all(u_obs[1500:] > -limit + 0.1)  # off the negative limit from the first sample
    law = discretize(transfer_form(d, spec), period, DiscreteMethod.TUSTIN)
    u_tf = np.asarray(control.forced_response(law, T=np.arange(2000) * period, U=y.T).outputs).ravel()
    assert np.all(np.clip(u_tf, -limit, limit)[1500:] <= -limit + 1e-12)  # wound up: still at −limit
