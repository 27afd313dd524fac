"""Tests for homeostasis (thesis Section 4.4): solution, growth and sloughing, the (k, rho) map,
gradients, plots and the `homeostasis` CLI."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.figure import Figure

import jaxrod
from jaxrod import (
    bimodality_condition,
    classify_profile,
    growth_stretch,
    homeostasis_gamma0,
    homeostasis_map,
    material_label,
    material_positions,
    plot_homeostasis_contours,
    plot_homeostasis_map,
    plot_homeostasis_profiles,
    plot_material_points,
    profile_class_name,
    slough_rate,
    sloughing_boundary,
    solve_homeostasis,
)
from jaxrod.internal import main

MU, N_STAR, N0 = 10.0, -0.5, -0.55


def _gauss_grid(a, b, m=40):
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (b - a) * x + 0.5 * (b + a), 0.5 * (b - a) * w


def _piecewise_gauss(s_cross, m=40):
    """Gauss-Legendre nodes/weights on [0, s_c] and [s_c, 1] (the integrands are smooth on
    each piece: g has a kink at s_c)."""
    xa, wa = _gauss_grid(0.0, s_cross, m)
    xb, wb = _gauss_grid(s_cross, 1.0, m)
    return np.concatenate([xa, xb]), np.concatenate([wa, wb])


@pytest.fixture(scope="module")
def bimodal():
    """A bimodal case, k = 1000, rho = 10 (k_c = 164), on 401 points."""
    return solve_homeostasis(1000.0, 10.0, MU, N_STAR, N0, num=401)


def test_requested_grid_and_status(bimodal):
    assert bool(bimodal.successful) and int(bimodal.status) == 0
    np.testing.assert_allclose(bimodal.g0, 0.5, rtol=1e-14)
    sc = float(bimodal.s_cross)
    assert 0.0 < sc < 1.0
    # an arbitrary grid, with points below s0 (series values) and at the crossing
    grid = jnp.array([0.0, 1e-4, 3e-3, sc, 0.1, 0.5, 1.0])
    sol = solve_homeostasis(1000.0, 10.0, MU, N_STAR, N0, s=grid)
    np.testing.assert_allclose(sol.n[3], N_STAR, atol=1e-12)
    for name in ("n", "p", "v", "growth_exponent"):
        np.testing.assert_allclose(
            getattr(sol, name)[-1], getattr(bimodal, name)[-1], rtol=1e-10, atol=1e-13
        )
        np.testing.assert_allclose(
            getattr(sol, name)[4], getattr(bimodal, name)[40], rtol=1e-10, atol=1e-13
        )
    np.testing.assert_allclose(sol.y1, bimodal.y1, rtol=1e-10)
    # an unordered grid: a ValueError, or under the user's jit a runtime error (not NaN)
    with pytest.raises(ValueError, match="non-decreasing within"):
        solve_homeostasis(1000.0, 10.0, MU, N_STAR, N0, s=grid[::-1])
    with pytest.raises(eqx.EquinoxRuntimeError, match="non-decreasing within"):
        eqx.filter_jit(lambda g: solve_homeostasis(1000.0, 10.0, MU, N_STAR, N0, s=g).n)(
            grid[::-1])
    assert float(sol.n[0]) == N0 and float(sol.v[0]) == 0.0 and float(sol.p[0]) == 0.0
    # stagnation: status 1, reported where it happened; throw=True raises, naming it
    weak = solve_homeostasis(50.0, 35.0, MU, N_STAR, N0, throw=False)
    assert int(weak.status) == 1 and 0.3 < float(weak.s_end) < 0.4
    with pytest.raises(jaxrod.SolverError, match="stagnation point"):
        solve_homeostasis(50.0, 35.0, MU, N_STAR, N0, throw=True)
    with pytest.raises(eqx.EquinoxRuntimeError, match="stagnation point"):
        eqx.filter_jit(lambda k: solve_homeostasis(k, 35.0, MU, N_STAR, N0, throw=True).n)(50.0)
    assert bool(weak.result == jaxrod.RESULTS.stagnation_point)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(rho=0.0), "rho > 0"),
        (dict(rho=-1.0), "rho > 0"),
        (dict(n0=-0.61), r"n0 > n\* - 1/mu"),
        (dict(n0=-0.65), r"g\(0\) = W\(0\) \+ mu"),
        (dict(n0=-1.0, mu=0.5), r"1 \+ n0 > 0"),
        (dict(k=-1.0), "k >= 0"),
        (dict(sigma_w=0.0), "sigma_w > 0"),
    ],
)
def test_bad_parameters(kwargs, match):
    p = dict(k=200.0, rho=35.0, mu=MU, n_star=N_STAR, n0=N0, sigma_w=0.16) | kwargs
    with pytest.raises(ValueError, match=match):
        solve_homeostasis(**p)
    if kwargs == dict(rho=0.0):  # inside jit: eqx.error_if
        with pytest.raises(eqx.EquinoxRuntimeError, match="rho > 0"):
            eqx.filter_jit(lambda r: solve_homeostasis(200.0, r, MU, N_STAR, N0).n)(0.0)
        # throw=False inside jit: reported (NaN outputs, a result code), and the program has no
        # host callback, so the persistent compilation cache can store it
        def report(r, s):
            sol = solve_homeostasis(200.0, r, MU, N_STAR, N0, s=s, throw=False)
            return sol.g, sol.result._value, sol.successful

        grid = jnp.linspace(0.0, 1.0, 401)  # the fixture's grid: `good` is compiled already
        lowered = jax.jit(report).lower(jnp.asarray(0.0), grid)
        assert "callback" not in lowered.as_text()
        # (the check would see one: an equinox check compiles to a host callback)
        assert "callback" in jax.jit(lambda x: eqx.error_if(x, x > 0, "m")).lower(1.0).as_text()
        compiled = lowered.compile()
        invalid = jaxrod.RESULTS.invalid_parameters._value
        for r, s, ok in ((0.0, grid, False), (35.0, grid[::-1], False), (35.0, grid, True)):
            g, result, successful = compiled(jnp.asarray(r), s)
            assert bool(successful) == ok
            assert bool(np.all(np.isfinite(np.asarray(g)))) == ok
            assert (int(result) == int(invalid)) == (not ok)
        good = solve_homeostasis(200.0, 35.0, MU, N_STAR, N0, num=401)
        np.testing.assert_allclose(compiled(jnp.asarray(35.0), grid)[0], good.g, rtol=1e-10)
    if "rho" in kwargs or "n0" in kwargs:
        with pytest.raises(ValueError, match=match):
            homeostasis_map(jnp.array([200.0]), jnp.array([p["rho"]]), mu=p["mu"], n0=p["n0"])


def test_sloughing_identity_and_growth(bimodal):
    sc = float(bimodal.s_cross)
    x, w = _piecewise_gauss(sc)
    sol = solve_homeostasis(1000.0, 10.0, MU, N_STAR, N0, s=jnp.asarray(x))
    n, v, g, i = (np.asarray(a) for a in (sol.n, sol.v, sol.g, sol.growth_exponent))
    rate = float(slough_rate(bimodal))
    # (4.76): -v(1)/(1 + n(1)) = int_0^1 g/(1 + n) ds
    err = abs(np.sum(w * g / (1.0 + n)) - rate)
    assert err < 5e-11 * rate, err  # solver rtol 1e-11; measured 2.2e-12 absolute
    # the growth exponent I(s) = int_0^s (g(0) - g)/v: check I(1) (the integrand -> 0 at 0)
    integrand = (0.5 - g) / v
    np.testing.assert_allclose(np.sum(w * integrand), bimodal.y1[3], rtol=1e-9)
    # L_mu(0) = int_0^1 ds / ((1 + n) gamma) = 1 with gamma0 from the closed form; L_mu decays
    # like e^{-g(0) t}
    gamma0 = float(homeostasis_gamma0(bimodal))
    for t in (0.0, 0.7, 3.0):
        gam = np.asarray(growth_stretch(sol, t, gamma0))
        quad = np.sum(w / ((1.0 + n) * gam))
        np.testing.assert_allclose(quad, np.exp(-0.5 * t), rtol=1e-11)
        np.testing.assert_allclose(sloughing_boundary(bimodal, t), np.exp(-0.5 * t), rtol=1e-12)
    gam = growth_stretch(bimodal, jnp.array([0.0, 1.0]))
    assert gam.shape == (2, 401)
    # d/dt log gamma = g(0) at every s (4.65); in the Eulerian frame gamma_t = g gamma + v gamma_s
    np.testing.assert_allclose(jnp.log(gam[1] / gam[0]), 0.5, rtol=1e-13)
    # material label S0(s, 0): 0 at the base, 1 at s = 1, increasing
    lab = material_label(bimodal, 0.0)
    assert float(lab[0]) == 0.0 and bool(jnp.all(jnp.diff(lab) > 0))
    np.testing.assert_allclose(lab[-1], 1.0, rtol=1e-13)


def test_material_positions(bimodal):
    labels = jnp.array([0.0, 0.2, 0.4, 0.6, 0.8])
    t = jnp.array([0.0, 0.5, 1.0, 2.0])
    pos = np.asarray(material_positions(bimodal, labels, t))
    assert pos.shape == (4, 5)
    assert np.all(pos[:, 0] == 0.0)
    # sloughed once S0 > L_mu(t) = e^{-t/2}
    sloughed = np.asarray(labels)[None, :] > np.exp(-0.5 * np.asarray(t))[:, None]
    assert np.array_equal(np.isnan(pos), sloughed)
    # points migrate towards s = 1 (Fig. 4.17)
    assert np.all(np.diff(pos[:, 1]) > 0)
    # check by solving at the found positions: S0(s(S0, t), t) = S0
    ok = np.isfinite(pos) & (pos > 0)
    sol = solve_homeostasis(1000.0, 10.0, MU, N_STAR, N0, s=jnp.sort(jnp.asarray(pos[ok])))
    order = np.argsort(pos[ok])
    tt = np.broadcast_to(np.asarray(t)[:, None], pos.shape)[ok][order]
    target = np.broadcast_to(np.asarray(labels)[None, :], pos.shape)[ok][order]
    f0 = np.asarray(material_label(sol, 0.0, homeostasis_gamma0(bimodal)))
    np.testing.assert_allclose(
        f0 * np.exp(-0.5 * tt), target, rtol=2e-7
    )  # cubic Hermite, h = 1/400
    assert np.all(np.diff(pos[0]) > 0)  # labels stay ordered


def test_gradients_vs_finite_differences():
    """g(0.03), the sloughing rate and n(1) w.r.t. (k, rho, mu, n*, sigma_W), AD vs central FD,
    through the located crossing n = n*. The differentiated program holds no host callback (with
    `throw=False`), so JAX's persistent compilation cache can store it."""
    base = np.array([1000.0, 10.0, MU, N_STAR, 0.16])
    grid = jnp.array([0.0, 0.03, 1.0])  # s = 0.03 < s_cross = 0.043: feedback on

    def outputs(x):
        sol = solve_homeostasis(x[0], x[1], x[2], x[3], N0, x[4], s=grid, throw=False)
        return jnp.stack([sol.g[1], slough_rate(sol), sol.y1[0]])

    # One compiled program gives the Jacobian and (as its auxiliary output, from the same forward
    # pass) the values, so the finite differences compile no separate forward solve.
    jac_and_value = jax.jit(jax.jacrev(lambda x: (lambda y: (y, y))(outputs(x)), has_aux=True))
    f = lambda x: jac_and_value(x)[1]  # noqa: E731
    jac = np.asarray(jac_and_value(jnp.asarray(base))[0])
    assert "callback" not in jac_and_value.lower(jnp.asarray(base)).as_text()
    for j in range(5):
        h = 1e-5 * max(abs(base[j]), 1.0) if j != 4 else 1e-6
        e = np.zeros(5)
        e[j] = h
        fd = (np.asarray(f(jnp.asarray(base + e))) - np.asarray(f(jnp.asarray(base - e)))) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, rtol=2e-6, atol=1e-9 * np.abs(jac).max())


def test_map_classification_and_exception():
    ks = jnp.array([100.0, 200.0, 400.0, 600.0, 700.0, 1000.0])
    rhos = jnp.array([5.0, 10.0, 20.0, 35.0, 45.0])
    m = homeostasis_map(ks, rhos)
    assert m.n1.shape == (6, 5) and m.g.shape == (6, 5, 101)
    ok = np.asarray(m.successful)
    assert ok[1:].all() and not ok[0, -1]  # k = 100, rho = 45: stagnation point
    # numerical local minimum at s = 0 agrees with (4.60) everywhere it has a solution
    lm, pred, bi = (np.asarray(a) for a in (m.local_min_at_base, m.predicted, m.bimodal))
    assert np.array_equal(lm[ok], pred[ok])
    assert np.all(bi[pred & ok])
    # the thesis's exception, k = 600, rho = 45 (k_c = 710.9): maximal away from the base, but
    # with a local maximum at s = 0, so (4.60) says "not bimodal"
    i, j = 3, 4
    assert bool(bi[i, j]) and not bool(pred[i, j]) and not bool(lm[i, j])
    np.testing.assert_allclose(m.boundary_k[j], 7.8125 * 91.0)
    assert 0.1 < float(m.s_gmax[i, j]) < 0.15 and float(m.g_max[i, j]) > 0.55
    sol = solve_homeostasis(600.0, 45.0, MU, N_STAR, N0, num=101)
    assert profile_class_name(classify_profile(sol.s, sol.g)) == "maximal_away_from_base"
    assert not bool(bimodality_condition(600.0, 45.0, MU, N_STAR, N0))
    # the map's integrator against solve_homeostasis
    np.testing.assert_allclose(m.n1[i, j], sol.y1[0], atol=1e-8)
    np.testing.assert_allclose(m.v1_abs[i, j], -sol.y1[2], atol=1e-8)
    np.testing.assert_allclose(m.slough_rate[i, j], slough_rate(sol), atol=1e-8)
    np.testing.assert_allclose(m.g[i, j], sol.g, atol=1e-8)
    # trends of Figs. 4.14-4.16: n(1) and |v(1)| grow with k, fall with rho
    assert np.all(np.diff(np.asarray(m.n1)[1:, 2], axis=0) > 0)
    assert np.all(np.diff(np.asarray(m.v1_abs)[3, :], axis=0) < 0)
    for fig in (plot_homeostasis_map(m), plot_homeostasis_contours(m)):
        assert isinstance(fig, Figure)


def test_plots(bimodal):
    assert isinstance(plot_homeostasis_profiles((0.0, 200.0, 1000.0), 35.0, num=101), Figure)
    assert isinstance(plot_homeostasis_profiles(200.0, (10.0, 35.0), num=101), Figure)
    assert isinstance(plot_material_points(bimodal, nt=20), Figure)


def _cli(argv):
    return main(argv)


def test_cli(tmp_path, capsys):
    assert _cli(["homeostasis", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for key in (
        "g0",
        "n1",
        "v1",
        "bimodal",
        "s_gmax",
        "slough_rate",
        "k",
        "rho",
        "predicted_bimodal_4_60",
    ):
        assert key in report
    assert report["k"] == 200.0 and report["rho"] == 35.0 and report["mu"] == 10.0
    np.testing.assert_allclose(report["slough_rate"], 0.1587618174, atol=1e-9)
    assert report["bimodal"] is False and report["predicted_bimodal_4_60"] is False
    out = tmp_path / "h"
    assert _cli(["homeostasis", "--k", "600", "--rho", "45", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "sloughing rate" in text
    saved = json.loads((out / "homeostasis.json").read_text())
    assert saved["bimodal"] is True and saved["predicted_bimodal_4_60"] is False
    assert (out / "homeostasis_profiles.png").stat().st_size > 0
    assert (out / "homeostasis_material_points.png").stat().st_size > 0
    assert _cli(["homeostasis", "--k", "50", "--json"]) == 1  # stagnation point
    assert json.loads(capsys.readouterr().out)["success"] is False
    for bad in (
        ["--rho", "0"],
        ["--k", "-1"],
        ["--n0", "-0.7"],
        ["--sigma-w", "x"],
        ["--rho", "nan"],
    ):
        with pytest.raises(SystemExit) as exc:
            _cli(["homeostasis", *bad])
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--rho must be > 0" in err and "n* - 1/mu" in err
