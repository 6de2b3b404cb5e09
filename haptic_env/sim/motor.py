"""The DC motor's electrical side and the drive's current loop around it.

Winding: L di/dt = v - R i - k_e w (SI: H, V, ohm, A, V s/rad, rad/s). The mechanical side (rotor
inertia reflected to the carriage, friction, load) is MuJoCo's joint; the two are coupled once per
physics step (w held over the step, the mean torque k_t i applied over it).

Current loop: a discrete PI at the drive's current-loop rate (EPOS4: 25 kHz; here the nearest whole
number of sub-periods per physics step), tuned by pole-zero cancellation of the winding
(kp = L w_c, ki = R w_c), its output voltage limited to the supply with anti-windup. Without
saturation the loop over one physics step is linear in (i, integrator) with inputs (i_ref, w), so it
is advanced by a precomputed transition matrix; when the voltage would saturate, the sub-periods
are stepped one by one.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from haptic_env.params import DriveParams, MotorParams


def winding_step(current_A: float, voltage_V: float, speed_rad_s: float, dt_s: float, motor: MotorParams) -> float:
    """Exact zero-order-hold update of the winding current over dt_s (A)."""
    R, L = motor.resistance_ohm, motor.inductance_H
    i_ss = (voltage_V - motor.back_emf_V_s_rad * speed_rad_s) / R
    return i_ss + (current_A - i_ss) * math.exp(-R * dt_s / L)


class DCMotor:
    """A complete DC motor with a rigid load (inertia J_kg_m2, viscous b_N_m_s at the shaft), driven by
    voltage, advanced exactly (matrix exponential of the linear 2-state model) at period dt_s.
    State: current (A), speed (rad/s). For studies of the motor alone and for tests; the rig's axes
    use `CurrentLoop` with MuJoCo's mechanics instead.
    """

    def __init__(self, motor: MotorParams, load_inertia_kg_m2: float, viscous_N_m_s: float, dt_s: float) -> None:
        if load_inertia_kg_m2 < 0 or viscous_N_m_s < 0 or dt_s <= 0:
            raise ValueError(f"load_inertia_kg_m2={load_inertia_kg_m2}, viscous_N_m_s={viscous_N_m_s} must be >= 0 "
                             f"and dt_s={dt_s} > 0")
        R, L, k = motor.resistance_ohm, motor.inductance_H, motor.torque_constant_Nm_A
        J = motor.rotor_inertia_kg_m2 + load_inertia_kg_m2
        A = np.array([[-R / L, -motor.back_emf_V_s_rad / L], [k / J, -viscous_N_m_s / J]])
        B = np.array([[1.0 / L, 0.0], [0.0, -1.0 / J]])  # inputs: voltage (V), load torque (N m)
        M = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 4))]]) * dt_s)
        self.Ad, self.Bd = M[:2, :2], M[:2, 2:]
        self.state = np.zeros(2)

    def step(self, voltage_V: float, load_torque_Nm: float = 0.0) -> np.ndarray:
        """Advance one period; returns [current A, speed rad/s]."""
        self.state = self.Ad @ self.state + self.Bd @ np.array([voltage_V, load_torque_Nm])
        return self.state


class CurrentLoop:
    """The drive's PI current loop on the winding, advanced one physics step at a time."""

    def __init__(self, motor: MotorParams, drive: DriveParams, dt_s: float) -> None:
        self.motor = motor
        self.n_sub = max(1, int(round(drive.current_loop_rate_Hz * dt_s)))
        self.ts = dt_s / self.n_sub
        wc = 2.0 * math.pi * drive.current_loop_bandwidth_Hz
        self.kp = motor.inductance_H * wc
        self.ki = motor.resistance_ohm * wc
        self.v_max = drive.supply_voltage_V
        self.i_limit = drive.current_limit_A
        R, L, ke = motor.resistance_ohm, motor.inductance_H, motor.back_emf_V_s_rad
        self.decay = math.exp(-R * self.ts / L)
        self.gain = (1.0 - self.decay) / R  # current per volt of (v - k_e w) over one sub-period
        self.ke = ke
        # one sub-period, state x = [i, z] (z = integrator, V), input u = [i_ref, w]:
        # v = kp (i_ref - i) + z ; i+ = a i + g (v - ke w) ; z+ = z + ki ts (i_ref - i)
        a, g, kp, kits = self.decay, self.gain, self.kp, self.ki * self.ts
        A1 = np.array([[a - g * kp, g], [-kits, 1.0]])
        B1 = np.array([[g * kp, -g * ke], [kits, 0.0]])
        An = np.linalg.matrix_power(A1, self.n_sub)
        Bn = sum(np.linalg.matrix_power(A1, k) for k in range(self.n_sub)) @ B1
        # mean current over the step: (1/n) sum_k i_k after each sub-period
        Cm = sum(np.linalg.matrix_power(A1, k + 1) for k in range(self.n_sub))[0] / self.n_sub
        Dm = (sum(sum(np.linalg.matrix_power(A1, j) for j in range(k + 1)) for k in range(self.n_sub)) @ B1)[0] \
            / self.n_sub
        self._An = tuple(float(v) for v in An.ravel())
        self._Bn = tuple(float(v) for v in Bn.ravel())
        self._Cm = tuple(float(v) for v in Cm)
        self._Dm = tuple(float(v) for v in Dm)
        self.reset()

    @property
    def step_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The unsaturated physics step as linear maps of x = [i (A), z (V)] and u = [i_ref (A), w (rad/s)]:
        x+ = An x + Bn u and mean current = Cm x + Dm u (An, Bn 2x2; Cm, Dm length 2)."""
        return (np.array(self._An).reshape(2, 2), np.array(self._Bn).reshape(2, 2), np.array(self._Cm),
                np.array(self._Dm))

    def reset(self) -> None:
        self.current = 0.0
        self.integrator = 0.0
        self.mean_current = 0.0
        self.voltage = 0.0

    def update(self, current_ref_A: float, speed_rad_s: float) -> float:
        """Advance one physics step toward `current_ref_A` (clipped to the current limit); returns the
        mean current over the step (A), which sets the step's motor torque."""
        lim = self.i_limit
        r = lim if current_ref_A > lim else (-lim if current_ref_A < -lim else current_ref_A)
        i, z = self.current, self.integrator
        kp, v_max = self.kp, self.v_max
        v0 = kp * (r - i) + z
        if -v_max <= v0 <= v_max:
            a0, a1, a2, a3 = self._An
            b0, b1, b2, b3 = self._Bn
            c0, c1 = self._Cm
            d0, d1 = self._Dm
            self.mean_current = mean = c0 * i + c1 * z + d0 * r + d1 * speed_rad_s
            self.current = i_end = a0 * i + a1 * z + b0 * r + b1 * speed_rad_s
            self.integrator = z_end = a2 * i + a3 * z + b2 * r + b3 * speed_rad_s
            self.voltage = v0
            if abs(kp * (r - i_end) + z_end) <= v_max:
                return mean
            # the end of the step would saturate: redo it sub-period by sub-period
            self.current, self.integrator = i, z
        total = 0.0
        for _ in range(self.n_sub):
            e = r - self.current
            v = self.kp * e + self.integrator
            if v > self.v_max or v < -self.v_max:
                v = self.v_max if v > 0 else -self.v_max
                if v * e <= 0:  # anti-windup: integrate only toward leaving saturation
                    self.integrator += self.ki * self.ts * e
            else:
                self.integrator += self.ki * self.ts * e
            self.current = self.decay * self.current + self.gain * (v - self.ke * speed_rad_s)
            total += self.current
            self.voltage = v
        self.mean_current = total / self.n_sub
        return self.mean_current
