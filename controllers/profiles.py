"""Point-to-point motion profiles: trapezoidal (velocity-limited, acceleration-limited) and S-curve
(jerk-limited), evaluated in closed form at any time, as a drive's profile generator does.

Hand-written: no maintained Python library offers time-parameterised trapezoidal/S-curve profiles with
separate acceleration and deceleration limits (ruckig does, but is a compiled dependency for this one job).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _check(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class ProfileState:
    """Position (units), velocity (units/s) and acceleration (units/s^2) at one instant."""

    position: float
    velocity: float
    acceleration: float


class TrapezoidalProfile:
    """Move from `start` to `target`, ending at rest, with |v| <= v_max, accel a_acc, decel a_dec.

    Triangular when the distance is too short to reach v_max. Units are the caller's (rad, m, ...).
    `start_velocity` (signed; default 0, a rest-to-rest move) starts the move while moving, as a drive's
    profile generator takes a new set-point mid-move ("change set immediately"): toward the target it
    accelerates (or slows to v_max) and then brakes as late as it can; moving away from the target, or too
    fast to stop before it, it first brakes to rest at a_dec and then moves rest-to-rest.
    """

    def __init__(self, start: float, target: float, v_max: float, a_acc: float, a_dec: float | None = None,
                 t0: float = 0.0, start_velocity: float = 0.0) -> None:
        a_dec = a_acc if a_dec is None else a_dec
        _check("v_max", v_max)
        _check("a_acc", a_acc)
        _check("a_dec", a_dec)
        if not (math.isfinite(start) and math.isfinite(target)):
            raise ValueError(f"start and target must be finite, got {start!r}, {target!r}")
        if not math.isfinite(start_velocity):
            raise ValueError(f"start_velocity must be finite, got {start_velocity!r}")
        self.start, self.target, self.t0 = float(start), float(target), float(t0)
        self.start_velocity = float(start_velocity)
        #: (duration s, acceleration) pieces from (start, start_velocity); None: the rest-to-rest closed form below
        self._segments: list[tuple[float, float]] | None = None
        if self.start_velocity != 0.0:
            self._plan_from_moving(v_max, a_acc, a_dec)
            return
        distance = abs(target - start)
        self.direction = 1.0 if target >= start else -1.0
        self.a_acc, self.a_dec = a_acc, a_dec
        # peak velocity of the triangular profile covering the whole distance
        v_peak = math.sqrt(2.0 * distance * a_acc * a_dec / (a_acc + a_dec)) if distance > 0 else 0.0
        self.v_peak = min(v_max, v_peak)
        self.t_acc = self.v_peak / a_acc
        self.t_dec = self.v_peak / a_dec
        d_acc = 0.5 * a_acc * self.t_acc**2
        d_dec = 0.5 * a_dec * self.t_dec**2
        self.t_cruise = (distance - d_acc - d_dec) / self.v_peak if self.v_peak > 0 else 0.0
        self.t_cruise = max(self.t_cruise, 0.0)
        self._d_acc, self._d_cruise = d_acc, self.v_peak * self.t_cruise
        self.duration = self.t_acc + self.t_cruise + self.t_dec

    def _plan_from_moving(self, v_max: float, a_acc: float, a_dec: float) -> None:
        u = self.start_velocity
        gap = self.target - self.start
        s = 1.0 if gap > 0 else (-1.0 if gap < 0 else -math.copysign(1.0, u))
        stop = u * u / (2.0 * a_dec)  # braking distance at a_dec
        if u * s <= 0.0 or stop > abs(gap):
            # moving away, or too fast to stop before the target: brake to rest, then a rest-to-rest move
            rest = TrapezoidalProfile(self.start + math.copysign(stop, u), self.target, v_max, a_acc, a_dec)
            s2 = rest.direction
            segs = [(abs(u) / a_dec, -math.copysign(a_dec, u)),
                    (rest.t_acc, s2 * a_acc), (rest.t_cruise, 0.0), (rest.t_dec, -s2 * a_dec)]
        else:
            u, dist = abs(u), abs(gap)
            if u > v_max:  # slow to v_max, cruise, brake
                cruise = (dist - stop) / v_max
                segs = [((u - v_max) / a_dec, -s * a_dec), (cruise, 0.0), (v_max / a_dec, -s * a_dec)]
            else:  # from u up to the peak the distance allows (at most v_max), cruise, brake
                v_peak = min(v_max, math.sqrt((2.0 * a_acc * a_dec * dist + a_dec * u * u) / (a_acc + a_dec)))
                d_acc = (v_peak**2 - u * u) / (2.0 * a_acc)
                cruise = max(0.0, (dist - d_acc - v_peak**2 / (2.0 * a_dec)) / v_peak)
                segs = [((v_peak - u) / a_acc, s * a_acc), (cruise, 0.0), (v_peak / a_dec, -s * a_dec)]
        self._segments = [(t, a) for t, a in segs if t > 0.0]
        self.direction = s
        self.a_acc, self.a_dec = a_acc, a_dec
        self.duration = sum(t for t, _ in self._segments)
        self.v_peak = max([abs(u)] + [abs(v) for v in self._segment_velocities()])

    def _segment_velocities(self) -> list[float]:
        v, out = self.start_velocity, []
        for t, a in self._segments or []:
            v += a * t
            out.append(v)
        return out

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def __call__(self, t: float) -> ProfileState:
        tau = t - self.t0
        s = self.direction
        if tau <= 0.0:
            return ProfileState(self.start, self.start_velocity, 0.0)
        if tau >= self.duration:
            return ProfileState(self.target, 0.0, 0.0)
        if self._segments is not None:
            p, v = self.start, self.start_velocity
            for seg_t, a in self._segments:
                if tau < seg_t:
                    return ProfileState(p + v * tau + 0.5 * a * tau * tau, v + a * tau, a)
                p += v * seg_t + 0.5 * a * seg_t * seg_t
                v += a * seg_t
                tau -= seg_t
            return ProfileState(self.target, 0.0, 0.0)
        if tau < self.t_acc:
            return ProfileState(self.start + s * 0.5 * self.a_acc * tau**2, s * self.a_acc * tau, s * self.a_acc)
        tau -= self.t_acc
        if tau < self.t_cruise:
            return ProfileState(self.start + s * (self._d_acc + self.v_peak * tau), s * self.v_peak, 0.0)
        tau -= self.t_cruise
        p = self._d_acc + self._d_cruise + self.v_peak * tau - 0.5 * self.a_dec * tau**2
        return ProfileState(self.start + s * p, s * (self.v_peak - self.a_dec * tau), -s * self.a_dec)


class SCurveProfile:
    """Rest-to-rest jerk-limited (7-segment) move: |v| <= v_max, |a| <= a_max, |j| <= j_max.

    Symmetric acceleration and deceleration. When the distance is short, the peak velocity is lowered
    (found by bisection on the covered distance, which is monotone in it).
    """

    def __init__(self, start: float, target: float, v_max: float, a_max: float, j_max: float,
                 t0: float = 0.0) -> None:
        for name, value in (("v_max", v_max), ("a_max", a_max), ("j_max", j_max)):
            _check(name, value)
        if not (math.isfinite(start) and math.isfinite(target)):
            raise ValueError(f"start and target must be finite, got {start!r}, {target!r}")
        self.start, self.target, self.t0 = float(start), float(target), float(t0)
        self.direction = 1.0 if target >= start else -1.0
        self.j_max = j_max
        distance = abs(target - start)
        if distance == 0.0:
            self.v_peak, self.tj, self.ta, self.tv = 0.0, 0.0, 0.0, 0.0
        else:
            v = v_max
            if self._ramp_distance(v, a_max, j_max) * 2 > distance:
                lo, hi = 0.0, v_max
                for _ in range(80):
                    v = 0.5 * (lo + hi)
                    if self._ramp_distance(v, a_max, j_max) * 2 > distance:
                        hi = v
                    else:
                        lo = v
                v = lo
            self.v_peak = v
            self.tj, self.ta = self._ramp_times(v, a_max, j_max)
            self.tv = (distance - 2 * self._ramp_distance(v, a_max, j_max)) / v if v > 0 else 0.0
            self.tv = max(self.tv, 0.0)
        self.a_peak = self.j_max * self.tj
        self.t_ramp = 2 * self.tj + self.ta
        self.duration = 2 * self.t_ramp + self.tv
        self._build_segments()

    @staticmethod
    def _ramp_times(v: float, a_max: float, j_max: float) -> tuple[float, float]:
        """Jerk time and constant-acceleration time to go from rest to v."""
        if v * j_max >= a_max**2:
            tj = a_max / j_max
            return tj, v / a_max - tj
        return math.sqrt(v / j_max), 0.0

    @classmethod
    def _ramp_distance(cls, v: float, a_max: float, j_max: float) -> float:
        tj, ta = cls._ramp_times(v, a_max, j_max)
        return v * (2 * tj + ta) / 2.0  # the ramp is point-symmetric about its midpoint

    def _build_segments(self) -> None:
        j = self.j_max
        jerks = [j, 0.0, -j, 0.0, -j, 0.0, j]
        times = [self.tj, self.ta, self.tj, self.tv, self.tj, self.ta, self.tj]
        self._segments = []
        p, v, a, t = 0.0, 0.0, 0.0, 0.0
        for jk, dt in zip(jerks, times, strict=True):
            self._segments.append((t, p, v, a, jk))
            p += v * dt + a * dt**2 / 2 + jk * dt**3 / 6
            v += a * dt + jk * dt**2 / 2
            a += jk * dt
            t += dt

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def __call__(self, t: float) -> ProfileState:
        tau = t - self.t0
        s = self.direction
        if tau <= 0.0:
            return ProfileState(self.start, 0.0, 0.0)
        if tau >= self.duration:
            return ProfileState(self.target, 0.0, 0.0)
        for ts, p, v, a, jk in reversed(self._segments):
            if tau >= ts:
                dt = tau - ts
                pos = p + v * dt + a * dt**2 / 2 + jk * dt**3 / 6
                vel = v + a * dt + jk * dt**2 / 2
                acc = a + jk * dt
                return ProfileState(self.start + s * pos, s * vel, s * acc)
        raise AssertionError("unreachable")
