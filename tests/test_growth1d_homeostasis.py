"""Tests for the chapter-4 1D growth laws (`_growth1d`) and homeostasis (`_homeostasis`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import simpson, solve_ivp

from jaxrod import (
    PROFILE_CLASSES,
    AbstractGrowthLaw,
    EverPresentFeedback,
    ThresholdFeedback,
    WntGrowth,
    bimodality_condition,
    bimodality_threshold,
    classify_profile,
    homeostasis_series,
    incremental_growth,
    is_bimodal,
    profile_class_name,
    rigid_growth,
    rigid_growth_everpresent,
    rigid_growth_threshold,
    slough_rate,
    solve_homeostasis,
    wnt,
)

MU, N_STAR, N0 = 10.0, -0.5, -0.55  # defaults of Section 4.4 / Fig. 4.13


# ---------------------------------------------------------------------------------------------
# Growth laws and the k -> inf closed forms
# ---------------------------------------------------------------------------------------------


def test_wnt_and_laws():
    assert float(wnt(0.0)) == 1.0
    np.testing.assert_allclose(wnt(0.16), np.exp(-1.0), rtol=1e-15)
    np.testing.assert_allclose(wnt(0.08, sigma_w=0.08), np.exp(-1.0), rtol=1e-15)
    with pytest.raises(TypeError):
        AbstractGrowthLaw()
    w, n = 0.3, -0.45
    assert float(WntGrowth().rate(w, n)) == w
    np.testing.assert_allclose(EverPresentFeedback(2.0, -0.4).rate(w, n), w + 2.0 * (n + 0.4))
    thr = ThresholdFeedback(2.0, -0.5)
    assert float(thr.rate(w, n)) == w  # n > n*: feedback off
    np.testing.assert_allclose(thr.rate(w, -0.6), w + 2.0 * (-0.1), rtol=1e-14)
    smooth = ThresholdFeedback(2.0, -0.5, smoothing=1e-3)
    np.testing.assert_allclose(smooth.rate(w, -0.6), thr.rate(w, -0.6), rtol=1e-12)
    np.testing.assert_allclose(smooth.rate(w, -0.5), w, rtol=1e-15)  # continuous at n*
    assert float(jnp.abs(smooth.rate(w, n) - w)) < 1e-20
    assert np.isfinite(jax.grad(smooth.rate, argnums=1)(w, -0.5))
    with pytest.raises(ValueError):
        ThresholdFeedback(2.0, -0.4, smoothing=0.0)
    with pytest.raises(NotImplementedError):
        rigid_growth(smooth, 1.0, w)


_RATE = jax.jit(lambda law, w, n: law.rate(w, n))


def _ode_gamma(law, w, t_end):
    """Numerical oracle: gamma_dot = gamma * rate(w, 1/gamma - 1), gamma(0) = 1 (4.13)."""

    def rhs(t, y):
        return [y[0] * float(_RATE(law, w, 1.0 / y[0] - 1.0))]

    sol = solve_ivp(rhs, (0.0, t_end), [1.0], method="DOP853", rtol=1e-13, atol=1e-14)
    return sol.y[0, -1]


# (w, mu, n*, t): w = W(S0) on [0, 1]; cases on both sides of t* for the threshold law and of
# lam = w - mu (1 + n*) = 0 for the ever-present one.
CASES = [
    (1.0, 10.0, -0.4, 0.2),  # t* = 0.51: before
    (1.0, 10.0, -0.4, 2.0),  # after
    (0.5, 0.3, -0.4, 3.0),  # lam > 0, growth blows up
    (0.2, 1.0, -0.5, 5.0),  # t* = 3.47: after
    (0.02, 2.0, -0.5, 4.0),  # t* = 34.7: before
    (0.8, 2.0, -0.6, 2.5),  # lam = 0 exactly (ever-present)
]


@pytest.mark.parametrize("w, mu, n_star, t", CASES)
def test_rigid_closed_forms_vs_ode(w, mu, n_star, t):
    for law, closed in [
        (EverPresentFeedback(mu, n_star), rigid_growth_everpresent),
        (ThresholdFeedback(mu, n_star), rigid_growth_threshold),
    ]:
        ref = _ode_gamma(law, w, t)
        gamma = closed(t, w, mu, n_star)
        np.testing.assert_allclose(gamma, ref, rtol=1e-9)
        np.testing.assert_allclose(rigid_growth(law, t, w), gamma, rtol=1e-15)
        # incremental growth gamma_dot / gamma, against d/dt log gamma of the closed form
        dlog = jax.grad(lambda tt, c=closed: jnp.log(c(tt, w, mu, n_star)))(t)
        np.testing.assert_allclose(incremental_growth(law, t, w), dlog, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(rigid_growth(WntGrowth(), t, w), np.exp(w * t), rtol=1e-15)
    np.testing.assert_allclose(incremental_growth(WntGrowth(), t, w), w, rtol=1e-15)


def test_rigid_closed_forms_structure():
    # lam = 0 branch: gamma = 1 + mu t, with finite gradients
    w, mu, n_star = 0.8, 2.0, -0.6
    np.testing.assert_allclose(rigid_growth_everpresent(1.5, w, mu, n_star), 1.0 + mu * 1.5)
    grads = jax.grad(rigid_growth_everpresent, argnums=(0, 1, 2, 3))(1.5, w, mu, n_star)
    assert all(np.isfinite(gr) for gr in grads)
    # threshold: gamma = e^{w t} before t*, n reaches n* at t*, then n -> n* - w/mu
    w, mu, n_star = 0.5, 4.0, -0.3
    t_star = np.log(1.0 / (1.0 + n_star)) / w
    ts = jnp.linspace(0.0, 0.999 * t_star, 7)
    np.testing.assert_allclose(rigid_growth_threshold(ts, w, mu, n_star), np.exp(w * ts))
    np.testing.assert_allclose(
        1.0 / rigid_growth_threshold(t_star, w, mu, n_star) - 1.0, n_star, rtol=1e-13
    )
    n_late = 1.0 / rigid_growth_threshold(200.0, w, mu, n_star) - 1.0
    np.testing.assert_allclose(n_late, n_star - w / mu, rtol=1e-12)
    # vmap over Wnt level along the rod
    s = jnp.linspace(0.0, 1.0, 5)
    out = jax.vmap(lambda ww: rigid_growth_threshold(2.0, ww, mu, n_star))(wnt(s))
    np.testing.assert_allclose(out, rigid_growth_threshold(2.0, wnt(s), mu, n_star))


def test_classify_profile():
    s = jnp.linspace(0.0, 1.0, 101)
    codes = {
        "wnt_driven_monotone": wnt(s),
        "non_monotone_max_at_base": wnt(s) + 0.3 * jnp.exp(-(((s - 0.5) / 0.1) ** 2)),
        "maximal_away_from_base": wnt(s) + 1.5 * jnp.exp(-(((s - 0.3) / 0.1) ** 2)),
    }
    for name, g in codes.items():
        code = classify_profile(s, g)
        assert code.dtype == jnp.int32
        assert profile_class_name(code) == name
        assert PROFILE_CLASSES[int(jax.jit(classify_profile)(s, g))] == name
    # a flat profile is monotone; k -> inf incremental growth profiles (Figs. 4.5, 4.9)
    assert int(classify_profile(s, jnp.ones_like(s))) == 0
    g_ever = incremental_growth(EverPresentFeedback(10.0, -0.4), 1.0, wnt(s))
    assert profile_class_name(classify_profile(s, g_ever)) == "wnt_driven_monotone"
    g_thr = incremental_growth(ThresholdFeedback(10.0, -0.4), 1.0, wnt(s))
    assert profile_class_name(classify_profile(s, g_thr)) == "maximal_away_from_base"


# ---------------------------------------------------------------------------------------------
# Homeostasis (Section 4.4)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def base():
    """k = 200, rho = 35 (Figs. 4.14-4.15) on 801 points (subsampled for 401/201 grids)."""
    return solve_homeostasis(200.0, 35.0, MU, N_STAR, N0, num=801)


def test_series_start(base):
    s = 1e-3
    n, p, v = homeostasis_series(s, 200.0, 35.0, MU, N_STAR, N0)
    g0 = 1.0 + MU * (N0 - N_STAR)
    # p'(0) = rho/(rho + g(0)) (footnote to 4.57), v'(0) = -g(0)
    dp, dv = (
        jax.grad(lambda x, i=i: homeostasis_series(x, 200.0, 35.0, MU, N_STAR, N0)[i])(0.0)
        for i in (1, 2)
    )
    np.testing.assert_allclose(dp, 35.0 / (35.0 + g0), rtol=1e-14)
    np.testing.assert_allclose(dv, -g0, rtol=1e-14)
    assert float(p) < s and float(v) < 0.0 and float(n) > N0
    np.testing.assert_allclose(base.g[0], 0.5, rtol=1e-12)
    assert bool(base.successful)
    # a smaller first step changes the solution by < 1e-8
    small = solve_homeostasis(200.0, 35.0, MU, N_STAR, N0, num=801, s0=1e-4)
    for a, b in [(base.n, small.n), (base.p, small.p), (base.v, small.v)]:
        assert float(jnp.max(jnp.abs(a - b))) < 1e-8


def test_homeostasis_profiles_and_sloughing(base):
    # physically consistent: alpha = 1 + n > 0, v < 0 on (0, 1], p lags behind s
    assert bool(jnp.all(1.0 + base.n > 0.0)) and bool(jnp.all(base.v[1:] < 0.0))
    assert bool(jnp.all(base.p[1:] < base.s[1:]))
    np.testing.assert_allclose(base.n[-1], 0.0161661803, atol=1e-9)
    np.testing.assert_allclose(base.v[-1], -0.1613283895, atol=1e-9)
    rate = slough_rate(base)
    np.testing.assert_allclose(rate, 0.1587618174, atol=1e-9)
    # (4.77): -v(1)/(1 + n(1)) = int_0^1 g/(1 + n) ds, and pointwise
    # -v(s)/(1 + n(s)) = int_0^s g/(1 + n), since (v/(1 + n))' = -g/(1 + n).
    f = np.asarray(base.g / (1.0 + base.n))
    s = np.asarray(base.s)
    # On [0, 0.2] n < n* (it crosses n* at s ~ 0.211), the integrand is smooth: Simpson with
    # h = 1/800 is accurate to ~1e-11.
    i = 160
    assert float(s[i]) == 0.2 and bool(jnp.all(base.n[: i + 1] < N_STAR))
    partial = simpson(f[: i + 1], x=s[: i + 1])
    np.testing.assert_allclose(partial, -base.v[i] / (1.0 + base.n[i]), atol=1e-10)
    # Over [0, 1] g has a kink where n crosses n* (jump mu n'/(1 + n) ~ 10 in f'), so composite
    # Simpson is only O(h^2) there: check |error| < 2 h^2 on 201/401/801 points.
    for step in (4, 2, 1):
        err = abs(simpson(f[::step], x=s[::step]) - float(rate))
        h = float(s[step] - s[0])
        assert err < 2.0 * h**2, (step, err)
    assert abs(simpson(f[::2], x=s[::2]) - float(rate)) < 1e-5  # 401 points


@pytest.mark.parametrize(
    "k, rho, bimodal",
    [(200.0, 35.0, False), (1000.0, 35.0, True), (50.0, 10.0, False), (400.0, 10.0, True)],
)
def test_bimodality_classification_vs_inequality(k, rho, bimodal):
    res = solve_homeostasis(k, rho, MU, N_STAR, N0)
    assert bool(res.successful)
    assert bool(is_bimodal(res)) == bimodal
    assert bool(bimodality_condition(k, rho, MU, N_STAR, N0)) == bimodal
    code = profile_class_name(classify_profile(res.s, res.g))
    assert code == ("maximal_away_from_base" if bimodal else "non_monotone_max_at_base")


def test_bimodality_threshold_formula():
    # (4.61) with the defaults: 2/(0.16^2 * 10) * (rho / 0.5 + 1)
    np.testing.assert_allclose(bimodality_threshold(MU, N_STAR, N0, 35.0), 7.8125 * 71.0)
    # general form (4.60): -W''(0)/mu (rho/g(0) + 1), W''(0) by autodiff
    w2 = jax.grad(jax.grad(wnt))(0.0)
    g0 = 1.0 + MU * (N0 - N_STAR)
    np.testing.assert_allclose(
        bimodality_threshold(MU, N_STAR, N0, 35.0), -w2 / MU * (35.0 / g0 + 1.0), rtol=1e-14
    )
    # feedback off at the base (n0 > n*): never bimodal
    assert not bool(bimodality_condition(1e8, 35.0, MU, N_STAR, -0.45))


def test_stagnation_point_flagged():
    # weak foundation: g < 0 far from the base, v reaches 0 at s ~ 0.33 (with p = s)
    res = solve_homeostasis(50.0, 35.0, MU, N_STAR, N0, throw=False)
    assert not bool(res.successful)
    assert not np.isfinite(float(slough_rate(res)))


def test_slough_rate_gradient_and_vmap(base):
    def rate(k, rho):
        return slough_rate(solve_homeostasis(k, rho, MU, N_STAR, N0))

    k, rho = 200.0, 35.0
    dk, drho = jax.grad(rate, argnums=(0, 1))(k, rho)
    for x, d, fn in [(k, dk, lambda x: rate(x, rho)), (rho, drho, lambda x: rate(k, x))]:
        h = 1e-4 * x
        fd = (float(fn(x + h)) - float(fn(x - h))) / (2.0 * h)
        np.testing.assert_allclose(d, fd, rtol=1e-5)
    # the default grid gives the same slough rate as the 801-point fixture
    np.testing.assert_allclose(rate(k, rho), slough_rate(base), rtol=1e-11)
    ks = jnp.array([150.0, 200.0, 400.0])
    batched = jax.vmap(lambda kk: solve_homeostasis(kk, rho, MU, N_STAR, N0))(ks)
    for i, kk in enumerate(ks):
        single = solve_homeostasis(kk, rho, MU, N_STAR, N0)
        np.testing.assert_allclose(batched.n[i], single.n, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batched.v[i], single.v, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batched.g[i], single.g, rtol=1e-12, atol=1e-14)
