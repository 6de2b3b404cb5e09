"""Linear models of the teleoperation architectures, built from the same parameter objects as the loop.

Every architecture in contact with a linear tissue has one mechanical degree of freedom per side, so
its characteristic equation is 1 + L0(s) e^{-sT} = 0 with T the round-trip delay and L0 a
delay-free loop transfer function (python-control ``TransferFunction``). ``TeleopLinearModel`` keeps
the blocks L0 is made of, so it also gives the sampled loop of the simulation (``loop_discrete``) and
the two-port hybrid parameters (``controllers.stability.twoport``).

Blocks (position domain, s = Laplace variable):

* master with hand: Pm(s) = 1 / ((M + m_h) s^2 + (B + b_h) s + k_h), force -> handle position;
* slave tracking Gs(s) = x_s / x_c (ideal: 1; first order: 1 / (tau s + 1); or any TF);
* tissue Ze(s) = k_e + b_e s (linearised at the operating point);
* controllers from the architecture parameters.

P-P and P-F are special cases of the four-channel form of
:class:`~controllers.teleop.architectures.FourChannelParams`; with it

    L0 = -(c4 Cm Gs - c2 Ze Gs)(c1 Pm - c3 A Hm Pm) / ((1 + (c6 Hm + Cm) Pm)(1 + c5 A Ze Gs)),

Cm = kp + kd s, Hm = k_h + b_h s (the measured hand force), A = 1 / (b_a s + k_a). Wave variables:
L0 = -Gamma_m Gamma_e with reflection coefficients Gamma = (Z - b) / (Z + b) of the master (device +
hand) and slave (tissue seen through the slave) impedances, |Gamma| <= 1 for passive terminations:
stable for any delay. Time-domain passivity control is time varying and has no linear model.

The four-channel family is assembled as a state-space interconnection of those blocks (algebraic
loops solved exactly, minimal by construction); TransferFunctions are derived from it. The sampled
loop is used in state-space form by the margin functions: polynomial forms lose all precision when
the poles of a sampled loop cluster near z = 1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.linalg import expm

from controllers.teleop._validate import require_finite, require_nonnegative, require_positive
from controllers.teleop.architectures import (
    ArchitectureParams,
    FourChannelParams,
    PositionForceParams,
    PositionPositionParams,
    TimeDomainPassivityParams,
    WaveVariableParams,
)
from controllers.teleop.channel import ChannelParams
from controllers.teleop.master import HandImpedance, MasterDeviceParams
from controllers.teleop.slave import IdealSlaveParams


@dataclass(frozen=True)
class LinearEnvironment:
    """Tissue linearised at the operating point: force = k_e x + b_e v (N).

    Attributes:
        stiffness_N_per_m: k_e (N/m), >= 0.
        damping_Ns_per_m: b_e (N s/m), >= 0.
    """

    stiffness_N_per_m: float
    damping_Ns_per_m: float = 0.0

    def __post_init__(self) -> None:
        require_nonnegative("LinearEnvironment", "stiffness_N_per_m", self.stiffness_N_per_m)
        require_nonnegative("LinearEnvironment", "damping_Ns_per_m", self.damping_Ns_per_m)

    @classmethod
    def from_ideal_slave(cls, params: IdealSlaveParams, axis: int = 0) -> LinearEnvironment:
        """The tissue of an :class:`IdealSlaveParams` along ``axis`` (diagonal term)."""
        k = params.stiffness_matrix()
        return cls(float(k[axis, axis]), params.damping_per_axis()[axis])


def linearise_stiffness(
    position_m: Sequence[float],
    force_N: Sequence[float],
    operating_point_m: float,
    half_width_m: float | None = None,
) -> float:
    """Slope dF/dx (N/m) of a measured force-position curve at ``operating_point_m``.

    Least-squares line through the samples within ``half_width_m`` of the point (default: the two
    nearest samples on each side, and the point itself if sampled). Positions must be strictly
    increasing.
    """
    x = np.asarray(position_m, dtype=float)
    f = np.asarray(force_N, dtype=float)
    if x.ndim != 1 or x.shape != f.shape or x.size < 2:
        raise ValueError(
            "linearise_stiffness: position_m and force_N must be 1-D of equal length >= 2, "
            f"got {x.shape}, {f.shape}"
        )
    if np.any(np.diff(x) <= 0):
        raise ValueError("linearise_stiffness: position_m must be strictly increasing")
    x0 = require_finite("linearise_stiffness", "operating_point_m", operating_point_m)
    if not x[0] <= x0 <= x[-1]:
        raise ValueError(
            f"linearise_stiffness: operating_point_m = {x0!r} outside the data [{x[0]}, {x[-1]}]"
        )
    if half_width_m is None:
        below, above = np.flatnonzero(x < x0)[-2:], np.flatnonzero(x > x0)[:2]
        sel = np.concatenate([below, np.flatnonzero(x == x0), above])
    else:
        require_positive("linearise_stiffness", "half_width_m", half_width_m)
        sel = np.flatnonzero(np.abs(x - x0) <= half_width_m)
        if sel.size < 2:
            raise ValueError(f"linearise_stiffness: fewer than 2 samples within {half_width_m} m of {x0} m")
    return float(np.polyfit(x[sel], f[sel], 1)[0])


@dataclass(frozen=True)
class SlaveTracking:
    """Closed-loop position tracking of the slave, x_s / x_c, as a continuous TF (None = ideal, 1)."""

    transfer_function: ct.TransferFunction | None = None

    def __post_init__(self) -> None:
        g = self.transfer_function
        if g is not None:
            if not isinstance(g, ct.TransferFunction) or not g.isctime() or g.ninputs != 1 or g.noutputs != 1:
                raise TypeError(
                    f"SlaveTracking: transfer_function must be a continuous SISO TransferFunction, got {g!r}"
                )
            num, den = _nd(g)
            if len(num) > len(den):
                raise ValueError("SlaveTracking: transfer_function must be proper")

    @classmethod
    def ideal(cls) -> SlaveTracking:
        """A perfect position source (deadbeat in the sampled loop)."""
        return cls(None)

    @classmethod
    def first_order(cls, time_constant_s: float) -> SlaveTracking:
        """1 / (tau s + 1); tau = 0 gives the ideal slave."""
        tau = require_nonnegative("SlaveTracking.first_order", "time_constant_s", time_constant_s)
        return cls(None) if tau == 0 else cls(ct.tf([1.0], [tau, 1.0]))

    @classmethod
    def from_bandwidth(cls, bandwidth_hz: float) -> SlaveTracking:
        """First-order tracking with -3 dB bandwidth ``bandwidth_hz`` (Hz)."""
        f = require_positive("SlaveTracking.from_bandwidth", "bandwidth_hz", bandwidth_hz)
        return cls.first_order(1.0 / (2.0 * np.pi * f))

    @classmethod
    def from_ideal_slave(cls, params: IdealSlaveParams) -> SlaveTracking:
        """The tracking of an :class:`IdealSlaveParams` (its lag time constant)."""
        return cls.first_order(params.lag_time_constant_s)

    @property
    def is_ideal(self) -> bool:
        return self.transfer_function is None

    def tf(self) -> ct.TransferFunction:
        """Gs(s)."""
        return ct.tf([1.0], [1.0]) if self.transfer_function is None else self.transfer_function

    def block(self, dt_s: float | None) -> _Block:
        """Slave as a block from setpoint to its (position, velocity) readings.

        Continuous (``dt_s`` None): inputs (x_c, v_c), outputs (x_s, v_s). Sampled: the setpoint is held
        over a period and read at the end of it (left limit), input x_c; the ideal slave then reads
        x_c(k-1) and its mean velocity (x_c(k-1) - x_c(k-2)) / dt.
        """
        if self.transfer_function is None:
            if dt_s is None:
                return _static(np.eye(2), ["xc", "vc"], ["xs", "vs"])
            return _Block(
                np.array([[0.0, 0.0], [1.0, 0.0]]),
                np.array([[1.0], [0.0]]),
                np.array([[1.0, 0.0], [1.0 / dt_s, -1.0 / dt_s]]),
                np.zeros((2, 1)),
                ["xc"],
                ["xs", "vs"],
            )
        g = ct.ss(self.transfer_function)
        ag, bg, cg, dg = (np.asarray(x, dtype=float) for x in (g.A, g.B, g.C, g.D))
        if np.any(dg != 0.0):
            raise ValueError(
                "SlaveTracking: a tracking TF with direct feedthrough other than the ideal 1 is not supported"
            )
        if dt_s is None:
            return _Block(
                ag,
                bg,
                np.vstack([cg, cg @ ag]),
                np.array([[0.0], [float((cg @ bg).item())]]),
                ["xc"],
                ["xs", "vs"],
            )
        phi, gam = _zoh(ag, bg, dt_s)
        n = ag.shape[0]
        a = np.zeros((n + 1, n + 1))
        a[:n, :n] = phi
        b = np.vstack([gam, [[1.0]]])
        c = np.zeros((2, n + 1))
        c[0, :n] = cg
        c[1, :n] = cg @ ag
        c[1, n] = float((cg @ bg).item())  # velocity at the end of the step sees the setpoint held during it
        return _Block(a, b, c, np.zeros((2, 1)), ["xc"], ["xs", "vs"])


@dataclass(frozen=True)
class SampledSlave:
    """Slave and tissue together as one sampled block at the loop period: setpoint -> readings.

    ``system`` is a discrete ``control.StateSpace`` (``dt`` = the loop period) with one input, the
    setpoint x_c(k) sent at step k, and three outputs, the reading of time k: slave position x_s (m),
    velocity v_s (m/s) and tissue force f_e (N, + resists insertion), all deviations from an operating
    point. No direct feedthrough: the reading of time k depends on setpoints up to k-1, so the block
    carries the slave's own step (the ideal slave of :meth:`SlaveTracking.block` is the special case
    x_s(k) = x_c(k-1)). Used by the sampled loop (``loop_discrete_ss``) in place of the slave tracking
    and the tissue blocks, when a model of the real slave's sampled dynamics exists (e.g. the rig's drive
    at its servo rate lifted to the loop period, ``haptic_env.teleop_slave.rig_sampled_slave``).
    """

    system: ct.StateSpace

    def __post_init__(self) -> None:
        g = self.system
        if not isinstance(g, ct.StateSpace) or not g.isdtime(strict=True):
            raise TypeError(f"SampledSlave: system must be a discrete-time StateSpace, got {g!r}")
        if g.ninputs != 1 or g.noutputs != 3:
            raise ValueError(
                f"SampledSlave: system needs 1 input (x_c) and 3 outputs (x_s, v_s, f_e), got {g.ninputs} and "
                f"{g.noutputs}"
            )
        if np.any(np.asarray(g.D) != 0.0):
            raise ValueError("SampledSlave: system must have no direct feedthrough (D = 0)")

    @property
    def dt_s(self) -> float:
        return float(self.system.dt)

    def block(self) -> _Block:
        g = self.system
        return _Block(
            np.asarray(g.A, dtype=float),
            np.asarray(g.B, dtype=float),
            np.asarray(g.C, dtype=float),
            np.zeros((3, 1)),
            ["xc"],
            ["xs", "vs", "fe"],
        )

    def _response(self, z: np.ndarray) -> np.ndarray:
        """C (z I - A)^-1 B at each z: (len(z), 3) complex, columns (x_s, v_s, f_e) per unit x_c."""
        g = self.system
        a, b, c = (np.asarray(x, dtype=float) for x in (g.A, g.B, g.C))
        eye = np.eye(a.shape[0])
        return np.array([c @ np.linalg.solve(zi * eye - a, b) for zi in z])[:, :, 0]

    def frequency_response(self, omega_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_s / x_c, f_e / x_c) at z = exp(j w dt) for frequencies ``omega_rad_s`` (rad/s)."""
        w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
        out = self._response(np.exp(1j * w * self.dt_s))
        return out[:, 0], out[:, 2]

    def impedance(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """Tissue force over slave position read at the same step, f_e / x_s (N/m, complex)."""
        gx, gf = self.frequency_response(omega_rad_s)
        return gf / gx

    def minimal(self, rel_tol: float = 1e-8, n_grid: int = 2000) -> SampledSlave:
        """Balanced truncation (square-root method, discrete Gramians by ``scipy.linalg``) that drops the
        states whose Hankel singular values are below ``rel_tol`` x the largest: the uncontrollable or
        unobservable parts of a model built from physical blocks (e.g. column modes the knife does not
        excite). Outputs are scaled by their peak gain on ``n_grid`` frequencies first; the dropped part
        bounds the scaled error by 2 x the sum of the dropped singular values. Needs a stable system.
        Written here because python-control's ``balred`` and ``minreal`` for state space need slycot."""
        from scipy.linalg import solve_discrete_lyapunov

        g = self.system
        a, b, c = (np.asarray(x, dtype=float) for x in (g.A, g.B, g.C))
        if np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
            raise ValueError("SampledSlave.minimal: the system must be stable")
        resp = np.abs(self._response(np.exp(1j * np.linspace(1e-3, np.pi, n_grid))))
        scale = np.maximum(resp.max(axis=0), 1e-300)
        cs = c / scale[:, None]
        p = solve_discrete_lyapunov(a, b @ b.T)
        q = solve_discrete_lyapunov(a.T, cs.T @ cs)

        def root(m: np.ndarray) -> np.ndarray:
            e, v = np.linalg.eigh(0.5 * (m + m.T))
            return v * np.sqrt(np.clip(e, 0.0, None))

        lp, lq = root(p), root(q)
        u, sv, vt = np.linalg.svd(lq.T @ lp)
        r = int(np.sum(sv > rel_tol * sv[0]))
        s_half = 1.0 / np.sqrt(sv[:r])
        t = lp @ vt[:r].T * s_half
        ti = (s_half[:, None] * u[:, :r].T) @ lq.T
        return SampledSlave(ct.ss(ti @ a @ t, ti @ b, c @ t, np.zeros((3, 1)), self.dt_s))

    def with_force_filter(self, h: ct.TransferFunction) -> SampledSlave:
        """The same slave with its force reading passed through ``h`` (a strictly proper TF; a continuous
        one is discretised by zero-order hold at the loop period), e.g. a force estimator's lag."""
        hd = h if h.isdtime(strict=True) else ct.sample_system(h, self.dt_s, "zoh")
        hs = ct.ss(hd)
        if abs(float(hs.dt) - self.dt_s) > 1e-12 * self.dt_s or np.any(np.asarray(hs.D) != 0.0):
            raise ValueError("SampledSlave.with_force_filter: h must be strictly proper at the loop period")
        g = self.system
        a, b, c = (np.asarray(x, dtype=float) for x in (g.A, g.B, g.C))
        ah, bh, ch = (np.asarray(x, dtype=float) for x in (hs.A, hs.B, hs.C))
        n, nh = a.shape[0], ah.shape[0]
        a2 = np.block([[a, np.zeros((n, nh))], [bh @ c[2:3, :], ah]])
        b2 = np.vstack([b, np.zeros((nh, 1))])
        c2 = np.vstack([np.hstack([c[:2, :], np.zeros((2, nh))]), np.hstack([np.zeros((1, n)), ch])])
        return SampledSlave(ct.ss(a2, b2, c2, np.zeros((3, 1)), self.dt_s))


@dataclass(frozen=True)
class _Block:
    """A linear block x' = A x + B u, y = C x + D u with named inputs and outputs."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    inputs: list[str]
    outputs: list[str]


def _static(d: Sequence[Sequence[float]], inputs: list[str], outputs: list[str]) -> _Block:
    dm = np.asarray(d, dtype=float)
    return _Block(
        np.zeros((0, 0)), np.zeros((0, dm.shape[1])), np.zeros((dm.shape[0], 0)), dm, inputs, outputs
    )


def _zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a * dt_s
    aug[:n, n:] = b * dt_s
    e = expm(aug)
    return e[:n, :n], e[:n, n:]


def _assemble(blocks: list[_Block], inp: str, out: str, dt: float) -> ct.StateSpace:
    """Connect blocks by signal name (each output name once; inputs are outputs or ``inp``) and return
    the system from ``inp`` to ``out``. Algebraic loops are solved exactly: y = (I - D M)^-1 (C x + D N r).
    Written here because control.interconnect refuses algebraic loops and linearises numerically."""
    names = [o for blk in blocks for o in blk.outputs]
    if len(set(names)) != len(names):
        raise ValueError(f"_assemble: duplicate outputs in {names}")
    idx = {o: i for i, o in enumerate(names)}
    n_states = sum(blk.a.shape[0] for blk in blocks)
    n_in = sum(len(blk.inputs) for blk in blocks)
    a = np.zeros((n_states, n_states))
    b = np.zeros((n_states, n_in))
    c = np.zeros((len(names), n_states))
    d = np.zeros((len(names), n_in))
    m = np.zeros((n_in, len(names)))
    nvec = np.zeros((n_in, 1))
    xs = us = ys = 0
    for blk in blocks:
        nx, nu, ny = blk.a.shape[0], len(blk.inputs), len(blk.outputs)
        a[xs : xs + nx, xs : xs + nx] = blk.a
        b[xs : xs + nx, us : us + nu] = blk.b
        c[ys : ys + ny, xs : xs + nx] = blk.c
        d[ys : ys + ny, us : us + nu] = blk.d
        for j, name in enumerate(blk.inputs):
            if name == inp:
                nvec[us + j, 0] = 1.0
            elif name in idx:
                m[us + j, idx[name]] = 1.0
            else:
                raise ValueError(f"_assemble: input {name!r} is not connected")
        xs, us, ys = xs + nx, us + nu, ys + ny
    lhs = np.eye(len(names)) - d @ m
    cy = np.linalg.solve(lhs, c)
    dy = np.linalg.solve(lhs, d @ nvec)
    a_cl = a + b @ m @ cy
    b_cl = b @ (m @ dy + nvec)
    row = idx[out]
    return ct.ss(a_cl, b_cl, cy[row : row + 1, :], dy[row : row + 1, :], dt)


def _negate(sys: ct.StateSpace) -> ct.StateSpace:
    return ct.ss(sys.A, sys.B, -sys.C, -sys.D, sys.dt)


def _nd(g: ct.TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    num = np.trim_zeros(np.atleast_1d(np.asarray(g.num[0][0], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(g.den[0][0], dtype=float)), "f")
    return (num if num.size else np.zeros(1)), den


def _min(g: ct.TransferFunction) -> ct.TransferFunction:
    """Cancel common pole-zero pairs (the block algebra creates many)."""
    try:
        return ct.minreal(g, tol=1e-9, verbose=False)
    except Exception:  # pragma: no cover - minreal failing leaves the TF correct, only larger
        return g


@dataclass(frozen=True)
class _FourChannelCoeffs:
    kp: float
    kd: float
    c1: float
    c2: float
    c3: float
    c4: float
    c5: float
    c6: float
    adm_b: float
    adm_k: float


@dataclass(frozen=True)
class TeleopLinearModel:
    """Linear model of one axis of a teleoperator in contact (see the module docstring).

    Attributes:
        architecture: name of the architecture.
        device_mass_kg, device_damping_Ns_per_m: master device alone (M, B).
        hand: the operator's hand impedance.
        environment: tissue at the operating point.
        slave: slave tracking.
        forward_delay_s, backward_delay_s: one-way delays T1, T2 (s).
        coefficients: four-channel gains (P-P, P-F and 4-channel), or None.
        wave_impedance_Ns_per_m: b for wave variables, or None.
        sampled_slave: slave and tissue as one sampled block, used by the sampled loop at its period
            instead of ``slave`` and ``environment`` (which the continuous analyses keep using), or None.
    """

    architecture: str
    device_mass_kg: float
    device_damping_Ns_per_m: float
    hand: HandImpedance
    environment: LinearEnvironment
    slave: SlaveTracking
    forward_delay_s: float
    backward_delay_s: float
    coefficients: _FourChannelCoeffs | None = None
    wave_impedance_Ns_per_m: float | None = None
    sampled_slave: SampledSlave | None = None

    @property
    def round_trip_delay_s(self) -> float:
        """T = T1 + T2 (s)."""
        return self.forward_delay_s + self.backward_delay_s

    def with_delays(self, forward_delay_s: float, backward_delay_s: float) -> TeleopLinearModel:
        """The same model with other one-way delays (s)."""
        from dataclasses import replace

        require_nonnegative("TeleopLinearModel.with_delays", "forward_delay_s", forward_delay_s)
        require_nonnegative("TeleopLinearModel.with_delays", "backward_delay_s", backward_delay_s)
        return replace(self, forward_delay_s=float(forward_delay_s), backward_delay_s=float(backward_delay_s))

    # -- state-space assembly of the four-channel family (exact algebra, minimal by construction)
    def _master_ss(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.device_mass_kg + self.hand.mass_kg
        b = self.device_damping_Ns_per_m + self.hand.damping_Ns_per_m
        k = self.hand.stiffness_N_per_m
        return np.array([[0.0, 1.0], [-k / m, -b / m]]), np.array([[0.0], [1.0 / m]])

    def _four_channel_blocks(self, dt_s: float | None) -> list[_Block]:
        c = self.coefficients
        kh, bh = self.hand.stiffness_N_per_m, self.hand.damping_Ns_per_m
        ke, be = self.environment.stiffness_N_per_m, self.environment.damping_Ns_per_m
        a, bm = self._master_ss()
        if dt_s is not None:
            a, bm = _zoh(a, bm, dt_s)
        sampled = self.sampled_slave if dt_s is not None else None
        if sampled is not None and abs(sampled.dt_s - dt_s) > 1e-12 * dt_s:
            raise ValueError(
                f"TeleopLinearModel: the sampled slave has dt = {sampled.dt_s!r} s, the loop dt_s = {dt_s!r} s"
            )
        blocks = [
            _Block(a, bm, np.eye(2), np.zeros((2, 1)), ["F"], ["xm", "vm"]),
            _static(
                [[1.0, -(c.c6 * kh + c.kp), -(c.c6 * bh + c.kd)], [0.0, -kh, -bh]],
                ["r", "xm", "vm"],
                ["F", "fhm"],
            ),
            _static([[c.c4 * c.kp, c.c4 * c.kd, -c.c2]], ["xs", "vs", "fe"], ["r_out"]),
        ]
        if sampled is None:
            blocks.insert(2, _static([[ke, be]], ["xs", "vs"], ["fe"]))
        admittance = c.c3 != 0.0 or c.c5 != 0.0
        continuous = dt_s is None
        if admittance:
            if continuous:
                if c.adm_b <= 0.0:
                    raise ValueError(
                        "TeleopLinearModel: the continuous four-channel model needs "
                        "admittance_damping_Ns_per_m > 0 when c3 or c5 is not 0"
                    )
                blocks.append(
                    _Block(
                        np.array([[-c.adm_k / c.adm_b]]),
                        np.array([[1.0 / c.adm_b]]),
                        np.array([[1.0], [-c.adm_k / c.adm_b]]),
                        np.array([[0.0], [1.0 / c.adm_b]]),
                        ["ua"],
                        ["y", "ydot"],
                    )
                )
            else:
                den = c.adm_b + c.adm_k * dt_s  # implicit Euler, the new value is used at once
                ar, g = c.adm_b / den, dt_s / den
                blocks.append(
                    _Block(
                        np.array([[ar]]), np.array([[g]]), np.array([[ar]]), np.array([[g]]), ["ua"], ["y"]
                    )
                )
        if continuous:
            ins = ["xm", "vm", "fhm", "fe"] + (["y", "ydot"] if admittance else [])
            d = [
                [c.c1, 0.0, 0.0, 0.0] + ([1.0, 0.0] if admittance else []),
                [0.0, c.c1, 0.0, 0.0] + ([0.0, 1.0] if admittance else []),
                [0.0, 0.0, c.c3, -c.c5] + ([0.0, 0.0] if admittance else []),
            ]
            blocks.append(_static(d, ins, ["xc", "vc", "ua"]))
        else:
            ins = ["xm", "fhm", "fe"] + (["y"] if admittance else [])
            d = [
                [c.c1, 0.0, 0.0] + ([1.0] if admittance else []),
                [0.0, c.c3, -c.c5] + ([0.0] if admittance else []),
            ]
            blocks.append(_static(d, ins, ["xc", "ua"]))
        blocks.append(self.slave.block(dt_s) if sampled is None else sampled.block())
        return blocks

    def loop_ss(self) -> ct.StateSpace:
        """Delay-free loop L0 as a StateSpace (continuous); see :meth:`loop`."""
        if self.wave_impedance_Ns_per_m is not None:
            return ct.ss(self.loop())
        if self.coefficients is None:
            raise ValueError(f"TeleopLinearModel: architecture {self.architecture!r} has no linear loop")
        return _negate(_assemble(self._four_channel_blocks(None), "r", "r_out", 0))

    def loop(self) -> ct.TransferFunction:
        """Delay-free loop L0(s): the closed loop is 1 + L0(s) e^{-sT} = 0."""
        if self.wave_impedance_Ns_per_m is not None:
            gs = self.slave.tf()
            b = self.wave_impedance_Ns_per_m
            m = self.device_mass_kg + self.hand.mass_kg
            bm = self.device_damping_Ns_per_m + self.hand.damping_Ns_per_m
            k = self.hand.stiffness_N_per_m
            gamma_m = ct.tf([m, bm - b, k], [m, bm + b, k])  # (Zm - b)/(Zm + b), Zm = m s + bm + k/s
            ze = ct.tf([self.environment.damping_Ns_per_m, self.environment.stiffness_N_per_m], [1.0]) * gs
            s_b = ct.tf([b, 0.0], [1.0])
            gamma_e = (ze - s_b) / (ze + s_b)  # Ze = (k_e + b_e s) Gs / s
            return _min(-gamma_m * gamma_e)
        return _min(ct.tf(self.loop_ss()))

    def loop_discrete_ss(self, dt_s: float) -> ct.StateSpace:
        """Delay-free loop of the sampled simulation at period ``dt_s`` (s), as a discrete StateSpace:
        ZOH master, slave readings at the end of each step, implicit-Euler admittance. The channel
        adds z^-(n1 + n2)."""
        require_positive("TeleopLinearModel.loop_discrete", "dt_s", dt_s)
        if self.coefficients is None:
            raise ValueError(
                f"TeleopLinearModel.loop_discrete: no sampled model for {self.architecture!r} (wave "
                "ports are analysed through their passivity; use loop() for the continuous model)"
            )
        return _negate(_assemble(self._four_channel_blocks(dt_s), "r", "r_out", dt_s))

    def loop_discrete(self, dt_s: float) -> ct.TransferFunction:
        """:meth:`loop_discrete_ss` as a TransferFunction in z."""
        return _min(ct.tf(self.loop_discrete_ss(dt_s)))

    def device_impedance(self, s: np.ndarray) -> np.ndarray:
        """Z_md(s) = M s + B of the device alone (velocity domain), at complex ``s``."""
        return self.device_mass_kg * s + self.device_damping_Ns_per_m


def _delay_of(value: float | ChannelParams, name: str) -> float:
    if isinstance(value, ChannelParams):
        return float(value.delay_s)
    return require_nonnegative("linear_model", name, value)


def linear_model(
    architecture: ArchitectureParams,
    master: MasterDeviceParams,
    hand: HandImpedance,
    environment: LinearEnvironment | float,
    slave: SlaveTracking | ct.TransferFunction | float | None = None,
    forward_delay_s: float | ChannelParams = 0.0,
    backward_delay_s: float | ChannelParams = 0.0,
    sampled_slave: SampledSlave | None = None,
) -> TeleopLinearModel:
    """Linear model of one axis from the parameter objects the loop uses.

    Args:
        architecture: P-P, P-F, four-channel or wave parameters.
        master: the device axis (its mass and damping; force limits and stops are not linear).
        hand: the operator's hand.
        environment: the linearised tissue, or its stiffness (N/m).
        slave: slave tracking: a SlaveTracking, a continuous TF x_s/x_c, a first-order bandwidth (Hz),
            or None for the ideal slave.
        forward_delay_s, backward_delay_s: one-way delays (s), or the ChannelParams (nominal delay;
            jitter and loss are not linear).
        sampled_slave: optional sampled model of slave and tissue together for the sampled loop
            (:class:`SampledSlave`); ``slave`` and ``environment`` remain the continuous model.
    """
    if isinstance(architecture, TimeDomainPassivityParams):
        raise TypeError(
            "linear_model: time-domain passivity control is time varying and has no linear model; analyse "
            "its underlying position-force loop with PositionForceParams(force_gain=...) instead"
        )
    if not isinstance(master, MasterDeviceParams):
        raise TypeError(f"linear_model: master must be MasterDeviceParams, got {type(master).__name__}")
    if not isinstance(hand, HandImpedance):
        raise TypeError(f"linear_model: hand must be HandImpedance, got {type(hand).__name__}")
    if sampled_slave is not None and not isinstance(sampled_slave, SampledSlave):
        raise TypeError(f"linear_model: sampled_slave must be SampledSlave, got {type(sampled_slave).__name__}")
    env = environment if isinstance(environment, LinearEnvironment) else LinearEnvironment(float(environment))
    if slave is None:
        tracking = SlaveTracking.ideal()
    elif isinstance(slave, SlaveTracking):
        tracking = slave
    elif isinstance(slave, int | float) and not isinstance(slave, bool):
        tracking = SlaveTracking.from_bandwidth(float(slave))
    else:
        tracking = SlaveTracking(slave)
    t1 = _delay_of(forward_delay_s, "forward_delay_s")
    t2 = _delay_of(backward_delay_s, "backward_delay_s")
    common = dict(
        device_mass_kg=master.mass_kg,
        device_damping_Ns_per_m=master.damping_Ns_per_m,
        hand=hand,
        environment=env,
        slave=tracking,
        forward_delay_s=t1,
        backward_delay_s=t2,
        sampled_slave=sampled_slave,
    )
    if isinstance(architecture, PositionForceParams):
        coeffs = _FourChannelCoeffs(0.0, 0.0, 1.0, architecture.force_gain, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return TeleopLinearModel("position-force", coefficients=coeffs, **common)
    if isinstance(architecture, PositionPositionParams):
        coeffs = _FourChannelCoeffs(
            architecture.kp_N_per_m, architecture.kd_Ns_per_m, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0
        )
        return TeleopLinearModel("position-position", coefficients=coeffs, **common)
    if isinstance(architecture, FourChannelParams):
        a = architecture
        coeffs = _FourChannelCoeffs(
            a.kp_N_per_m,
            a.kd_Ns_per_m,
            a.c1,
            a.c2,
            a.c3,
            a.c4,
            a.c5,
            a.c6,
            a.admittance_damping_Ns_per_m,
            a.admittance_stiffness_N_per_m,
        )
        return TeleopLinearModel("four-channel", coefficients=coeffs, **common)
    if isinstance(architecture, WaveVariableParams):
        return TeleopLinearModel(
            "wave-variables", wave_impedance_Ns_per_m=architecture.impedance_Ns_per_m, **common
        )
    raise TypeError(f"linear_model: unknown architecture parameters {type(architecture).__name__}")


def principal_stiffnesses(stiffness_matrix: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (N/m, ascending) and unit eigenvectors (columns) of a symmetric tissue stiffness
    matrix. A loop with the same master on every axis splits along these directions; the largest
    eigenvalue sets the critical delay."""
    k = np.asarray(stiffness_matrix, dtype=float)
    if k.ndim != 2 or k.shape[0] != k.shape[1]:
        raise ValueError(f"principal_stiffnesses: need a square matrix, got shape {k.shape}")
    if not np.allclose(k, k.T):
        raise ValueError("principal_stiffnesses: the stiffness matrix must be symmetric")
    return np.linalg.eigh(k)


def multi_axis_critical_delay(
    model_for_stiffness: Callable[[float], TeleopLinearModel], stiffness_matrix: Sequence[Sequence[float]]
) -> tuple[float, np.ndarray]:
    """Critical round-trip delay (s) of a multi-axis loop with identical axes: the minimum over the
    principal stiffnesses of the single-axis exact delay margin. Returns (T*, T* per eigenvalue)."""
    from controllers.stability.margins import delay_margin

    eig, _ = principal_stiffnesses(stiffness_matrix)
    per_axis = np.array([delay_margin(model_for_stiffness(float(k))).critical_delay_s for k in eig])
    return float(np.min(per_axis)), per_axis
