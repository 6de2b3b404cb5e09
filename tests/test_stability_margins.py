"""Critical delay and gain: closed forms, Nyquist counts, Pade convergence, sampled margins."""

import math
import warnings

import control as ct
import numpy as np
import pytest
from scipy.optimize import brentq

from controllers.stability import (
    critical_gain,
    critical_gain_pade,
    delay_margin,
    delay_margin_nyquist,
    delay_margin_pade,
    linear_model,
    multi_axis_critical_delay,
    nyquist_stability,
    sampled_margins,
)
from controllers.teleop import (
    HandImpedance,
    MasterDeviceParams,
    PositionForceParams,
    TimeDomainPassivityParams,
)

M, B, KE = 0.5, 2.0, 500.0
DEV = MasterDeviceParams(mass_kg=M, damping_Ns_per_m=B)


def t_star_closed_form(m, b, k):
    wc = math.sqrt((-(b**2) + math.sqrt(b**4 + 4 * m**2 * k**2)) / (2 * m**2))
    return math.atan(b / (m * wc)) / wc


def pf_model(k=KE, kf=1.0, delay=0.0):
    return linear_model(PositionForceParams(kf), DEV, HandImpedance.absent(), k, None, delay / 2, delay / 2)


def test_exact_delay_margin_two_ways_against_closed_form():
    t = t_star_closed_form(M, B, KE)
    assert t == pytest.approx(4.01e-3, abs=5e-6)
    pm = delay_margin(pf_model())
    ny = delay_margin_nyquist(pf_model())
    assert pm.critical_delay_s == pytest.approx(t, rel=1e-9)
    assert ny.critical_delay_s == pytest.approx(t, rel=1e-6)
    assert pm.crossover_rad_s == pytest.approx(
        math.sqrt((-(B**2) + math.sqrt(B**4 + 4 * M**2 * KE**2)) / (2 * M**2))
    )


def test_delay_margin_refuses_a_crossover_without_a_finite_phase_margin(monkeypatch):
    """An overflow in python-control's phase at a crossover (NaN margin) must not drop that crossover silently
    (the critical delay would come out too long): delay_margin raises instead."""
    real = ct.stability_margins

    def overflowed(sys, returnall=False):
        gm, pm, sm, wpc, wgc, wms = real(sys, returnall=returnall)
        return gm, np.full_like(np.asarray(pm, dtype=float), np.nan), sm, wpc, wgc, wms

    assert math.isfinite(delay_margin(pf_model()).critical_delay_s)
    monkeypatch.setattr(ct, "stability_margins", overflowed)
    with pytest.raises(ArithmeticError, match="without a finite phase margin"):
        delay_margin(pf_model())


def test_nyquist_count_changes_at_the_critical_delay_and_matches_python_control():
    t = t_star_closed_form(M, B, KE)
    assert nyquist_stability(pf_model(), 0.99 * t).stable
    r = nyquist_stability(pf_model(), 1.01 * t)
    assert not r.stable and r.closed_loop_unstable_poles == 2  # a complex pair crossed
    assert isinstance(r.frd, ct.FrequencyResponseData)
    # second method: python-control's own count on an FRD of a loop without imaginary-axis poles
    l0 = ct.tf([20.0], [0.05, 1.05, 1.0])
    w = np.logspace(-3, 4, 200000)
    for delay in (0.0, 0.05, 0.1, 0.5):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            count = ct.nyquist_response(ct.frd(l0(1j * w) * np.exp(-1j * w * delay), w)).count
        assert nyquist_stability(l0, delay).encirclements == count


def test_critical_gain_against_closed_form():
    # m s^2 + b s + g K e^{-sT} = 0 has a root jw where wT = atan(b / (m w)) and g K = w sqrt(m^2 w^2 + b^2)
    for delay in (0.002, 0.01, 0.03):
        w = brentq(lambda x, t=delay: x * t - math.atan(B / (M * x)), 1e-6, math.pi / delay)
        g_closed = w * math.sqrt(M**2 * w**2 + B**2) / KE
        exact = critical_gain(pf_model(delay=delay))
        assert exact.critical_gain_factor == pytest.approx(g_closed, rel=1e-8)
        assert exact.phase_crossover_rad_s == pytest.approx(w, rel=1e-8)
        pade = critical_gain_pade(pf_model(delay=delay), 6)
        assert pade.critical_gain_factor == pytest.approx(g_closed, rel=1e-4)
        # the critical gain at delay T and the critical delay at that gain describe one boundary
        assert delay_margin(pf_model(kf=g_closed)).critical_delay_s == pytest.approx(delay, rel=1e-6)


def test_pade_converges_to_the_exact_delay_margin():
    # L0 = K / s: phase margin 90 deg at w = K, T* = pi / (2K) exactly. Pade 1: 2 atan(wT/2) = pi/2 gives
    # T = 2/K (+27 %); Pade 2: x^2 + 6x - 12 = 0 for x = wT gives +0.75 % (teleop notes).
    k = 50.0
    l0 = ct.tf([k], [1.0, 0.0])
    exact = math.pi / (2 * k)
    assert delay_margin(l0).critical_delay_s == pytest.approx(exact, rel=1e-9)
    errors = []
    for order in range(1, 7):
        p = delay_margin_pade(l0, order)
        assert p.relative_error == pytest.approx((p.critical_delay_s - exact) / exact, rel=1e-9)
        errors.append(abs(p.relative_error))
    assert delay_margin_pade(l0, 1).critical_delay_s == pytest.approx(2.0 / k, rel=1e-6)
    x2 = (-6 + math.sqrt(84)) / 2
    assert delay_margin_pade(l0, 2).critical_delay_s == pytest.approx(x2 / k, rel=1e-6)
    assert errors[0] == pytest.approx(4 / math.pi - 1, rel=1e-5)
    assert all(a > b for a, b in zip(errors[:4], errors[1:5], strict=True))  # decreasing until the floor
    assert errors[4] < 1e-6 and errors[5] < 1e-6  # orders 5-6 essentially exact
    # Pade overestimates the critical delay
    assert all(delay_margin_pade(l0, n).critical_delay_s > exact for n in (1, 2, 3))


def test_pade_on_the_force_reflection_loop():
    errors = [abs(delay_margin_pade(pf_model(), n).relative_error) for n in range(1, 7)]
    assert errors[0] > errors[1] > errors[2]
    assert max(errors[4:]) < 1e-6


def test_sampled_margin_approaches_continuous_minus_hold_and_slave_step():
    t = t_star_closed_form(M, B, KE)
    for dt in (1e-4, 2e-4):
        sm = sampled_margins(pf_model(), dt)
        assert sm.critical_delay_s == pytest.approx(t - 1.5 * dt, abs=0.02 * dt)
        assert isinstance(sm.loop, ct.TransferFunction) and sm.loop.dt == dt


def test_sampled_gain_margin_against_pole_check():
    dt, n = 1e-3, 2
    sm = sampled_margins(pf_model(), dt, delay_samples=n)
    g = sm.gain_margin
    assert 1.0 < g < 2.0
    ld = pf_model().loop_discrete_ss(dt) * ct.ss(ct.tf([1.0], [1.0, 0.0, 0.0], dt))

    def stable(gain):
        return bool(np.all(np.abs(ct.feedback(gain * ld, 1).poles()) < 1.0))

    assert stable(0.999 * g) and not stable(1.001 * g)


def test_multi_axis_critical_delay_is_set_by_the_largest_eigenvalue():
    k = [[400.0, 100.0], [100.0, 400.0]]  # eigenvalues 300 and 500 N/m
    t, per_axis = multi_axis_critical_delay(lambda ke: pf_model(k=ke), k)
    assert t == pytest.approx(t_star_closed_form(M, B, 500.0), rel=1e-9)
    assert per_axis[0] == pytest.approx(t_star_closed_form(M, B, 300.0), rel=1e-9)


def test_bad_inputs_raise_naming_them():
    with pytest.raises(ValueError, match="order"):
        delay_margin_pade(pf_model(), 0)
    with pytest.raises(ValueError, match="delay_s"):
        nyquist_stability(pf_model(), -1e-3)
    with pytest.raises(ValueError, match="forward_delay_s"):
        linear_model(PositionForceParams(), DEV, HandImpedance(), KE, None, -1e-3, 0.0)
    with pytest.raises(TypeError, match="time varying"):
        linear_model(TimeDomainPassivityParams(), DEV, HandImpedance(), KE)
    with pytest.raises(ValueError, match="dt_s"):
        sampled_margins(pf_model(), 0.0)
    with pytest.raises(ValueError, match="stiffness_N_per_m"):
        linear_model(PositionForceParams(), DEV, HandImpedance(), -5.0)


def test_linearised_stiffness_is_the_local_slope():
    x = np.linspace(0.0, 0.02, 41)
    f = 200.0 * x + 3e4 * x**2  # dF/dx = 200 + 6e4 x
    from controllers.stability import linearise_stiffness

    assert linearise_stiffness(x, f, 0.01) == pytest.approx(200.0 + 6e4 * 0.01, rel=1e-2)
    with pytest.raises(ValueError, match="operating_point_m"):
        linearise_stiffness(x, f, 0.05)


def test_wave_model_is_stable_for_any_delay():
    from controllers.stability import LinearEnvironment
    from controllers.teleop import WaveVariableParams

    dev = MasterDeviceParams(mass_kg=0.1, damping_Ns_per_m=0.5)
    for t in (0.0, 0.01, 0.3, 2.0):
        model = linear_model(
            WaveVariableParams(10.0), dev, HandImpedance(), LinearEnvironment(500.0, 1.0), None, t, t
        )
        assert nyquist_stability(model).stable
        assert delay_margin(model).critical_delay_s == math.inf


def test_nyquist_margin_finds_the_first_loss_of_stability_when_windows_follow():
    """L0 = 0.6 s / ((s^2 + 0.4 s + 1)(s + 1)) crosses |L0| = 1 twice, and stability in T is not monotone:
    unstable windows alternate with stable ones. Both exact methods give the first loss of stability. A
    high-order Pade closed loop confirms it: stable at 0.99 T*, unstable at 1.01 T*."""
    s = ct.tf("s")
    loop = 0.6 * s / ((s**2 + 0.4 * s + 1) * (s + 1))
    t_pm = delay_margin(loop).critical_delay_s
    t_nyq = delay_margin_nyquist(loop).critical_delay_s
    assert t_nyq == pytest.approx(t_pm, rel=1e-6)

    def pade_stable(t):
        num, den = ct.pade(t, 12)
        return bool(np.all(ct.feedback(loop * ct.tf(num, den), 1).poles().real < 0))

    assert pade_stable(0.99 * t_pm) and not pade_stable(1.01 * t_pm)


def test_sampled_phase_margin_is_negative_where_the_loop_is_unstable():
    """Beyond the critical round trip (2.5 samples here) the phase margin is negative, as the gain margin
    below one says; within it, positive."""
    sm = sampled_margins(pf_model(), 1e-3)
    n_star = sm.critical_delay_samples
    for n in (2, 3):
        m = sampled_margins(pf_model(), 1e-3, delay_samples=n)
        assert (m.phase_margin_deg > 0) == (n < n_star) == (m.gain_margin > 1.0)
        assert -180.0 < m.phase_margin_deg <= 180.0


def test_wave_model_drift_mode_is_marginal_not_unstable():
    """With an ideal slave L0(0) = -1: the closed loop has a root at s = 0 for every delay (position drift).
    It is neither counted as unstable by the Nyquist count nor taken for a crossover at w -> 0."""
    from controllers.stability import LinearEnvironment
    from controllers.teleop import WaveVariableParams

    dev = MasterDeviceParams(mass_kg=0.3, damping_Ns_per_m=1.5)
    for t in (0.0, 0.05, 0.2):
        model = linear_model(WaveVariableParams(20.0), dev, HandImpedance(), LinearEnvironment(800.0, 3.0), None,
                             t / 2, t / 2)
        assert abs(model.loop()(0.0) + 1.0) < 1e-9
        assert nyquist_stability(model).stable
    assert delay_margin(model).critical_delay_s == math.inf
    assert delay_margin_nyquist(model).critical_delay_s == math.inf


def _pp_model(hand):
    from controllers.stability import LinearEnvironment
    from controllers.teleop import PositionPositionParams

    return linear_model(PositionPositionParams(kp_N_per_m=200.0, kd_Ns_per_m=2.0), DEV, hand, LinearEnvironment(KE),
                        None)


def test_critical_gain_counts_the_real_root_through_s_0_of_a_position_position_loop():
    """P-P with a hand: L0(0) = -0.5 < 0, so 1 + g L0 has a real root at s = 0 (z = 1) at g = 2 whatever the
    delay. Oracle: the closed-loop poles of g L0 (python-control's feedback), stable at 1.9, a real pole in the
    right half plane at 2.1; every critical-gain function must give 2, not a phase crossover's larger gain."""
    from controllers.stability import critical_gain_curve, sampled_critical_gains

    model = _pp_model(HandImpedance())
    l0 = model.loop()
    assert float(np.real(l0(0.0))) == pytest.approx(-0.5, rel=1e-9)
    assert np.max(ct.feedback(1.9 * l0, 1).poles().real) < 0
    worst = ct.feedback(2.1 * l0, 1).poles()
    assert np.max(worst.real) > 0 and abs(worst[np.argmax(worst.real)].imag) < 1e-9
    dt = 1e-3
    got = [critical_gain(model, 0.0).critical_gain_factor, critical_gain(model, 0.05).critical_gain_factor,
           critical_gain_pade(model, 2, 0.05).critical_gain_factor, sampled_margins(model, dt, 0).gain_margin,
           *sampled_critical_gains(model, dt, np.array([0, 50])), *critical_gain_curve(model, np.array([0.0, 0.05]))]
    np.testing.assert_allclose(got, 2.0, rtol=1e-9)
    assert not nyquist_stability(model, 0.05, 2.1).stable and nyquist_stability(model, 0.05, 1.9).stable


def test_sampled_margins_leave_out_the_drift_mode_at_z_1():
    """P-P without a hand: L_d(1) = -1, a closed-loop root at z = 1 for every delay (drift), marginal. The critical
    round trip is where another root leaves the unit circle. Oracle: eigenvalues of the sampled loop closed around a
    chain of n unit delays, the root at z = 1 left out: inside at n = 142, outside at n = 143."""
    model = _pp_model(HandImpedance.absent())
    dt = 1e-3
    ld = ct.ss(model.loop_discrete_ss(dt))
    a, b, c, d = (np.asarray(x, dtype=float) for x in (ld.A, ld.B, ld.C, ld.D))
    assert d.item() == 0.0

    def largest_other_root(n: int) -> float:
        nx = a.shape[0]
        acl = np.zeros((nx + n, nx + n))
        acl[:nx, :nx] = a
        acl[nx, :nx] = c[0]
        for i in range(1, n):
            acl[nx + i, nx + i - 1] = 1.0
        acl[:nx, nx + n - 1:] = -b
        z = np.linalg.eigvals(acl)
        return float(np.max(np.abs(np.delete(z, np.argmin(np.abs(z - 1.0))))))

    assert largest_other_root(142) < 1.0 < largest_other_root(143)
    sm = sampled_margins(model, dt)
    assert 142.0 < sm.critical_delay_samples < 143.0
    assert sm.gain_margin > 1.0 and math.isfinite(sampled_margins(model, dt, 10).phase_margin_deg)


def test_pade_critical_gain_skips_the_loops_own_imaginary_axis_poles():
    """L0 = 2 (s + 1) / (s^2 + 4) with T = 0.3 s: python-control reports gm ~ 0 at the undamped pole (w = 2),
    which is no crossover. Oracle: the closed loop with a 12th-order Pade delay, stable at 0.99 g*, unstable at
    1.01 g*, with g* from the exact method."""
    s = ct.tf("s")
    l0 = 2 * (s + 1) / (s**2 + 4)
    t = 0.3
    g = critical_gain(l0, t).critical_gain_factor
    pade = ct.tf(*ct.pade(t, 12))
    for factor, stable in ((0.99, True), (1.01, False)):
        poles = ct.feedback(factor * g * l0 * pade, 1).poles()
        assert (np.max(poles.real) < 0) == stable
    assert critical_gain_pade(l0, 8, t).critical_gain_factor == pytest.approx(g, rel=1e-6)


def test_crossovers_far_below_the_loops_poles_are_found():
    """L0 = 1 / (s (s + 100)) crosses |L0| = 1 at 0.01 rad/s, 1e-4 of its pole. Closed forms: T* = (pi/2 - atan(wc /
    100)) / wc; at delay T the phase crossover solves pi/2 - atan(w/100) - w T = 0 and g* = w sqrt(w^2 + 100^2).
    Sampled: P-F with kf = 2e-4 crosses over at 0.05 rad/s, below the linear grid's first point."""
    s = ct.tf("s")
    l0 = 1 / (s * (s + 100))
    wc = brentq(lambda w: w * math.hypot(w, 100.0) - 1.0, 1e-6, 1.0)
    t_star = (math.pi / 2 - math.atan(wc / 100)) / wc
    assert delay_margin_nyquist(l0).critical_delay_s == pytest.approx(t_star, rel=1e-6)
    for t in (100.0, 1000.0):
        w = brentq(lambda w, t=t: math.pi / 2 - math.atan(w / 100) - w * t, 1e-9, math.pi / 2 / t)
        assert critical_gain(l0, t).critical_gain_factor == pytest.approx(w * math.hypot(w, 100.0), rel=1e-6)
    slow = pf_model(kf=2e-4)
    cont = delay_margin(slow).critical_delay_s
    assert sampled_margins(slow, 1e-3).critical_delay_s == pytest.approx(cont, rel=1e-3)


def test_sampled_margins_keep_a_slow_crossover_of_a_loop_with_the_drift_mode():
    """P-P with soft gains and no hand (drift mode at z = 1) crosses over at 0.62 rad/s, below ten grid steps: the
    sampled critical delay must still be found (5.56 s, the continuous one within 0.5 %), not called infinite."""
    from controllers.stability import LinearEnvironment
    from controllers.teleop import PositionPositionParams

    model = linear_model(PositionPositionParams(kp_N_per_m=0.1, kd_Ns_per_m=0.001),
                         MasterDeviceParams(mass_kg=0.5, damping_Ns_per_m=0.05), HandImpedance.absent(),
                         LinearEnvironment(KE), None)
    cont = delay_margin_nyquist(model).critical_delay_s
    sampled = sampled_margins(model, 1e-3).critical_delay_s
    assert 5.0 < cont < 6.0 and sampled == pytest.approx(cont, rel=5e-3)
