"""Two-port hybrid parameters and Llewellyn's absolute stability against closed forms."""

import numpy as np
import pytest

from controllers.stability import hybrid_parameters, linear_model, llewellyn
from controllers.teleop import (
    FourChannelParams,
    HandImpedance,
    MasterDeviceParams,
    PositionForceParams,
    WaveVariableParams,
)

DEV = MasterDeviceParams(mass_kg=0.1, damping_Ns_per_m=0.5)
KE = 500.0
W = np.logspace(-1, 3, 3000)


def test_force_reflection_eta_is_cos_omega_t():
    for t in (0.0, 0.01, 0.1):
        m = linear_model(PositionForceParams(1.0), DEV, HandImpedance(), KE, None, t / 2, t / 2)
        res = llewellyn(hybrid_parameters(m, W))
        # h12 h21 = -kf Gs e^{-jwT}: eta = Re(kf e^{-jwT}) / kf = cos(wT) (ideal slave, Re h22 = 0)
        np.testing.assert_allclose(res.eta, np.cos(W * t), atol=1e-12)
        np.testing.assert_allclose(res.re_h11, DEV.damping_Ns_per_m, rtol=1e-12)
        assert res.absolutely_stable is (t == 0.0)  # with any delay, not absolutely stable


@pytest.mark.parametrize("t", [0.0, 0.02, 0.2, 1.0])
def test_wave_two_port_is_absolutely_stable_and_feels_the_line_stiffness(t):
    b = 10.0
    m = linear_model(WaveVariableParams(b), DEV, HandImpedance(), KE, None, t / 2, t / 2)
    res = llewellyn(hybrid_parameters(m, W))
    assert res.absolutely_stable and res.worst_eta >= 1.0 - 1e-9
    # low frequency: the tissue spring felt as 1 / (1/k_e + T1/b) plus the device's own impedance
    w = np.array([1e-3])
    zt = hybrid_parameters(m, w).transmitted_impedance(KE / (1j * w))
    k_felt = 1.0 / (1.0 / KE + (t / 2) / b)
    assert (-zt.imag * w)[0] == pytest.approx(k_felt, rel=1e-5)


def test_four_channel_transparent_without_delay_and_not_with_it():
    arch = FourChannelParams()
    ze = KE / (1j * W)
    err = {}
    for t in (0.0, 0.05):
        m = linear_model(arch, DEV, HandImpedance(), KE, None, t / 2, t / 2)
        zt = hybrid_parameters(m, W).transmitted_impedance(ze)
        err[t] = np.abs(zt / ze - 1.0)
    low = W < 0.3
    assert np.all(err[0.0][low] < 1e-3)  # transparent (Z_t = Z_e) at low frequency
    mid = (W > 5) & (W < 20)
    assert np.all(err[0.05][mid] > err[0.0][mid])  # the delay degrades transparency


def test_bad_frequencies_raise():
    m = linear_model(PositionForceParams(), DEV, HandImpedance(), KE)
    with pytest.raises(ValueError, match="omega_rad_s"):
        hybrid_parameters(m, np.array([0.0, 1.0]))


def test_wave_two_port_is_absolutely_stable_right_beside_its_line_resonances():
    """At wT = (2k + 1) pi the line's 1 + e^{-jwT} vanishes; an ideal slave's Re h22 is still exactly 0 and eta 1 (the
    textbook tanh / sech of a lossless line), so frequencies a hair beside them pass."""
    b, t = 10.0, 0.1
    m = linear_model(WaveVariableParams(b), DEV, HandImpedance(), KE, None, t / 2, t / 2)
    k = np.arange(4)
    w = np.concatenate([(2 * k + 1) * np.pi / t * (1 + 1e-7), (2 * k + 1) * np.pi / t * (1 - 1e-9), [1.0]])
    res = llewellyn(hybrid_parameters(m, w))
    assert res.absolutely_stable
    np.testing.assert_allclose(res.re_h22, 0.0, atol=1e-12)
    np.testing.assert_allclose(res.eta, 1.0, rtol=1e-9)


def test_four_channel_two_port_terminated_by_hand_and_tissue_has_the_loops_critical_root():
    """Second method for the loop's critical point: at the delay margin (T*, wc) of the loop model, the two-port
    closed by the whole hand (m_h s + b_h + k_h / s) and the tissue (b_e + k_e / s) has a root at s = j wc:
    (h11 + Z_h)(1 + h22 Z_e) - h12 h21 Z_e = 0, with the controller's c3 / c6 on the sensed hand force."""
    from controllers.stability import LinearEnvironment, delay_margin

    hand = HandImpedance(mass_kg=0.2)
    m = linear_model(FourChannelParams(), MasterDeviceParams(mass_kg=0.5, damping_Ns_per_m=2.0), hand,
                     LinearEnvironment(KE, 3.0), None)
    dm = delay_margin(m)
    assert np.isfinite(dm.critical_delay_s)
    t, wc = dm.critical_delay_s, dm.crossover_rad_s
    s = 1j * wc
    h11, h12, h21, h22 = hybrid_parameters(m.with_delays(t / 2, t / 2), np.array([wc])).arrays()
    zh = hand.mass_kg * s + hand.damping_Ns_per_m + hand.stiffness_N_per_m / s
    ze = 3.0 + KE / s
    char = (h11 + zh) * (1 + h22 * ze) - h12 * h21 * ze
    assert abs(char[0]) < 1e-9 * abs(((h11 + zh) * (1 + h22 * ze))[0])
