"""The teleoperator as a two-port between hand and tissue: hybrid parameters and Llewellyn's criterion.

Hybrid form (velocity domain, the device's own impedance inside the two-port, hand and tissue
outside as its terminations):

    [ F_h  ]   [ h11  h12 ] [ v_h ]
    [ -v_e ] = [ h21  h22 ] [ F_e ]

Llewellyn: the two-port is absolutely stable (stable with every passive hand and tissue) iff at
every frequency Re h11 >= 0, Re h22 >= 0 and

    eta = (2 Re h11 Re h22 - Re(h12 h21)) / |h12 h21| >= 1

(for a unilateral two-port, h12 h21 = 0, the first two conditions suffice; eta is reported as inf).
The transmitted impedance with a tissue Z_e is Z_t = h11 - h12 h21 Z_e / (1 + h22 Z_e).

Four-channel family (P-P and P-F included), velocity domain with C' = kd + kp / s, E_i = e^{-s T_i}:

    (1 + c6) F_h = (Z_md + C' - c6 m_h s) v_h - c4 C' E2 v_e + c2 E2 F_e
    v_e = Gs (c1 E1 v_h + s A (c3 E1 (F_h + m_h s v_h) - c5 F_e)),  A = 1 / (b_a s + k_a),

solved per frequency. F_h is the port's force, the hand termination's whole force (its mass m_h, damping
and stiffness); the controller's c3 and c6 channels take the force the handle's sensor reads, F_h + m_h s v_h,
as the loop model and the simulation do. Wave variables: a lossless line of impedance b between the device and the
slave, h = [[Z_md + b tanh, sech], [-Gs sech, Gs tanh / b]] with tanh = (1 - E)/(1 + E) and
sech = 2 E_i / (1 + E), E = E1 E2 (T1 = T2 gives the textbook tanh(s T1), sech(s T1)).
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from controllers.stability.models import TeleopLinearModel


@dataclass(frozen=True)
class HybridParameters:
    """h11 (N s/m), h12 (-), h21 (-), h22 (m/(N s)) over frequency, as FrequencyResponseData."""

    omega_rad_s: np.ndarray
    h11: ct.FrequencyResponseData
    h12: ct.FrequencyResponseData
    h21: ct.FrequencyResponseData
    h22: ct.FrequencyResponseData

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The four parameters as complex arrays over ``omega_rad_s``."""
        return tuple(np.asarray(h.frdata[0, 0, :]) for h in (self.h11, self.h12, self.h21, self.h22))

    def transmitted_impedance(self, environment_impedance: np.ndarray) -> np.ndarray:
        """Z_t = h11 - h12 h21 Z_e / (1 + h22 Z_e) felt at the hand for tissue impedance Z_e(jw)."""
        h11, h12, h21, h22 = self.arrays()
        ze = np.asarray(environment_impedance)
        return h11 - h12 * h21 * ze / (1.0 + h22 * ze)


@dataclass(frozen=True)
class LlewellynResult:
    """Llewellyn's absolute stability over frequency.

    Attributes:
        omega_rad_s: frequencies (rad/s).
        re_h11, re_h22: real parts.
        eta: Llewellyn's eta (inf for a unilateral two-port).
        absolutely_stable: all conditions hold at every frequency (to ``tolerance``).
        worst_eta, worst_omega_rad_s: smallest eta and where.
    """

    omega_rad_s: np.ndarray
    re_h11: np.ndarray
    re_h22: np.ndarray
    eta: np.ndarray
    absolutely_stable: bool
    worst_eta: float
    worst_omega_rad_s: float


def hybrid_parameters(model: TeleopLinearModel, omega_rad_s: np.ndarray) -> HybridParameters:
    """Hybrid parameters of ``model`` at the frequencies ``omega_rad_s`` (rad/s, > 0)."""
    w = np.asarray(omega_rad_s, dtype=float)
    if w.ndim != 1 or w.size == 0 or np.any(w <= 0):
        raise ValueError(
            "hybrid_parameters: omega_rad_s must be a non-empty 1-D array of positive frequencies"
        )
    s = 1j * w
    e1 = np.exp(-s * model.forward_delay_s)
    e2 = np.exp(-s * model.backward_delay_s)
    num, den = (
        np.atleast_1d(np.asarray(x, dtype=float))
        for x in (model.slave.tf().num[0][0], model.slave.tf().den[0][0])
    )
    gs = np.polyval(num, s) / np.polyval(den, s)
    zmd = model.device_impedance(s)
    if model.wave_impedance_Ns_per_m is not None:
        b = model.wave_impedance_Ns_per_m
        # closed forms on the imaginary axis: (1 - E) / (1 + E) = j tan(wT/2), 2 E_i / (1 + E) =
        # e^{+-jw(T1 - T2)/2} / cos(wT/2); the quotients themselves lose the exact zero real parts to rounding
        # near wT = (2k + 1) pi, where 1 + E vanishes
        t1, t2 = model.forward_delay_s, model.backward_delay_s
        half = 0.5 * w * (t1 + t2)
        th = 1j * np.tan(half)
        h11 = zmd + b * th
        h12 = np.exp(0.5j * w * (t1 - t2)) / np.cos(half)
        h21 = -gs * np.exp(0.5j * w * (t2 - t1)) / np.cos(half)
        h22 = gs * th / b
    else:
        c = model.coefficients
        cp = c.kd + c.kp / s
        adm = 1.0 / (c.adm_b * s + c.adm_k) if (c.adm_b or c.adm_k) else np.zeros_like(s)
        sa = s * adm
        # the controller's hand force (c3, c6) is what the handle's sensor reads, as in the loop model and the
        # simulation: the hand's spring and damper, i.e. the port force plus the hand's own inertia m_h s v_h
        mh_s = model.hand.mass_kg * s
        # unknowns (F_h, v_e); two inputs: v_h = 1 and F_e = 1
        a11 = (1.0 + c.c6) * np.ones_like(s)
        a12 = c.c4 * cp * e2
        a21 = -gs * sa * c.c3 * e1
        a22 = np.ones_like(s)
        det = a11 * a22 - a12 * a21
        out = []
        for b1, b2 in ((zmd + cp - c.c6 * mh_s, gs * e1 * (c.c1 + sa * c.c3 * mh_s)), (c.c2 * e2, -gs * sa * c.c5)):
            fh = (b1 * a22 - a12 * b2) / det
            ve = (a11 * b2 - a21 * b1) / det
            out.append((fh, ve))
        (fh_v, ve_v), (fh_f, ve_f) = out
        h11, h21, h12, h22 = fh_v, -ve_v, fh_f, -ve_f
    return HybridParameters(w, ct.frd(h11, w), ct.frd(h12, w), ct.frd(h21, w), ct.frd(h22, w))


def llewellyn(h: HybridParameters, tolerance: float = 1e-9) -> LlewellynResult:
    """Llewellyn's absolute stability test on hybrid parameters over their frequencies."""
    h11, h12, h21, h22 = h.arrays()
    r11, r22 = h11.real, h22.real
    p = h12 * h21
    mag = np.abs(p)
    scale = np.maximum(np.abs(h11) * np.abs(h22), 1.0)
    unilateral = mag <= 1e-14 * scale
    with np.errstate(divide="ignore", invalid="ignore"):
        eta = np.where(unilateral, np.inf, (2.0 * r11 * r22 - p.real) / np.where(unilateral, 1.0, mag))
    ok = (r11 >= -tolerance) & (r22 >= -tolerance) & (eta >= 1.0 - tolerance)
    i = int(np.argmin(eta))
    return LlewellynResult(
        h.omega_rad_s, r11, r22, eta, bool(np.all(ok)), float(eta[i]), float(h.omega_rad_s[i])
    )
