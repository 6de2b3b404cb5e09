"""PID anti-windup and motion profiles against closed-form results."""

import math

import numpy as np
import pytest

from controllers import PID, SCurveProfile, TrapezoidalProfile


def _integrate(profile, t_end, dt=1e-4):
    ts = np.arange(0.0, t_end, dt)
    states = [profile(t) for t in ts]
    return ts, np.array([[s.position, s.velocity, s.acceleration] for s in states])


def test_trapezoid_duration_and_limits():
    v, a, d = 20.9, 2094.0, 1000.0  # rad/s, rad/s^2 (200 rpm, 20,000 rpm/s; slower decel)
    dist = 30.0
    p = TrapezoidalProfile(1.0, 1.0 + dist, v, a, d)
    # closed form: cruise distance = dist - v^2/2a - v^2/2d
    assert p.duration == pytest.approx(v / a + v / d + (dist - v**2 / (2 * a) - v**2 / (2 * d)) / v)
    ts, s = _integrate(p, p.duration + 0.01)
    assert s[:, 1].max() <= v + 1e-9 and s[:, 2].max() <= a + 1e-9 and s[:, 2].min() >= -d - 1e-9
    # the velocity integrates to the position (a second method)
    assert np.trapezoid(s[:, 1], ts) == pytest.approx(dist, rel=1e-3)
    assert p(p.t_end).position == 31.0 and p(p.t_end).velocity == 0.0


def test_trapezoid_triangular_and_reverse():
    p = TrapezoidalProfile(0.0, -0.5, 10.0, 4.0)
    # too short for 10 rad/s: peak sqrt(d a) = sqrt(2)
    assert p.v_peak == pytest.approx(math.sqrt(0.5 * 4.0))
    assert p(p.duration / 2).velocity == pytest.approx(-p.v_peak, rel=1e-6)
    assert p(10.0).position == -0.5


def test_s_curve_duration_and_jerk():
    v, a, j = 2.0, 4.0, 40.0
    dist = 5.0
    p = SCurveProfile(0.0, dist, v, a, j)
    # long move, a reached: ramp time v/a + a/j, duration = dist/v + v/a + a/j
    assert p.duration == pytest.approx(dist / v + v / a + a / j)
    ts, s = _integrate(p, p.duration + 0.01, dt=1e-4)
    assert abs(s[-1, 0] - dist) < 1e-9
    jerk = np.diff(s[:, 2]) / 1e-4
    assert np.abs(jerk).max() <= j * 1.001
    assert np.abs(s[:, 2]).max() <= a + 1e-9 and np.abs(s[:, 1]).max() <= v + 1e-9
    assert np.trapezoid(s[:, 1], ts) == pytest.approx(dist, rel=1e-3)


def test_s_curve_short_move_lowers_peak_velocity():
    p = SCurveProfile(0.0, 0.01, 2.0, 4.0, 40.0)
    assert p.v_peak < 2.0
    assert p(p.t_end).position == pytest.approx(0.01)


def test_pid_anti_windup_recovers_fast():
    """A saturated PI on an integrator plant: with clamping the overshoot stays small; without it the
    integrator winds up (a second, unclamped controller is the oracle)."""

    def run(anti_windup: bool):
        pid = PID(kp=4.0, ki=2.0, dt_s=1e-3, output_limit=1.0)  # linear loop critically damped
        x, xs = 0.0, []
        for _ in range(6000):
            e = 1.0 - x
            if anti_windup:
                u = pid.update(e)
            else:
                pid.integral += pid.ki * e * pid.dt_s
                u = max(-1.0, min(1.0, pid.kp * e + pid.integral))
            x += 0.5 * u * 1e-3  # an integrator plant slow enough to keep the output saturated for 2 s
            xs.append(x)
        return np.array(xs)

    with_aw, without = run(True), run(False)
    assert with_aw.max() < 1.05
    assert without.max() > with_aw.max() + 0.2


def test_pid_rejects_bad_gains():
    with pytest.raises(ValueError, match="kp"):
        PID(kp=-1.0)
    with pytest.raises(ValueError, match="dt_s"):
        PID(kp=1.0, dt_s=0.0)


def test_pure_integral_pid_with_back_calculation_saturates_and_recovers():
    """kp = 0 has no Ti for the default tracking time: the integrator is bled to the limit within a sample, so the
    controller leaves saturation on the second sample of a reversed error, as a clamped one does (the oracle: the
    same outputs while saturated, since the clamp stops integrating at the limit too)."""
    back = PID(kp=0.0, ki=10.0, output_limit=1.0, anti_windup="backcalc")
    clamp = PID(kp=0.0, ki=10.0, output_limit=1.0, anti_windup="clamp")
    for _ in range(1000):
        assert back.update(0.5) == clamp.update(0.5)
    assert back.integral == pytest.approx(1.0, abs=10.0 * 0.5 * 1e-3)
    for _ in range(2):
        out, ref = back.update(-0.5), clamp.update(-0.5)
    assert out == pytest.approx(ref, abs=1e-12) and out < 1.0
    with pytest.raises(ValueError, match="tracking_time_s"):
        PID(kp=1.0, ki=1.0, anti_windup="backcalc", tracking_time_s=0.0)


def test_tracking_observer_accepts_only_stable_sampled_settings():
    """Oracle: the eigenvalues of the observer's forward-Euler error matrix [[1 - l1 dt, dt], [-l2 dt, 1]]."""
    from controllers.observer import TrackingObserver

    dt = 1e-3
    for damping, x in ((0.7, 0.9), (0.4, 0.7), (0.4, 0.9), (0.3, 0.62)):
        wn = x / dt
        a = np.array([[1 - 2 * damping * wn * dt, dt], [-wn * wn * dt, 1.0]])
        stable = bool(np.max(np.abs(np.linalg.eigvals(a))) < 1.0)
        if not stable:
            with pytest.raises(ValueError, match="too high"):
                TrackingObserver(wn / (2 * math.pi), dt, damping)
            continue
        obs = TrackingObserver(wn / (2 * math.pi), dt, damping)
        for k in range(2000):  # a 1 rad/s ramp
            v = obs.update(k * dt)
        assert v == pytest.approx(1.0, rel=1e-3)


@pytest.mark.parametrize(("start", "target", "u"), [
    (0.0, 1.0, 0.5),    # toward the target, below v_max
    (0.0, 1.0, 3.0),    # toward the target, above v_max: slows to it
    (0.0, 1.0, -1.0),   # moving away: brakes, comes back
    (0.0, 0.05, 1.5),   # too fast to stop in time: overshoots, comes back
    (0.3, 0.3, 0.8),    # no distance left, still moving
])
def test_trapezoid_started_while_moving_is_continuous_and_limited(start, target, u):
    """Oracle: the profile's own velocity integrated numerically gives its position; it starts at the given velocity,
    ends at rest on the target, and keeps |a| within the limits and |v| within max(v_max, |u|)."""
    v_max, a, d = 2.0, 4.0, 5.0
    p = TrapezoidalProfile(start, target, v_max, a, d, t0=0.2, start_velocity=u)
    t = np.linspace(0.2, 0.2 + p.duration, 20001)
    states = [p(x) for x in t]
    pos = np.array([s.position for s in states])
    vel = np.array([s.velocity for s in states])
    acc = np.array([s.acceleration for s in states])
    assert vel[0] == u and pos[0] == start
    assert pos[-1] == target and vel[-1] == 0.0 and p(p.t_end + 1.0).position == target
    integrated = start + np.concatenate([[0.0], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * np.diff(t))])
    np.testing.assert_allclose(pos, integrated, atol=1e-6)
    assert np.max(np.abs(np.diff(vel))) < 1e-2  # no velocity jump
    assert np.max(np.abs(acc)) <= max(a, d) + 1e-12
    assert np.max(np.abs(vel)) <= max(v_max, abs(u)) + 1e-12
