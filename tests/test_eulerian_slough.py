"""Tests for the Eulerian sloughing rod (development -> homeostasis, stability of the
homeostatic state; thesis Section 4.4): its steady state is the homeostasis selected by the free
top end n(1) = 0 (second order in h), the development from the unstressed rod converges to it,
and small perturbations decay at the leading eigenvalue's rate."""

import numpy as np
import pytest

from jaxrod import (
    homeostasis_spectrum,
    selected_base_stress,
    simulate_slough_eulerian,
    slough_rate,
)

K, RHO, MU, NS = 200.0, 35.0, 10.0, -0.5
NUM = 41


@pytest.fixture(scope="module")
def selected():
    return selected_base_stress(K, RHO, MU, NS)


@pytest.fixture(scope="module")
def spectrum(selected):
    return homeostasis_spectrum(K, RHO, MU, NS, num=NUM)


def test_selected_state_has_a_free_top_end(selected):
    n0, h = selected
    assert abs(float(h.y1[0])) < 1e-9
    assert NS - 1.0 / MU < n0 < NS


def test_steady_state_converges_to_the_homeostasis_at_second_order(selected, spectrum):
    n0, h = selected
    errs = []
    for num in (NUM, 2 * NUM - 1):
        sp = spectrum if num == NUM else homeostasis_spectrum(K, RHO, MU, NS, num=num)
        assert float(sp.newton_residual) < 1e-10
        errs.append(abs(float(sp.n[0]) - n0))
        rate = -float(sp.v[-1]) / (1.0 + float(sp.n[-1]))
        np.testing.assert_allclose(rate, float(slough_rate(h)), rtol=5e-3)
    order = np.log2(errs[0] / errs[1])
    assert 1.6 < order < 2.6, (order, errs)


def test_development_reaches_homeostasis(spectrum):
    run = simulate_slough_eulerian(K, RHO, MU, NS, num=NUM, t1=15.0, num_saves=16)
    assert bool(run.successful)
    dist = np.max(np.abs(np.asarray(run.p) - np.asarray(spectrum.p)[None, :]), axis=1)
    assert dist[-1] < 1e-5 and dist[-1] < 1e-3 * dist[1], dist
    np.testing.assert_allclose(run.n0[-1], spectrum.n[0], atol=1e-6)


def test_small_perturbations_decay_at_the_leading_eigenvalue(spectrum):
    lam = float(np.real(spectrum.leading))
    assert lam < 0.0  # stable
    assert abs(float(np.imag(spectrum.leading))) < 1e-12
    mode = np.real(np.asarray(spectrum.mode))
    mode = mode / np.max(np.abs(mode))
    run = simulate_slough_eulerian(K, RHO, MU, NS, num=NUM, t1=3.0, num_saves=13,
                                   p0=np.asarray(spectrum.p) + 1e-6 * mode, rtol=1e-11,
                                   atol=1e-14)
    d = np.max(np.abs(np.asarray(run.p) - np.asarray(spectrum.p)[None, :]), axis=1)
    fit = np.polyfit(np.asarray(run.ts), np.log(d), 1)[0]
    np.testing.assert_allclose(fit, lam, rtol=1e-2)


def test_bad_input():
    with pytest.raises(ValueError, match="num"):
        simulate_slough_eulerian(num=3)
    with pytest.raises(ValueError, match="rho"):
        simulate_slough_eulerian(rho=0.0)
    with pytest.raises(ValueError, match="no homeostatic state"):
        selected_base_stress(0.0, 35.0)  # n = n0 < 0 everywhere: never n(1) = 0
