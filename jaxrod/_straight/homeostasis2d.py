"""Beyond the thesis: homeostasis of the buckled crypt (thesis Appendix C, solved).

Appendix C of the thesis writes down the homeostasis construction of Section 4.4 for a planar
(2D) rod but does not solve it. In homeostasis the tangent angle `theta(s)` (the shape) and the
incremental growth `g(s)` are fixed in the Eulerian frame (C.1), so all profiles are functions
of the current arc length `s` only (C.14)-(C.18). The half crypt runs from the base `s = 0`
(the symmetry point) to the sloughing boundary `s = 1`; the Eulerian system (C.19)-(C.23) is

    x' = cos theta,              y' = sin theta,
    theta' = m / E_b + kappa0(s),            m' = n_x sin theta - n_y cos theta,
    n_x' = k (x - p_x),          n_y' = k (y - p_y),
    p_x' = -rho (x - p_x) / v,   p_y' = -rho (y - p_y) / v,
    (v / alpha)' = -g / alpha,   alpha = 1 + n3,   n3 = n_x cos theta + n_y sin theta,

with the threshold law on the axial stress (C.15), (4.56),
`g(s; n3) = W(s) + mu (n3 - n*) H(n* - n3)`. The `v` equation is the compatibility condition
(C.13); written out, `v' = -g + v alpha' / alpha` with
`alpha' = k [(x - p_x) cos theta + (y - p_y) sin theta] + theta' (n_y cos theta - n_x sin theta)`.

Conditions at the base (C.24) and by the mirror symmetry of the crypt about `s = 0`:
`x = y = theta = 0`, `n_y = 0` (the shear force of a symmetric rod vanishes on its axis),
`p = r` and `v = 0` (bounded solutions of the singular `p` equations), and, as in 1D,
`n_x(0) = n3(0) = n0` a parameter. The base moment `m0 = m(0)` is the one unknown: the top is
clamped horizontally, `theta(1) = 0` (the crypt meets the flat intervillus region).

**What bends it.** With `kappa0 = 0` the straight state (`theta = y = n_y = p_y = m = 0`) solves
the problem for every parameter, and the reduced system is exactly the 1D system (4.53)-(4.55).
Buckled homeostatic states would then exist only as bifurcations at isolated parameter values,
where the linearised clamped problem is singular: `d theta(1) / d m0 = 0` at the straight state
(`straight_buckling_determinant` locates them). A *preferred curvature* `kappa0(s) =
kappa exp(-(s / sigma_kappa)^2)`, concentrated at the base and fixed in space like the Wnt
signal, makes a well-posed problem instead: for `kappa = 0` the straight state is the unique
nearby solution whenever `d theta(1)/d m0 != 0`, and by the implicit function theorem a smooth
branch of bent (crypt-shaped) homeostatic states continues from it in `kappa`, as long as
`d theta(1)/d m0 != 0` along the branch. Instead of `kappa` one may prescribe the crypt's depth
`D = y(1) - y(0)` and solve for `kappa` as a second unknown (residual `y(1) - D`); that is well
posed while the 2x2 Jacobian of `(theta(1), y(1))` in `(m0, kappa)` is nonsingular. We use the
bending law `m = E_b (theta' - kappa0)` with the current arc length, as Appendix C writes it
(C.7); `E_b` is the bending stiffness relative to the stretching stiffness.

**Singular start.** With `w = v / s` the system has the form `s y' = F(s, y)` with `F(0, y(0))
= 0` at the base data above (`w(0) = -g(0)`): a regular singular point. The Jacobian
`J = dF/dy(0, y(0))` has eigenvalues `0` (the regular components), `-rho/g(0)` (twice, the
foundation attachments) and `-1` (the velocity), so `k I - J` is invertible for every order
`k >= 1` and the bounded solution has a unique power series `y = sum_k y_k s^k` with

    y_k = (k I - J)^{-1} R_k,     R_k = [s^k] F(s, sum_{j<k} y_j s^j),

the Taylor coefficients `R_k` being computed by Taylor-mode automatic differentiation
(`jax.experimental.jet`). For a straight shape this reproduces the 1D series of
`jaxrod.homeostasis_series` (`p'(0) = rho / (rho + g(0))`, the footnote to (4.57)). Truncated
at order `K` (`order`) and evaluated at `s0`, it is accurate to `O(s0^(K+1))`; the solve then
integrates the regular system from `s0` to 1 (adaptive Dormand-Prince, steps landing on the
crossings of the kink `n3 = n*` of the threshold law, as in `jaxrod.homeostasis_map`). The
base moment is found by Newton's method (`_newton`: optimistix's iteration, written so that
one forward-mode pass gives the residual and its Jacobian) with implicit differentiation, so
the solution is differentiable (forward mode) in all parameters.

**Bimodality with curvature.** Near the base, `n3 = n_x cos theta + n_y sin theta` gives
`n3''(0) = n_x''(0) - n0 theta'(0)^2` (`n_y'(0) = k (y - p_y)(0) = 0`), and `n_x''(0) =
k g(0) / (rho + g(0))` as in 1D, so (4.59)-(4.60) become

    g''(0) = W''(0) + mu H(n* - n0) (k g(0) / (rho + g(0)) - n0 kappa_b^2),

with `kappa_b = theta'(0) = m0 / E_b + kappa0(0)` the base curvature: `g` has a local minimum at
the base (bimodal) iff `k > (rho / g(0) + 1) (-W''(0) / mu + n0 kappa_b^2)`
(`bimodality_threshold_2d`). Under base compression (`n0 < 0`) curvature lowers the threshold:
as the wall turns, the mostly horizontal compressive force has a smaller axial component, the
axial stress rises away from the base faster, feedback inhibition lifts, and the growth peak
moves up the crypt wall.

Also here: the sloughing rate `mu_dot = -v(1) / alpha(1) = int_0^1 g / alpha ds` (as (4.76),
from `(v/alpha)' = -g/alpha`) and `homeostasis2d_map`, a `(k, rho)` sweep.
"""

import functools
import math

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
from jax.experimental.jet import jet

from .._cache import cached_jit
from .._custom_types import Array, ArrayLike, Bool, Float, Int
from .._misc import as_float as _f, is_concrete as _is_concrete, map_batches
from .._results import RESULTS, raise_if_failed
from .homeostasis import (
    _dormand_prince_step,
    _parameter_checks,
    _result_of,
    homeostasis_growth,
)
from .laws import heaviside, wnt

__all__ = [
    "Homeostasis2DBranch",
    "Homeostasis2DMap",
    "Homeostasis2DSolution",
    "bimodality_threshold_2d",
    "continue_homeostasis_2d",
    "homeostasis2d_map",
    "homeostasis2d_rhs",
    "homeostasis2d_series",
    "homeostasis2d_summary",
    "solve_homeostasis_2d",
    "straight_buckling_determinant",
]

def _result_of_status(status):
    """The [`jaxrod.RESULTS`][] item of an integer code of `_integrate`/`_solve`: 0-3 as in
    `jaxrod.solve_homeostasis` (successful, stagnation_point, loss_of_stretch (of `1 + n3`),
    integration_failed), 4: the shooting Newton iteration did not converge
    (`RESULTS.max_steps_reached`: continue from a nearby solution)."""
    return RESULTS.where(status == 4, RESULTS.max_steps_reached,
                         _result_of(jnp.minimum(status, 3)))

# State layout of the singular form s y' = F(s, y).
_X, _Y, _TH, _M, _NX, _NY, _PX, _PY, _W, _I = range(10)
_SIZE = 10


def _unpack(params):
    return params  # (k, rho, mu, n_star, n0, sigma_w, eb, kappa, sigma_kappa)


def homeostasis2d_rhs(s, y, params, switch):
    """The singular form `F(s, y) = s y'` of the 2D homeostasis system (module docstring,
    thesis (C.19)-(C.23)), state `y = (x, y, theta, m, n_x, n_y, p_x, p_y, w = v/s, I)`,
    `params = (k, rho, mu, n*, n0, sigma_W, E_b, kappa, sigma_kappa)`, the threshold switch
    `H(n* - n3)` frozen to `switch`. `I` is the growth exponent `int_0^s (g(0) - g)/v`."""
    k, rho, mu, n_star, n0, sigma_w, eb, kappa, sigma_k = params
    x, yy, th, m, nx, ny, px, py, w, _ = (y[i] for i in range(_SIZE))
    c, sn = jnp.cos(th), jnp.sin(th)
    n3 = nx * c + ny * sn
    alpha = 1.0 + n3
    g = wnt(s, sigma_w) + mu * (n3 - n_star) * switch
    g0 = 1.0 + mu * (n0 - n_star) * heaviside(n_star - n0)
    dth = m / eb + kappa * jnp.exp(-((s / sigma_k) ** 2))
    qx, qy = x - px, yy - py
    dalpha = k * (qx * c + qy * sn) + dth * (ny * c - nx * sn)
    return jnp.stack(
        [
            s * c,
            s * sn,
            s * dth,
            s * (nx * sn - ny * c),
            s * k * qx,
            s * k * qy,
            -rho * qx / w,
            -rho * qy / w,
            -g - w + s * w * dalpha / alpha,
            (g0 - g) / w,
        ]
    )


def _base_state(params, m0):
    k, rho, mu, n_star, n0 = params[:5]
    g0 = 1.0 + mu * (n0 - n_star) * heaviside(n_star - n0)
    z = jnp.zeros_like(n0)
    return jnp.stack([z, z, z, m0 + z, n0, z, z, z, -g0, z])


@functools.partial(jax.jit, static_argnames="order")  # host calls: one program, not eager jets
def _taylor_coefficients(params, m0, order):
    """`(y_0, ..., y_K)` of the bounded series solution at the base (module docstring)."""
    n_star, n0 = params[3], params[4]
    sw = heaviside(n_star - n0)
    y0 = _base_state(params, m0)
    jac = jax.jacfwd(lambda y: homeostasis2d_rhs(0.0 * n0, y, params, sw))(y0)
    eye = jnp.eye(_SIZE, dtype=y0.dtype)
    # derivative convention of jet: x(t) = x0 + sum_j d_j t^j / j!
    factorials = jnp.asarray([math.factorial(j) for j in range(order + 1)], y0.dtype)
    sser = [jnp.ones_like(n0)] + [jnp.zeros_like(n0)] * (order - 1)

    def add_order(kk, coeffs):
        # One jet of the full order, traced once: its term kk - 1 (the s^kk coefficient of
        # F) depends only on the series terms below kk, the rows still zero do not enter it.
        dser = [coeffs[j] * factorials[j] for j in range(1, order + 1)]
        _, out = jet(
            lambda s, y: homeostasis2d_rhs(s, y, params, sw), (0.0 * n0, y0), (sser, dser)
        )
        r_k = jnp.stack(out)[kk - 1] / factorials[kk]
        return coeffs.at[kk].set(jnp.linalg.solve(kk.astype(y0.dtype) * eye - jac, r_k))

    coeffs = jnp.zeros((order + 1, _SIZE), y0.dtype).at[0].set(y0)
    return jax.lax.fori_loop(1, order + 1, add_order, coeffs)


def homeostasis2d_series(s, params, m0, order=4):
    """The series solution at `s` (state layout of `homeostasis2d_rhs`), truncated at `s^order`:
    accurate to `O(s^(order + 1))`. `params` as in `homeostasis2d_rhs`."""
    coeffs = _taylor_coefficients(tuple(_f(p) for p in params), _f(m0), int(order))
    s = _f(s)
    powers = s[..., None] ** jnp.arange(coeffs.shape[0], dtype=s.dtype)
    return powers @ coeffs


class Homeostasis2DSolution(eqx.Module):
    """Homeostatic profiles of the bent half crypt (from `solve_homeostasis_2d`).

    Arrays on the grid `s`: shape `x, y, theta`, moment `m`, force `n_x, n_y`, attachments
    `p_x, p_y`, flow velocity `v` (`= -` the material velocity), axial stress `n3`, growth
    profile `g = W + mu (n3 - n*) H(n* - n3)` and growth exponent `I = int (g(0) - g)/v`.
    `y1` is the state (layout of `homeostasis2d_rhs`, with `w = v`) at `s = 1`. Scalars:
    the parameters, the base moment `m0`, the preferred-curvature amplitude `kappa` (solved for
    when a depth was prescribed), `g0 = g(0)`, `base_curvature = theta'(0)`, `depth =
    y(1) - y(0)`, `slough_rate = -v(1) / (1 + n3(1))`, `jacobian_det` (of the shooting residual
    in its unknowns: near zero means the clamped problem is close to singular; not
    differentiable, its derivatives are NaN), `s_end`, and
    `result` (a [`jaxrod.RESULTS`][] item: `successful`, `stagnation_point`, `loss_of_stretch`
    (of `1 + n3`), `integration_failed`, or `max_steps_reached` when the shooting for the base
    moment did not converge) with `successful = (result == RESULTS.successful)`.
    """

    s: Float[Array, " num"]
    x: Float[Array, " num"]
    y: Float[Array, " num"]
    theta: Float[Array, " num"]
    m: Float[Array, " num"]
    n_x: Float[Array, " num"]
    n_y: Float[Array, " num"]
    p_x: Float[Array, " num"]
    p_y: Float[Array, " num"]
    v: Float[Array, " num"]
    n3: Float[Array, " num"]
    g: Float[Array, " num"]
    growth_exponent: Float[Array, " num"]
    y1: Float[Array, " 10"]
    k: Float[Array, ""]
    rho: Float[Array, ""]
    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    n0: Float[Array, ""]
    sigma_w: Float[Array, ""]
    bending_stiffness: Float[Array, ""]
    kappa: Float[Array, ""]
    sigma_kappa: Float[Array, ""]
    m0: Float[Array, ""]
    g0: Float[Array, ""]
    base_curvature: Float[Array, ""]
    depth: Float[Array, ""]
    slough_rate: Float[Array, ""]
    jacobian_det: Float[Array, ""]
    crossings: Int[Array, ""]
    s_end: Float[Array, ""]
    result: RESULTS
    successful: Bool[Array, ""]


def _n3(y):
    return y[_NX] * jnp.cos(y[_TH]) + y[_NY] * jnp.sin(y[_TH])


def _integrate(params, m0, ts, *, s0, order, rtol, atol, max_steps, v_tol):
    """Series start at `s0`, then the regular system `y' = F(s, y) / s` to `s = 1`.

    Adaptive Dormand-Prince 5(4) (the tableau of `jaxrod.homeostasis_map`) in a
    `lax.while_loop`, with steps clipped to land on the grid `ts` and the threshold switch
    `H(n* - n3)` frozen within a step: a step over which `n3` crosses `n*` is rejected and
    retried to end just past the crossing (secant estimate, overshoot `<= 1e-10` in `s`), after
    which the switch flips, so every step sees a smooth right-hand side; `n3` may cross `n*` any
    number of times. Step sizes are excluded from differentiation (`stop_gradient`), so
    forward-mode derivatives are those of the discrete solution; `g` is continuous at the kink,
    so the kink's position does not enter them. Returns `(status, s_end, y at ts, crossings)`;
    points `ts <= s0` take the series values.
    """
    mu, n_star = params[2], params[3]
    del mu
    coeffs = _taylor_coefficients(params, m0, order)
    powers = jnp.arange(coeffs.shape[0], dtype=coeffs.dtype)

    def series(s):
        return (s[..., None] ** powers) @ coeffs

    def rhs(s, y, sw):
        return homeostasis2d_rhs(s, y, params, sw) / s

    s_init = _f(s0)
    y_init = series(s_init)
    near = ts <= s0
    out = jnp.where(near[:, None], series(jnp.where(near, ts, 0.0)), jnp.inf)
    j0 = jnp.sum(near).astype(jnp.int32)
    num = ts.shape[0]
    eps_s = 1e-10

    def cond(c):
        s, y, sw, h, j, out, status, it, nc = c
        return (j < num) & (status == 0)

    def body(c):
        s, y, sw, h, j, out, status, it, nc = c
        target = ts[jnp.minimum(j, num - 1)]
        gap = target - s
        clipped = h >= gap
        he = jax.lax.stop_gradient(jnp.where(clipped, gap, h))
        y5, err = _dormand_prince_step(lambda t, x: rhs(t, x, sw), s, y, he)
        scale = atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y5))
        errn = jax.lax.stop_gradient(jnp.sqrt(jnp.mean((err / scale) ** 2)))
        finite = jnp.all(jnp.isfinite(y5)) & jnp.isfinite(errn)
        accept = (errn <= 1.0) & finite
        fac = jnp.where(
            finite, jnp.clip(0.9 * jnp.where(errn > 0, errn, 1e-10) ** -0.2, 0.2, 5.0), 0.2
        )
        h_new = he * fac
        # the kink: d (n3 - n*) > 0 means the stress left the current side of the threshold
        d = jnp.where(sw > 0.0, 1.0, -1.0)
        f0 = jax.lax.stop_gradient((_n3(y) - n_star) * d)
        f1 = jax.lax.stop_gradient((_n3(y5) - n_star) * d)
        crossing = accept & (f1 > 0.0)
        frac = jnp.clip(-f0 / jnp.where(crossing, f1 - f0, 1.0), 0.0, 1.0)
        overshoot = (1.0 - frac) * he
        retry = crossing & (overshoot > eps_s)
        accept = accept & jnp.logical_not(retry)
        h_new = jnp.where(retry, frac * he + 0.5 * eps_s, h_new)
        flip = accept & crossing
        sw_new = jnp.where(flip, 1.0 - sw, sw)
        s_new = jnp.where(accept, jnp.where(clipped, target, s + he), s)
        y_new = jnp.where(accept, y5, y)
        land = accept & clipped
        out = jnp.where(land, out.at[j].set(y5), out)
        j_new = jnp.where(land, j + 1, j)
        h_new = jnp.where(land & ~flip, jnp.maximum(h, h_new), h_new)
        bad = accept & ((y5[_W] >= -v_tol) | (1.0 + _n3(y5) <= 0.0))
        stuck = (it + 1 >= max_steps) | (h_new < 1e-14)
        status = jnp.where(
            bad, jnp.where(1.0 + _n3(y5) <= 0.0, 2, 1), jnp.where(stuck, 3, 0)
        ).astype(jnp.int32)
        return s_new, y_new, sw_new, h_new, j_new, out, status, it + 1, nc + flip.astype(jnp.int32)

    c0 = (
        s_init,
        y_init,
        heaviside(n_star - params[4]),
        0.1 * s_init,
        j0,
        out,
        jnp.asarray(0, jnp.int32),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(0, jnp.int32),
    )
    s_end, _, _, _, _, out, status, _, nc = jax.lax.while_loop(cond, body, c0)
    return status, s_end, out, nc


def _split_unknowns(u, params, depth_mode):
    if depth_mode:
        params = params[:7] + (u[1],) + params[8:]
    return u[0], params


def _residual(u, args):
    params, depth, depth_mode, opts = args
    m0, params = _split_unknowns(u, params, depth_mode)
    status, _, ys, _ = _integrate(params, m0, jnp.ones(1, dtype=u.dtype), **opts)
    y1 = ys[-1]
    r = [y1[_TH]]
    if depth_mode:
        r.append(y1[_Y] - depth)
    r = jnp.stack(r)
    # a failed integration has no meaningful residual: make Newton stop with a clear failure
    return jnp.where(status == 0, r, jnp.nan)


def _newton(params, depth, u0, depth_mode, opts, newton):
    """Newton's method for the shooting unknowns `u` of `R(u) = 0` (`_residual`), differentiable
    by the implicit function theorem. Returns `(u, converged)`.

    The iterates and the stopping rule are those of `optimistix.Newton` with its Cauchy
    termination: `u <- u - J^{-1} R(u)` until the step is below `atol + rtol |u|` and
    `|R(u)| < atol` (max norms), at most `steps` iterations; a non-finite iterate (a failed
    integration has a NaN residual) stops it unconverged. It is written here rather than taken
    from `optimistix.root_find` because optimistix's `Newton` linearises the residual with
    `jax.linearize`, whose partial evaluation keeps a primal copy of the integrator's
    `lax.while_loop` beside the tangent one, so every Newton solve traced the integration (and
    its series start, the larger part of the program) twice. Here one forward-mode pass gives
    `R` and `dR/du` together, and the implicit-function-theorem tangent
    `du = -J^{-1} dR/dtheta dtheta` at the solution is one more such pass (all the tangent
    directions batched)."""
    rtol, atol, steps = newton
    static = {key: value for key, value in opts.items() if key != "s0"}

    def residual(params, depth, u, s0):
        return _residual(u, (params, depth, depth_mode, dict(static, s0=s0)))

    def value_and_jacobian(params, depth, u, s0):
        basis = jnp.eye(u.shape[0], dtype=u.dtype)
        r, cols = jax.vmap(lambda e: jax.jvp(lambda v: residual(params, depth, v, s0), (u,),
                                             (e,)), out_axes=(None, 0))(basis)
        return r, cols.T  # J[i, j] = dR_i / du_j

    # Everything traced is an argument (a custom_jvp function must not close over tracers).
    @jax.custom_jvp
    def solve(params, depth, u0, s0):
        def cond(c):
            _, step, done, _ = c
            return jnp.logical_not(done) & (step < steps)

        def body(c):
            u, step, _, _ = c
            r, jac = value_and_jacobian(params, depth, u, s0)
            diff = jnp.linalg.solve(jac, r)
            u_new = u - diff
            converged = (jnp.max(jnp.abs(diff) / (atol + rtol * jnp.abs(u_new))) < 1.0) & (
                jnp.max(jnp.abs(r)) < atol)
            finite = jnp.all(jnp.isfinite(u_new))
            return u_new, step + 1, converged | jnp.logical_not(finite), converged & finite

        c0 = (u0, jnp.asarray(0), jnp.asarray(False), jnp.asarray(False))
        u, _, _, converged = jax.lax.while_loop(cond, body, c0)
        return u, converged

    @solve.defjvp
    def _(primals, tangents):
        params, depth, u0, s0 = primals
        dparams, ddepth = tangents[:2]  # (the guess has no effect on a converged solution)
        u, converged = solve(*primals)
        nu = u.shape[0]
        # direction 0: (dparams, ddepth); directions 1..nu: the unknowns' unit vectors
        stack = lambda t: jnp.concatenate([t[None], jnp.zeros((nu,) + t.shape, t.dtype)])
        t_params, t_depth = jax.tree.map(stack, (dparams, ddepth))
        t_u = jnp.concatenate([jnp.zeros((1, nu), u.dtype), jnp.eye(nu, dtype=u.dtype)])
        dr = jax.vmap(lambda tp, td, tu: jax.jvp(
            lambda p, d, v: residual(p, d, v, s0), (params, depth, u), (tp, td, tu))[1]
        )(t_params, t_depth, t_u)
        du = -jnp.linalg.solve(dr[1:].T, dr[0])
        return (u, converged), (du, np.zeros((), jax.dtypes.float0))

    return solve(params, depth, u0, opts["s0"])


def _final_pass(params, depth, u, ts, depth_mode, opts):
    """The integration at the solution `u` on the grid `ts` (`_integrate`'s outputs) and
    `det dR/du`, the shooting residual's Jacobian in its unknowns (the singular-point monitor
    `jacobian_det`), from one forward-mode pass: the residual `theta(1)` (and `y(1) - depth`)
    is read off the last grid point (`s = 1`), so the monitor's derivative rides along the
    integration the solution needs anyway rather than in a second one.

    The monitor is not differentiable: its tangent is NaN, never a silent zero (a derivative
    would be a second derivative through the integrator, which would make every differentiated
    solve compile several times longer); the integration's outputs have their ordinary
    tangents (one forward-mode pass of the plain integration)."""

    static = {key: value for key, value in opts.items() if key != "s0"}

    def integrate(params, depth, u, ts, s0):
        m0, p = _split_unknowns(u, params, depth_mode)
        return _integrate(p, m0, ts, s0=s0, **static)

    def residual_of(ys_full, depth):
        y1 = ys_full[-1]
        if depth_mode:
            return jnp.stack([y1[_TH], y1[_Y] - depth])[: u.shape[0]]
        return y1[_TH][None]

    # Everything traced is an argument (a custom_jvp function must not close over tracers).
    @jax.custom_jvp
    def final(params, depth, u, ts, s0):
        basis = jnp.eye(u.shape[0], dtype=u.dtype)
        primal, tangent = jax.vmap(
            lambda e: jax.jvp(lambda v: integrate(params, depth, v, ts, s0), (u,), (e,)),
            out_axes=(None, 0),
        )(basis)
        jac = jax.vmap(lambda ys: residual_of(ys, depth), out_axes=1)(tangent[2])
        det = jnp.linalg.det(jac) if depth_mode else jac[0, 0]
        return primal, det

    @final.defjvp
    def _(primals, tangents):
        params, depth, u, ts, s0 = primals
        # (the grid and s0 are not differentiable: `_solve_ad` refuses their tangents)
        out, dout = jax.jvp(lambda p, d, v: integrate(p, d, v, ts, s0), (params, depth, u),
                            tangents[:3])
        _, det = final(*primals)
        return (out, det), (dout, jnp.full_like(det, jnp.nan))

    return final(params, depth, u, ts, opts["s0"])


@cached_jit  # static: the keyword options (Python values)
def _solve(params, depth, u0, ts, s0, *, depth_mode, order, rtol, atol, max_steps, v_tol,
           newton, homotopy_steps):
    opts = dict(s0=s0, order=order, rtol=rtol, atol=atol, max_steps=max_steps, v_tol=v_tol)
    # A Newton run that went non-finite (its residual is NaN wherever the integration stops
    # early) is reported from its starting point, so the result says why the integration
    # stopped (e.g. a stagnation point: no homeostatic state) rather than "non-finite state".
    def newton_from(u_start, p, d):
        u, converged = _newton(p, d, u_start, depth_mode, opts, newton)
        return jnp.where(jnp.all(jnp.isfinite(u)), u, u_start), converged

    if homotopy_steps > 1:
        # Continue from the straight state: kappa (or the depth) from 0 to its value in equal
        # steps, each Newton solve started from the previous one. The last step is the solve
        # itself (one Newton solve in the program, in the loop); only it is differentiated,
        # the others just find its guess.
        fixed, fixed_depth = jax.lax.stop_gradient((params, depth))
        if depth_mode:
            def step_problem(frac):
                return fixed, frac * fixed_depth
        else:
            def step_problem(frac):
                return fixed[:7] + (frac * fixed[7],) + fixed[8:], fixed_depth

        def step(carry, frac):
            last = frac == 1.0
            p_step, d_step = step_problem(frac)
            p_step = tuple(jnp.where(last, a, b) for a, b in zip(params, p_step, strict=True))
            d_step = jnp.where(last, depth, d_step)
            return newton_from(carry[0], p_step, d_step), None

        fracs = jnp.arange(1, homotopy_steps + 1, dtype=u0.dtype) / homotopy_steps
        u_start = jnp.zeros_like(u0) if not depth_mode else u0.at[1].set(0.0)
        (u, converged), _ = jax.lax.scan(
            step, (jax.lax.stop_gradient(u_start), jnp.asarray(False)), fracs)
    else:
        u, converged = newton_from(u0, params, depth)
    ts_full = jnp.concatenate([ts, jnp.ones(1, dtype=ts.dtype)])
    (status, s_end, ys_full, crossings), det = _final_pass(params, depth, u, ts_full,
                                                          depth_mode, opts)
    m0, params = _split_unknowns(u, params, depth_mode)
    ys, y1 = ys_full[:-1], ys_full[-1]
    res = jnp.where(depth_mode, jnp.stack([y1[_TH], y1[_Y] - depth])[: u.shape[0]],
                    y1[_TH][None])
    converged = converged & jnp.all(jnp.abs(res) <= 1e3 * newton[1] + 1e-8)
    status = jnp.where(status != 0, status, jnp.where(converged, 0, 4)).astype(jnp.int32)
    k, rho, mu, n_star, n0, sigma_w, eb, kappa, sigma_k = params
    th = ys[:, _TH]
    nx, ny = ys[:, _NX], ys[:, _NY]
    n3 = nx * jnp.cos(th) + ny * jnp.sin(th)
    g = homeostasis_growth(ts, n3, mu, n_star, sigma_w)
    ok = status == 0
    n3_1 = _n3(y1)
    g0 = 1.0 + mu * (n0 - n_star) * heaviside(n_star - n0)
    return Homeostasis2DSolution(
        s=ts, x=ys[:, _X], y=ys[:, _Y], theta=th, m=ys[:, _M], n_x=nx, n_y=ny,
        p_x=ys[:, _PX], p_y=ys[:, _PY], v=ys[:, _W] * ts, n3=n3, g=g, growth_exponent=ys[:, _I],
        y1=jnp.where(ok, y1, jnp.inf),
        k=k, rho=rho, mu=mu, n_star=n_star, n0=n0, sigma_w=sigma_w, bending_stiffness=eb,
        kappa=kappa, sigma_kappa=sigma_k, m0=m0, g0=g0,
        base_curvature=m0 / eb + kappa,
        depth=jnp.where(ok, y1[_Y], jnp.nan),
        slough_rate=jnp.where(ok, -y1[_W] / (1.0 + n3_1), jnp.nan),
        jacobian_det=det,
        crossings=crossings,
        s_end=jnp.where(ok, 1.0, s_end),
        result=_result_of_status(status),
        successful=ok,
    )


def _inexact(tree):
    return eqx.partition(tree, eqx.is_inexact_array)


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def _solve_ad(params, depth, u0, ts, s0, static):
    """`_solve`, differentiable in forward *and* reverse mode.

    The integrator is a `lax.while_loop`, which JAX can push tangents through but cannot
    transpose. The tangent map is therefore written as `J @ dtheta`, with `J` the Jacobian with
    respect to the ten scalars `theta = (params, depth)` by forward mode (`_jacobian`, one
    vmapped JVP of ten columns, compiled once and shared by `jax.jvp` and `jax.grad`): `J`
    depends only on the primal and a matrix product transposes, so `jax.grad` works (the
    cotangent is `J^T ct`). The guess `u0` has no effect on a converged solution (zero
    tangent); the grid `s` and `s0` are not differentiable (a clear error)."""
    return _solve(params, depth, u0, ts, s0, **dict(static))


@functools.partial(jax.jit, static_argnums=(5,))  # a host callback: not stored
def _jacobian(params, depth, u0, ts, s0, static):
    flat, unravel = jax.flatten_util.ravel_pytree((params, depth))

    def inexact_out(theta):
        p, d = unravel(theta)
        return _inexact(_solve(p, d, u0, ts, s0, **dict(static)))[0]

    return jax.jacfwd(inexact_out)(flat)


def _solve_ad_jvp(static, primals, tangents):
    params, depth, u0, ts, s0 = primals
    dparams, ddepth, _, dts, ds0 = tangents
    zero = jax.custom_derivatives.SymbolicZero
    if not (isinstance(dts, zero) and isinstance(ds0, zero)):
        raise ValueError("solve_homeostasis_2d: derivatives with respect to the grid `s` or the "
                         "series start `s0` are not supported; differentiate with respect to "
                         "the physical parameters, kappa or depth.")
    out = _solve(params, depth, u0, ts, s0, **dict(static))
    jac = _jacobian(params, depth, u0, ts, s0, static)
    dtheta = jax.tree.map(lambda t, p: jnp.zeros_like(p) if isinstance(t, zero) else t,
                          (dparams, ddepth), (params, depth),
                          is_leaf=lambda t: isinstance(t, zero))
    dflat, _ = jax.flatten_util.ravel_pytree(dtheta)
    dout = jax.tree.map(lambda j: j @ dflat, jac)
    _, rest = _inexact(out)
    drest = jax.tree.map(lambda x: np.zeros(np.shape(x), jax.dtypes.float0), rest)
    return out, eqx.combine(dout, drest)


_solve_ad.defjvp(_solve_ad_jvp, symbolic_zeros=True)


def solve_homeostasis_2d(
    k: ArrayLike = 200.0,
    rho: ArrayLike = 35.0,
    mu: ArrayLike = 10.0,
    n_star: ArrayLike = -0.5,
    n0: ArrayLike = -0.55,
    sigma_w: ArrayLike = 0.16,
    *,
    kappa: ArrayLike = 0.0,
    depth: ArrayLike | None = None,
    bending_stiffness: ArrayLike = 0.1,
    sigma_kappa: ArrayLike = 0.16,
    m0_guess: ArrayLike = 0.0,
    homotopy_steps: int = 1,
    num: int = 201,
    s: Float[ArrayLike, " grid"] | None = None,
    s0: float = 5e-4,
    order: int = 4,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    max_steps: int = 20000,
    v_tol: float = 1e-6,
    newton_rtol: float = 1e-10,
    newton_atol: float = 1e-11,
    newton_steps: int = 40,
    throw: bool = True,
) -> Homeostasis2DSolution:
    """Solve the homeostasis of the bent half crypt (thesis Appendix C; module docstring).

    Parameters as in [`jaxrod.solve_homeostasis`][] (Section 4.4 defaults `mu = 10`,
    `n* = -0.5`, `n(0) = -0.55`; `k = 200`, `rho = 35` of Figs. 4.14-4.15), plus the preferred
    curvature `kappa0(s) = kappa exp(-(s / sigma_kappa)^2)` and the bending stiffness
    `E_b = bending_stiffness`. With `depth` given, `kappa` is the initial guess and is solved
    for so that `y(1) - y(0) = depth`. Newton's method starts from `m0_guess` (and `kappa`);
    with `homotopy_steps = N > 1` it first continues from the straight state through
    `N - 1` intermediate values of `kappa` (or of the depth), which is what a strongly bent
    crypt needs.

    The series start (order `order`, at `s = s0`) and the stopping rules (stagnation
    `-v <= v_tol s`, loss of stretch `1 + n3 <= 0`) are those of [`jaxrod.solve_homeostasis`][];
    the integrator is an adaptive Dormand-Prince 5(4) with steps landing on the kinks of `g`
    (see `_integrate`). Differentiable in forward (`jax.jvp`, `jax.jacfwd`)
    and reverse mode (`jax.grad`, `jax.vjp`) in the physical parameters, `kappa` and `depth`
    (not in the grid `s` or `s0`), the base moment by the implicit function theorem;
    `vmap`-able.
    `throw=True` (default) raises a [`jaxrod.SolverError`][] when the solve fails, naming the
    reason (its `partial` is the solution); `throw=False` reports it in `result` /
    `successful`. Bad parameters always raise a `ValueError`.
    """
    params = tuple(_f(p) for p in (k, rho, mu, n_star, n0, sigma_w, bending_stiffness, kappa,
                                   sigma_kappa))
    if _is_concrete(*params):
        from .homeostasis import _check_parameters

        _check_parameters(*params[:6])
        if not bool(jnp.all(params[6] > 0.0)):
            raise ValueError(
                f"solve_homeostasis_2d: need bending_stiffness > 0, got {np.asarray(params[6])}"
            )
        if not bool(jnp.all(params[8] > 0.0)):
            raise ValueError(
                f"solve_homeostasis_2d: need sigma_kappa > 0, got {np.asarray(params[8])}"
            )
    if not _is_concrete(*params):
        # inside the user's own jit/vmap/jacfwd: the checks become runtime errors there (the
        # compiled core `_solve` holds no callbacks, so it stays cacheable)
        k_checked = params[0]
        for failed, message in _parameter_checks(*params[:6]):
            k_checked = eqx.error_if(k_checked, failed, f"solve_homeostasis_2d: {message}")
        params = (k_checked,) + params[1:]
    if _is_concrete(s0) and not 0.0 < float(s0) < 0.01:
        raise ValueError(f"solve_homeostasis_2d: need 0 < s0 < 0.01, got s0 = {s0}")
    if int(order) < 1:
        raise ValueError(f"solve_homeostasis_2d: need order >= 1, got {order}")
    if int(homotopy_steps) < 1:
        raise ValueError(f"solve_homeostasis_2d: need homotopy_steps >= 1, got {homotopy_steps}")
    if s is None:
        if int(num) < 2:
            raise ValueError(f"solve_homeostasis_2d: need num >= 2, got num = {num}")
        grid = jnp.linspace(0.0, 1.0, int(num))
    else:
        grid = _f(s)
        if grid.ndim != 1 or grid.shape[0] < 1:
            raise ValueError("solve_homeostasis_2d: s must be a non-empty 1D grid")
        if _is_concrete(grid):
            gn = np.asarray(grid)
            if not (np.all(np.diff(gn) >= 0.0) and gn[0] >= 0.0 and gn[-1] <= 1.0):
                raise ValueError("solve_homeostasis_2d: s must be non-decreasing within [0, 1]")
    depth_mode = depth is not None
    u0 = jnp.stack([_f(m0_guess), params[7]]) if depth_mode else jnp.stack([_f(m0_guess)])
    static = (
        ("depth_mode", depth_mode), ("order", int(order)), ("rtol", float(rtol)),
        ("atol", float(atol)), ("max_steps", int(max_steps)), ("v_tol", float(v_tol)),
        ("newton", (float(newton_rtol), float(newton_atol), int(newton_steps))),
        ("homotopy_steps", int(homotopy_steps)),
    )
    sol = _solve_ad(params, _f(depth) if depth_mode else _f(0.0), u0, grid, _f(s0), static)
    if throw:
        detail = ""
        if _is_concrete(sol.s_end, sol.k, sol.m0):
            detail = (f" (stopped at s = {float(np.max(sol.s_end)):.6g}; k = {np.asarray(sol.k)}, "
                      f"rho = {np.asarray(sol.rho)}, n0 = {np.asarray(sol.n0)}, kappa = "
                      f"{np.asarray(sol.kappa)}, m0 = {np.asarray(sol.m0)})")
        sol = raise_if_failed(sol, sol.result, where="solve_homeostasis_2d", detail=detail)
    return sol


def bimodality_threshold_2d(mu, n_star, n0, rho, base_curvature, sigma_w=0.16):
    """Critical stiffness of the bent crypt: `g''(0) > 0` (bimodal) iff `k > k_c` with

        k_c = (rho / g(0) + 1) (-W''(0) / mu + n0 kappa_b^2),   W''(0) = -2 / sigma_W^2,

    the generalisation of (4.60)-(4.61) to a base curvature `kappa_b = theta'(0)` (module
    docstring); equal to [`jaxrod.bimodality_threshold`][] for `kappa_b = 0`. `inf` if the
    feedback is off at the base (`n0 >= n*`); `k_c <= 0` means bimodal for every `k`.
    """
    mu, n_star, n0, rho, kb = (_f(x) for x in (mu, n_star, n0, rho, base_curvature))
    h0 = heaviside(n_star - n0)
    g0 = 1.0 + mu * (n0 - n_star) * h0
    on = h0 > 0.0
    mu_eff = jnp.where(on, mu, 1.0)
    return jnp.where(on, (rho / g0 + 1.0) * (2.0 / sigma_w**2 / mu_eff + n0 * kb**2), jnp.inf)


def straight_buckling_determinant(k, rho, mu=10.0, n_star=-0.5, n0=-0.55, sigma_w=0.16, *,
                                  bending_stiffness=0.1, s0=5e-4, order=4, rtol=1e-10,
                                  atol=1e-12, max_steps=20000, v_tol=1e-6):
    """`d theta(1) / d m0` at the straight homeostatic state (`kappa = 0`, `m0 = 0`).

    Its zeros are the parameters where the clamped 2D problem is ill posed: a buckled
    homeostatic branch bifurcates from the straight one and the continuation in `kappa` (module
    docstring) loses uniqueness. Returns `(value, result)` (`nan` and the
    [`jaxrod.RESULTS`][] item of the straight solve where it failed). `vmap`-able.
    """
    params = tuple(_f(p) for p in (k, rho, mu, n_star, n0, sigma_w, bending_stiffness, 0.0, 0.16))
    return _straight_det(params, _f(s0), order=int(order), rtol=float(rtol),
                         atol=float(atol), max_steps=int(max_steps), v_tol=float(v_tol))


@cached_jit  # static: the keyword options
def _straight_det(params, s0, **opts):
    opts = dict(opts, s0=s0)
    def theta1(m0):
        status, _, ys, _ = _integrate(params, m0, jnp.ones(1, dtype=m0.dtype), **opts)
        return ys[-1, _TH], status

    (_, status), (d, _) = jax.jvp(theta1, (_f(0.0),), (_f(1.0),))
    return jnp.where(status == 0, d, jnp.nan), _result_of_status(status)


# ---------------------------------------------------------------------------------------------
# Continuation from the straight crypt, and the (k, rho) map of bent crypts
# ---------------------------------------------------------------------------------------------


class Homeostasis2DBranch(eqx.Module):
    """A branch of bent homeostatic crypts from `continue_homeostasis_2d`.

    `values` are the continuation parameter's values reached (`kappa` or the depth), `solutions`
    the [`jaxrod.Homeostasis2DSolution`][]s stacked along a leading axis (a pytree of arrays,
    index with `jax.tree.map(lambda x: x[i], branch.solutions)`), `stopped` the reason the
    continuation stopped early (`""` when every value was reached).
    """

    parameter: str = eqx.field(static=True)
    values: Float[Array, " steps"]
    solutions: Homeostasis2DSolution
    stopped: str = eqx.field(static=True)


def continue_homeostasis_2d(
    values: Float[ArrayLike, " steps"], *, parameter: str = "kappa", **kwargs
) -> Homeostasis2DBranch:
    """Natural-parameter continuation of the bent crypt from the straight one.

    `parameter` is `"kappa"` (the preferred-curvature amplitude; the base moment is solved for)
    or `"depth"` (the depth `y(1) - y(0)`; base moment and `kappa` are solved for). `values`
    should start near 0 (the straight state) and change in small steps; each solve starts from
    a secant extrapolation of the previous two. Further keyword arguments go to
    [`jaxrod.solve_homeostasis_2d`][]. The continuation stops at the first failure (the reason
    is kept in `stopped`; the solutions reached are returned): typically the shooting Jacobian
    `jacobian_det` has passed through zero, i.e. the clamped problem is singular there (a fold
    of the branch or a bifurcation), or the flow stagnates.
    """
    if parameter not in ("kappa", "depth"):
        raise ValueError(f"continue_homeostasis_2d: parameter must be 'kappa' or 'depth', got "
                         f"{parameter!r}")
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise ValueError("continue_homeostasis_2d: values must be a non-empty 1D array")
    kwargs = dict(kwargs, throw=False)
    for bad in ("kappa", "depth", "m0_guess", "homotopy_steps"):
        if bad in kwargs and bad != ("kappa" if parameter == "depth" else None):
            raise ValueError(f"continue_homeostasis_2d: {bad!r} is set by the continuation")
    kappa_fixed = kwargs.pop("kappa", 0.0)
    sols, reached, history = [], [], []
    stopped = ""
    for value in values:
        if len(history) >= 2:
            (v1, u1), (v2, u2) = history[-2], history[-1]
            t = (value - v2) / (v2 - v1) if v2 != v1 else 0.0
            guess = u2 + t * (u2 - u1)
        elif history:
            guess = history[-1][1]
        else:
            guess = np.zeros(2)
        if parameter == "kappa":
            sol = solve_homeostasis_2d(kappa=value, m0_guess=guess[0], **kwargs)
        else:
            sol = solve_homeostasis_2d(
                depth=value, kappa=guess[1] if history else kappa_fixed, m0_guess=guess[0],
                **kwargs,
            )
        if not bool(sol.successful):
            stopped = (f"{parameter} = {value:g}: {RESULTS[sol.result]}; "
                       f"last jacobian_det = "
                       f"{float(sols[-1].jacobian_det) if sols else float('nan'):.4g}")
            break
        sols.append(sol)
        reached.append(value)
        history.append((value, np.array([float(sol.m0), float(sol.kappa)])))
    if not sols:
        raise ValueError(f"continue_homeostasis_2d: no solution at the first value ({stopped})")
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *sols)
    return Homeostasis2DBranch(parameter, jnp.asarray(reached), stacked, stopped)


def homeostasis2d_summary(sol: Homeostasis2DSolution) -> dict:
    """Scalar summary of a (concrete) solution: `g0`, `s_gmax` (where `g` is maximal on the
    grid), `bimodal` (`g` maximal away from the base), `local_min_at_base`, `predicted`
    (`k > bimodality_threshold_2d`), `k_threshold`, `slough_rate`, `depth`, `base_curvature`,
    `m0`, `kappa`, `jacobian_det`, `successful`, `result` (its message)."""
    ok = bool(sol.successful)
    g = np.asarray(sol.g)
    s = np.asarray(sol.s)

    def num(x):
        x = float(x)
        return x if np.isfinite(x) else None

    kc = bimodality_threshold_2d(sol.mu, sol.n_star, sol.n0, sol.rho, sol.base_curvature,
                                 sol.sigma_w)
    i = int(np.nanargmax(g)) if ok else 0
    return {
        "successful": ok,
        "result": RESULTS[sol.result],
        "g0": num(sol.g0),
        "s_gmax": float(s[i]) if ok else None,
        "g_max": float(g[i]) if ok else None,
        "bimodal": ok and bool(g[0] < g[i] - 1e-10 * abs(g[i])),
        "local_min_at_base": ok and bool(g[1] > g[0]),
        "predicted": bool(float(sol.k) > float(kc)),
        "k_threshold": num(kc),
        "slough_rate": num(sol.slough_rate) if ok else None,
        "depth": num(sol.depth) if ok else None,
        "base_curvature": num(sol.base_curvature),
        "m0": num(sol.m0),
        "kappa": num(sol.kappa),
        "jacobian_det": num(sol.jacobian_det),
    }


class Homeostasis2DMap(eqx.Module):
    """`(k, rho)` sweep of bent crypts at fixed `kappa` (from `homeostasis2d_map`).

    Fields of shape `(len(k), len(rho))`: `result` ([`jaxrod.RESULTS`][]), `successful`,
    `bimodal` (`g` maximal away from the base on the grid), `local_min_at_base`
    (`g(s_1) > g(0)`), `predicted_2d` (the curvature-corrected threshold,
    `bimodality_threshold_2d` at the solution's base curvature), `predicted_1d` ((4.61)),
    `s_gmax`, `slough_rate`, `depth`, `base_curvature`, `jacobian_det`; `g` of shape
    `(len(k), len(rho), num)` on `s`.
    """

    k: Float[Array, " nk"]
    rho: Float[Array, " nr"]
    kappa: Float[Array, ""]
    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    n0: Float[Array, ""]
    sigma_w: Float[Array, ""]
    s: Float[Array, " num"]
    result: RESULTS
    successful: Bool[Array, "nk nr"]
    bimodal: Bool[Array, "nk nr"]
    local_min_at_base: Bool[Array, "nk nr"]
    predicted_2d: Bool[Array, "nk nr"]
    predicted_1d: Bool[Array, "nk nr"]
    s_gmax: Float[Array, "nk nr"]
    slough_rate: Float[Array, "nk nr"]
    depth: Float[Array, "nk nr"]
    base_curvature: Float[Array, "nk nr"]
    jacobian_det: Float[Array, "nk nr"]
    g: Float[Array, "nk nr num"]


@cached_jit  # static: rtol, atol, homotopy_steps
def _map_solve(kk, rr, rest, grid, *, rtol, atol, homotopy_steps):
    # One compiled program per grid shape and options: the parameters are arguments, so a
    # second map (other k, rho, kappa, ...) reuses it.
    def point(k, rho):
        params = (k, rho) + rest
        return _solve(params, _f(0.0), jnp.zeros(1), grid, _f(5e-4), depth_mode=False, order=4,
                      rtol=rtol, atol=atol, max_steps=20000, v_tol=1e-6,
                      newton=(1e-10, 1e-11, 40), homotopy_steps=homotopy_steps)

    return map_batches(point, kk, rr)


def homeostasis2d_map(
    k_values: Float[ArrayLike, " nk"],
    rho_values: Float[ArrayLike, " nr"],
    *,
    kappa: ArrayLike = 1.0,
    mu: ArrayLike = 10.0,
    n_star: ArrayLike = -0.5,
    n0: ArrayLike = -0.55,
    sigma_w: ArrayLike = 0.16,
    bending_stiffness: ArrayLike = 0.1,
    sigma_kappa: ArrayLike = 0.16,
    num: int = 101,
    homotopy_steps: int = 4,
    rtol: float = 1e-9,
    atol: float = 1e-11,
) -> Homeostasis2DMap:
    """Solve the bent crypt on the grid `k_values x rho_values` (one compiled program that
    runs [`jaxrod.solve_homeostasis_2d`][] over the grid in tiles, see `map_batches`; each
    point continued from the straight state in `homotopy_steps` steps of `kappa`) and classify
    the growth profiles as in Fig. 4.13."""
    ks, rs = _f(k_values), _f(rho_values)
    if ks.ndim != 1 or rs.ndim != 1 or ks.size == 0 or rs.size == 0:
        raise ValueError("homeostasis2d_map: k_values and rho_values must be non-empty 1D arrays")
    if int(num) < 3:
        raise ValueError(f"homeostasis2d_map: need num >= 3, got {num}")
    kk, rr = jnp.meshgrid(ks, rs, indexing="ij")
    kk, rr = kk.ravel(), rr.ravel()
    from .homeostasis import _check_parameters

    _check_parameters(kk, rr, _f(mu), _f(n_star), _f(n0), _f(sigma_w))
    grid = jnp.linspace(0.0, 1.0, int(num))
    rest = tuple(_f(p) for p in (mu, n_star, n0, sigma_w, bending_stiffness, kappa, sigma_kappa))

    sols = _map_solve(kk, rr, rest, grid, rtol=float(rtol), atol=float(atol),
                      homotopy_steps=int(homotopy_steps))
    g = sols.g
    ok = sols.successful
    gmax = jnp.max(g, axis=-1)
    kc2 = bimodality_threshold_2d(mu, n_star, n0, rr, sols.base_curvature, sigma_w)
    from .homeostasis import bimodality_condition

    shape = (ks.shape[0], rs.shape[0])
    nan = jnp.nan

    def r(x):
        return x.reshape(shape + x.shape[1:])

    return Homeostasis2DMap(
        k=ks, rho=rs, kappa=_f(kappa), mu=_f(mu), n_star=_f(n_star), n0=_f(n0),
        sigma_w=_f(sigma_w), s=grid,
        result=jax.tree.map(r, sols.result), successful=r(ok),
        bimodal=r(ok & (g[:, 0] < gmax - 1e-10 * jnp.abs(gmax))),
        local_min_at_base=r(ok & (g[:, 1] > g[:, 0])),
        predicted_2d=r(kk > kc2),
        predicted_1d=r(bimodality_condition(kk, rr, mu, n_star, n0, sigma_w)),
        s_gmax=r(jnp.where(ok, grid[jnp.argmax(g, axis=-1)], nan)),
        slough_rate=r(sols.slough_rate), depth=r(sols.depth),
        base_curvature=r(jnp.where(ok, sols.base_curvature, nan)),
        jacobian_det=r(sols.jacobian_det), g=r(jnp.where(ok[:, None], g, nan)),
    )
