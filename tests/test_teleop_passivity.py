"""Wave variables and time-domain passivity control: energy balances against independent sums."""

import dataclasses

import numpy as np
import pytest

from controllers.stability import delay_margin, linear_model
from controllers.teleop import (
    ChannelParams,
    HandImpedance,
    HoldStill,
    IdealSlave,
    IdealSlaveParams,
    MasterDeviceParams,
    Operator,
    PortIntegration,
    PositionForceParams,
    ProbeAndHold,
    TeleopLoop,
    TimeDomainPassivityParams,
    WaveVariableParams,
    label_stability,
)

DT = 1e-3
DEV = MasterDeviceParams(mass_kg=0.1, damping_Ns_per_m=0.5)
HAND = HandImpedance()
KE = 500.0


def run(arch, n1, n2, duration=4.0, contact=0.002, jitter=0, loss=0.0, seed=0, target=0.01):
    slave = IdealSlave(IdealSlaveParams(tissue_stiffness_N_per_m=KE, contact_position_m=contact), DT)
    op = Operator(HAND, (ProbeAndHold(target_m=target, start_time_s=0.1, approach_time_s=0.5),))
    fwd = ChannelParams(delay_s=n1 * DT, jitter_s=jitter * DT, loss_probability=loss)
    bwd = ChannelParams(delay_s=n2 * DT, jitter_s=jitter * DT, loss_probability=loss)
    loop = TeleopLoop(arch, slave, DEV, op, fwd, bwd, dt_s=DT, rng=np.random.default_rng(seed))
    return loop.run(duration)


@pytest.mark.parametrize("n1, n2", [(0, 0), (5, 5), (20, 20), (3, 30)])
def test_wave_channel_never_outputs_more_energy_than_it_received(n1, n2):
    rec = run(WaveVariableParams(impedance_Ns_per_m=10.0), n1, n2)
    d = rec.diagnostics[0]
    e_in = np.cumsum(d["master_port_power_W"]) * DT
    e_out = np.cumsum(d["slave_port_power_W"]) * DT
    scale = max(1.0, float(np.max(np.abs(e_in))))
    assert np.all(e_in - e_out >= -1e-12 * scale)
    # Independent oracle: the difference is exactly the energy of the waves in flight,
    # (dt/2) (sum of u_m^2 over the last n1 steps + sum of v_s^2 over the last n2 + 1 steps).
    u2 = d["wave_u_master"] ** 2
    v2 = d["wave_v_slave"] ** 2
    c_u = np.concatenate([[0.0], np.cumsum(u2)])
    c_v = np.concatenate([[0.0], np.cumsum(v2)])
    k = np.arange(1, len(u2) + 1)
    in_flight = 0.5 * DT * ((c_u[k] - c_u[np.maximum(k - n1, 0)]) + (c_v[k] - c_v[np.maximum(k - n2 - 1, 0)]))
    np.testing.assert_allclose(e_in - e_out, in_flight, atol=1e-12 * scale)


def test_wave_channel_stays_passive_with_jitter_and_loss():
    rec = run(WaveVariableParams(impedance_Ns_per_m=10.0), 10, 10, jitter=5, loss=0.05, seed=3)
    d = rec.diagnostics[0]
    e_in = np.cumsum(d["master_port_power_W"]) * DT
    e_out = np.cumsum(d["slave_port_power_W"]) * DT
    assert np.all(e_in - e_out >= -1e-12)
    assert label_stability(rec, settle_s=0.5).stable


def test_wave_channel_stays_passive_when_the_device_saturates():
    """A force-limited device applies less than the wave port asks; the wave sent on carries the applied force,
    so the teleoperator still puts out no energy (the record's independent sum of port works)."""
    slave = IdealSlave(IdealSlaveParams(tissue_stiffness_N_per_m=1000.0, contact_position_m=0.005), DT)
    motion = ProbeAndHold(target_m=0.03, start_time_s=0.05, approach_time_s=0.15)
    op = Operator(HandImpedance(0.2, 4.0, 400.0), (motion,))
    rec = TeleopLoop(WaveVariableParams(10.0), slave, MasterDeviceParams(0.045, 0.5, max_force_N=1.0), op,
                     ChannelParams(delay_s=0.05), ChannelParams(delay_s=0.05), dt_s=DT).run(4.0)
    assert np.mean(np.abs(rec.f_master_N) >= 1.0 - 1e-12) > 0.02  # saturated for a while
    assert np.max(rec.network_energy_J) <= 1e-9


@pytest.mark.parametrize("n", [0, 10, 30])
def test_wave_felt_stiffness_at_low_frequency(n):
    b = 10.0
    rec = run(WaveVariableParams(impedance_Ns_per_m=b), n, n, duration=6.0, contact=None)
    # The sampled loop's round trip is n1 + n2 + 1 samples (the slave's step), so T1 = (2n + 1) dt / 2.
    t1 = (2 * n + 1) * DT / 2
    k_felt = 1.0 / (1.0 / KE + t1 / b)
    x_m, f = rec.x_m_m[-1, 0], -rec.f_master_N[-1, 0]
    assert abs(rec.v_m_m_s[-1, 0]) < 1e-6  # settled
    assert f / x_m == pytest.approx(k_felt, rel=2e-3)
    assert rec.f_true_N[-1, 0] / rec.x_s_m[-1, 0] == pytest.approx(KE, rel=1e-9)


def test_explicit_wave_ports_go_unstable_where_trapezoidal_ports_do_not():
    # free space, no delay: a sampled mass read at the start of the step is active at high frequency (the
    # Touch's mass without its force limit: a saturating device applies, and sends on, less than the port asks)
    slave_params = IdealSlaveParams(tissue_stiffness_N_per_m=0.0)
    device = dataclasses.replace(MasterDeviceParams.touch(), max_force_N=np.inf)
    results = {}
    for integration in PortIntegration:
        slave = IdealSlave(slave_params, DT)
        op = Operator(HAND, (ProbeAndHold(target_m=0.01, start_time_s=0.1, approach_time_s=0.5),))
        loop = TeleopLoop(WaveVariableParams(10.0, integration=integration), slave, device, op, dt_s=DT)
        rec = loop.run(2.0)
        results[integration] = label_stability(
            rec, limit_cycle_amplitude_m=1e-3, signal="slave_position"
        ).stable
    assert results[PortIntegration.TRAPEZOIDAL] and not results[PortIntegration.EXPLICIT]


def test_wave_variables_stable_where_force_reflection_is_not():
    t_star = delay_margin(linear_model(PositionForceParams(1.0), DEV, HAND, KE)).critical_delay_s
    n = int(round(2 * t_star / DT))  # twice the critical delay each way
    assert not label_stability(run(PositionForceParams(1.0), n, n), settle_s=0.5).stable
    assert label_stability(run(WaveVariableParams(10.0), n, n), settle_s=0.5).stable


def _observer_checks(rec):
    """The observers and the bounds of their one-step prediction errors, from the record."""
    d = rec.diagnostics[0]
    w_m, w_s = d["observer_master_J"], d["observer_slave_J"]
    f, x = rec.f_true_N[:, 0], rec.x_s_m[:, 0]
    # one-step prediction error of the slave controller (its force changes during the step):
    step_err = 0.5 * np.abs(np.diff(f)) * np.abs(np.diff(x))
    bound = np.concatenate([[0.0], np.maximum.accumulate(step_err)])
    # the master controller predicts the handle's step as a free mass under its force and the hand's; the
    # device's damping and the hand force's change over the step are the error (summed: while the observer is
    # below zero the controller allows no predicted output, and each step's error can add to the dip)
    m = DEV.mass_kg + HAND.mass_kg
    f_m, v_m, f_h = rec.f_master_N[:-1, 0], rec.v_m_m_s[:-1, 0], rec.f_hand_N[:-1, 0]
    predicted = v_m * DT + (f_m + f_h) * DT**2 / (2 * m)
    bound_m = np.concatenate([[0.0], np.cumsum(np.abs(f_m) * np.abs(np.diff(rec.x_m_m[:, 0]) - predicted))])
    return w_m, w_s, bound, bound_m


def _check_passive(rec, bound, bound_m):
    """The master observer books the actuator's actual work (force held over the step x the handle's
    displacement, as the loop sums it), and the whole teleoperator puts out no more energy than its
    controllers' prediction errors: the network energy of the record, an independent sum."""
    d = rec.diagnostics[0]
    booked = d["energy_out_master_J"] - d["energy_in_master_J"]  # up to the start of each step
    np.testing.assert_allclose(booked[1:], rec.master_work_J[:-1, 0], rtol=1e-9, atol=1e-15)
    assert np.all(rec.network_energy_J[:-1, 0] <= bound_m[1:] + bound[1:] + 1e-12)  # row k: slave reading k + 1


@pytest.mark.parametrize("n", [10, 20])
def test_passivity_observers_stay_above_their_bound_with_the_controller_on(n):
    t_star = delay_margin(linear_model(PositionForceParams(1.0), DEV, HAND, KE)).critical_delay_s
    assert 2 * n * DT > t_star  # the underlying force reflection is unstable at this delay
    rec = run(TimeDomainPassivityParams(), n, n, duration=6.0)
    w_m, w_s, bound, bound_m = _observer_checks(rec)
    assert np.all(w_m >= -bound_m - 1e-12) and bound_m[-1] < 1e-6
    assert np.all(w_s >= -bound - 1e-12)
    _check_passive(rec, bound, bound_m)
    assert label_stability(rec, settle_s=0.5).stable
    # observers only: the same run goes negative far beyond the bound and oscillates
    off = run(TimeDomainPassivityParams(enabled=False), n, n, duration=6.0)
    w_m_off, w_s_off, bound_off, bound_m_off = _observer_checks(off)
    assert np.min(w_m_off + bound_m_off) < -1e-3 and np.min(w_s_off + bound_off) < -1e-3
    assert not label_stability(off, settle_s=0.5).stable


def test_passivity_control_with_jitter_and_loss():
    rec = run(TimeDomainPassivityParams(), 15, 15, duration=4.0, jitter=8, loss=0.1, seed=5)
    w_m, w_s, bound, bound_m = _observer_checks(rec)
    assert np.all(w_m >= -bound_m - 1e-12) and bound_m[-1] < 1e-6
    assert np.all(w_s >= -bound - 1e-12)
    _check_passive(rec, bound, bound_m)
    assert label_stability(rec, settle_s=0.5).stable


def test_hold_still_without_contact_injects_nothing():
    slave = IdealSlave(IdealSlaveParams(tissue_stiffness_N_per_m=KE, contact_position_m=0.01), DT)
    op = Operator(HAND, (HoldStill(0.0),))
    for arch in (WaveVariableParams(), TimeDomainPassivityParams(), PositionForceParams()):
        rec = TeleopLoop(arch, slave, DEV, op, ChannelParams(delay_s=0.01), ChannelParams(delay_s=0.01)).run(
            0.5
        )
        assert np.all(rec.f_master_N == 0.0) and np.all(rec.x_s_m == 0.0)
