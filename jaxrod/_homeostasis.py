"""Homeostasis of a growing 1D rod on a remodelling foundation (thesis section 4.4).

In homeostasis the Eulerian profiles on `s in [0, 1]` are time independent: stress `n(s)`,
foundation attachments `p(s)` and flow velocity `v(s)` (the material velocity is `-v`) satisfy
(4.53)-(4.56)

    n' = k (s - p),
    p' = -rho (s - p) / v,
    v' = -g(s; n) + v k (s - p) / (1 + n),      g(s; n) = W(s) + mu (n - n*) H(n* - n),

with `p(0) = 0`, `v(0) = 0` (4.57) and `n(0) = n0` a parameter. `g` is the homeostatic
incremental-growth profile; `W` is the Wnt profile (4.12).

The system is singular at `s = 0` because `v(0) = 0`. The bounded solution is unique (the other
solutions of the `p` equation behave like `s^(-rho/g(0))`) and has a power series in `s` with
`n` even and `p`, `v` odd:

    p = a s + p3 s^3,   v = -g0 s + v3 s^3,   n = n0 + k c s^2 / 2 - k p3 s^4 / 4,

    g0 = g(0; n0) = 1 + mu (n0 - n*) H(n* - n0),   a = p'(0) = rho / (rho + g0),  c = 1 - a,
    g2 = g''(0)/2 = mu H k c / 2 - 1/sigma_W^2,    v3 = (-g2 - g0 k c / (1 + n0)) / 3,
    p3 = rho c v3 / (g0 (3 g0 + rho)),

(`p'(0) = rho/(rho + g(0))` is the thesis's footnote to (4.57); `v'(0) = -g(0)` follows from the
`v` equation). `solve_homeostasis` evaluates this series at a small `s0` and integrates the
regular system from there to `s = 1` with diffrax. Perturbations of `p` introduced at `s0` decay
like `(s / s0)^(-rho/g0)`, so the result is insensitive to `s0`.

Non-smoothness: `g` has a kink (a jump in `dg/dn`) where `n` crosses `n*`. An adaptive
integrator can step through it by rejecting steps (the forward solution stays accurate), but
reverse-mode gradients through the kink step then lose accuracy (~1e-5 relative). Since
`n' = k (s - p) > 0` while `p < s`, `n` crosses `n*` at most once, so `solve_homeostasis`
integrates in two smooth phases: up to the crossing, located by a diffrax `Event` root find, and
from it to `s = 1` with the feedback off. The solution is C^1 in `s` and in the parameters.
"""

import functools

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._custom_types import Array, ArrayLike, Bool, Float
from ._growth1d import _f, heaviside, wnt

__all__ = [
    "HomeostasisSolution",
    "bimodality_condition",
    "bimodality_threshold",
    "homeostasis_growth",
    "homeostasis_rhs",
    "homeostasis_series",
    "is_bimodal",
    "slough_rate",
    "solve_homeostasis",
]


def homeostasis_growth(s, n, mu, n_star, sigma_w=0.16):
    """The homeostatic growth law `g(s; n) = W(s) + mu (n - n*) H(n* - n)` (4.56)."""
    n = _f(n)
    return wnt(s, sigma_w) + mu * (n - n_star) * heaviside(n_star - n)


def homeostasis_rhs(s, y, args):
    """Right-hand side of (4.53)-(4.55) for the state `y = (n, p, v)`; `args = (k, rho, mu, n*,
    sigma_w)`. Singular at `v = 0` (i.e. at `s = 0`)."""
    k, rho, mu, n_star, sigma_w = args
    n, p, v = y[0], y[1], y[2]
    q = s - p
    g = homeostasis_growth(s, n, mu, n_star, sigma_w)
    dn = k * q
    dp = -rho * q / v
    dv = -g + v * k * q / (1.0 + n)
    return jnp.stack([dn, dp, dv])


def homeostasis_series(s, k, rho, mu, n_star, n0, sigma_w=0.16):
    """Series solution `(n, p, v)` of (4.53)-(4.57) near the singular point `s = 0`.

    Accurate to `O(s^5)` in `p`, `v` and `O(s^6)` in `n` (see the module docstring). Uses
    `H(n* - n) = H(n* - n0)` near `s = 0`, valid for `n0 != n*`.
    """
    s, k, rho, mu, n_star, n0 = (_f(x) for x in (s, k, rho, mu, n_star, n0))
    h0 = heaviside(n_star - n0)
    g0 = 1.0 + mu * (n0 - n_star) * h0
    a = rho / (rho + g0)
    c = g0 / (rho + g0)
    g2 = mu * h0 * k * c / 2.0 - 1.0 / sigma_w**2
    v3 = (-g2 - g0 * k * c / (1.0 + n0)) / 3.0
    p3 = rho * c * v3 / (g0 * (3.0 * g0 + rho))
    n = n0 + k * c * s**2 / 2.0 - k * p3 * s**4 / 4.0
    p = a * s + p3 * s**3
    v = -g0 * s + v3 * s**3
    return n, p, v


class HomeostasisSolution(eqx.Module):
    """Homeostatic Eulerian profiles on the grid `s` (from `solve_homeostasis`).

    Fields `s, n, p, v, g` are arrays on the grid `s = linspace(0, 1, num)` (with the exact
    values `p(0) = v(0) = 0`, `n(0) = n0` at `s = 0`); the parameters are kept as 0-d arrays.
    `success` is False when the solution stopped before `s = 1` because it became physically
    inconsistent (`v` reached 0, a stagnation point, or `1 + n` reached 0); the profiles are
    then `inf` beyond the stopping point.
    """

    s: Float[Array, " num"]
    n: Float[Array, " num"]
    p: Float[Array, " num"]
    v: Float[Array, " num"]
    g: Float[Array, " num"]
    k: Float[Array, ""]
    rho: Float[Array, ""]
    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    n0: Float[Array, ""]
    sigma_w: Float[Array, ""]
    success: Bool[Array, ""]


def solve_homeostasis(
    k: ArrayLike,
    rho: ArrayLike,
    mu: ArrayLike,
    n_star: ArrayLike,
    n0: ArrayLike,
    sigma_w: ArrayLike = 0.16,
    num: int = 201,
    *,
    s0: float = 5e-4,
    rtol: float = 1e-11,
    atol: float = 1e-12,
    max_steps: int = 16384,
) -> HomeostasisSolution:
    """Solve the homeostasis system (4.53)-(4.57) on `s in [0, 1]`.

    Series start (`homeostasis_series`) at `s = s0`, then diffrax `Dopri8` with a PID step-size
    controller (`rtol`, `atol`), saving on the grid `linspace(0, 1, num)`, split at the point
    where `n` crosses `n*` (the kink of `g`, see the module docstring). Differentiable in all
    array arguments (reverse mode through diffrax's default checkpointed adjoint) and
    `vmap`-able; `num`, `s0`, tolerances and `max_steps` are static. Requires
    `s0 < 1/(num - 1)`.

    The solution is physically consistent only while `1 + n > 0` and `v < 0` (material flows
    towards `s = 1`, where it is sloughed). For weak foundations the growth `g` turns negative
    far from the base and `v` reaches 0 at a stagnation point inside `(0, 1)` (together with
    `p = s`; e.g. `k = 50, rho = 35` with the defaults `mu = 10, n* = -0.5, n0 = -0.55`, at
    `s ~ 0.33`): the solve then stops there with `success = False` (a diffrax `Event`) instead
    of running into the singularity of `p' = -rho (s - p)/v`.
    """
    num = int(num)
    s0 = float(s0)
    if not 0.0 < s0 < 1.0 / (num - 1):
        raise ValueError(f"need 0 < s0 < 1/(num - 1) = {1.0 / (num - 1)}, got s0 = {s0}")
    return _solve(
        *(_f(x) for x in (k, rho, mu, n_star, n0, sigma_w)),
        num=num,
        s0=s0,
        rtol=float(rtol),
        atol=float(atol),
        max_steps=int(max_steps),
    )


def _inconsistent(t, y, args, **kwargs):
    """Terminating event: stagnation point (`v >= 0`) or loss of stretch (`1 + n <= 0`)."""
    return (y[2] >= 0.0) | (1.0 + y[0] <= 0.0)


def _crossing(t, y, args, **kwargs):
    """Continuous event: `n - n*` changes sign (the kink of the threshold law)."""
    return y[0] - args[3]


def _phase_rhs(s, y, args):
    """(4.53)-(4.55) with the switch `H(n* - n)` frozen to `args[5]` (smooth within a phase)."""
    k, rho, mu, n_star, sigma_w, switch = args
    n, p, v = y[0], y[1], y[2]
    q = s - p
    g = wnt(s, sigma_w) + mu * (n - n_star) * switch
    return jnp.stack([k * q, -rho * q / v, -g + v * k * q / (1.0 + n)])


@functools.partial(jax.jit, static_argnames=("num", "s0", "rtol", "atol", "max_steps"))
def _solve(k, rho, mu, n_star, n0, sigma_w, *, num, s0, rtol, atol, max_steps):
    # The threshold switch H(n* - n) is piecewise constant in s: n' = k (s - p) > 0 while p < s,
    # so n crosses n* at most once (upwards, feedback on -> off). Phase 1 integrates from the
    # series start with the switch frozen at its value at s = 0 until n = n* (located by a root
    # finder) or s = 1; phase 2 continues from the crossing with the feedback off. Each phase is
    # smooth, so both the solution and its reverse-mode derivative keep the integrator's
    # accuracy (integrating straight through the kink costs ~1e-5 relative in gradients).
    ts = jnp.linspace(0.0, 1.0, num)
    y0 = jnp.stack(homeostasis_series(s0, k, rho, mu, n_star, n0, sigma_w))
    h0 = heaviside(n_star - n0)
    controller = diffrax.PIDController(rtol=rtol, atol=atol)
    root_finder = optx.Newton(rtol=1e-14, atol=1e-14)
    common = dict(
        terms=diffrax.ODETerm(_phase_rhs),
        solver=diffrax.Dopri8(),
        t1=1.0,
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
    )
    sol1 = diffrax.diffeqsolve(
        t0=s0,
        dt0=s0,
        y0=y0,
        args=(k, rho, mu, n_star, sigma_w, h0),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts[1:]), diffrax.SubSaveAt(t1=True)]),
        event=diffrax.Event([_crossing, _inconsistent], root_finder=root_finder),
        **common,
    )
    crossed = (sol1.event_mask[0] & (h0 > 0.0)) if sol1.event_mask is not None else False
    ok1 = (sol1.result == diffrax.RESULTS.successful) | crossed
    s_c = jnp.where(crossed, sol1.ts[1][-1], 1.0)
    y_c = jnp.where(crossed, sol1.ys[1][-1], y0)
    # Phase 2 (a zero-length solve at s = 1 when there is no crossing).
    sol2 = diffrax.diffeqsolve(
        t0=s_c,
        dt0=None,
        y0=y_c,
        args=(k, rho, mu, n_star, sigma_w, jnp.zeros_like(h0)),
        saveat=diffrax.SaveAt(ts=jnp.clip(ts[1:], s_c, 1.0)),
        event=diffrax.Event(_inconsistent),
        **common,
    )
    ok2 = (sol2.result == diffrax.RESULTS.successful) | jnp.logical_not(crossed)
    ys = jnp.where((crossed & (ts[1:] > s_c))[:, None], sol2.ys, sol1.ys[0])
    success = ok1 & ok2
    zero = jnp.zeros((1,))
    n = jnp.concatenate([n0[None], ys[:, 0]])
    p = jnp.concatenate([zero, ys[:, 1]])
    v = jnp.concatenate([zero, ys[:, 2]])
    g = homeostasis_growth(ts, n, mu, n_star, sigma_w)
    return HomeostasisSolution(
        s=ts,
        n=n,
        p=p,
        v=v,
        g=g,
        k=k,
        rho=rho,
        mu=mu,
        n_star=n_star,
        n0=n0,
        sigma_w=sigma_w,
        success=success,
    )


def is_bimodal(result: HomeostasisSolution) -> Bool[Array, ""]:
    """Whether `g` has a local minimum at `s = 0` on the grid (`g(s_1) > g(0)`), Fig. 4.13.

    Numerical counterpart of `bimodality_condition` (decided from the first grid interval, where
    `g(s) - g(0) ~ g''(0) s^2 / 2`).
    """
    return result.g[1] > result.g[0]


def bimodality_threshold(mu, n_star, n0, rho, sigma_w=0.16):
    """Critical stiffness `k_c` of (4.60)-(4.61): `g''(0) > 0` (bimodal) iff `k > k_c`.

    Near `s = 0`, `g''(0) = W''(0) + mu H(n* - n0) n''(0)` with
    `n''(0) = k (1 - p'(0)) = k g0 / (rho + g0)` (4.59), so

        k_c = -W''(0) / (mu H(n* - n0)) * (rho / g0 + 1),   W''(0) = -2 / sigma_W^2,
        g0 = g(0) = W(0) + mu (n0 - n*) H(n* - n0).

    With the feedback on at the base (`n0 < n*`) this is MODEL.md's (4.61)
    `2 / (sigma_W^2 mu) * (rho / (1 + mu (n0 - n*)) + 1)`. If `n0 >= n*` the feedback is off at
    the base, `g''(0) = W''(0) < 0` and `k_c = inf`. Needs `g0 > 0`, i.e. (4.58)
    `n* - 1/mu < n0`.
    """
    mu, n_star, n0, rho = _f(mu), _f(n_star), _f(n0), _f(rho)
    h0 = heaviside(n_star - n0)
    g0 = 1.0 + mu * (n0 - n_star) * h0
    w2 = -2.0 / sigma_w**2
    on = h0 > 0.0
    mu_eff = jnp.where(on, mu * h0, 1.0)
    return jnp.where(on, -w2 / mu_eff * (rho / g0 + 1.0), jnp.inf)


def bimodality_condition(k, rho, mu, n_star, n0, sigma_w=0.16) -> Bool[Array, ""]:
    """The inequality (4.60)-(4.61): `k > 2/(sigma_W^2 mu) (rho/(1 + mu (n0 - n*)) + 1)`.

    Written in the general form `k > -W''(0)/mu (rho/g(0) + 1)` with
    `g(0) = 1 + mu (n0 - n*) H(n* - n0)` (see `bimodality_threshold`); `False` if `n0 >= n*`.
    """
    return _f(k) > bimodality_threshold(mu, n_star, n0, rho, sigma_w)


def slough_rate(result: HomeostasisSolution) -> Float[Array, ""]:
    """The constant sloughing rate in homeostasis (4.77): `mu_dot = -v(1) / (1 + n(1))`.

    Equal to `int_0^1 g(s) / (1 + n(s)) ds`, since `(v / (1 + n))' = -g / (1 + n)` by (4.53)-(4.55)
    and `v(0) = 0`.
    """
    return -result.v[-1] / (1.0 + result.n[-1])
