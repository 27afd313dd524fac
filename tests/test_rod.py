"""The Chapter 2 rod: flat state, numerical critical growth, buckled solutions, measures."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import jaxrod

L0, K, GAMMA = 20.0, 0.15, 2.4
SOLVER = jaxrod.LobattoIIIA()


def f64(x):
    return jnp.asarray(x, dtype=jnp.float64)


@pytest.fixture(scope="module")
def critical(critical_growth):
    return critical_growth(K)  # the session's (conftest.py): L0 = 20, the default mesh


@pytest.fixture(scope="module")
def buckled(critical):
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=GAMMA)
    sol, branch = jaxrod.solve_buckled(rod, critical=critical, return_branch=True)
    return rod, sol, branch


@eqx.filter_jit
def _resolve(k, length, gamma, kvals, guess):
    """Re-solve the buckled rod from a guess, with an interpolated k profile scaled by k."""
    profile = jaxrod.Interpolated(k * kvals)
    rod = jaxrod.ExtensibleRod(length=length, foundation_stiffness=profile, growth=gamma)
    return jaxrod.solve_bvp(rod, SOLVER, guess, throw=False)


def _max_y(k, length, gamma, kvals, guess):
    return jaxrod.max_deflection(_resolve(k, length, gamma, kvals, guess))


KVALS = f64(np.ones(9))


# --------------------------------------------------------------------------------------------
# Linear stability


def test_numerical_critical_growth_matches_dispersion_relation(critical):
    analytic = float(jaxrod.critical_growth(K, L0))
    assert bool(critical.result == jaxrod.RESULTS.successful)
    assert abs(float(critical.growth) - analytic) < 1e-6
    # The numerical mode has the shape of the analytic one (2.24).
    mode = jaxrod.buckling_mode(K, L0)
    s0 = np.asarray(critical.mode.mesh) * L0
    y_num = np.asarray(critical.mode.values[:, 1])
    y_ana = np.asarray(mode(jnp.asarray(s0)))
    # A mode is defined up to its sign, and this one is antisymmetric: its two peaks are equal
    # to rounding, so normalising by the value at `argmax |y|` picks either; compare up to sign.
    y_num = y_num / np.max(np.abs(y_num))
    y_ana = y_ana / np.max(np.abs(y_ana))
    assert min(np.max(np.abs(y_num - y_ana)), np.max(np.abs(y_num + y_ana))) < 1e-4


def test_numerical_critical_growth_other_thesis_case():
    rod = jaxrod.ExtensibleRod(length=9.0, foundation_stiffness=0.1)
    cg = jaxrod.numerical_critical_growth(rod)
    assert abs(float(cg.growth) - float(jaxrod.critical_growth(0.1, 9.0))) < 1e-6


def _scipy_heterogeneous_critical_growth(k_of_s0, length, guess_gamma, guess_y):
    """Independent route: y'''' + (gamma - 1) y'' + k(S0) gamma y = 0, clamped, by scipy with
    gamma as an unknown parameter and int y^2 = 1 (flat state x = S0, n_x = 1/gamma - 1 holds
    for k heterogeneity)."""
    s = np.linspace(0.0, length, 401)
    y0 = np.interp(s, *guess_y)
    dy = np.gradient(y0, s)
    d2 = np.gradient(dy, s)
    d3 = np.gradient(d2, s)
    w = scipy.integrate.cumulative_trapezoid(y0**2, s, initial=0.0)
    scale = np.sqrt(w[-1])
    y_init = np.stack([y0, dy, d2, d3, w / scale]) / np.array([[scale], [scale], [scale],
                                                                [scale], [scale]])
    y_init[4] = w / w[-1]

    def fun(x, y, p):
        g = p[0]
        return np.vstack([y[1], y[2], y[3], -(g - 1) * y[2] - k_of_s0(x) * g * y[0], y[0] ** 2])

    def bc(ya, yb, p):
        return np.array([ya[0], ya[1], yb[0], yb[1], ya[4], yb[4] - 1.0])

    res = scipy.integrate.solve_bvp(fun, bc, s, y_init, p=[guess_gamma], tol=1e-9,
                                    max_nodes=100000)
    assert res.success, res.message
    return res.p[0]


def test_numerical_critical_growth_with_heterogeneity_matches_scipy():
    eps = 0.5
    profile = jaxrod.Multiplicative(0.04, eps, jaxrod.Cosine())
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=profile)
    cg = jaxrod.numerical_critical_growth(rod, num_intervals=400)
    mesh = np.asarray(cg.mode.mesh) * L0
    k_of_s0 = lambda x: 0.04 * (1 + eps * np.cos(2 * np.pi * x / L0))
    ref = _scipy_heterogeneous_critical_growth(
        k_of_s0, L0, float(cg.growth), (mesh, np.asarray(cg.mode.values[:, 1]))
    )
    assert abs(float(cg.growth) - ref) < 1e-6
    # Heterogeneity moves gamma* away from the homogeneous value.
    assert abs(float(cg.growth) - float(jaxrod.critical_growth(0.04, L0))) > 1e-3


def test_flat_state_energies_closed_form():
    gamma = 1.3
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=gamma)
    flat = jaxrod.flat_state(rod)
    np.testing.assert_allclose(flat.values[:, 0], flat.mesh * L0, atol=1e-12)
    np.testing.assert_allclose(flat.values[:, 3], 1 / gamma - 1, atol=1e-12)
    e = jaxrod.energies(rod, flat)
    assert abs(float(e.stretching) - L0 * gamma * (1 / gamma - 1) ** 2 / 2) < 1e-10
    assert abs(float(e.bending)) < 1e-20 and abs(float(e.foundation)) < 1e-20
    assert abs(float(jaxrod.net_axial_stress(rod, flat)) - (1 - 1 / gamma)) < 1e-12


def test_flat_state_rejects_inextensible_rod():
    with pytest.raises(ValueError, match="extensible"):
        jaxrod.flat_state(jaxrod.InextensibleRod(growth=1.2))


# --------------------------------------------------------------------------------------------
# Buckled solutions


def _scipy_rod(length, k, gamma, sol, tol=1e-8):
    """The same buckled-rod problem solved by scipy's solve_bvp from jaxrod's solution."""

    def fun(u, z):
        x, y, th, nx, ny, m = z
        c, s = np.cos(th), np.sin(th)
        alpha = 1 + nx * c + ny * s
        ag = alpha * gamma
        return length * np.vstack(
            [ag * c, ag * s, gamma * m, k * (x - length * u), k * y, ag * (nx * s - ny * c)]
        )

    def bc(za, zb):
        return np.array([za[0], za[1], za[2], zb[0] - length, zb[1], zb[2]])

    u = np.linspace(0.0, 1.0, 101)
    z = np.asarray(sol.evaluate(jnp.asarray(u))).T
    res = scipy.integrate.solve_bvp(fun, bc, u, z, tol=tol, max_nodes=200000)
    assert res.success, res.message
    uu = np.linspace(0.0, 1.0, 200001)
    return res, np.max(np.abs(res.sol(uu)[1]))


def test_buckled_solution_matches_scipy(buckled):
    rod, sol, branch = buckled
    assert bool(sol.successful)
    _, ref = _scipy_rod(L0, K, GAMMA, sol)
    assert abs(float(jaxrod.max_deflection(sol)) - ref) < 1e-6
    # Amplitude stepping walked up the supercritical branch from gamma*.
    assert np.all(np.diff(branch.growth) > 0)
    assert branch.growth[-1] >= GAMMA


def test_collocation_agrees_with_shooting(buckled):
    rod, sol, _ = buckled
    mesh = jnp.linspace(0.0, 1.0, 21)
    guess = jaxrod.Guess(mesh, sol.evaluate(mesh))
    shot = jaxrod.solve_bvp(rod, jaxrod.MultipleShooting(), guess)
    fine = jaxrod.solve_bvp(rod, SOLVER, jaxrod.Guess(jnp.linspace(0, 1, 801),
                                                      sol.evaluate(jnp.linspace(0, 1, 801))))
    np.testing.assert_allclose(shot.values, fine.evaluate(mesh), atol=1e-7)


def test_prescribed_amplitude_solves_for_growth(buckled):
    rod, sol, branch = buckled
    at = float(branch.solutions[-1].mesh[100])
    amp = f64(1.2)
    s = jaxrod.solve_for_growth(rod, amp, branch.solutions[-1], at=f64(at))
    g = float(s.parameters[0])
    assert float(jaxrod.critical_growth(K, L0)) < g < GAMMA
    # Fixing that growth reproduces the prescribed deflection.
    fixed = jaxrod.solve_bvp(rod.with_growth(g), SOLVER, jaxrod.Guess(s.mesh, s.values))
    assert abs(float(fixed.evaluate(f64(at))[1]) - 1.2) < 1e-8
    # d gamma / d amplitude by implicit differentiation vs finite differences.
    fn = lambda a: jaxrod.solve_for_growth(rod, a, branch.solutions[-1], at=f64(at)).parameters[0]
    dg = jax.grad(fn)(amp)
    h = 1e-5
    fd = (fn(amp + h) - fn(amp - h)) / (2 * h)
    assert abs(float(dg) - float(fd)) < 1e-6 * abs(float(fd))


def test_inextensible_rod_conserves_length(buckled):
    rod, sol, _ = buckled
    gamma = 1.2
    inext = jaxrod.InextensibleRod(length=L0, foundation_stiffness=K, growth=gamma)
    s = jaxrod.solve_bvp(inext, SOLVER, jaxrod.Guess(sol.mesh, sol.values))
    u = jnp.linspace(0.0, 1.0, 20001)
    z = np.asarray(s.evaluate(u))
    arclength = np.sum(np.hypot(np.diff(z[:, 0]), np.diff(z[:, 1])))
    assert abs(arclength - gamma * L0) < 1e-5
    assert abs(z[-1, 0] - L0) < 1e-10


def test_energies_and_stress_against_fine_quadrature(buckled):
    rod, sol, _ = buckled
    e = jaxrod.energies(rod, sol)
    u = np.linspace(0.0, 1.0, 40001)
    z = np.asarray(sol.evaluate(jnp.asarray(u)))
    x, y, th, nx, ny, m = z.T
    n3 = nx * np.cos(th) + ny * np.sin(th)
    s0 = L0 * u
    trap = lambda f: np.trapezoid(f, s0)
    assert abs(float(e.bending) - trap(GAMMA * m**2 / 2)) < 1e-6
    assert abs(float(e.stretching) - trap(GAMMA * n3**2 / 2)) < 1e-6
    assert abs(float(e.foundation) - trap(K * ((x - s0) ** 2 + y**2) / 2)) < 1e-6
    assert abs(float(jaxrod.net_axial_stress(rod, sol)) - abs(trap(n3) / L0)) < 1e-7


def test_adaptive_mesh_reaches_tolerance(buckled):
    rod, sol, _ = buckled
    mesh = jnp.linspace(0.0, 1.0, 61)
    adaptive = jaxrod.solve_bvp_adaptive(rod, jaxrod.Guess(mesh, sol.evaluate(mesh)), tol=1e-6)
    assert float(adaptive.max_defect) <= 1e-6
    assert adaptive.mesh.shape[0] > 61
    _, ref = _scipy_rod(L0, K, GAMMA, sol, tol=1e-9)
    assert abs(float(jaxrod.max_deflection(adaptive)) - ref) < 1e-5
    with pytest.raises(RuntimeError, match="max_nodes"):
        jaxrod.solve_bvp_adaptive(rod, jaxrod.Guess(mesh, sol.evaluate(mesh)), tol=1e-12,
                                  max_nodes=100)


# --------------------------------------------------------------------------------------------
# Differentiation, jit and vmap


@jax.jit
def _reverse_and_forward(args, guess):
    """The gradient of `_max_y` in all four arguments (reverse mode) and its derivative in `k`
    (forward mode), both from one `jax.linearize` and so one compiled program: the gradient is
    the `jax.linear_transpose` of the linearised map (how `jax.grad` computes a VJP), the
    forward derivative that map on the tangent `(1, 0, 0, 0)` (what `jax.jacfwd` evaluates)."""
    _, jvp = jax.linearize(lambda *a: _max_y(*a, guess), *args)
    grads = jax.linear_transpose(jvp, *args)(jnp.ones(()))
    return grads, jvp(jnp.ones(()), jnp.zeros(()), jnp.zeros(()), jnp.zeros_like(args[3]))


def test_gradients_match_finite_differences(buckled):
    rod, sol, _ = buckled
    guess = jaxrod.Guess(sol.mesh, sol.values)
    args = (f64(K), f64(L0), f64(GAMMA), KVALS)
    grads, fwd = _reverse_and_forward(args, guess)
    h = 1e-5
    for i in range(3):
        up = list(args)
        dn = list(args)
        up[i] = args[i] + h
        dn[i] = args[i] - h
        fd = (_max_y(*up, guess) - _max_y(*dn, guess)) / (2 * h)
        assert abs(float(grads[i]) - float(fd)) < 1e-6 * abs(float(fd)), i
    direction = f64(np.cos(np.arange(9.0)))
    fd = (
        _max_y(*args[:3], KVALS + h * direction, guess)
        - _max_y(*args[:3], KVALS - h * direction, guess)
    ) / (2 * h)
    assert abs(float(jnp.dot(grads[3], direction)) - float(fd)) < 1e-6 * abs(float(fd))
    # Forward mode agrees with reverse mode.
    assert abs(float(fwd) - float(grads[0])) < 1e-10 * abs(float(fwd))


def test_vmap_over_k_and_length_matches_single_solves(buckled):
    rod, sol, _ = buckled
    guess = jaxrod.Guess(sol.mesh, sol.values)
    ks = f64([0.14, 0.15, 0.16])
    lengths = f64([19.8, 20.0, 20.3])
    batched = jax.vmap(lambda k, ln: _max_y(k, ln, f64(GAMMA), KVALS, guess))(ks, lengths)
    singles = [float(_max_y(k, ln, f64(GAMMA), KVALS, guess)) for k, ln in zip(ks, lengths)]
    np.testing.assert_allclose(np.asarray(batched), singles, rtol=1e-12)
    assert abs(singles[1] - float(jaxrod.max_deflection(sol))) < 1e-9


# --------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(foundation_stiffness=-0.1), "foundation stiffness"),
        (dict(length=0.0), "length L0 must be positive"),
        (dict(growth=-1.0), "growth"),
        (dict(stiffness=jaxrod.Multiplicative(1.0, 1.5)), "stiffness E"),
        (dict(foundation_stiffness=float("nan")), "NaN"),
    ],
)
def test_bad_rod_parameters_raise(buckled, kwargs, match):
    _, sol, _ = buckled
    params = dict(length=L0, foundation_stiffness=K, growth=GAMMA)
    params.update(kwargs)
    rod = jaxrod.ExtensibleRod(**params)
    with pytest.raises(eqx.EquinoxRuntimeError, match=match):
        jaxrod.solve_bvp(rod, SOLVER, jaxrod.Guess(sol.mesh, sol.values))


def test_failed_newton_says_how_to_help(buckled):
    rod, sol, _ = buckled
    bad = jaxrod.Guess(sol.mesh, sol.values * 0 + 1.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match="better initial guess|finer mesh|singular"):
        jaxrod.solve_bvp(rod, jaxrod.LobattoIIIA(max_steps=3), bad)


def test_buckle_below_critical_growth_is_refused(critical):
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=2.0)
    with pytest.raises(ValueError, match="critical growth"):
        jaxrod.solve_buckled(rod, critical=critical)


def test_profiles_reject_bad_shapes():
    with pytest.raises(ValueError, match="node values"):
        jaxrod.Interpolated(np.ones(1))
    with pytest.raises(ValueError, match="profile"):
        jaxrod.as_profile(np.ones((2, 2)))


# --------------------------------------------------------------------------------------------
# Heterogeneity in E and gamma, and the foundation imperfection


def _scipy_flat(length, k, e_of, g_of):
    """The flat state x' = gamma (1 + n_x / E), n_x' = k (x - S0) by scipy."""

    def fun(s, z):
        return np.vstack([g_of(s) * (1 + z[1] / e_of(s)), k * (z[0] - s)])

    def bc(za, zb):
        return np.array([za[0], zb[0] - length])

    s = np.linspace(0.0, length, 101)
    res = scipy.integrate.solve_bvp(fun, bc, s, np.vstack([s, 0 * s]), tol=1e-10,
                                    max_nodes=100000)
    assert res.success, res.message
    return res.sol


@pytest.mark.parametrize("which", ["stiffness", "growth_profile"])
def test_flat_state_with_heterogeneity_matches_scipy(which):
    xi = lambda s: 1 + 0.4 * np.cos(2 * np.pi * s / L0)
    profile = jaxrod.Multiplicative(1.0, 0.4, jaxrod.Cosine())
    gamma0 = 1.3
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=gamma0,
                               **{which: profile})
    flat = jaxrod.flat_state(rod, jnp.linspace(0.0, 1.0, 401))
    e_of = xi if which == "stiffness" else (lambda s: np.ones_like(s))
    g_of = (lambda s: gamma0 * xi(s)) if which == "growth_profile" else (lambda s: gamma0 + 0 * s)
    ref = _scipy_flat(L0, K, e_of, g_of)(np.asarray(flat.mesh) * L0)
    np.testing.assert_allclose(flat.values[:, 0], ref[0], atol=1e-8)
    np.testing.assert_allclose(flat.values[:, 3], ref[1], atol=1e-8)
    # The heterogeneity makes the flat state non-uniform: x is no longer S0.
    assert np.max(np.abs(np.asarray(flat.values[:, 0] - flat.mesh * L0))) > 1e-3


def test_imperfection_gives_a_linear_response_below_critical_growth():
    """Below gamma*, the additive imperfection (2.47) deflects the rod in proportion to eps."""
    gamma = 2.0
    mesh = jnp.linspace(0.0, 1.0, 201)
    flat = jnp.zeros((201, 6)).at[:, 0].set(mesh * L0).at[:, 3].set(1 / gamma - 1)

    @eqx.filter_jit
    def deflection(eps):
        rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=gamma,
                                   imperfection=eps, imperfection_shape=jaxrod.Cosine(2.0))
        sol = jaxrod.solve_bvp(rod, SOLVER, jaxrod.Guess(mesh, flat))
        return sol.values[100, 1], jaxrod.max_deflection(sol)

    y1, a1 = deflection(f64(1e-3))
    y2, a2 = deflection(f64(2e-3))
    y0, a0 = deflection(f64(0.0))
    assert float(a0) < 1e-14
    assert float(a1) > 1e-5
    # Linear response, up to the O(eps^2) from the nonlinearity (odd in eps by symmetry: O(eps^3)).
    assert abs(float(y2) / float(y1) - 2) < 1e-4
    ym, _ = deflection(f64(-1e-3))
    assert abs(float(ym) + float(y1)) < 1e-10
