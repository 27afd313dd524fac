"""Tests for the homeostasis of the bent half crypt (thesis Appendix C, `solve_homeostasis_2d`):
reduction to the 1D solver, the series start (against the 1D closed-form series and by a fitted
order), forward- and reverse-mode derivatives against finite differences, the curvature-dependent
bimodality threshold, the ill-posed (singular) points, and bad input."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrod import (
    RESULTS,
    bimodality_condition,
    bimodality_threshold_2d,
    homeostasis2d_map,
    homeostasis2d_series,
    slough_rate,
    solve_homeostasis,
    solve_homeostasis_2d,
    straight_buckling_determinant,
)

MU, N_STAR, N0 = 10.0, -0.5, -0.55
# one grid for every solve (a new grid shape would compile again): fine near the base for
# g''(0), then uniform
GRID = np.concatenate([[0.0, 1e-3, 2e-3, 4e-3], np.linspace(0.05, 1.0, 17)])


def solve(**kw):
    kw.setdefault("k", 200.0)
    kw.setdefault("rho", 35.0)
    kw.setdefault("s", GRID)
    return solve_homeostasis_2d(mu=MU, n_star=N_STAR, n0=kw.pop("n0", N0), **kw)


def test_map_is_the_pointwise_solve_and_classifies_it():
    """`homeostasis2d_map` over a 2 x 2 (k, rho) grid at kappa = 2 (notebook 07's reduced map,
    which runs after this file and reuses its compiled program) gives, at every point, the
    single solve with the same options (continued from the straight state in four steps of
    kappa), and classifies each growth profile by its own definitions."""
    ks, rhos = np.array([100.0, 1000.0]), np.array([5.0, 50.0])
    m = homeostasis2d_map(ks, rhos, kappa=2.0, num=21)
    assert m.g.shape == (2, 2, 21) and m.s.shape == (21,)
    ok = np.asarray(m.successful)
    assert ok.sum() == 3  # (k, rho) = (1000, 5) does not converge at kappa = 2
    for i, k in enumerate(ks):
        for j, rho in enumerate(rhos):
            one = solve_homeostasis_2d(k, rho, MU, N_STAR, N0, kappa=2.0, num=21,
                                       homotopy_steps=4, rtol=1e-9, atol=1e-11, throw=False)
            assert bool(one.successful) == ok[i, j]
            if not ok[i, j]:  # reported as failed, never a number
                assert np.all(np.isnan(np.asarray(m.g[i, j])))
                assert np.isnan(float(m.base_curvature[i, j]))
                assert not (m.bimodal[i, j] or m.local_min_at_base[i, j])
                continue
            for name in ("depth", "base_curvature", "slough_rate"):
                np.testing.assert_allclose(getattr(m, name)[i, j], getattr(one, name),
                                           rtol=1e-9, atol=1e-12, err_msg=name)
            np.testing.assert_allclose(m.g[i, j], one.g, rtol=1e-9, atol=1e-12)
    g = np.asarray(m.g)[ok]
    gmax = g.max(axis=-1)
    np.testing.assert_array_equal(np.asarray(m.bimodal)[ok],
                                  g[:, 0] < gmax - 1e-10 * np.abs(gmax))
    np.testing.assert_array_equal(np.asarray(m.local_min_at_base)[ok], g[:, 1] > g[:, 0])
    np.testing.assert_array_equal(np.asarray(m.s_gmax)[ok], np.asarray(m.s)[g.argmax(axis=-1)])
    kk, rr = np.meshgrid(ks, rhos, indexing="ij")
    kc2 = np.asarray(bimodality_threshold_2d(MU, N_STAR, N0, rr, m.base_curvature))
    np.testing.assert_array_equal(np.asarray(m.predicted_2d)[ok], (kk > kc2)[ok])
    np.testing.assert_array_equal(m.predicted_1d, bimodality_condition(kk, rr, MU, N_STAR, N0))
    # both profile types occur on this grid (the classification is not vacuous)
    bimodal = np.asarray(m.bimodal)[ok]
    assert np.any(bimodal) and not np.all(bimodal)


@pytest.fixture(scope="module")
def bent():
    return solve(kappa=0.5)


@pytest.mark.parametrize("k, rho", [(200.0, 35.0), (1000.0, 10.0)])
def test_straight_shape_is_the_1d_solution(k, rho):
    sol = solve(k=k, rho=rho)
    h = solve_homeostasis(k, rho, MU, N_STAR, N0, s=GRID)
    assert bool(sol.successful) and bool(h.successful)
    for name in ("y", "theta", "m", "n_y", "p_y"):
        assert np.all(np.asarray(getattr(sol, name)) == 0.0), name
    np.testing.assert_allclose(sol.x, GRID, rtol=0, atol=1e-14)
    np.testing.assert_allclose(sol.n3, h.n, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(sol.p_x, h.p, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(sol.v, h.v, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(sol.g, h.g, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(sol.growth_exponent, h.growth_exponent, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(sol.slough_rate, slough_rate(h), rtol=1e-9)
    assert float(sol.m0) == 0.0 and float(sol.depth) == 0.0


@pytest.mark.parametrize("n0", [-0.55, -0.45])
def test_series_is_the_1d_series_for_a_straight_shape(n0):
    """The jet recursion reproduces the hand-derived 1D series coefficients (feedback on and
    off at the base): n = n0 + k c s^2/2 - k p3 s^4/4, p = a s + p3 s^3, v = -g0 s + v3 s^3."""
    # white-box: the coefficient recursions themselves
    from jaxrod._straight.homeostasis import _series_coefficients
    from jaxrod._straight.homeostasis2d import _taylor_coefficients

    k, rho = 200.0, 35.0
    params = tuple(jnp.asarray(x) for x in (k, rho, MU, N_STAR, n0, 0.16, 0.01, 0.0, 0.16))
    c = np.asarray(_taylor_coefficients(params, jnp.asarray(0.0), 4))
    _, g0, a, cc, _, v3, p3, _ = (float(x) for x in _series_coefficients(k, rho, MU, N_STAR, n0,
                                                                         0.16))
    np.testing.assert_allclose(c[:, 4], [n0, 0, k * cc / 2, 0, -k * p3 / 4], rtol=1e-13,
                               atol=1e-13)
    np.testing.assert_allclose(c[:, 6], [0, a, 0, p3, 0], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(c[:3, 8], [-g0, 0, v3], rtol=1e-13, atol=1e-13)  # w = v / s
    # the straight shape: x = s, nothing else moves
    np.testing.assert_allclose(c[:, 0], [0, 1, 0, 0, 0], rtol=0, atol=1e-15)
    assert np.all(c[:, [1, 2, 3, 5, 7]] == 0.0)


def test_series_solves_the_singular_system():
    """Bent case: the truncated series satisfies s y' = F(s, y) to O(s^(order + 1))."""
    from jaxrod import homeostasis2d_rhs

    params = tuple(jnp.asarray(x) for x in (200.0, 35.0, MU, N_STAR, N0, 0.16, 0.01, 2.0, 0.16))
    order = 4

    def defect(s):
        y = homeostasis2d_series(s, params, 0.03, order)
        dy = jax.jacfwd(lambda t: homeostasis2d_series(t, params, 0.03, order))(s)
        return jnp.max(jnp.abs(s * dy - homeostasis2d_rhs(s, y, params, 1.0)))

    ss = np.array([2e-3, 4e-3, 8e-3])
    d = np.array([float(defect(jnp.asarray(x))) for x in ss])
    slope = np.polyfit(np.log(ss), np.log(d), 1)[0]
    assert abs(slope - (order + 1)) < 0.15, (slope, d)


def test_singular_start_converges_at_the_expected_order(bent):
    """Truncating the series at order 2 leaves an O(s0^3) error in the solution at s = 1."""
    s0s = np.array([2e-3, 4e-3, 8e-3])
    errs = []
    for s0 in s0s:
        sol = solve(kappa=0.5, order=2, s0=float(s0))
        errs.append(np.max(np.abs(np.asarray(sol.y1) - np.asarray(bent.y1))))
    slope = np.polyfit(np.log(s0s), np.log(errs), 1)[0]
    assert abs(slope - 3.0) < 0.2, (slope, errs)
    assert errs[0] > 1e-9  # well above the integrator's accuracy, so the fit means something


def test_bent_solution_satisfies_its_conditions(bent):
    assert bool(bent.successful)
    assert abs(float(bent.y1[2])) < 1e-10  # theta(1) = 0, clamped top
    assert float(bent.depth) != 0.0 and float(bent.m0) != 0.0
    # the sloughing rate is the net growth int g / alpha (as (4.76))
    dense = solve(kappa=0.5, s=np.linspace(0.0, 1.0, 2001))
    integrand = np.asarray(dense.g / (1.0 + dense.n3))
    rate = np.trapezoid(integrand, dense.s)
    np.testing.assert_allclose(dense.slough_rate, rate, rtol=1e-5)
    np.testing.assert_allclose(dense.slough_rate, bent.slough_rate, rtol=1e-9)


def test_prescribed_depth_solves_for_the_curvature(bent):
    sol = solve(depth=float(bent.depth), kappa=0.3, m0_guess=0.0)
    assert bool(sol.successful)
    np.testing.assert_allclose(sol.kappa, 0.5, rtol=1e-8)
    np.testing.assert_allclose(sol.m0, bent.m0, rtol=1e-7)


def test_derivatives_match_finite_differences():
    """Forward- and reverse-mode (`jax.grad`) derivatives in (k, kappa, n0) through the
    implicit base moment, against central differences. Both run the one tangent rule
    `J @ dtheta` (which is what lets `jax.grad` through the integrator's loop). The forward
    derivative is taken with `jax.linearize`, which runs that rule exactly as `jax.jvp` does
    but compiles the same programs as `jax.grad` (a `jax.jvp` beside it would compile the
    Jacobian a second time: JAX's partial evaluation re-lowers a jitted call under `grad`)."""

    def outputs_and_det(x):
        k, kappa, n0 = x
        sol = solve(k=k, kappa=kappa, n0=n0)
        return jnp.stack([sol.slough_rate, sol.depth, sol.g[6], sol.m0]), sol.jacobian_det

    def outputs(x):
        return outputs_and_det(x)[0]

    x = jnp.array([200.0, 0.5, -0.55])
    direction = jnp.array([10.0, 0.3, 0.004])
    _, tangent = jax.linearize(outputs_and_det, x)
    jvp, det_tangent = tangent(direction)
    # The singular-point monitor is not differentiated (that would be a second derivative
    # through the integrator): NaN, never a silent zero; the other derivatives are unaffected.
    assert np.isnan(float(det_tangent))
    h = 1e-4
    fd = (outputs(x + h * direction) - outputs(x - h * direction)) / (2 * h)
    np.testing.assert_allclose(jvp, fd, rtol=2e-5, atol=1e-8)
    weights = jnp.array([3.0, 1.0, 0.5, 0.2])
    grad = jax.grad(lambda x: weights @ outputs(x))(x)
    np.testing.assert_allclose(grad @ direction, weights @ jvp, rtol=1e-10)
    hs = jnp.array([1e-2, 1e-5, 1e-6])
    fd_grad = jnp.stack([weights @ (outputs(x.at[i].add(hs[i])) - outputs(x.at[i].add(-hs[i])))
                         / (2 * hs[i]) for i in range(3)])
    np.testing.assert_allclose(grad, fd_grad, rtol=2e-5, atol=1e-9)
    assert np.all(np.abs(np.asarray(grad)) > 1e-8)  # every direction really moves the output


def test_curvature_moves_the_bimodality_threshold():
    """g''(0) of the bent solutions equals W''(0) + mu (k g0/(rho + g0) - n0 kappa_b^2), and
    the threshold (4.60) generalised by `bimodality_threshold_2d` separates the profiles."""
    rho = 35.0
    g0 = 1.0 + MU * (N0 - N_STAR)
    predicted = []
    for k, kappa in [(200.0, 0.5), (400.0, 0.5), (400.0, 2.0)]:
        sol = solve(k=k, rho=rho, kappa=kappa, m0_guess=0.025 * kappa)
        kb = float(sol.base_curvature)
        g = np.asarray(sol.g)
        g2_num = 2.0 * (g[1] - g[0]) / GRID[1] ** 2
        g2 = -2.0 / 0.16**2 + MU * (k * g0 / (rho + g0) - N0 * kb**2)
        np.testing.assert_allclose(g2_num, g2, rtol=2e-3)
        kc = float(bimodality_threshold_2d(MU, N_STAR, N0, rho, kb))
        assert (g[1] > g[0]) == (k > kc)
        predicted.append(k > kc)
    assert predicted == [False, False, True]  # curvature made k = 400 bimodal (1D: k_c = 555)
    # at zero curvature the 1D threshold (4.61)
    np.testing.assert_allclose(
        bimodality_threshold_2d(MU, N_STAR, N0, rho, 0.0), 2 / (0.16**2 * MU) * (rho / g0 + 1)
    )


def test_singular_points_of_the_clamped_problem():
    """`straight_buckling_determinant` is the shooting Jacobian at the straight state; it
    vanishes at k_b ~ 192 for E_b = 0.01, rho = 35 (a buckling point of the homeostatic
    crypt, where the continuation in kappa is ill posed), and the response of the base moment
    to a small preferred curvature grows like 1 / det there."""
    d, result = straight_buckling_determinant(200.0, 35.0, MU, N_STAR, N0, bending_stiffness=0.01)
    assert bool(result == RESULTS.successful)
    sol = solve(kappa=1e-4, bending_stiffness=0.01)
    np.testing.assert_allclose(sol.jacobian_det, d, rtol=1e-4)

    def det(k):
        return float(straight_buckling_determinant(k, 35.0, MU, N_STAR, N0,
                                                   bending_stiffness=0.01)[0])

    a, b = 175.0, 200.0
    fa = det(a)
    assert fa * det(b) < 0.0
    for _ in range(20):
        c = 0.5 * (a + b)
        if det(c) * fa > 0.0:
            a = c
        else:
            b = c
    k_b = 0.5 * (a + b)
    assert 190.0 < k_b < 194.0, k_b  # measured 192.03
    kappa = 1e-4
    far = solve(k=150.0, kappa=kappa, bending_stiffness=0.01)
    near = solve(k=k_b + 0.2, kappa=kappa, bending_stiffness=0.01)
    assert abs(float(near.m0)) > 20.0 * abs(float(far.m0))
    # m0 det / kappa = -d theta(1) / d kappa varies slowly: the blow-up is all in 1 / det
    ratio = (float(near.m0) * float(near.jacobian_det)) / (float(far.m0) * float(far.jacobian_det))
    assert 0.3 < ratio < 3.0, ratio


def test_bad_input():
    with pytest.raises(ValueError, match="bending_stiffness"):
        solve_homeostasis_2d(bending_stiffness=0.0)
    with pytest.raises(ValueError, match="g\\(0\\)"):
        solve_homeostasis_2d(n0=-0.7)
    with pytest.raises(ValueError, match="order"):
        solve_homeostasis_2d(order=0)
    with pytest.raises(ValueError, match="s0"):
        solve_homeostasis_2d(s0=0.5)


def test_cli_buckled(tmp_path, capsys):
    from jaxrod.internal import main

    argv = ["homeostasis", "--shape", "buckled", "--kappa", "0.5", "--steps", "2", "--num", "21"]
    assert main(argv + ["--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("g0", "s_gmax", "bimodal", "slough_rate", "depth", "converged", "successful"):
        assert key in report, key
    assert report["converged"] is True and report["successful"] is True
    sol = solve(kappa=0.5, s=np.linspace(0.0, 1.0, 21))
    np.testing.assert_allclose(report["depth"], float(sol.depth), rtol=1e-8)
    np.testing.assert_allclose(report["slough_rate"], float(sol.slough_rate), rtol=1e-8)
    out = tmp_path / "b"
    assert main(argv + ["--out", str(out)]) == 0
    assert "depth" in capsys.readouterr().out
    assert json.loads((out / "homeostasis2d.json").read_text())["converged"] is True
    for name in ("homeostasis2d_profiles.png", "homeostasis2d_branch.png"):
        assert (out / name).stat().st_size > 0
    with pytest.raises(SystemExit):
        main(argv + ["--bending-stiffness", "0"])


def test_straight_failure_reports_the_1d_reason():
    """Where the straight crypt has no homeostatic state (a stagnation point before s = 1 at
    k = 100, rho = 50), the 2D solver says so, as the 1D solver does."""
    one = solve_homeostasis(100.0, 50.0, MU, N_STAR, N0, throw=False)
    two = solve(k=100.0, rho=50.0, kappa=0.0, throw=False)
    assert one.result == RESULTS.stagnation_point
    assert two.result == RESULTS.stagnation_point and not bool(two.successful)


def test_grid_derivatives_are_refused():
    with pytest.raises(ValueError, match="grid"):
        jax.jvp(lambda s0: solve(s0=s0).depth, (5e-4,), (1.0,))

