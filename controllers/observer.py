"""Velocity observer for a quantised encoder: a second-order tracking loop with a model feed-forward.

Like the EPOS4's velocity observer: the estimate follows the measured angle through a PLL-style loop
(bandwidth `bandwidth_Hz`, damping 0.7) and uses the commanded acceleration (torque / inertia) between
encoder edges, so the velocity loop sees far less quantisation noise than a finite difference gives.
"""

from __future__ import annotations

import math


class TrackingObserver:
    """Estimates angle (rad) and velocity (rad/s) from a quantised angle at period dt_s."""

    def __init__(self, bandwidth_Hz: float, dt_s: float, damping: float = 0.7) -> None:
        if not (bandwidth_Hz > 0 and dt_s > 0 and damping > 0):
            raise ValueError(f"bandwidth_Hz, dt_s and damping must be positive, got {bandwidth_Hz}, {dt_s}, {damping}")
        wn = 2.0 * math.pi * bandwidth_Hz
        x = wn * dt_s
        # the sampled error dynamics z^2 - (2 - 2 zeta x) z + (1 - 2 zeta x + x^2) (forward Euler, x = wn dt) are
        # stable only for x < 2 zeta (and, by Jury's test, x^2 - 4 zeta x + 4 > 0 and x^2 - 2 zeta x + 2 > 0)
        if x > 1.0 or not (x < 2.0 * damping and x * x - 4.0 * damping * x + 4.0 > 0 and
                           x * x - 2.0 * damping * x + 2.0 > 0):
            raise ValueError(f"observer bandwidth_Hz={bandwidth_Hz} with damping={damping} is too high for "
                             f"dt_s={dt_s} (wn dt = {x:.3g}: needs <= 1 and a stable sampled loop)")
        self.l1 = 2.0 * damping * wn
        self.l2 = wn * wn
        self.dt_s = dt_s
        self.reset(0.0)

    def reset(self, angle_rad: float, velocity_rad_s: float = 0.0) -> None:
        self.angle = angle_rad
        self.velocity = velocity_rad_s

    def update(self, measured_angle_rad: float, acceleration_rad_s2: float = 0.0) -> float:
        """Advance one sample with the new measurement; returns the velocity estimate (rad/s)."""
        err = measured_angle_rad - self.angle
        dt = self.dt_s
        self.angle += dt * (self.velocity + self.l1 * err)
        self.velocity += dt * (self.l2 * err + acceleration_rad_s2)
        return self.velocity
