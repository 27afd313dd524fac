"""Closed-form linear stability of the homogeneous rod, (2.16)-(2.28)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

import jaxrod  # noqa: F401  (enables float64)
from jaxrod import (
    BucklingMode,
    buckling_mode,
    critical_growth,
    critical_growths,
    dispersion_relation,
    infinite_critical_growth,
)

# Fig. 2.1 (L0 = 20, varying k) and Fig. 2.2 (k = 0.1, varying L0).
THESIS_CASES = [(1e-3, 20.0), (0.15, 20.0), (0.375, 20.0), (0.625, 20.0)] + [
    (0.1, 20.0),
    (0.1, 14.0),
    (0.1, 9.0),
    (0.1, 7.0),
]
# First critical growths measured with this module (and checked below against brentq).
THESIS_FIRST_ROOTS = {
    (1e-3, 20.0): 1.1325201605,
    (0.15, 20.0): 2.2621055479,
    (0.375, 20.0): 3.3275790797,
    (0.625, 20.0): 4.4159630952,
    (0.1, 20.0): 1.9760073135,
    (0.1, 14.0): 2.0991795105,
    (0.1, 9.0): 2.3900130794,
    (0.1, 7.0): 2.7513548836,
}


# ---------------------------------------------------------------------------------------------
# Independent numpy reference: (2.26) exactly as written, real w± (a > b).


def np_gamma_inf(k):
    return 1 + 2 * k + 2 * np.sqrt(k + k * k)


def np_dispersion(gamma, k, length):
    a = (gamma - 1) / 2
    b = np.sqrt(k * gamma)
    r = np.sqrt(a * a - b * b)
    wp, wm = np.sqrt(a + r), np.sqrt(a - r)
    return (
        a * np.sin(length * wp) * np.sin(length * wm)
        + b * np.cos(length * wp) * np.cos(length * wm)
        - b
    )


def np_roots(k, length, gamma_hi, num=200_001):
    """Roots of (2.26) in (gamma_inf, gamma_hi]: dense scan (finer near gamma_inf) + brentq."""
    g_inf = np_gamma_inf(k)
    t = np.linspace(0.0, 1.0, num)[1:] ** 2
    grid = g_inf + (gamma_hi - g_inf) * t
    d = np_dispersion(grid, k, length)
    (idx,) = np.nonzero(np.sign(d[1:]) != np.sign(d[:-1]))
    roots = [
        brentq(np_dispersion, grid[i], grid[i + 1], args=(k, length), xtol=1e-15, rtol=1e-15)
        for i in idx
    ]
    return np.array(roots), grid[idx], grid[idx + 1]


def np_thesis_mode(gamma, k, length, s):
    """(2.24) with the constants (2.25) exactly as printed."""
    a = (gamma - 1) / 2
    b = np.sqrt(k * gamma)
    r = np.sqrt(a * a - b * b)
    wp, wm = np.sqrt(a + r), np.sqrt(a - r)
    den = wm * np.sin(length * wp) - wp * np.sin(length * wm)
    c2 = wm * (np.cos(length * wm) - np.cos(length * wp)) / den
    c3 = wp * (np.cos(length * wp) - np.cos(length * wm)) / den
    y = np.cos(wp * s) - np.cos(wm * s) + c2 * np.sin(wp * s) + c3 * np.sin(wm * s)
    dy = -wp * np.sin(wp * s) + wm * np.sin(wm * s) + c2 * wp * np.cos(wp * s)
    dy = dy + c3 * wm * np.cos(wm * s)
    d2y = -(wp**2) * np.cos(wp * s) + wm**2 * np.cos(wm * s) - c2 * wp**2 * np.sin(wp * s)
    d2y = d2y - c3 * wm**2 * np.sin(wm * s)
    return y, dy, d2y


def five_point(f, x, h):
    return (f(x - 2 * h) - 8 * f(x - h) + 8 * f(x + h) - f(x + 2 * h)) / (12 * h)


# ---------------------------------------------------------------------------------------------


def test_infinite_critical_growth():
    ks = np.array([0.0, 1e-3, 0.04, 0.1, 0.15, 0.375, 0.625, 1.0, 10.0])
    g = np.asarray(infinite_critical_growth(ks))
    np.testing.assert_allclose(g, 1 + 2 * ks + 2 * np.sqrt(ks + ks**2), rtol=1e-15)
    # It is where a = b, i.e. w+ = w-.
    np.testing.assert_allclose((g - 1) / 2, np.sqrt(ks * g), rtol=1e-13, atol=1e-15)
    assert float(infinite_critical_growth(0.15)) == pytest.approx(2.1306623862918075, rel=1e-15)


def test_dispersion_relation_is_2_26():
    rng = np.random.default_rng(0)
    for k, length in [(1e-3, 20.0), (0.15, 20.0), (0.625, 7.0), (5.0, 3.0)]:
        g_inf = np_gamma_inf(k)
        gamma = g_inf + rng.uniform(1e-6, 2.0, 50) * (1 + k)
        ours = np.asarray(dispersion_relation(gamma, k, length))
        a, b = (gamma - 1) / 2, np.sqrt(k * gamma)
        lit = np_dispersion(gamma, k, length)
        np.testing.assert_allclose(ours, lit, atol=1e-12 * np.max(a + b))
        # Below gamma_inf, w± are complex conjugates and (2.26) is still real.
        gamma = 1 + rng.uniform(0.0, 1.0, 20) * (g_inf - 1)
        a, b = (gamma - 1) / 2, np.sqrt(k * gamma)
        r = np.sqrt((a * a - b * b).astype(complex))
        wp, wm = np.sqrt(a + r), np.sqrt(a - r)
        lit = a * np.sin(length * wp) * np.sin(length * wm)
        lit = lit + b * np.cos(length * wp) * np.cos(length * wm) - b
        ours = np.asarray(dispersion_relation(gamma, k, length))
        np.testing.assert_allclose(ours, lit.real, rtol=1e-9, atol=1e-12 * np.max(a + b))
    # D vanishes (trivially) at gamma_inf, and identically at k = 0.
    assert abs(float(dispersion_relation(np_gamma_inf(0.15), 0.15, 20.0))) < 1e-14
    assert np.max(np.abs(dispersion_relation(jnp.linspace(1, 3, 7), 0.0, 20.0))) < 1e-14


@pytest.mark.parametrize("k, length", THESIS_CASES)
def test_thesis_critical_growth(k, length):
    gamma = float(critical_growth(k, length))
    g_inf = np_gamma_inf(k)
    assert gamma > g_inf
    a, b = (gamma - 1) / 2, np.sqrt(k * gamma)
    assert abs(float(dispersion_relation(gamma, k, length))) < 1e-13 * (a + b)
    assert abs(np_dispersion(gamma, k, length)) < 1e-12 * (a + b)
    # Independent dense scan of (2.26) as printed: its first sign change brackets gamma*, so
    # there is no smaller root above gamma_inf; brentq on that bracket agrees.
    roots, lo, hi = np_roots(k, length, gamma + 0.5 * (gamma - g_inf))
    assert lo[0] <= gamma <= hi[0]
    assert abs(roots[0] - gamma) < 1e-10
    assert gamma == pytest.approx(THESIS_FIRST_ROOTS[(k, length)], abs=1e-9)


def test_close_roots_and_higher_modes():
    gammas = np.asarray(critical_growths(0.15, 20.0, 3))
    assert gammas[0] == pytest.approx(2.26210, abs=2e-5)
    assert gammas[1] == pytest.approx(2.26619, abs=2e-5)
    assert np.all(np.diff(gammas) > 0)
    roots, _, _ = np_roots(0.15, 20.0, gammas[-1] + 0.2 * (gammas[-1] - gammas[-2]))
    np.testing.assert_allclose(gammas, roots[:3], rtol=1e-12)
    assert float(critical_growth(0.15, 20.0, mode_index=2)) == pytest.approx(gammas[2], rel=1e-15)
    # The second root is only a little above the first for k = 0.1 and k = 0.625 at L0 = 20.
    for k, gap in [(0.1, 0.035), (0.625, 0.018)]:
        g = np.asarray(critical_growths(k, 20.0, 3))
        assert g[1] - g[0] == pytest.approx(gap, abs=1e-3)
        roots, _, _ = np_roots(k, 20.0, g[2] + 0.2 * (g[2] - g[1]))
        np.testing.assert_allclose(g, roots[:3], rtol=1e-12)


def test_euler_limit():
    # k -> 0+: clamped Euler buckling, gamma = 1 + (2 theta / L0)^2 with theta = pi, 2 pi
    # (symmetric modes) or tan(theta) = theta (antisymmetric).
    length = 7.0
    g = np.asarray(critical_growths(1e-12, length, 3))
    u = brentq(lambda u: np.tan(u) - u, 4.0, 4.6)
    euler = 1 + (2 * np.array([np.pi, u, 2 * np.pi]) / length) ** 2
    np.testing.assert_allclose(g, euler, rtol=1e-10)


# (k, L0, which root); the higher modes are built from a given gamma.
MODE_CASES = [(1e-3, 20.0, 0), (0.15, 20.0, 0), (0.15, 20.0, 1), (0.625, 20.0, 0), (0.1, 7.0, 2)]


@jax.jit
def autodiff_derivatives(mode, s):
    """y1 and its first four derivatives by nested jax.grad, at the points s."""
    fns = [mode]
    for _ in range(4):
        fns.append(jax.grad(fns[-1]))
    return [jax.vmap(f)(s) for f in fns]


@pytest.mark.parametrize("k, length, n", MODE_CASES)
def test_buckling_mode(k, length, n):
    if n == 0:
        mode = buckling_mode(k, length)
        gamma = float(critical_growth(k, length))
    else:
        gamma = float(critical_growths(k, length, 3)[n])
        mode = buckling_mode(k, length, gamma)
    assert isinstance(mode, BucklingMode)
    assert float(mode.gamma) == pytest.approx(gamma, rel=1e-15)
    s = jnp.linspace(0.0, length, 13)
    y, d1, d2, d3, d4 = (np.asarray(v) for v in autodiff_derivatives(mode, s))
    # Clamped ends.
    assert np.all(np.abs([y[0], y[-1], d1[0], d1[-1]]) < 1e-12)
    # The linear ODE y'''' + (gamma - 1) y'' + k gamma y = 0, relative to the size of its terms.
    terms = np.stack([d4, (gamma - 1) * d2, k * gamma * y])
    assert np.all(np.abs(terms.sum(0)) <= 1e-8 * np.abs(terms).sum(0))
    # The closed-form derivatives agree with autodiff.
    for got, want in zip(mode.derivatives(s), (y, d1, d2, d3)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # Normalisation: max |y1| = 1 and y1''(0) > 0; symmetric or antisymmetric about L0/2.
    assert d2[0] > 0
    grid = np.linspace(0.0, length, 20001)
    values = np.asarray(mode(grid))
    assert np.max(np.abs(values)) <= 1 + 1e-12
    i = np.argmax(np.abs(values))
    bounds = (grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)])
    best = minimize_scalar(
        lambda t: -abs(float(mode(t))), bounds=bounds, method="bounded", options={"xatol": 1e-10}
    )
    assert -best.fun == pytest.approx(1.0, abs=1e-10)
    parity = -1.0 if bool(mode.antisymmetric) else 1.0
    np.testing.assert_allclose(np.asarray(mode(length - grid)), parity * values, atol=1e-12)
    # Same function as (2.24)-(2.25) as printed, once normalised the same way; and the printed
    # constants do satisfy all four end conditions at gamma*.
    ty, tdy, td2y = np_thesis_mode(gamma, k, length, grid)
    scale = np.max(np.abs(ty))
    for end in (0, -1):
        assert abs(ty[end]) < 1e-9 * scale and abs(tdy[end]) < 1e-9 * scale
    ty = ty / scale * np.sign(td2y[0])
    np.testing.assert_allclose(values, ty, atol=1e-8)


def test_buckling_mode_at_given_gamma():
    gammas = critical_growths(0.15, 20.0, 3)
    default = buckling_mode(0.15, 20.0)
    given = [buckling_mode(0.15, 20.0, g) for g in gammas]
    assert bool(given[0].antisymmetric) == bool(default.antisymmetric)
    np.testing.assert_allclose(given[0].coefficients, default.coefficients, rtol=1e-12)
    # The two lowest modes are of opposite symmetry (they come from different factors of (2.26)).
    assert bool(given[0].antisymmetric) != bool(given[1].antisymmetric)


@pytest.mark.parametrize("k, length", [(0.15, 20.0), (1e-3, 20.0), (0.1, 7.0), (0.625, 20.0)])
def test_critical_growth_gradients(k, length):
    # (0.15, 20) and (0.625, 20) have antisymmetric first modes, the others symmetric ones.
    dk, dl = jax.grad(critical_growth, argnums=(0, 1))(k, length)
    fd_k = five_point(lambda x: float(critical_growth(x, length)), k, 1e-4 * k)
    fd_l = five_point(lambda x: float(critical_growth(k, x)), length, 1e-4 * length)
    assert float(dk) == pytest.approx(fd_k, rel=1e-6)
    assert float(dl) == pytest.approx(fd_l, rel=1e-6)


def test_buckling_mode_gradient():
    s = 6.3
    f = lambda k_, l_: buckling_mode(k_, l_)(s)
    dk, dl = jax.grad(f, argnums=(0, 1))(0.15, 20.0)
    assert float(dk) == pytest.approx(five_point(lambda x: float(f(x, 20.0)), 0.15, 1e-5), rel=1e-6)
    assert float(dl) == pytest.approx(five_point(lambda x: float(f(0.15, x)), 20.0, 1e-4), rel=1e-6)


TRACES = []


@jax.jit
def grid_critical_growth(k, length):
    TRACES.append(None)
    return jax.vmap(jax.vmap(critical_growth))(k, length)


def test_vmap_jit_broadcast():
    ks = jnp.array([1e-3, 0.1, 0.15, 0.625])
    ls = jnp.array([7.0, 9.0, 14.0, 20.0, 35.0])
    kk, ll = jnp.meshgrid(ks, ls, indexing="ij")
    grid = grid_critical_growth(kk, ll)
    loop = np.array([[float(critical_growth(k, l)) for l in ls] for k in ks])
    np.testing.assert_allclose(grid, loop, rtol=1e-14)
    # A second call with other values does not retrace.
    np.testing.assert_allclose(grid_critical_growth(kk[::-1], ll), loop[::-1], rtol=1e-14)
    assert len(TRACES) == 1
    # Broadcast inputs are handled by one vmapped call too.
    np.testing.assert_allclose(critical_growth(ks[:, None], ls[None, :]), loop, rtol=1e-14)


def test_bad_inputs():
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"`k` must be > 0"):
        critical_growth(-0.1, 20.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"identically zero"):
        critical_growth(0.0, 20.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"`length` \(L0\) must be > 0"):
        critical_growth(0.1, 0.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"`k` must be a finite number"):
        critical_growth(jnp.nan, 20.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"`length` must be a finite number"):
        critical_growths(0.1, jnp.inf, 3)
    bad = jnp.ones((4, 5)).at[2, 3].set(-1.0)
    with pytest.raises(Exception, match=r"`k` must be > 0"):  # inside a user's jit and vmap
        grid_critical_growth(0.1 * bad, 20 * jnp.ones((4, 5)))
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"`gamma` must exceed gamma_inf"):
        buckling_mode(0.15, 20.0, 2.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"`k` must be >= 0"):
        infinite_critical_growth(-1.0)
    with pytest.raises(ValueError, match=r"`mode_index` must be a Python int >= 0"):
        critical_growth(0.1, 20.0, mode_index=-1)
    with pytest.raises(ValueError, match=r"`num_scan` must be a Python int"):
        critical_growth(0.1, 20.0, num_scan=100.0)
    with pytest.raises(ValueError, match=r"must be scalars"):
        buckling_mode(jnp.array([0.1, 0.2]), 20.0)
