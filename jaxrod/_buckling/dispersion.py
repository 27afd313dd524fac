"""Closed-form linear stability of the homogeneous extensible rod on a Winkler foundation.

Chapter 2, (2.16)-(2.28): linearising the extensible rod (2.9)-(2.13) about the flat state (2.15)
with `E = 1` and constant `k`, `gamma` gives

    y'''' + (gamma - 1) y'' + k gamma y = 0   on S0 in [0, L0],   y = y' = 0 at S0 = 0, L0.

With `a = (gamma - 1)/2`, `b = sqrt(k gamma)`, `w± = sqrt(a ± sqrt(a² - b²))` this has a nonzero
solution exactly when the dispersion relation (2.26) holds.

**How the roots are found.** Write `wbar = (w+ + w-)/2`, `delta = (w+ - w-)/2` (so
`wbar² = (a + b)/2`, `delta² = (a - b)/2`, `w+ w- = b`), `theta = L0 delta`, `X = L0 wbar` and
`sinc(z) = sin(z)/z`. Then (2.26) factorises exactly as

    D = a sin(L0 w+) sin(L0 w-) + b cos(L0 w+) cos(L0 w-) - b
      = -(L0²/2) (a² - b²) [sinc(theta) + sinc(X)] [sinc(theta) - sinc(X)],

and the two brackets are the conditions for modes symmetric and antisymmetric about `L0/2`
(`y = A cos(w+ x) + B cos(w- x)`, resp. `A sin(w+ x) + B sin(w- x)`, with `x = S0 - L0/2`).
The two lowest critical growths are often very close (`k = 0.15, L0 = 20`: 2.26211 and 2.26620)
because they belong to different factors; each factor on its own has well separated roots, so
the factors are scanned separately. The scan uses `theta = L0 delta` as the variable: the map
`theta -> gamma = (sqrt(k) + sqrt(k + 1 + 4 theta²/L0²))²` is increasing from `gamma_inf`
(`theta = 0`), and since `X = sqrt(theta² + b L0²) > theta`:

- both factors are positive on `0 <= theta <= pi/2` (no root there);
- at `theta = m pi` the factors have opposite signs, at `theta = (m + 1/2) pi` the same sign;

so every interval `[j pi/2, (j + 1) pi/2]`, `j >= 1`, holds a root, and the `n`-th critical
growth (counting from 0) has `pi/2 < theta <= (n + 2) pi/2`. In particular `gamma*` lies between
`gamma(pi/2)` and `gamma(pi)`, whatever `k > 0` and `L0 > 0`.
"""

import functools
import math

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp

from .._cache import cached_jit
from .._custom_types import Array, ArrayLike, Bool, Float, Scalar, ScalarLike
from .._results import check_inputs, is_traced

# Shape aliases (kept out of annotations' string syntax).
RealArray = Float[Array, "..."]
Roots = Float[Array, "... num_modes"]
Coefficients = Float[Array, "2"]
BoolScalar = Bool[Array, ""]

_HALF_PI = 0.5 * math.pi
_MARGIN = 8  # extra scan points beyond the guaranteed window
_CHUNK = 512  # scan points evaluated per iteration (bounds memory under vmap)
_BISECTIONS = 30
_NEWTON_STEPS = 4

# --------------------------------------------------------------------------------------------
# Input checks. With concrete inputs the public functions run them on the host first
# (`check_inputs`: one small compiled program without callbacks) and call the jitted core with
# `checked=False`, so that the core holds no host callback and JAX's persistent compilation cache
# stores it. With traced inputs (a user's jit/vmap/grad) the core is compiled with
# `checked=True`: the checks run through `equinox.error_if`. `checked` is a static Python bool,
# so the two are separate compilations and neither disarms the other.


def _as_float(x):
    return jnp.asarray(x, dtype=float)


def _finite_message(name, where):
    return f"{where}: `{name}` must be a finite number, got NaN or inf."


def _check(x, name, where, bad, bad_message, checked=True):
    """One `equinox.branched_error_if` per argument: not finite, or `bad(x)` (nothing if not
    `checked`).

    Called inside the jitted functions, so that it costs no compilation of its own.
    """
    if not checked:
        return x
    nonfinite = ~jnp.isfinite(x)
    return eqx.branched_error_if(
        x,
        nonfinite | bad(x),
        jnp.where(nonfinite, 0, 1),
        [_finite_message(name, where), f"{where}: {bad_message}"],
    )


def _check_finite(x, name, where, checked=True):
    if not checked:
        return x
    return eqx.error_if(x, ~jnp.isfinite(x), _finite_message(name, where))


def _check_k(k, where, *, allow_zero, checked=True):
    if allow_zero:
        message = "the foundation stiffness `k` must be >= 0, got a negative value."
        return _check(_as_float(k), "k", where, lambda k: k < 0, message, checked)
    message = (
        "the foundation stiffness `k` must be > 0, got k <= 0. (At k = 0 the relation (2.26) "
        "is identically zero, since w- = 0; the Euler limit gamma* -> 1 + 4 pi^2 / L0^2 is "
        "reached continuously as k -> 0+, so a tiny k such as 1e-12 can stand in for it.)"
    )
    return _check(_as_float(k), "k", where, lambda k: k <= 0, message, checked)


def _check_length(length, where, checked=True):
    message = "the rod length `length` (L0) must be > 0, got length <= 0."
    return _check(_as_float(length), "length", where, lambda v: v <= 0, message, checked)


def _compiled_checks(check, *args) -> bool:
    """Whether the jitted core must compile its checks (`args` traced); if not, run `check`
    on the host now (raising `InvalidInputError`, an `EquinoxRuntimeError`)."""
    if is_traced(args):
        return True
    check_inputs(check, *args)
    return False


def _check_static(num, name, where, minimum):
    if isinstance(num, bool) or not isinstance(num, int) or num < minimum:
        raise ValueError(f"{where}: `{name}` must be a Python int >= {minimum}, got {num!r}.")


# --------------------------------------------------------------------------------------------
# Smooth special functions.


def _sinc(x):
    """`sin(x)/x`, smooth (and safely differentiable) through `x = 0`."""
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    x2 = x * x
    return jnp.where(small, 1 - x2 / 6 * (1 - x2 / 20), jnp.sin(xs) / xs)


def _sinc_sqrt(z):
    """`sinc(sqrt(z))`, an entire function of `z` (`sinh(sqrt(-z))/sqrt(-z)` for `z < 0`)."""
    small = jnp.abs(z) < 1e-6
    zs = jnp.where(small, 1.0, z)
    r = jnp.sqrt(jnp.abs(zs))
    big = jnp.where(zs > 0, jnp.sin(r) / r, jnp.sinh(r) / r)
    series = 1 - z / 6 * (1 - z / 20 * (1 - z / 42))
    return jnp.where(small, series, big)


# --------------------------------------------------------------------------------------------
# The two factors of (2.26) in the scan variable theta = L0 (w+ - w-)/2.


def _gamma_of_theta(theta, k, length):
    """Inverse of `theta = L0 sqrt((a - b)/2)` on `gamma >= gamma_inf`."""
    r = jnp.sqrt(k + 1 + (2 * theta / length) ** 2)
    return (jnp.sqrt(k) + r) ** 2


def _b_of_theta(theta, k, length):
    # b = sqrt(k gamma) = sqrt(k) (sqrt(k) + r), written without the product under the root.
    r = jnp.sqrt(k + 1 + (2 * theta / length) ** 2)
    return k + jnp.sqrt(k) * r


def _factors(theta, bl2):
    """The symmetric and antisymmetric factors of (2.26) as functions of `theta` and `b L0²`.

    `sym = sinc(theta) + sinc(X)` with `X = L0 wbar = sqrt(theta² + b L0²)`; `anti` is the
    determinant of the antisymmetric end conditions in the basis `sin(w+ x), sin(w- x)/w-`,
    `sin(u) cos(v) - u cos(u) sinc(v)` with `u = L0 w+/2`, `v = L0 w-/2`, which equals
    `(delta/w-) X [sinc(theta) - sinc(X)]` but stays well conditioned when `w-` is small.
    Both are positive for `0 < theta <= pi/2`.
    """
    x = jnp.sqrt(theta**2 + bl2)
    sym = _sinc(theta) + _sinc(x)
    u = 0.5 * (x + theta)
    v = 0.5 * bl2 / (x + theta)
    anti = jnp.sin(u) * jnp.cos(v) - u * jnp.cos(u) * _sinc(v)
    return sym, anti


def _factor_theta(theta, k, length, antisymmetric):
    bl2 = _b_of_theta(theta, k, length) * length**2
    sym, anti = _factors(theta, bl2)
    return jnp.where(antisymmetric, anti, sym)


def _refine(f, lo, hi):
    """Root of `f` in a sign-change bracket: bisection, then Newton kept inside the bracket."""
    pos_lo = f(lo) > 0

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        same = (f(mid) > 0) == pos_lo
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, hi = lax.fori_loop(0, _BISECTIONS, bisect, (lo, hi))

    def newton(_, x):
        fx, dfx = jax.jvp(f, (x,), (jnp.ones_like(x),))
        x_new = x - fx / dfx
        ok = jnp.isfinite(x_new) & (x_new >= lo) & (x_new <= hi)
        return jnp.where(ok, x_new, x)

    return lax.fori_loop(0, _NEWTON_STEPS, newton, 0.5 * (lo + hi))


def _roots(k, length, num_modes, num_scan):
    """The first `num_modes` critical growths of one rod (scalars `k > 0`, `length > 0`).

    Returns `(gammas, thetas, antisymmetric)`, each of shape `(num_modes,)`.
    """
    h = _HALF_PI / num_scan
    total = num_modes * num_scan + _MARGIN
    num_chunks = -(-total // _CHUNK)
    offsets = jnp.arange(_CHUNK + 1)
    slots = jnp.arange(num_modes)

    def cond(carry):
        chunk, counts, _ = carry
        return (chunk < num_chunks) & (jnp.sum(counts) < num_modes)

    def body(carry):
        chunk, counts, lows = carry
        j = chunk * _CHUNK + offsets
        theta = _HALF_PI + h * j.astype(float)
        bl2 = _b_of_theta(theta, k, length) * length**2
        new_counts = []
        for i, f in enumerate(_factors(theta, bl2)):
            pos = f > 0
            change = pos[1:] != pos[:-1]
            # Index of the (s+1)-th sign change in this chunk, for each slot s.
            cumulative = jnp.cumsum(change)
            idx = jnp.sum(cumulative[None, :] <= slots[:, None], axis=1)
            found = jnp.minimum(cumulative[-1], num_modes)
            target = jnp.where(slots < found, counts[i] + slots, num_modes)
            lows = lows.at[i, target].set(j[idx], mode="drop")
            new_counts.append(jnp.minimum(counts[i] + found, num_modes))
        return chunk + 1, jnp.stack(new_counts), lows

    init = (jnp.asarray(0), jnp.zeros(2, int), jnp.full((2, num_modes), -1))
    _, _, lows = lax.while_loop(cond, body, init)

    antisymmetric = jnp.broadcast_to(jnp.array([[False], [True]]), (2, num_modes)).reshape(-1)
    lows = lows.reshape(-1)

    def refine(j_lo, anti):
        f = lambda t: _factor_theta(t, k, length, anti)
        j_safe = jnp.maximum(j_lo, 0).astype(float)
        theta = _refine(f, _HALF_PI + h * j_safe, _HALF_PI + h * (j_safe + 1))
        return jnp.where(j_lo >= 0, theta, jnp.inf)

    thetas = jax.vmap(refine)(lows, antisymmetric)
    order = jnp.argsort(thetas)[:num_modes]
    thetas, antisymmetric = thetas[order], antisymmetric[order]
    found = jnp.isfinite(thetas)
    thetas = jnp.where(found, thetas, jnp.nan)
    gammas = _gamma_of_theta(thetas, k, length)
    return gammas, thetas, antisymmetric


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _roots_ift(k, length, num_modes, num_scan):
    gammas, _, antisymmetric = _roots(k, length, num_modes, num_scan)
    return gammas, antisymmetric.astype(gammas.dtype)


@_roots_ift.defjvp
def _roots_ift_jvp(num_modes, num_scan, primals, tangents):
    # Implicit function theorem on the factor F of (2.26) that vanishes at each root. In the
    # scan variable, F(theta*, k, L0) = 0 gives dtheta* = -(F_k dk + F_L dL) / F_theta, and then
    # dgamma* = gamma_theta dtheta* + gamma_k dk + gamma_L dL. This is the same as
    # dgamma* = -(D_k dk + D_L dL) / D_gamma at a simple root of D = (const) F G, G != 0; unlike
    # the latter it stays finite where a symmetric and an antisymmetric root cross (D has a
    # double root there and gamma* a kink; the derivative returned is that of the branch taken).
    k, length = primals
    dk, dlength = tangents
    k, length = lax.stop_gradient(k), lax.stop_gradient(length)
    gammas, thetas, antisymmetric = _roots(k, length, num_modes, num_scan)

    def one(theta, anti):
        f = lambda t, k_, l_: _factor_theta(t, k_, l_, anti)
        _, f_theta = jax.jvp(lambda t: f(t, k, length), (theta,), (jnp.ones_like(theta),))
        _, f_dot = jax.jvp(lambda k_, l_: f(theta, k_, l_), (k, length), (dk, dlength))
        dtheta = -f_dot / f_theta
        _, dgamma = jax.jvp(_gamma_of_theta, (theta, k, length), (dtheta, dk, dlength))
        return dgamma

    dgammas = jax.vmap(one)(thetas, antisymmetric)
    parity = antisymmetric.astype(gammas.dtype)
    return (gammas, parity), (dgammas, jnp.zeros_like(parity))


def _broadcast_map(fn, *args):
    """Apply a scalar function over broadcast arrays with one `vmap`."""
    args = jnp.broadcast_arrays(*args)
    shape = args[0].shape
    flat = [a.reshape(-1) for a in args]
    out = jax.vmap(fn)(*flat)
    return jax.tree_util.tree_map(lambda o: o.reshape(shape + o.shape[1:]), out)


# --------------------------------------------------------------------------------------------
# Public API.


def _infinite_critical_growth_checks(k):
    return _check_k(k, "infinite_critical_growth", allow_zero=True)


@cached_jit
def _infinite_critical_growth(k, checked=True):
    k = _check_k(k, "infinite_critical_growth", allow_zero=True, checked=checked)
    return 1 + 2 * k + 2 * jnp.sqrt(k + k**2)


def infinite_critical_growth(k: ScalarLike | ArrayLike) -> RealArray:
    """The critical growth of an infinitely long rod, `gamma_inf = 1 + 2k + 2 sqrt(k + k²)` (2.28).

    This is where `a = b` in (2.26) (`w+ = w-`); it is the infimum of the critical growths of
    finite rods, approached as `L0 -> oo`, and at `gamma_inf` the relation (2.26) holds trivially
    (with only the zero solution on a finite rod).

    **Arguments:**

    - `k`: the foundation stiffness, `k >= 0` (any array shape; `k = 0` gives 1).

    **Returns:** `gamma_inf`, with the shape of `k`.
    """
    k = _as_float(k)
    return _infinite_critical_growth(k, _compiled_checks(_infinite_critical_growth_checks, k))


def _dispersion_relation_checks(gamma, k, length):
    where = "dispersion_relation"
    return (
        _check_finite(gamma, "gamma", where),
        _check_k(k, where, allow_zero=True),
        _check_length(length, where),
    )


@eqx.filter_jit
def _dispersion_relation(gamma, k, length, checked=True):
    where = "dispersion_relation"
    gamma = _check_finite(gamma, "gamma", where, checked)
    k = _check_k(k, where, allow_zero=True, checked=checked)
    length = _check_length(length, where, checked)
    a = (gamma - 1) / 2
    b = jnp.sqrt(k * gamma)
    l2 = length**2
    sinc_difference = _sinc_sqrt(0.5 * l2 * (a + b)) ** 2 - _sinc_sqrt(0.5 * l2 * (a - b)) ** 2
    return 0.5 * l2 * (a - b) * (a + b) * sinc_difference


def dispersion_relation(
    gamma: ScalarLike | ArrayLike, k: ScalarLike | ArrayLike, length: ScalarLike | ArrayLike
) -> RealArray:
    """The dispersion relation (2.26) of the clamped homogeneous rod,
    `D = a sin(L0 w+) sin(L0 w-) + b cos(L0 w+) cos(L0 w-) - b`.

    Here `a = (gamma - 1)/2`, `b = sqrt(k gamma)`, `w± = sqrt(a ± sqrt(a² - b²))`. It is
    evaluated in the algebraically identical factorised form

        D = (L0²/2) (a² - b²) [sinc²(L0 wbar) - sinc²(L0 delta)],
        wbar² = (a + b)/2,  delta² = (a - b)/2,  sinc(z) = sin(z)/z,

    which needs no `sqrt(a² - b²)` and so is accurate near `gamma_inf` (2.28), and is the real
    analytic continuation of (2.26) to `gamma < gamma_inf`, where `w±` are complex conjugates
    and (2.26) is still real. Critical growths are its roots above `gamma_inf`
    ([`jaxrod.critical_growth`][]). At `k = 0` it vanishes identically (`w- = 0`).

    **Arguments:** `gamma` (growth stretch, `>= 1` for the physical problem), `k >= 0`,
    `length` (`L0 > 0`); arrays broadcast against each other.

    **Returns:** `D`, with the broadcast shape.
    """
    gamma, k, length = _as_float(gamma), _as_float(k), _as_float(length)
    checked = _compiled_checks(_dispersion_relation_checks, gamma, k, length)
    return _dispersion_relation(gamma, k, length, checked)


def _critical_growths_checks(k, length):
    where = "critical_growth"
    return _check_k(k, where, allow_zero=False), _check_length(length, where)


@cached_jit
def _critical_growths(k, length, num_modes, num_scan, checked=True):
    # One message prefix for critical_growth and critical_growths, so that they share compiles.
    where = "critical_growth"
    k = _check_k(k, where, allow_zero=False, checked=checked)
    length = _check_length(length, where, checked)
    return _broadcast_map(lambda k_, l_: _roots_ift(k_, l_, num_modes, num_scan)[0], k, length)


def critical_growths(
    k: ScalarLike | ArrayLike,
    length: ScalarLike | ArrayLike,
    num_modes: int,
    *,
    num_scan: int = 4000,
) -> Roots:
    """The first `num_modes` critical growths of the homogeneous rod: the smallest roots of (2.26)
    strictly above `gamma_inf` (2.28), in increasing order.

    See [`jaxrod.critical_growth`][] for the method; this returns all of the first `num_modes`
    roots at once (the last axis), at the cost of one call for the highest. Double roots (where
    a symmetric and an antisymmetric mode cross) are listed twice.

    **Arguments:**

    - `k`: foundation stiffness, `> 0`; `length`: `L0 > 0`. Arrays broadcast against each other.
    - `num_modes`: how many roots (a Python int `>= 1`).
    - `num_scan`: scan points per factor of (2.26) and per mode (a Python int).

    **Returns:** an array of shape `broadcast(k, length).shape + (num_modes,)`.
    """
    where = "critical_growths"
    _check_static(num_modes, "num_modes", where, 1)
    _check_static(num_scan, "num_scan", where, 16)
    k, length = _as_float(k), _as_float(length)
    checked = _compiled_checks(_critical_growths_checks, k, length)
    return _critical_growths(k, length, num_modes, num_scan, checked)


def critical_growth(
    k: ScalarLike | ArrayLike,
    length: ScalarLike | ArrayLike,
    *,
    mode_index: int = 0,
    num_scan: int = 4000,
) -> RealArray:
    """The critical growth `gamma*` of the homogeneous extensible rod on a Winkler foundation:
    the smallest root of the dispersion relation (2.26) strictly above `gamma_inf` (2.28).

    (At `gamma_inf` itself (2.26) holds trivially, `w+ = w-`, with only the zero solution; that
    root is never returned.) `mode_index = 1` gives the second root, and so on.

    **Method.** (2.26) factorises into a symmetric and an antisymmetric factor (see the module
    docstring). Each factor is scanned separately on a uniform grid in
    `theta = L0 (w+ - w-)/2`, which maps monotonically onto `gamma >= gamma_inf` and spaces the
    roots about evenly; the `n`-th root is known to lie in `pi/2 < theta <= (n + 2) pi/2`, so
    that window (plus a small margin) is scanned with `num_scan` points per factor per mode
    (spacing `pi / (2 num_scan)`; the scan stops at the first chunk that holds enough sign
    changes). The first sign changes are refined by bisection and a bracketed Newton polish to
    machine precision (about `1e-15` relative). (Were no root found, which the bracketing
    argument rules out for valid inputs, the result would be NaN.)

    Close roots (`k = 0.15, L0 = 20`: 2.26211 and 2.26620) belong to different factors and are
    separated however close they are. Two roots of the *same* factor closer than the scan
    spacing would be missed; they only occur near a tangency where both disappear.

    **Differentiation.** Forward and reverse mode use the implicit function theorem on the
    factor that vanishes (equivalently `dgamma* = -(D_k dk + D_L dL)/D_gamma`), never the
    iterations. At a crossing of a symmetric and an antisymmetric root `gamma*` has a kink and
    the derivative of the branch that was selected is returned.

    **Arguments:**

    - `k`: foundation stiffness, `> 0` (`k = 0` is rejected: (2.26) is then identically zero;
      the Euler value `1 + 4 pi²/L0²` is the limit `k -> 0+`).
    - `length`: the rod length `L0 > 0` (scaled as in (2.14)).
    - `mode_index`: which root, counting from 0 (a Python int).
    - `num_scan`: scan points per factor and per mode (a Python int; the default separates
      roots of one factor down to `theta`-distances of about `4e-4`).

    Arrays `k` and `length` broadcast against each other and are evaluated with one `vmap`; the
    function is jitted (different values do not recompile) and can be `vmap`ped, `jit`ted and
    differentiated. Invalid values (`k <= 0`, `length <= 0`, NaN, inf) raise an error, also
    under `jit`.

    **Returns:** `gamma*`, with the broadcast shape of `k` and `length`.
    """
    where = "critical_growth"
    _check_static(mode_index, "mode_index", where, 0)
    _check_static(num_scan, "num_scan", where, 16)
    k, length = _as_float(k), _as_float(length)
    checked = _compiled_checks(_critical_growths_checks, k, length)
    return _critical_growths(k, length, mode_index + 1, num_scan, checked)[..., -1]


class BucklingMode(eqx.Module):
    """A buckling mode `y1` of the homogeneous rod, (2.24)-(2.25), as a function of `S0`.

    Build it with [`jaxrod.buckling_mode`][]. With `x = S0 - L0/2` it is

        symmetric:      y1 = A cos(w+ x) + B cos(w- x)
        antisymmetric:  y1 = A sin(w+ x) + B sin(w- x) / w-

    normalised so that `max |y1| = 1` on `[0, L0]` and `y1''(0) > 0`. This is the same function
    as the thesis' form (2.24) with the constants (2.25) (whose signs are right: they satisfy
    all four end conditions at a root), but better conditioned: (2.24) pins the coefficients
    of `cos(w± S0)` to `±1`, so (2.25) blows up where its denominator
    `w- sin(L0 w+) - w+ sin(L0 w-)` vanishes (it is `3e-4` at the first root for `k = 0.15`,
    `L0 = 20`).

    The other components of the linearised solution (2.16)-(2.18) follow from `y1` (with
    `E = 1`): `theta1 = y1'`, `m1 = y1''/gamma`, `n_y1 = (1/gamma - 1) y1' - y1'''/gamma`,
    `x1 = n_x1 = 0`. [`jaxrod.BucklingMode.derivatives`][] gives `y1, y1', y1'', y1'''` in
    closed form.

    **Attributes:** `k`, `length`, `gamma`, `w_plus`, `w_minus`, `coefficients` (`(A, B)`),
    `antisymmetric` (a boolean array: whether `y1(L0 - S0) = -y1(S0)`).
    """

    k: Scalar
    length: Scalar
    gamma: Scalar
    w_plus: Scalar
    w_minus: Scalar
    coefficients: Coefficients
    antisymmetric: BoolScalar

    def derivatives(
        self, s0: ScalarLike | ArrayLike
    ) -> tuple[RealArray, RealArray, RealArray, RealArray]:
        """`(y1, y1', y1'', y1''')` at `s0` (any shape), in closed form."""
        return _mode_derivatives(self, jnp.asarray(s0, dtype=float))

    def __call__(self, s0: ScalarLike | ArrayLike) -> RealArray:
        """`y1(s0)` (any shape)."""
        return self.derivatives(s0)[0]


@eqx.filter_jit
def _mode_derivatives(mode, s0):
    x = s0 - 0.5 * mode.length
    wp, wm = mode.w_plus, mode.w_minus
    c_a, c_b = mode.coefficients[0], mode.coefficients[1]
    cp, sp = jnp.cos(wp * x), jnp.sin(wp * x)
    cm, sm = jnp.cos(wm * x), jnp.sin(wm * x)
    sym = (
        c_a * cp + c_b * cm,
        -c_a * wp * sp - c_b * wm * sm,
        -c_a * wp**2 * cp - c_b * wm**2 * cm,
        c_a * wp**3 * sp + c_b * wm**3 * sm,
    )
    anti = (
        c_a * sp + c_b * sm / wm,
        c_a * wp * cp + c_b * cm,
        -c_a * wp**2 * sp - c_b * wm * sm,
        -c_a * wp**3 * cp - c_b * wm**2 * cm,
    )
    return tuple(jnp.where(mode.antisymmetric, q, p) for p, q in zip(sym, anti))


def _unit_coefficients(wp, wm, half, antisymmetric):
    """Null vector `(A, B)` of the end conditions at `x = L0/2`, from the better scaled row."""
    cp, sp = jnp.cos(wp * half), jnp.sin(wp * half)
    cm, sm = jnp.cos(wm * half), jnp.sin(wm * half)
    # Rows (y, y') at x = L0/2 in the chosen basis; each candidate is orthogonal to its row.
    # Rows are compared after dividing by the largest sizes their entries can have.
    sym_y, sym_dy = (cp, cm), (-wp * sp, -wm * sm)
    sym_y_size, sym_dy_size = (1.0, 1.0), (wp, wm)
    anti_y, anti_dy = (sp, sm / wm), (wp * cp, cm)
    anti_y_size, anti_dy_size = (1.0, jnp.minimum(half, 1 / wm)), (wp, 1.0)

    def pick(row1, size1, row2, size2):
        n1 = jnp.hypot(row1[0] / size1[0], row1[1] / size1[1])
        n2 = jnp.hypot(row2[0] / size2[0], row2[1] / size2[1])
        c1 = jnp.stack([row1[1], -row1[0]])
        c2 = jnp.stack([row2[1], -row2[0]])
        c = jnp.where(n1 >= n2, c1, c2)
        return c / jnp.linalg.norm(c)

    sym = pick(sym_y, sym_y_size, sym_dy, sym_dy_size)
    anti = pick(anti_y, anti_y_size, anti_dy, anti_dy_size)
    return jnp.where(antisymmetric, anti, sym)


def _factor_gamma(gamma, k, length, antisymmetric):
    a = (gamma - 1) / 2
    b = jnp.sqrt(k * gamma)
    theta = length * jnp.sqrt(jnp.maximum((a - b) / 2, 0.0))
    return _factor_theta(theta, k, length, antisymmetric)


def _nearest_parity(gamma, k, length):
    """Whether `gamma` is closer (in Newton distance) to an antisymmetric than a symmetric root."""

    def distance(anti):
        f = lambda g: _factor_gamma(g, k, length, anti)
        val, slope = jax.jvp(f, (gamma,), (jnp.ones_like(gamma),))
        return jnp.abs(val / slope)

    return distance(True) < distance(False)


def _mode(k, length, gamma, antisymmetric, num_samples):
    a = (gamma - 1) / 2
    b = jnp.sqrt(k * gamma)
    root = jnp.sqrt((a - b) * (a + b))
    wp = jnp.sqrt(a + root)
    wm = b / wp  # = sqrt(a - root), without cancellation
    coefficients = _unit_coefficients(wp, wm, 0.5 * length, antisymmetric)
    mode = BucklingMode(k, length, gamma, wp, wm, coefficients, antisymmetric)

    # Normalise: max |y1| = 1 (from samples, refined by Newton on y1' = 0 near the four largest),
    # and y1''(0) > 0. The maximiser is held fixed in differentiation (envelope theorem).
    stopped = lax.stop_gradient(mode)
    s = jnp.linspace(0.0, 1.0, num_samples) * lax.stop_gradient(length)
    ds = s[1] - s[0]
    _, top = lax.top_k(jnp.abs(stopped(s)), 4)
    s_max = s[top]
    for _ in range(3):
        _, dy, d2y, _ = stopped.derivatives(s_max)
        step = jnp.clip(-dy / jnp.where(d2y == 0, 1.0, d2y), -ds, ds)
        s_max = jnp.clip(s_max + step, 0.0, s[-1])
    y_max = jnp.max(jnp.abs(mode(lax.stop_gradient(s_max))))
    d2y0 = mode.derivatives(0.0)[2]
    sign = jnp.where(lax.stop_gradient(d2y0) >= 0, 1.0, -1.0)
    return eqx.tree_at(lambda m: m.coefficients, mode, coefficients * sign / y_max)


_GAMMA_MESSAGE = (
    "`gamma` must exceed gamma_inf = 1 + 2k + 2 sqrt(k + k^2) (2.28), where the "
    "critical growths of a finite rod lie; got gamma <= gamma_inf."
)


def _buckling_mode_checks(k, length, gamma):
    where = "buckling_mode"
    k = _check_k(k, where, allow_zero=False)
    length = _check_length(length, where)
    if gamma is not None:
        gamma_inf = 1 + 2 * k + 2 * jnp.sqrt(k + k**2)
        gamma = _check(gamma, "gamma", where, lambda g: g <= gamma_inf, _GAMMA_MESSAGE)
    return k, length, gamma


@cached_jit
def _buckling_mode(k, length, gamma, mode_index, num_scan, num_samples, checked=True):
    where = "buckling_mode"
    k = _check_k(k, where, allow_zero=False, checked=checked)
    length = _check_length(length, where, checked)
    if gamma is None:
        gammas, parity = _roots_ift(k, length, mode_index + 1, num_scan)
        gamma = gammas[mode_index]
        antisymmetric = parity[mode_index] > 0.5
    else:
        gamma_inf = 1 + 2 * k + 2 * jnp.sqrt(k + k**2)
        gamma = _check(gamma, "gamma", where, lambda g: g <= gamma_inf, _GAMMA_MESSAGE, checked)
        stop = lax.stop_gradient
        antisymmetric = _nearest_parity(stop(gamma), stop(k), stop(length))
    return _mode(k, length, gamma, antisymmetric, num_samples)


def buckling_mode(
    k: ScalarLike,
    length: ScalarLike,
    gamma: ScalarLike | None = None,
    *,
    mode_index: int = 0,
    num_scan: int = 4000,
    num_samples: int = 2001,
) -> BucklingMode:
    """The buckling mode `y1(S0)` of (2.24)-(2.25) at a critical growth, as a
    [`jaxrod.BucklingMode`][] (call it on `S0`; `.derivatives(S0)` gives `y1, ..., y1'''`).

    It solves `y'''' + (gamma - 1) y'' + k gamma y = 0`, `y = y' = 0` at `S0 = 0, L0`, and is
    normalised so that `max |y1| = 1` on `[0, L0]` with the sign fixed by `y1''(0) > 0` (the
    moment `m1(0) = y1''(0)/gamma` is positive; this can only fail at isolated `(k, L0)` where
    `y1''(0) = 0`). Modes are symmetric or antisymmetric about `L0/2`.

    **Arguments:**

    - `k > 0`, `length` (`L0 > 0`): scalars (`vmap` for several rods).
    - `gamma`: the growth at which to take the mode; by default
      `critical_growth(k, length, mode_index=mode_index)`. A given `gamma` should be a root of
      (2.26) above `gamma_inf` (e.g. another [`jaxrod.critical_growths`][] entry); whether its
      mode is symmetric or antisymmetric is decided by which factor of (2.26) is nearer to zero.
      Away from a root the result satisfies only half of the end conditions.
    - `mode_index`, `num_scan`: passed to [`jaxrod.critical_growth`][] when `gamma` is `None`.
    - `num_samples`: sample points used to locate `max |y1|` before a Newton polish.

    **Returns:** a [`jaxrod.BucklingMode`][]; it is a pytree of arrays, differentiable with
    respect to `k`, `length` and `gamma` (through [`jaxrod.critical_growth`][] by default).
    """
    where = "buckling_mode"
    _check_static(mode_index, "mode_index", where, 0)
    _check_static(num_scan, "num_scan", where, 16)
    _check_static(num_samples, "num_samples", where, 16)
    k, length = _as_float(k), _as_float(length)
    gamma = None if gamma is None else _as_float(gamma)
    if any(jnp.ndim(v) != 0 for v in (k, length, gamma) if v is not None):
        raise ValueError(
            f"{where}: `k`, `length` and `gamma` must be scalars; use jax.vmap for several rods."
        )
    checked = _compiled_checks(_buckling_mode_checks, k, length, gamma)
    return _buckling_mode(k, length, gamma, mode_index, num_scan, num_samples, checked)
