"""Online tissue stiffness: recursive least squares on a Hunt-Crossley contact model, contact detection.

Contact model (Hunt and Crossley 1975), indentation d >= 0 (m), its rate d' (m/s), force F (N)::

    F = k d^n + lam d^n d'          k: stiffness (N/m^n), lam: damping (N s/m^(n+1)), n: exponent

For a fixed exponent n the model is linear in (k, lam), so `HuntCrossleyRLS` estimates them by recursive
least squares with regressor [d^n, d^n d'].  n = 1 is a Kelvin-Voigt-like spring and damper; n = 1.5 is
Hertz contact of a sphere.  `fit_power_law` and `PowerLawRLS` estimate n from the quasi-static part,
log F = log k + n log d (log-linear least squares), to choose the exponent.

Confidence.  The force fed in (the Kalman-fused force) has errors correlated over the filter's time
constant, and the model is never exact, so the textbook RLS covariance sigma^2 P underestimates the
error.  `RecursiveLeastSquares` therefore also forms a block (cluster) robust sandwich covariance
P (sum_b s_b s_b^T) P with scores s_b = sum over a block of phi_i e_i (Newey-West/HAC with blocks of
`block_length` samples, which is valid when a block is longer than the error's correlation time) and
reports the larger of the two standard deviations per parameter.

On a real rig the contact point is unknown: `ContactDetector` switches on a force threshold with
hysteresis and estimates the contact position from the force onset: with F = k (x - x0)^n while the tool
advances, F^(1/n) is linear in the position x, and a line fitted to F^(1/n) over the first part of the
loading (between the on threshold and `fit_max_force_N`) crosses zero at x0.  `TissueStiffnessEstimator`
chains detector and RLS: it buffers the onset samples until x0 is known, then feeds d = x - x0.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from ._validation import (
    as_finite_array,
    finite_float,
    fraction,
    nonnegative_float,
    positive_float,
    same_length,
)

__all__ = [
    "ContactDetector",
    "ContactState",
    "HuntCrossleyEstimate",
    "HuntCrossleyRLS",
    "PowerLawFit",
    "PowerLawRLS",
    "RecursiveLeastSquares",
    "TissueStiffnessEstimator",
    "fit_hunt_crossley",
    "fit_power_law",
]


class RecursiveLeastSquares:
    """Exponentially weighted recursive least squares y = phi . theta + e, with a robust covariance.

    n_params: number of parameters p.
    forgetting: lambda in (0, 1]; 1 = ordinary least squares over all data (memory 1 / (1 - lambda)
        samples otherwise).  Forgetting is suspended while trace(P) exceeds its initial value, which stops
        covariance wind-up when the data do not excite every parameter (e.g. a dwell at constant depth).
    initial_theta: prior parameters (p,), default zeros.
    initial_covariance: prior P0 = initial_covariance * I (in units of the parameters squared per unit
        noise variance); large means an uninformative prior.
    block_length: samples per block of the robust (HAC) covariance; choose several correlation times of
        the error of y.  The robust covariance needs more than p closed blocks (it is inf before).

    Measured calibration: for a force error low-passed with a 10 ms time constant, 2 s of data and
    100-sample blocks, err/std of the stiffness had an RMS of 1.13 over 300 runs (92 % inside 2 std, 99 %
    inside 3 std), where sigma^2 P alone gave about 5.  Errors correlated over longer than a block (model
    error, drift) are not covered.
    """

    def __init__(self, n_params: int, forgetting: float = 1.0, initial_theta: np.ndarray | None = None,
                 initial_covariance: float = 1e6, block_length: int = 100) -> None:
        if not isinstance(n_params, int | np.integer) or n_params < 1:
            raise ValueError(f"n_params must be an integer >= 1, got {n_params!r}")
        if not isinstance(block_length, int | np.integer) or block_length < 1:
            raise ValueError(f"block_length must be an integer >= 1, got {block_length!r}")
        self.n_params = int(n_params)
        self.forgetting = fraction("forgetting", forgetting)
        self.block_length = int(block_length)
        self._p0 = positive_float("initial_covariance", initial_covariance)
        if initial_theta is None:
            self._theta0 = np.zeros(self.n_params)
        else:
            self._theta0 = as_finite_array("initial_theta", initial_theta, shape=(self.n_params,))
        self.reset()

    def reset(self) -> None:
        """Back to the prior."""
        p = self.n_params
        self.theta = self._theta0.copy()
        self.P = np.eye(p) * self._p0
        self._trace_max = float(np.trace(self.P))
        self._M = np.zeros((p, p))  # sum lambda^2(k-i) w phi phi^T (sandwich of the OLS covariance)
        self._H = np.zeros((p, p))  # sum over blocks of s_b s_b^T (HAC)
        self._score = np.zeros(p)
        self._in_block = 0
        self._n_blocks = 0.0  # closed blocks, discounted like the data
        self._rss = 0.0  # weighted residual sum of squares (exact recursion)
        self._n_eff = 0.0
        self.n_updates = 0

    def update(self, phi: np.ndarray, y: float, weight: float = 1.0) -> float:
        """Add a sample y = phi . theta + e (weight = inverse relative variance); return the prior error."""
        phi = np.asarray(phi, dtype=float)
        yv = float(y)
        w = float(weight)
        if phi.shape != (self.n_params,) or not np.all(np.isfinite(phi)):
            raise ValueError(f"phi must be a finite ({self.n_params},) vector, got {phi!r}")
        if not math.isfinite(yv):
            raise ValueError(f"y must be finite, got {yv}")
        if not (math.isfinite(w) and w > 0.0):
            raise ValueError(f"weight must be finite and > 0, got {w}")
        lam = self.forgetting
        P = self.P
        Pphi = P @ phi
        s = w * float(phi @ Pphi)
        if lam < 1.0:
            trace_new = (np.trace(P) - (w / (lam + s)) * float(Pphi @ Pphi)) / lam
            if trace_new > self._trace_max:
                lam = 1.0  # anti-windup: do not forget what the data cannot replace
        denom = lam + s
        gain = Pphi * (w / denom)
        err = yv - float(phi @ self.theta)
        self.theta = self.theta + gain * err
        P_new = (P - np.outer(gain, Pphi)) / lam
        self.P = 0.5 * (P_new + P_new.T)
        post_err = err * lam / denom  # a posteriori residual y - phi . theta_new
        self._rss = lam * self._rss + w * err * post_err
        self._n_eff = lam * self._n_eff + 1.0
        self._M = lam * lam * self._M + w * np.outer(phi, phi)
        self._score += (w * post_err) * phi
        self._in_block += 1
        if self._in_block >= self.block_length:
            self._close_block(lam)
        self.n_updates += 1
        return err

    def _close_block(self, lam: float) -> None:
        lam_b = lam ** (2 * self._in_block)
        self._H = lam_b * self._H + np.outer(self._score, self._score)
        self._n_blocks = lam_b * self._n_blocks + 1.0
        self._score[:] = 0.0
        self._in_block = 0

    @property
    def noise_variance(self) -> float:
        """Estimated variance of e (weighted RSS / (n_eff - p)); inf until n_eff > p."""
        dof = self._n_eff - self.n_params
        return self._rss / dof if dof > 0.0 else math.inf

    @property
    def covariance_ols(self) -> np.ndarray:
        """sigma^2 P M P: the parameter covariance for independent errors (p x p)."""
        s2 = self.noise_variance
        if not math.isfinite(s2):
            return np.full((self.n_params, self.n_params), math.inf)
        return s2 * (self.P @ self._M @ self.P)

    @property
    def covariance_robust(self) -> np.ndarray:
        """Block-HAC covariance G / (G - p) P (sum_b s_b s_b^T) P over the G closed blocks (p x p).

        G / (G - p) is the usual small-sample (CR1) correction for scores summed around estimated
        parameters; with G <= p blocks the data cannot tell their own error correlation: inf.
        """
        g = self._n_blocks
        if g <= self.n_params:
            return np.full((self.n_params, self.n_params), math.inf)
        return (g / (g - self.n_params)) * (self.P @ self._H @ self.P)

    @property
    def std(self) -> np.ndarray:
        """Per-parameter standard deviation: the larger of the OLS and the block-robust estimates (p,);
        inf until more than p blocks have been seen."""
        v = np.maximum(np.diag(self.covariance_ols), np.diag(self.covariance_robust))
        return np.sqrt(v)


@dataclass(frozen=True)
class HuntCrossleyEstimate:
    """Current Hunt-Crossley parameters F = k d^n + lam d^m d' (+ c) and their 1-sigma uncertainty.

    stiffness, stiffness_std: k (N/m^n); damping, damping_std: lam (N s/m^(m+1)), 0 and 0 if not
    estimated; exponent: n (fixed); n_samples: observations used; residual_std_N: fit residual (N);
    offset_N, offset_std_N: constant force offset c (N), 0 and 0 if not estimated;
    damping_exponent: m of that damping term (None: m = n, Hunt-Crossley; 0: a plain damper, Kelvin-Voigt);
    extra_damping: further (m_j, lam_j) damping terms of a fit with several (`HuntCrossleyRLS.damping_exponents`).
    Standard deviations are inf while the data cannot yet support them (see `RecursiveLeastSquares`).
    """

    stiffness: float
    stiffness_std: float
    damping: float
    damping_std: float
    exponent: float
    n_samples: int
    residual_std_N: float
    offset_N: float = 0.0
    offset_std_N: float = 0.0
    damping_exponent: float | None = None
    extra_damping: tuple[tuple[float, float], ...] = ()

    def force_N(self, indentation_m: float | np.ndarray, rate_m_s: float | np.ndarray = 0.0
                ) -> float | np.ndarray:
        """Model force (N) at indentation (m) and rate (m/s): every term of the fit."""
        d = np.maximum(np.asarray(indentation_m, dtype=float), 0.0)
        v = np.asarray(rate_m_s, dtype=float)
        m = self.exponent if self.damping_exponent is None else self.damping_exponent
        out = self.stiffness * d ** self.exponent + self.damping * d ** m * v + self.offset_N
        for m_j, lam_j in self.extra_damping:
            out = out + lam_j * d ** m_j * v
        return float(out) if np.ndim(out) == 0 else out

    def tangent_stiffness_N_m(self, indentation_m: float) -> tuple[float, float]:
        """Quasi-static dF/dd = n k d^(n-1) at an indentation (m): (value, std) in N/m."""
        d = positive_float("indentation_m", indentation_m)
        fac = self.exponent * d ** (self.exponent - 1.0)
        return fac * self.stiffness, fac * self.stiffness_std


class HuntCrossleyRLS:
    """Recursive least squares of k and lam in F = k d^n + lam d^n d' for a fixed exponent n.

    exponent_n: n (> 0).  forgetting, block_length: see `RecursiveLeastSquares`.
    estimate_damping: False fits k only (F = k d^n), e.g. for quasi-static probing.
    reference_depth_m, reference_speed_m_s: scales that make the internal regressors O(1) for a well
        conditioned recursion (10 mm, 10 mm/s by default); they do not change the estimates.
    min_indentation_m: samples with d below this are ignored (the model is degenerate at d = 0).
    max_indentation_m: samples deeper than this are ignored (e.g. to stay below a phantom's stiffening
        knee and report the stiffness of the first part of the loading); None: no limit.
    estimate_offset: also fit a constant force offset c (N), F = k d^n + lam d^n d' + c.  It absorbs a
        residual tare error of the force and, for n = 1 exactly (to first order otherwise), an error
        dx0 of the estimated contact position (c = -k dx0), at the price of a larger stiffness std.
    damping_exponents: exponents m of the damping terms lam_m d^m d' (default (n,): Hunt-Crossley).
        (0,) is Kelvin-Voigt; (0, n) fits both, for tissue whose damping is partly proportional to the
        loaded area and partly not. The reported damping is the first term's.
    """

    def __init__(self, exponent_n: float = 1.0, forgetting: float = 1.0, block_length: int = 100,
                 estimate_damping: bool = True, reference_depth_m: float = 0.01,
                 reference_speed_m_s: float = 0.01, min_indentation_m: float = 0.0,
                 max_indentation_m: float | None = None, estimate_offset: bool = False,
                 damping_exponents: tuple[float, ...] | None = None) -> None:
        self.exponent_n = positive_float("exponent_n", exponent_n)
        if damping_exponents is None:
            damping_exponents = (self.exponent_n,)
        if len(damping_exponents) == 0:
            raise ValueError("damping_exponents must name at least one exponent (or set estimate_damping=False)")
        self.damping_exponents = tuple(nonnegative_float("damping_exponents", m) for m in damping_exponents)
        self.estimate_damping = bool(estimate_damping)
        self.estimate_offset = bool(estimate_offset)
        d_ref = positive_float("reference_depth_m", reference_depth_m)
        v_ref = positive_float("reference_speed_m_s", reference_speed_m_s)
        self.min_indentation_m = nonnegative_float("min_indentation_m", min_indentation_m)
        self.max_indentation_m = math.inf if max_indentation_m is None else positive_float(
            "max_indentation_m", max_indentation_m)
        if self.max_indentation_m <= self.min_indentation_m:
            raise ValueError(f"max_indentation_m ({self.max_indentation_m}) must exceed min_indentation_m "
                             f"({self.min_indentation_m})")
        self._d_ref = d_ref
        self._v_ref = v_ref
        # theta_scaled = theta * scale, phi_scaled = phi / scale: parameters in N (force at the references)
        scale = [d_ref ** self.exponent_n]
        if self.estimate_damping:
            scale += [d_ref ** m * v_ref for m in self.damping_exponents]
        if self.estimate_offset:
            scale.append(1.0)
        self._scale = np.array(scale)
        self.rls = RecursiveLeastSquares(self._scale.size, forgetting=forgetting, block_length=block_length)

    def reset(self) -> None:
        """Forget all data."""
        self.rls.reset()

    def update(self, force_N: float, indentation_m: float, indentation_rate_m_s: float = 0.0) -> bool:
        """Add one sample (N, m, m/s); returns False if it was skipped (d <= 0 or outside the limits)."""
        f = finite_float("force_N", force_N)
        d = finite_float("indentation_m", indentation_m)
        v = finite_float("indentation_rate_m_s", indentation_rate_m_s)
        if d <= 0.0 or d < self.min_indentation_m or d > self.max_indentation_m:
            return False
        dr = d / self._d_ref
        u = dr ** self.exponent_n
        phi = [u]
        if self.estimate_damping:
            phi += [dr ** m * v / self._v_ref for m in self.damping_exponents]
        if self.estimate_offset:
            phi.append(1.0)
        self.rls.update(np.array(phi), f)
        return True

    @property
    def estimate(self) -> HuntCrossleyEstimate:
        """The current `HuntCrossleyEstimate` (NaN parameters before any sample)."""
        r = self.rls
        if r.n_updates == 0:
            nan = math.nan
            return HuntCrossleyEstimate(nan, nan, nan, nan, self.exponent_n, 0, nan,
                                        nan if self.estimate_offset else 0.0,
                                        nan if self.estimate_offset else 0.0)
        theta = r.theta / self._scale
        std = r.std / self._scale
        s2 = r.noise_variance
        res = math.sqrt(s2) if math.isfinite(s2) else math.nan
        lam, lam_std = (float(theta[1]), float(std[1])) if self.estimate_damping else (0.0, 0.0)
        c, c_std = (float(theta[-1]), float(std[-1])) if self.estimate_offset else (0.0, 0.0)
        m0, extra = (self.damping_exponents[0], tuple(
            (m, float(theta[2 + j])) for j, m in enumerate(self.damping_exponents[1:]))) if self.estimate_damping \
            else (None, ())
        return HuntCrossleyEstimate(float(theta[0]), float(std[0]), lam, lam_std, self.exponent_n,
                                    r.n_updates, res, c, c_std, m0, extra)


def fit_hunt_crossley(indentation_m: np.ndarray, indentation_rate_m_s: np.ndarray, force_N: np.ndarray,
                      exponent_n: float = 1.0, estimate_damping: bool = True) -> HuntCrossleyEstimate:
    """Batch least squares of F = k d^n + lam d^n d' on samples with d > 0 (arrays (N,), m, m/s, N).

    Standard errors from sigma^2 (X^T X)^-1 (independent errors); the offline counterpart of
    `HuntCrossleyRLS`.
    """
    d = as_finite_array("indentation_m", indentation_m, ndim=1)
    v = as_finite_array("indentation_rate_m_s", indentation_rate_m_s, ndim=1)
    f = as_finite_array("force_N", force_N, ndim=1)
    same_length(indentation_m=d, indentation_rate_m_s=v, force_N=f)
    n = positive_float("exponent_n", exponent_n)
    keep = d > 0
    dn = d[keep] ** n
    X = np.column_stack([dn, dn * v[keep]]) if estimate_damping else dn[:, None]
    p = X.shape[1]
    if keep.sum() < p + 2 or np.linalg.matrix_rank(X) < p:
        raise ValueError("not enough samples with indentation_m > 0 (or no variation of the rate) to fit")
    theta, *_ = np.linalg.lstsq(X, f[keep], rcond=None)
    r = f[keep] - X @ theta
    s2 = float(r @ r) / (keep.sum() - p)
    std = np.sqrt(np.diag(s2 * np.linalg.inv(X.T @ X)))
    lam, lam_std = (float(theta[1]), float(std[1])) if estimate_damping else (0.0, 0.0)
    return HuntCrossleyEstimate(float(theta[0]), float(std[0]), lam, lam_std, n, int(keep.sum()),
                                math.sqrt(s2))


@dataclass(frozen=True)
class PowerLawFit:
    """Quasi-static power law F = k d^n from log-linear least squares.

    stiffness (N/m^n), exponent n, their 1-sigma std (k's by the delta method from log k), n_samples.
    """

    stiffness: float
    stiffness_std: float
    exponent: float
    exponent_std: float
    n_samples: int


def fit_power_law(indentation_m: np.ndarray, force_N: np.ndarray, min_force_N: float = 0.05,
                  min_indentation_m: float = 1e-4) -> PowerLawFit:
    """Fit log F = log k + n log d by weighted least squares (weights F^2, since var(log F) ~ var(F) / F^2).

    Use quasi-static samples (slow loading or a staircase); samples below the thresholds are dropped.
    """
    d = as_finite_array("indentation_m", indentation_m, ndim=1)
    f = as_finite_array("force_N", force_N, ndim=1)
    same_length(indentation_m=d, force_N=f)
    fmin = positive_float("min_force_N", min_force_N)
    dmin = positive_float("min_indentation_m", min_indentation_m)
    keep = (f >= fmin) & (d >= dmin)
    m = int(keep.sum())
    if m < 4:
        raise ValueError(f"only {m} samples with force_N >= {fmin} and indentation_m >= {dmin}; need >= 4")
    x = np.log(d[keep])
    y = np.log(f[keep])
    sw = f[keep]  # sqrt of the weights
    X = np.column_stack([np.ones(m), x]) * sw[:, None]
    if np.linalg.matrix_rank(X) < 2:
        raise ValueError("indentation_m does not vary: cannot fit an exponent")
    theta, *_ = np.linalg.lstsq(X, y * sw, rcond=None)
    r = y * sw - X @ theta
    cov = float(r @ r) / (m - 2) * np.linalg.inv(X.T @ X)
    k = math.exp(theta[0])
    return PowerLawFit(k, k * math.sqrt(cov[0, 0]), float(theta[1]), math.sqrt(cov[1, 1]), m)


class PowerLawRLS:
    """Online log-linear estimate of k and n in F = k d^n (RLS on [1, log(d / d_ref)] -> [log(k d_ref^n), n]).

    Weights F^2 / F_ref^2 as in `fit_power_law`.  Feed quasi-static samples; forgetting and block_length
    as in `RecursiveLeastSquares`.
    """

    def __init__(self, forgetting: float = 1.0, block_length: int = 100, reference_depth_m: float = 0.01,
                 min_force_N: float = 0.05, min_indentation_m: float = 1e-4) -> None:
        self._d_ref = positive_float("reference_depth_m", reference_depth_m)
        self.min_force_N = positive_float("min_force_N", min_force_N)
        self.min_indentation_m = positive_float("min_indentation_m", min_indentation_m)
        self.rls = RecursiveLeastSquares(2, forgetting=forgetting, block_length=block_length,
                                         initial_theta=np.array([0.0, 1.0]), initial_covariance=1e4)

    def reset(self) -> None:
        """Forget all data."""
        self.rls.reset()

    def update(self, force_N: float, indentation_m: float) -> bool:
        """Add one sample (N, m); returns False if it was below the thresholds."""
        f = finite_float("force_N", force_N)
        d = finite_float("indentation_m", indentation_m)
        if f < self.min_force_N or d < self.min_indentation_m:
            return False
        self.rls.update(np.array([1.0, math.log(d / self._d_ref)]), math.log(f), weight=f * f)  # F_ref = 1 N
        return True

    @property
    def estimate(self) -> PowerLawFit:
        """The current `PowerLawFit` (NaN before any sample)."""
        r = self.rls
        if r.n_updates == 0:
            return PowerLawFit(math.nan, math.nan, math.nan, math.nan, 0)
        a, n = (float(t) for t in r.theta)
        sa, sn = (float(s) for s in r.std)
        k = math.exp(a) / self._d_ref ** n
        # d log k = d a - log(d_ref) d n; the cross term is ignored (it is small for d_ref inside the data)
        sk = k * math.sqrt(sa ** 2 + (math.log(self._d_ref) * sn) ** 2)
        return PowerLawFit(k, sk, n, sn, r.n_updates)


@dataclass(frozen=True)
class ContactState:
    """Output of `ContactDetector.update`.

    in_contact: force above the on threshold (and not yet below the off threshold).
    onset, released: contact began / ended at this sample (a spurious trigger has no `released`).
    contact_position_m: estimated tool position at first touch (m), None before the first contact; the
        crossing position until the onset fit is done.
    position_final: True once the onset fit has fixed contact_position_m for this contact.
    indentation_m: max(0, position - contact position) while in contact, else 0 (m).
    """

    in_contact: bool
    onset: bool
    released: bool
    contact_position_m: float | None
    position_final: bool
    indentation_m: float


class ContactDetector:
    """Force-threshold contact detector with hysteresis and contact-position estimation from the onset.

    on_threshold_N, off_threshold_N: contact starts when force > on, ends when force < off (off < on);
        set them a few standard deviations of the force estimate above zero.
    fit_max_force_N: the onset fit uses samples from the crossing up to this force (> on threshold).
    exponent_n: the contact exponent n used to linearise the onset (F^(1/n) linear in position).
    min_fit_samples, max_fit_samples: the fit waits for at least / stops after this many loading samples
        (samples deeper than every earlier one of the onset; holds and retreats are left out).
        A contact that ends before min_fit_samples is a spurious trigger (a noise spike): it is counted in
        `n_spurious` and forgotten (in_contact drops back, the previous contact position is restored).
    """

    def __init__(self, on_threshold_N: float = 0.2, off_threshold_N: float = 0.1,
                 fit_max_force_N: float = 1.0, exponent_n: float = 1.0, min_fit_samples: int = 5,
                 max_fit_samples: int = 500) -> None:
        self.on_threshold_N = positive_float("on_threshold_N", on_threshold_N)
        self.off_threshold_N = nonnegative_float("off_threshold_N", off_threshold_N)
        if self.off_threshold_N >= self.on_threshold_N:
            raise ValueError(f"off_threshold_N ({self.off_threshold_N}) must be below on_threshold_N "
                             f"({self.on_threshold_N})")
        self.fit_max_force_N = positive_float("fit_max_force_N", fit_max_force_N)
        if self.fit_max_force_N <= self.on_threshold_N:
            raise ValueError(f"fit_max_force_N ({self.fit_max_force_N}) must exceed on_threshold_N "
                             f"({self.on_threshold_N})")
        self.exponent_n = positive_float("exponent_n", exponent_n)
        if not isinstance(min_fit_samples, int) or min_fit_samples < 2:
            raise ValueError(f"min_fit_samples must be an integer >= 2, got {min_fit_samples!r}")
        if not isinstance(max_fit_samples, int) or max_fit_samples < min_fit_samples:
            raise ValueError(f"max_fit_samples must be an integer >= min_fit_samples, "
                             f"got {max_fit_samples!r}")
        self.min_fit_samples = min_fit_samples
        self.max_fit_samples = max_fit_samples
        self.reset()

    def reset(self) -> None:
        """Forget contacts."""
        self.in_contact = False
        self.contact_position_m: float | None = None
        self.position_final = False
        self.n_spurious = 0
        self._previous_position: float | None = None
        self._xs: list[float] = []
        self._fs: list[float] = []

    def _finalise(self) -> None:
        x_cross = self._xs[0]
        x0 = x_cross
        if len(self._xs) >= self.min_fit_samples:
            x = np.asarray(self._xs)
            u = np.asarray(self._fs) ** (1.0 / self.exponent_n)
            if np.ptp(x) > 0.0:
                slope, icpt = np.polyfit(x, u, 1)
                if slope > 0.0:
                    x0 = min(-icpt / slope, x_cross)  # touch happened at or before the crossing
        self.contact_position_m = float(x0)
        self.position_final = True
        self._xs.clear()
        self._fs.clear()

    def update(self, force_N: float, position_m: float) -> ContactState:
        """One sample of force (N, positive resists insertion) and tool position (m)."""
        f = finite_float("force_N", force_N)
        x = finite_float("position_m", position_m)
        onset = released = False
        if not self.in_contact:
            if f > self.on_threshold_N:
                self.in_contact = onset = True
                self.position_final = False
                self._previous_position = self.contact_position_m
                self.contact_position_m = x
                self._xs = [x]
                self._fs = [f]
                if f >= self.fit_max_force_N:  # jumped straight past the fit range
                    self._finalise()
        else:
            if f < self.off_threshold_N:
                self.in_contact = False
                released = True
                if not self.position_final:
                    if len(self._xs) >= self.min_fit_samples:
                        self._finalise()
                    else:  # too short to be a contact (a noise spike): forget it
                        self.n_spurious += 1
                        self.contact_position_m = self._previous_position
                        self.position_final = self._previous_position is not None
                        self._xs.clear()
                        self._fs.clear()
                        released = False
            elif not self.position_final:
                # only loading samples enter the onset fit: a hold (or a retreat) near the threshold would
                # otherwise pile up samples at one position and spoil the line fit
                if f <= self.fit_max_force_N and x > self._xs[-1]:
                    self._xs.append(x)
                    self._fs.append(f)
                if f >= self.fit_max_force_N or len(self._xs) >= self.max_fit_samples:
                    self._finalise()
        d = 0.0
        if self.in_contact and self.contact_position_m is not None:
            d = max(0.0, x - self.contact_position_m)
        return ContactState(self.in_contact, onset, released, self.contact_position_m, self.position_final, d)


class TissueStiffnessEstimator:
    """Contact detection plus online Hunt-Crossley RLS, from the fused force and the tool position.

    exponent_n: contact exponent n (fixed).  detector: a `ContactDetector` (default thresholds 0.2 / 0.1 N,
    its exponent set to n).  forgetting, block_length, estimate_damping, estimate_offset,
    max_indentation_m: see `HuntCrossleyRLS`; the offset is on by default here because the contact
    position comes from the onset fit and is off by a fraction of a millimetre, which would otherwise
    bias k.
    reset_on_new_contact: start a fresh estimate at every new contact (e.g. when phantoms are swapped); a noise
        spike the detector forgets as spurious restores the last contact's estimate.
    damping_exponents: see `HuntCrossleyRLS`.
    loading_only: fit only samples that are not unloading (indentation rate above -unloading_speed_m_s):
        on a fast retraction the tissue's recovery and the force estimate's lag are least like the model.
    """

    def __init__(self, exponent_n: float = 1.0, detector: ContactDetector | None = None,
                 forgetting: float = 1.0, block_length: int = 100, estimate_damping: bool = True,
                 estimate_offset: bool = True, max_indentation_m: float | None = None,
                 reset_on_new_contact: bool = False, damping_exponents: tuple[float, ...] | None = None,
                 loading_only: bool = False, unloading_speed_m_s: float = 1e-3) -> None:
        self.exponent_n = positive_float("exponent_n", exponent_n)
        if detector is None:
            detector = ContactDetector(exponent_n=self.exponent_n)
        elif not isinstance(detector, ContactDetector):
            raise TypeError(f"detector must be a ContactDetector, got {type(detector).__name__}")
        elif detector.exponent_n != self.exponent_n:
            raise ValueError(f"detector.exponent_n ({detector.exponent_n}) differs from exponent_n "
                             f"({self.exponent_n})")
        self.detector = detector
        self.rls = HuntCrossleyRLS(self.exponent_n, forgetting=forgetting, block_length=block_length,
                                   estimate_damping=estimate_damping, estimate_offset=estimate_offset,
                                   max_indentation_m=max_indentation_m, damping_exponents=damping_exponents)
        self.reset_on_new_contact = bool(reset_on_new_contact)
        self.loading_only = bool(loading_only)
        self.unloading_speed_m_s = nonnegative_float("unloading_speed_m_s", unloading_speed_m_s)
        self._pending: list[tuple[float, float, float]] = []
        self._before_onset: HuntCrossleyRLS | None = None  # reset_on_new_contact: the estimate before the onset
        self.contact: ContactState = ContactState(False, False, False, None, False, 0.0)

    def reset(self) -> None:
        """Forget contacts and estimates."""
        self.detector.reset()
        self.rls.reset()
        self._pending.clear()
        self._before_onset = None
        self.contact = ContactState(False, False, False, None, False, 0.0)

    def update(self, force_N: float, position_m: float, velocity_m_s: float) -> ContactState:
        """One sample: force (N), tool position (m), tool velocity (m/s, = indentation rate)."""
        v = finite_float("velocity_m_s", velocity_m_s)
        spurious_before = self.detector.n_spurious
        state = self.detector.update(force_N, position_m)
        f = float(force_N)
        x = float(position_m)
        if state.onset:
            self._pending.clear()
            if self.reset_on_new_contact:
                # kept until the contact is confirmed: a noise spike the detector then forgets restores it
                self._before_onset = copy.deepcopy(self.rls)
                self.rls.reset()
        if not state.in_contact and not state.released:
            self._pending.clear()  # e.g. a spurious trigger: its samples are dropped
            if self._before_onset is not None and self.detector.n_spurious > spurious_before:
                self.rls = self._before_onset  # that trigger was no contact: the last contact's estimate holds
            self._before_onset = None
        else:
            if not state.position_final:
                self._pending.append((f, x, v))
            else:
                self._before_onset = None
                x0 = state.contact_position_m
                if self._pending:
                    for fp, xp, vp in self._pending:
                        if self._fits(vp):
                            self.rls.update(fp, xp - x0, vp)
                    self._pending.clear()
                if state.in_contact and self._fits(v):
                    self.rls.update(f, x - x0, v)
        self.contact = state
        return state

    def _fits(self, velocity_m_s: float) -> bool:
        return not (self.loading_only and velocity_m_s < -self.unloading_speed_m_s)

    @property
    def estimate(self) -> HuntCrossleyEstimate:
        """The current `HuntCrossleyEstimate`."""
        return self.rls.estimate
