"""Weakly nonlinear analysis by autodiff: gamma2, the weakly nonlinear amplitude, the pitchfork
phase diagram (Fig. 2.3), the infinite-rod transition (A.26), the K3 shift and K4."""

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod

L0 = helpers.L0
K_TRANSITION = 0.38196  # thesis (A.26)


def f64(x):
    return jnp.asarray(x, dtype=jnp.float64)


NO_SHAPE = np.zeros(51)


def rod_of(k0, eps=0.0, imperfection=0.0, shape=NO_SHAPE):
    """One pytree structure for every rod here (so each solver compiles once)."""
    return jaxrod.ExtensibleRod(
        length=f64(L0), foundation_stiffness=jaxrod.Multiplicative(f64(k0), f64(eps)),
        imperfection=f64(imperfection), imperfection_shape=jaxrod.Interpolated(f64(shape)),
    )


@pytest.fixture(scope="module")
def forms(critical_growth, normal_forms):
    # The session's critical growths and normal forms of the canonical rods (conftest.py); with
    # eps = 0 and no imperfection they are those of `rod_of(k)` too.
    return {k: (helpers.rod(k), critical_growth(k), normal_forms(k)) for k in (0.15, 0.625)}


def test_pitchfork_type_and_gamma2_against_finite_amplitude(forms):
    for k, kind in ((0.15, "supercritical"), (0.625, "subcritical")):
        rod, _, nf = forms[k]
        assert nf.kind() == kind
        assert float(nf.K2) == 1.0 and float(nf.K1) == -float(nf.gamma2)
        # Independent: the continued branch at finite amplitude. gamma(A) = g* + gamma2 A^2 +
        # gamma4 A^4 + O(A^6) fitted through three points; g* is fitted too, because the
        # branch's own discretisation (a split mesh) puts its bifurcation O(h^4) away from the
        # eigen-solve's, which would otherwise bias (gamma - gamma*)/A^2 at small A.
        rows, rhs = [], []
        for a in (0.01, 0.02, 0.04):
            sol, growth = jaxrod.switch_branch(rod, nf, amplitude=a)
            amp = float(jaxrod.max_deflection(sol))
            rows.append([1.0, amp**2, amp**4])
            rhs.append(growth)
        _, fit, _ = np.linalg.solve(np.asarray(rows), np.asarray(rhs))
        assert abs(fit - float(nf.gamma2)) < 1e-5 * abs(float(nf.gamma2)), (k, fit, nf.gamma2)


def test_weakly_nonlinear_amplitude_converges_to_the_branch(forms):
    rod, _, nf = forms[0.15]
    errors = []
    # (Amplitudes not too small: the branch's split-mesh discretisation moves its bifurcation
    # O(h^4) = 1e-8 from gamma*, which would dominate C1 below A ~ 0.03.)
    for a in (0.06, 0.12, 0.24):
        sol, growth = jaxrod.switch_branch(rod, nf, amplitude=a)
        amp = float(jaxrod.max_deflection(sol))
        errors.append(abs(float(nf.amplitude(growth)) - amp) / amp)
    # C1(gamma) = sqrt((gamma - gamma*)/gamma2) has a relative error O(A^2).
    order = np.log2(np.asarray(errors[1:]) / np.asarray(errors[:-1]))
    assert errors[0] < 2e-3
    assert np.all(np.abs(order - 2) < 0.3), (errors, order)
    # Both signs: the normal form predicts mirror-image branches.
    minus, growth_minus = jaxrod.switch_branch(rod, nf, direction=-1, amplitude=0.08)
    plus, growth_plus = jaxrod.switch_branch(rod, nf, amplitude=0.08)
    assert abs(growth_minus - growth_plus) < 1e-10
    np.testing.assert_allclose(minus.values[:, 1], -plus.values[:, 1], atol=1e-9)


def test_phase_diagram_structure_and_infinite_rod_limit():
    k = np.linspace(0.02, 0.6, 30)
    lengths = np.asarray([10.0, 14.0, 18.0, 20.0, 30.0, 34.0, 38.0])
    diagram = jaxrod.pitchfork_phase_diagram(k, lengths, num_intervals=96, batch_size=128)
    assert diagram.successful.all()
    j20 = 3
    # Fig. 2.1 at L0 = 20: supercritical at k = 0.15, subcritical at k = 0.625 (> grid) and
    # already at k = 0.5.
    assert diagram.supercritical[np.argmin(abs(k - 0.15)), j20]
    assert not diagram.supercritical[np.argmin(abs(k - 0.5)), j20]
    # Small k supercritical, k near the top subcritical, for every L0 here.
    assert diagram.supercritical[0].all() and not diagram.supercritical[-1].any()
    # The boundary oscillates in L0 and approaches 0.38196 from below as L0 grows.
    transitions = diagram.transition()
    top = [float(np.max(t)) for t in transitions]
    short = np.mean([K_TRANSITION - t for t in top[:3]])
    long = np.mean([K_TRANSITION - t for t in top[4:]])
    assert 0 < long < short and long < 0.06, (short, long, top)


def test_infinite_rod_transition_matches_A26():
    k_star = jaxrod.infinite_rod_transition()
    assert abs(k_star - K_TRANSITION) < 1e-4
    assert float(jaxrod.infinite_rod_gamma2(0.3)) > 0 > float(jaxrod.infinite_rod_gamma2(0.45))


def test_infinite_rod_gamma2_converges_fourth_order():
    ref = float(jaxrod.infinite_rod_gamma2(f64(0.3), num_intervals=32))
    values = [float(jaxrod.infinite_rod_gamma2(f64(0.3), num_intervals=n)) for n in (4, 8)]
    errors = np.abs(np.asarray(values) - ref)
    order = np.log2(errors[0] / errors[1])
    assert order > 3.5, (values, ref, order)


def critical_growth_of(k0, eps):
    return jaxrod.numerical_critical_growth(rod_of(k0, eps)).growth


@pytest.fixture(scope="module")
def critical_gradient():
    """`(gamma*, (d gamma*/d k0, d gamma*/d eps))` of `rod_of(k0, eps)`: one compiled program
    gives the values (the K3 check, the finite differences) and the autodiff gradient, so the
    values do not compile a separate forward solve."""
    return jax.jit(jax.value_and_grad(critical_growth_of, argnums=(0, 1)))


def test_K3_shift_predicts_critical_growth(forms, critical_gradient):
    # Fig. 2.4-2.9 heterogeneity shape xi = cos(2 pi S0 / L0), in k.
    _, critical, nf = forms[0.15]
    rod = rod_of(0.15)  # the multiplicative k0 (1 + eps xi) with eps = 0
    shift = float(jaxrod.critical_growth_shift(rod, _amplitude_field, critical=critical))
    g0 = float(critical.growth)
    errors = []
    for eps in (0.02, 0.04, 0.08):
        g = float(critical_gradient(f64(0.15), f64(eps))[0])
        errors.append(abs(g - (g0 + shift * eps)))
    assert abs(shift) > 1e-3  # a real shift, not a vanishing one
    order = np.log2(np.asarray(errors[1:]) / np.asarray(errors[:-1]))
    assert np.all(np.abs(order - 2) < 0.3), (errors, order)
    # The same derivative by autodiff of the numerical critical growth (IFT); K3 = -shift.
    ad = float(critical_gradient(f64(0.15), f64(0.0))[1][1])
    assert abs(ad - shift) < 1e-6 * (1 + abs(shift))


def _amplitude_field(rod):
    return rod.foundation_stiffness.amplitude


def test_critical_growth_gradients_match_finite_differences(critical_gradient):
    k0, eps, h = f64(0.15), f64(0.3), 1e-6
    _, grads = critical_gradient(k0, eps)
    value = lambda k, e: critical_gradient(k, e)[0]  # noqa: E731
    fd_k = (value(k0 + h, eps) - value(k0 - h, eps)) / (2 * h)
    fd_e = (value(k0, eps + h) - value(k0, eps - h)) / (2 * h)
    np.testing.assert_allclose(grads[0], fd_k, rtol=1e-6)
    np.testing.assert_allclose(grads[1], fd_e, rtol=1e-5, atol=1e-9)
    # The homogeneous value agrees with the closed-form derivative of (2.26).
    analytic = jax.grad(lambda k: jaxrod.critical_growth(k, L0))(f64(0.15))
    np.testing.assert_allclose(critical_gradient(k0, f64(0.0))[1][0], analytic, rtol=1e-6)


def test_K4_imperfection_breaks_the_pitchfork(forms):
    _, _, nf = forms[0.15]
    # The imperfection shaped like the mode's deflection (Fig. 2.8) couples to it (K4 != 0).
    mode_shape = np.asarray(nf.mode.values[::4, 1])
    k4 = float(jaxrod.imperfection_coefficient(rod_of(0.15, shape=mode_shape), normal=nf))
    assert abs(k4) > 1e-2
    # Imperfect pitchfork (2.49): gamma(A; eps) = gamma* + gamma2 A^2 - K4 eps / A, so
    # A dgamma/deps -> -K4 as A -> 0 (error O(A^2)); dgamma/deps by central differences.
    i = int(np.argmax(np.abs(np.asarray(nf.mode.values[:, 1]))))
    at = nf.mode.mesh[i]

    def growth_at(eps, a):
        guess = nf.predict(f64(a))
        r = rod_of(0.15, imperfection=eps, shape=mode_shape)
        return float(jaxrod.solve_for_growth(r, guess.values[i, 1], guess, at=at).parameters[0])

    h = 1e-5
    slopes = [a * (growth_at(h, a) - growth_at(-h, a)) / (2 * h) for a in (0.02, 0.04)]
    extrapolated = (4 * slopes[0] - slopes[1]) / 3
    assert abs(extrapolated + k4) < 2e-3 * abs(k4), (slopes, k4)


def test_normal_form_rejects_inextensible_rod():
    with pytest.raises(ValueError, match="ExtensibleRod"):
        jaxrod.normal_form(jaxrod.InextensibleRod(length=20.0, foundation_stiffness=0.15))
    with pytest.raises(ValueError, match="k > 0"):
        jaxrod.pitchfork_phase_diagram([0.0, 0.1], [20.0])
