"""Tissue stiffness: Hunt-Crossley RLS against truth and batch least squares, honest std, contact onset."""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from estimators import (
    ContactDetector,
    HuntCrossleyRLS,
    PowerLawRLS,
    RecursiveLeastSquares,
    TissueStiffnessEstimator,
    fit_power_law,
)

DT = 1e-3


def hunt_crossley(d, v, k, lam, n):
    """Independent forward model F = k d^n + lam d^n d' for d > 0, no pulling (F >= 0)."""
    dn = np.where(d > 0, np.maximum(d, 0.0) ** n, 0.0)
    return np.maximum(k * dn + lam * dn * v, 0.0)


def oscillating_indentation(seconds=3.0):
    t = np.arange(0.0, seconds, DT)
    w = 2 * np.pi * 2.0
    d = 0.006 + 0.003 * np.sin(w * t)
    v = 0.003 * w * np.cos(w * t)
    return t, d, v


def correlated_noise(rng, n, std, tau_s=0.01):
    """First-order low-passed white noise (like the error of a Kalman-fused force), unit std scaled."""
    a = math.exp(-DT / tau_s)
    e = lfilter([1.0], [1.0, -a], rng.normal(size=n + 500))[500:]
    return std * e / math.sqrt(1.0 / (1.0 - a * a))


def probe_trajectory(x0=0.0123, x_max=0.020, speed=0.0239, acc=2.39, dwell_s=1.5):
    """Knife positions of a probe: free approach from 0 (trapezoidal velocity), dwell at x_max, return."""
    t_acc = speed / acc
    ramp = np.arange(0.0, t_acc, DT) * acc
    one = np.concatenate([ramp, np.full(int(round((x_max / speed - t_acc) / DT)), speed), ramp[::-1]])
    v = np.concatenate([one, np.zeros(int(dwell_s / DT)), -one, np.zeros(200)])
    x = np.cumsum(v) * DT
    return x, v


@pytest.mark.parametrize("n_exp", [1.0, 1.5])
def test_rls_recovers_k_and_lambda(n_exp):
    rng = np.random.default_rng(0)
    t, d, v = oscillating_indentation()
    k, lam = (300.0, 1500.0) if n_exp == 1.0 else (3000.0, 15000.0)
    f = hunt_crossley(d, v, k, lam, n_exp) + rng.normal(0.0, 0.03, t.size)
    rls = HuntCrossleyRLS(n_exp)
    for fi, di, vi in zip(f, d, v, strict=True):
        rls.update(fi, di, vi)
    est = rls.estimate
    assert est.stiffness == pytest.approx(k, rel=0.01)
    assert est.damping == pytest.approx(lam, rel=0.05)
    assert abs(est.stiffness - k) < 4 * est.stiffness_std
    assert abs(est.damping - lam) < 4 * est.damping_std
    assert est.residual_std_N == pytest.approx(0.03, rel=0.1)


def test_rls_equals_batch_least_squares():
    rng = np.random.default_rng(1)
    t, d, v = oscillating_indentation(1.0)
    f = hunt_crossley(d, v, 250.0, 800.0, 1.2) + rng.normal(0.0, 0.05, t.size)
    rls = HuntCrossleyRLS(1.2)
    for fi, di, vi in zip(f, d, v, strict=True):
        rls.update(fi, di, vi)
    X = np.column_stack([d ** 1.2, d ** 1.2 * v])
    theta, *_ = np.linalg.lstsq(X, f, rcond=None)
    assert rls.estimate.stiffness == pytest.approx(theta[0], rel=1e-6)
    assert rls.estimate.damping == pytest.approx(theta[1], rel=1e-5)
    # the generic RLS with forgetting tracks a change of parameters
    g = RecursiveLeastSquares(1, forgetting=0.99)
    for kk in range(2000):
        g.update(np.array([1.0]), (1.0 if kk < 1000 else 2.0) + rng.normal(0.0, 0.01))
    assert g.theta[0] == pytest.approx(2.0, abs=0.01)


def test_offset_absorbs_a_contact_position_error_and_max_depth_limits_the_fit():
    """With n = 1 a contact point off by dx0 is a force offset -k dx0: the offset variant stays unbiased."""
    rng = np.random.default_rng(7)
    t, d, v = oscillating_indentation(2.0)
    f = hunt_crossley(d, v, 300.0, 1500.0, 1.0) + rng.normal(0.0, 0.02, t.size)
    d_wrong = d - 2e-4  # contact point estimated 0.2 mm late
    with_offset, without = HuntCrossleyRLS(1.0, estimate_offset=True), HuntCrossleyRLS(1.0)
    for fi, di, vi in zip(f, d_wrong, v, strict=True):
        with_offset.update(fi, di, vi)
        without.update(fi, di, vi)
    good, bad = with_offset.estimate, without.estimate
    assert abs(good.stiffness - 300.0) < 3 * good.stiffness_std
    assert good.offset_N == pytest.approx(300.0 * 2e-4, abs=3 * good.offset_std_N)
    assert abs(bad.stiffness - 300.0) > 5 * bad.stiffness_std
    # a stiffening phantom (twice as stiff beyond 8 mm): the depth limit keeps the first slope
    stiff = np.where(d > 0.008, 300.0 * d + 300.0 * (d - 0.008), 300.0 * d)
    shallow = HuntCrossleyRLS(1.0, estimate_damping=False, max_indentation_m=0.008)
    for fi, di in zip(stiff, d, strict=True):
        shallow.update(fi, di)
    assert shallow.estimate.stiffness == pytest.approx(300.0, rel=1e-6)


@pytest.mark.parametrize("correlated", [False, True])
def test_reported_std_covers_the_error(correlated):
    """Over repeated runs the normalised error err/std has about unit spread: the std is neither
    optimistic nor uselessly wide, also when the force error is correlated (as after a Kalman filter)."""
    t, d, v = oscillating_indentation(2.0)
    k, lam = 300.0, 1500.0
    f0 = hunt_crossley(d, v, k, lam, 1.0)
    z, z_ols = [], []
    for seed in range(30):
        rng = np.random.default_rng(1000 + seed)
        noise = correlated_noise(rng, t.size, 0.05) if correlated else rng.normal(0.0, 0.05, t.size)
        rls = HuntCrossleyRLS(1.0, block_length=100)
        for fi, di, vi in zip(f0 + noise, d, v, strict=True):
            rls.update(fi, di, vi)
        est = rls.estimate
        z.append((est.stiffness - k) / est.stiffness_std)
        z_ols.append((est.stiffness - k) / math.sqrt(rls.rls.covariance_ols[0, 0]) * rls._scale[0])
    z = np.array(z)
    spread = math.sqrt(np.mean(z ** 2))
    # ideal: spread 1, 95 % within 2 std; the block-robust std runs about 20 % optimistic on correlated
    # errors (few blocks), so the bounds leave that room but would catch a std off by a factor of 2
    assert 0.5 < spread < 1.5
    assert np.mean(np.abs(z) < 2.0) >= 0.75
    assert np.mean(np.abs(z) < 3.0) >= 0.9
    if correlated:  # the textbook sigma^2 P would be far too optimistic here
        assert math.sqrt(np.mean(np.array(z_ols) ** 2)) > 2.0


def test_contact_detector_estimates_contact_position():
    x, v = probe_trajectory()
    rng = np.random.default_rng(2)
    for n_exp, k in ((1.0, 300.0), (1.5, 3000.0)):
        f = hunt_crossley(x - 0.0123, v, k, 0.0, n_exp) + rng.normal(0.0, 0.01, x.size)
        det = ContactDetector(on_threshold_N=0.05, off_threshold_N=0.02, fit_max_force_N=0.6,
                              exponent_n=n_exp)
        states = [det.update(fi, xi) for fi, xi in zip(f, x, strict=True)]
        assert sum(s.onset for s in states) == 1 and sum(s.released for s in states) == 1
        final = [s for s in states if s.position_final]
        assert final[0].contact_position_m == pytest.approx(0.0123, abs=1e-4)
        first_touch = int(np.argmax([s.in_contact for s in states]))
        assert x[first_touch] > 0.0123  # the threshold crossing alone would be late


def test_noise_spike_is_not_a_contact():
    det = ContactDetector(on_threshold_N=0.2, off_threshold_N=0.1, fit_max_force_N=1.0, min_fit_samples=5)
    f = np.concatenate([np.zeros(50), [0.5, 0.4], np.zeros(50)])
    states = [det.update(fi, 0.001 * i) for i, fi in enumerate(f)]
    assert det.n_spurious == 1
    assert states[-1].contact_position_m is None and not states[-1].in_contact
    assert sum(s.released for s in states) == 0


def test_contact_hysteresis_does_not_chatter():
    rng = np.random.default_rng(3)
    f = np.concatenate([np.linspace(0.0, 0.3, 100), 0.15 + rng.normal(0.0, 0.02, 2000), np.zeros(50)])
    det = ContactDetector(on_threshold_N=0.2, off_threshold_N=0.08, fit_max_force_N=0.5)
    states = [det.update(fi, 0.01 + 1e-5 * i) for i, fi in enumerate(f)]
    assert sum(s.onset for s in states) == 1
    assert sum(s.released for s in states) == 1
    assert states[-1].indentation_m == 0.0 and not states[-1].in_contact


def probe_estimate(k, seed):
    """Composite estimator on a simulated probe with unknown contact point and correlated force error."""
    x0, lam = 0.0123, 600.0
    x, v = probe_trajectory(x0=x0)
    rng = np.random.default_rng(seed)
    f = hunt_crossley(x - x0, v, k, lam, 1.0) + correlated_noise(rng, x.size, 0.03)
    tissue = TissueStiffnessEstimator(1.0, ContactDetector(0.2, 0.1, fit_max_force_N=1.0))
    for fi, xi, vi in zip(f, x, v, strict=True):
        tissue.update(fi, xi, vi)
    return tissue


def test_stiffness_estimator_tells_apart_phantoms_25_percent_apart():
    soft, hard = 300.0, 375.0
    est_soft = probe_estimate(soft, 10).estimate
    tissue_hard = probe_estimate(hard, 11)
    est_hard = tissue_hard.estimate
    assert tissue_hard.contact.contact_position_m == pytest.approx(0.0123, abs=2e-4)
    for est, k in ((est_soft, soft), (est_hard, hard)):
        assert est.stiffness == pytest.approx(k, rel=0.10)
        assert abs(est.stiffness - k) < 3 * est.stiffness_std
    gap = est_hard.stiffness - est_soft.stiffness
    assert gap > 3 * math.hypot(est_soft.stiffness_std, est_hard.stiffness_std)
    # tangent stiffness for n = 1 is k itself
    assert est_hard.tangent_stiffness_N_m(0.005)[0] == pytest.approx(est_hard.stiffness)


def test_power_law_exponent_log_linear():
    rng = np.random.default_rng(4)
    d = np.linspace(0.0005, 0.01, 2000)
    f = 2500.0 * d ** 1.4
    f_noisy = f * (1.0 + rng.normal(0.0, 0.02, d.size))
    fit = fit_power_law(d, f_noisy)
    assert fit.exponent == pytest.approx(1.4, abs=0.02)
    assert fit.stiffness == pytest.approx(2500.0, rel=0.1)
    assert abs(fit.exponent - 1.4) < 4 * fit.exponent_std
    online = PowerLawRLS()
    for fi, di in zip(f_noisy, d, strict=True):
        online.update(fi, di)
    assert online.estimate.exponent == pytest.approx(fit.exponent, abs=1e-3)
    assert online.estimate.stiffness == pytest.approx(fit.stiffness, rel=1e-2)


def test_bad_input_is_named():
    rls = HuntCrossleyRLS(1.0)
    with pytest.raises(ValueError, match="force_N"):
        rls.update(math.nan, 0.01, 0.0)
    with pytest.raises(ValueError, match="indentation_m"):
        rls.update(1.0, math.inf, 0.0)
    with pytest.raises(ValueError, match="exponent_n"):
        HuntCrossleyRLS(-1.0)
    with pytest.raises(ValueError, match="forgetting"):
        HuntCrossleyRLS(1.0, forgetting=0.0)
    with pytest.raises(ValueError, match="off_threshold_N"):
        ContactDetector(on_threshold_N=0.1, off_threshold_N=0.2)
    with pytest.raises(ValueError, match="fit_max_force_N"):
        ContactDetector(on_threshold_N=0.1, off_threshold_N=0.05, fit_max_force_N=0.05)
    with pytest.raises(ValueError, match="indentation_m"):
        fit_power_law(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="exponent_n"):
        TissueStiffnessEstimator(1.5, ContactDetector(exponent_n=1.0))
    assert math.isnan(HuntCrossleyRLS(1.0).estimate.stiffness)  # no data: NaN, not a made-up number


@pytest.mark.parametrize("exponents", [(0.0,), (1.0,), (0.0, 1.0)])
def test_estimate_force_is_the_fitted_model(exponents):
    """force_N reproduces noise-free F = k d + sum_m lam_m d^m d' + c with the fit's own damping exponents (the
    rig's plain damper m = 0 included): the oracle is the formula the data were made with."""
    from estimators.stiffness import HuntCrossleyRLS

    k, c, lams = 200.0, 0.1, dict(zip(exponents, (3.0, 40.0), strict=False))
    rng = np.random.default_rng(0)
    d = rng.uniform(0.001, 0.01, 400)
    v = rng.uniform(-0.02, 0.02, 400)

    def model(d, v):
        return k * d + sum(lam * d**m * v for m, lam in lams.items()) + c

    rls = HuntCrossleyRLS(1.0, damping_exponents=exponents, estimate_offset=True)
    for f, di, vi in zip(model(d, v), d, v, strict=True):
        rls.update(float(f), float(di), float(vi))
    est = rls.estimate
    for di, vi in ((0.005, 0.01), (0.008, -0.015)):
        assert est.force_N(di, vi) == pytest.approx(model(di, vi), rel=1e-8)


def test_a_noise_spike_between_contacts_keeps_the_last_estimate():
    """With reset_on_new_contact, a one-sample spike over the contact threshold (which the detector forgets as
    spurious) leaves the last contact's stiffness; a real second contact still starts a fresh estimate (oracle: the
    stiffnesses the synthetic contacts were made with, 250 and 400 N/m)."""
    from estimators.stiffness import ContactDetector, TissueStiffnessEstimator

    te = TissueStiffnessEstimator(1.0, ContactDetector(on_threshold_N=0.15, off_threshold_N=0.07, fit_max_force_N=0.8),
                                  max_indentation_m=0.010, reset_on_new_contact=True, damping_exponents=(0.0,),
                                  loading_only=True, block_length=20)
    t = np.arange(0, 2, 1e-3)

    def contact(k):
        x = 0.009 + 0.016 * (0.5 - 0.5 * np.cos(np.pi * np.clip(t / 2, 0, 1)))
        x = np.r_[x, x[-1] - 0.01 * np.arange(1, 1500) * 1e-3]
        vx = np.gradient(x, 1e-3)
        d = np.maximum(x - 0.012, 0)
        for f, xi, vi in zip(np.where(d > 0, k * d + 5 * vx, 0.0), x, vx, strict=True):
            te.update(float(f), float(xi), float(vi))
        return x[-1]

    x_end = contact(250.0)
    assert te.estimate.stiffness == pytest.approx(250.0, rel=1e-3)
    for f in (0.0, 0.3, 0.0):
        te.update(f, x_end, 0.0)
    assert te.detector.n_spurious == 1
    assert te.estimate.stiffness == pytest.approx(250.0, rel=1e-3)
    contact(400.0)
    assert te.estimate.stiffness == pytest.approx(400.0, rel=1e-3)
