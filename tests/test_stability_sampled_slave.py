"""SampledSlave (slave and tissue as one sampled block) against the loop's own ideal-slave blocks, and the
fast modal evaluation and balanced truncation against direct solves."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from controllers.stability import SampledSlave, linear_model, sampled_margins
from controllers.stability.margins import _Loop
from controllers.teleop import HandImpedance, MasterDeviceParams, PositionForceParams

DT = 1e-3


def ideal_slave_with_tissue(ke: float, be: float) -> SampledSlave:
    """x_s(k) = x_c(k-1), v_s = (x_c(k-1) - x_c(k-2)) / dt, f_e = ke x_s + be v_s: state (x_c(k-1), x_c(k-2))."""
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([[1.0], [0.0]])
    c = np.array([[1.0, 0.0], [1.0 / DT, -1.0 / DT], [ke + be / DT, -be / DT]])
    return SampledSlave(ct.ss(a, b, c, np.zeros((3, 1)), DT))


@pytest.mark.parametrize("ke, be, kf", [(500.0, 0.0, 1.0), (300.0, 1.5, 2.0)])
def test_sampled_slave_reproduces_the_ideal_slave_loop(ke, be, kf):
    # oracle: the model's own ideal-slave and tissue blocks (checked against closed forms elsewhere)
    dev, hand = MasterDeviceParams(mass_kg=0.5, damping_Ns_per_m=2.0), HandImpedance()
    plain = linear_model(PositionForceParams(kf), dev, hand, ke if be == 0 else _env(ke, be))
    sampled = linear_model(PositionForceParams(kf), dev, hand, 1.0, sampled_slave=ideal_slave_with_tissue(ke, be))
    a, b = sampled_margins(plain, DT), sampled_margins(sampled, DT)
    assert b.critical_delay_s == pytest.approx(a.critical_delay_s, rel=1e-9)
    # the continuous analyses keep using the continuous slave and environment
    assert sampled.loop().num[0][0][-1] == pytest.approx(linear_model(PositionForceParams(kf), dev, hand, 1.0)
                                                         .loop().num[0][0][-1])


def _env(ke, be):
    from controllers.stability import LinearEnvironment

    return LinearEnvironment(ke, be)


def test_sampled_slave_validation():
    good = ideal_slave_with_tissue(100.0, 0.0).system
    with pytest.raises(TypeError, match="discrete"):
        SampledSlave(ct.ss(good.A, good.B, good.C, good.D))
    with pytest.raises(ValueError, match="3 outputs"):
        SampledSlave(ct.ss(good.A, good.B, good.C[:2], np.zeros((2, 1)), DT))
    with pytest.raises(ValueError, match="feedthrough"):
        SampledSlave(ct.ss(good.A, good.B, good.C, np.ones((3, 1)), DT))
    dev = MasterDeviceParams(mass_kg=0.5, damping_Ns_per_m=2.0)
    model = linear_model(PositionForceParams(1.0), dev, HandImpedance(), 1.0, sampled_slave=SampledSlave(good))
    with pytest.raises(ValueError, match="dt"):
        sampled_margins(model, 2e-3)
    with pytest.raises(TypeError, match="sampled_slave"):
        linear_model(PositionForceParams(1.0), dev, HandImpedance(), 1.0, sampled_slave=good)


def _random_stable(n: int, rng: np.random.Generator) -> SampledSlave:
    a = rng.normal(size=(n, n))
    a *= 0.9 / np.max(np.abs(np.linalg.eigvals(a)))
    return SampledSlave(ct.ss(a, rng.normal(size=(n, 1)), rng.normal(size=(3, n)), np.zeros((3, 1)), DT))


def test_minimal_drops_unreachable_states_and_keeps_the_response():
    rng = np.random.default_rng(3)
    core = _random_stable(6, rng).system
    n_extra = 5  # states the input never reaches (zero rows of B, no coupling from the core)
    a = np.block([[np.asarray(core.A), rng.normal(size=(6, n_extra)) * 0.1], [np.zeros((n_extra, 6)),
                                                                              0.5 * np.eye(n_extra)]])
    b = np.vstack([np.asarray(core.B), np.zeros((n_extra, 1))])
    c = np.hstack([np.asarray(core.C), rng.normal(size=(3, n_extra))])
    full = SampledSlave(ct.ss(a, b, c, np.zeros((3, 1)), DT))
    red = full.minimal()
    assert red.system.nstates == 6
    w = np.linspace(1.0, np.pi / DT, 300)
    for x, y in zip(full.frequency_response(w), red.frequency_response(w), strict=True):
        assert np.max(np.abs(x - y)) <= 1e-7 * np.max(np.abs(x))


def test_force_filter_multiplies_the_force_response():
    s = ideal_slave_with_tissue(200.0, 1.0)
    h = ct.tf([50.0], [1.0, 50.0])
    f = s.with_force_filter(h)
    w = np.array([1.0, 30.0, 300.0])
    hd = ct.sample_system(h, DT, "zoh")
    gx0, gf0 = s.frequency_response(w)
    gx1, gf1 = f.frequency_response(w)
    np.testing.assert_allclose(gx1, gx0, rtol=1e-12)
    np.testing.assert_allclose(gf1, gf0 * hd(np.exp(1j * w * DT)), rtol=1e-9)


def test_modal_evaluation_matches_the_direct_solve():
    rng = np.random.default_rng(5)
    g = _random_stable(20, rng).system
    lp = _Loop(ct.ss(g.A, g.B, g.C[2:3], np.zeros((1, 1)), DT))
    z = np.exp(1j * np.linspace(1e-3, np.pi, 500))
    fast = lp(z)
    assert lp._modal is not None  # well-conditioned: the modal path is used
    np.testing.assert_allclose(fast, lp._direct(z), rtol=1e-9, atol=1e-12)
    # a defective A (a delay chain) keeps the direct solve
    chain = np.diag(np.ones(13), -1)
    lc = _Loop(ct.ss(chain, np.eye(14)[:, :1], np.eye(14)[-1:], np.zeros((1, 1)), DT))
    np.testing.assert_allclose(lc(z), z**-14, rtol=1e-9)
