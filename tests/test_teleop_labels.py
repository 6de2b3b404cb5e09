"""Stability label and delay x gain grids against synthetic envelopes and the sampled-loop boundary."""

import numpy as np
import pytest

from controllers.stability import critical_gain_curve, linear_model
from controllers.teleop import (
    ChannelParams,
    HandImpedance,
    HoldStill,
    IdealSlave,
    IdealSlaveParams,
    MasterDeviceParams,
    Operator,
    PositionForceParams,
    TeleopLoop,
    TeleopRecord,
    label_stability,
    run_grid,
)


def synthetic(rate_per_s, amplitude=1e-3, hold=0.5, duration=6.0, dt=1e-3):
    t = np.arange(int(duration / dt)) * dt
    x = 0.01 + amplitude * np.exp(rate_per_s * np.maximum(t - hold, 0)) * np.sin(2 * np.pi * 5 * t)
    z = np.zeros((t.size, 1))
    col = x[:, None]
    return TeleopRecord(dt, t, z, col, z, z, z, z, z, z, z, z, np.ones(t.size, bool), z, z, hold)


@pytest.mark.parametrize("rate", [-0.5, -0.05, 0.05, 0.5])
def test_label_follows_the_sign_of_the_envelope_growth(rate):
    v = label_stability(synthetic(rate))
    assert v.stable is (rate < 0)
    assert v.growth_rate_per_s == pytest.approx(rate, abs=0.05)
    if rate < 0:
        assert v.reference_m == pytest.approx(0.01, abs=1e-4)  # the hold position, once settled


def test_label_floor_and_limit_cycle():
    assert label_stability(synthetic(0.5, amplitude=1e-9)).stable  # below the amplitude floor
    # a constant-amplitude oscillation is unstable only with a limit-cycle amplitude given
    assert label_stability(synthetic(0.0), limit_cycle_amplitude_m=5e-4).stable is False
    with pytest.raises(ValueError, match="window_s"):
        label_stability(synthetic(0.0), window_s=4.0)
    with pytest.raises(ValueError, match="reference_m"):  # NaN would label any run stable
        label_stability(synthetic(0.5), reference_m=float("nan"))
    with pytest.raises(ValueError, match="limit_cycle_amplitude_m"):
        label_stability(synthetic(0.0), limit_cycle_amplitude_m=float("nan"))
    with pytest.raises(ValueError, match="signal"):
        label_stability(synthetic(0.0), signal="force")


def test_grid_outcomes_match_the_sampled_gain_boundary():
    dt, m, b, ke = 1e-3, 0.5, 2.0, 500.0
    dev = MasterDeviceParams(mass_kg=m, damping_Ns_per_m=b)
    model = linear_model(PositionForceParams(1.0), dev, HandImpedance.absent(), ke)
    delays = np.array([1, 2, 4]) * dt
    gains = np.array([0.5, 1.0, 1.6])
    boundary = critical_gain_curve(model, delays, dt)
    assert np.all(np.diff(boundary) < 0)  # more delay, less gain

    def run(delay, gain):
        n = round(delay / dt)
        slave = IdealSlave(IdealSlaveParams(tissue_stiffness_N_per_m=ke), dt)
        loop = TeleopLoop(
            PositionForceParams(gain),
            slave,
            dev,
            Operator(HandImpedance.absent(), (HoldStill(),)),
            ChannelParams(delay_s=(n - n // 2) * dt),
            ChannelParams(delay_s=(n // 2) * dt),
            dt_s=dt,
        )
        return loop.run(8.0, master_velocity_m_s=[0.01])

    seen = []
    grid = run_grid(run, delays, gains, {"window_s": 2.0}, on_result=lambda i, j, v, r: seen.append((i, j)))
    predicted = gains[:, None] < boundary[None, :]
    margin = np.abs(gains[:, None] / boundary[None, :] - 1.0) > 0.05
    assert margin.sum() >= 6
    np.testing.assert_array_equal(grid.stable[margin], predicted[margin])
    assert len(seen) == gains.size * delays.size and grid.stable.shape == (3, 3)


def _record(x: np.ndarray, hold: float, dt: float = 1e-3) -> TeleopRecord:
    t = np.arange(x.size) * dt
    z = np.zeros((t.size, 1))
    return TeleopRecord(dt, t, z, x[:, None], z, z, z, z, z, z, z, z, np.ones(t.size, bool), z, z, hold)


def test_one_late_aperiodic_excursion_is_not_envelope_growth():
    # the TDPA case of an earlier delay sweep (ecoflex30, kf = 1, 0 ms, f v dt master observer): a slow creep,
    # then once the passivity observer lets the stored energy out, one 0.9 mm step back and a settling recovery
    dt, hold = 1e-3, 1.2
    t = np.arange(int(4.5 / dt)) * dt
    x = 0.0163 + 0.0005 * (1 - np.exp(-np.maximum(t - hold, 0) / 1.0))
    tau = np.maximum(t - 4.30, 0.0)
    x -= 0.0009 * (tau / 0.05) * np.exp(1 - tau / 0.05) * (t > 4.30)  # down and back, one swing
    v = label_stability(_record(x, hold), settle_s=0.3, amplitude_floor_m=0.5e-3, limit_cycle_amplitude_m=1e-3)
    assert v.growth_ratio > 1 and v.late_peak_m > 0.5e-3  # the old criterion's inputs: "grew"
    assert v.stable and "aperiodic" in v.reason
    # still departing at the end of the run: a divergence, unstable
    y = 0.0163 + 0.0008 * np.maximum(t - 4.2, 0) / 0.3
    w = label_stability(_record(y, hold), settle_s=0.3, amplitude_floor_m=0.5e-3, limit_cycle_amplitude_m=1e-3)
    assert not w.stable and "departing" in w.reason
    # a growing oscillation stays unstable whatever its start
    z = 0.0163 + 0.0003 * np.exp(0.5 * np.maximum(t - hold, 0)) * np.sin(2 * np.pi * 6 * t)
    assert not label_stability(_record(z, hold), settle_s=0.3, amplitude_floor_m=0.5e-3).stable
    with pytest.raises(ValueError, match="min_half_cycles"):
        label_stability(_record(z, hold), min_half_cycles=0)
