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

Beyond the profiles (thesis Section 4.4, (4.62)-(4.77)):

- growth in homeostasis, `gamma(s, t) = gamma0 exp(g(0) t + I(s))` with the growth exponent
  `I(s) = int_0^s (g(0) - g(s')) / v(s') ds'` (integrated along with the profiles; the
  integrand tends to `g''(0) s / (2 g(0)) -> 0` at the base, where `g(0) - g` and `v` both
  vanish, and the series start handles it);
- the Lagrangian label `S0(s, t) = int_0^s ds' / ((1 + n) gamma)`, which has the closed form
  `S0(s, t) = -v(s) e^{-I(s)} e^{-g(0) t} / (g(0) (1 + n(s)) gamma0)` (differentiate:
  `(-v e^{-I} / (g(0) (1 + n)))' = e^{-I} / (1 + n)` by (4.53)-(4.55)), so the sloughing
  boundary `L_mu(t) = S0(1, t)` decays exactly like `e^{-g(0) t}` and `L_mu(0) = 1` fixes
  `gamma0 = -v(1) e^{-I(1)} / (g(0) (1 + n(1)))` (4.72)-(4.73), (4.77);
- the constant sloughing rate `mu_dot = -v(1) / (1 + n(1)) = int_0^1 g / (1 + n) ds` (4.76);
- the current positions `s(S0, t)` of material points (Fig. 4.17), by inverting `S0(s, t)`;
- `homeostasis_map`, the batched `(k, rho)` phase diagram of Fig. 4.13 with a dedicated
  vectorised integrator.
"""

import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._cache import cached_jit
from .._custom_types import Array, ArrayLike, Bool, Float, Int
from .._interpolation import hermite_cell
from .._misc import as_float as _f, is_concrete as _is_concrete, map_batches
from .._results import RESULTS, checks_as_nan, raise_if_failed
from .laws import heaviside, wnt

__all__ = [
    "HomeostasisMap",
    "HomeostasisSolution",
    "bimodality_condition",
    "bimodality_threshold",
    "growth_stretch",
    "homeostasis_gamma0",
    "homeostasis_growth",
    "homeostasis_map",
    "homeostasis_rhs",
    "homeostasis_series",
    "is_bimodal",
    "material_label",
    "material_positions",
    "slough_rate",
    "sloughing_boundary",
    "solve_homeostasis",
]

# The integer `status` codes of `HomeostasisSolution` / `HomeostasisMap`, in order (0: success).
_STATUS_RESULTS = (
    RESULTS.successful,
    RESULTS.stagnation_point,
    RESULTS.loss_of_stretch,
    RESULTS.integration_failed,
)


def _result_of(status) -> RESULTS:
    """The [`jaxrod.RESULTS`][] item of an integer status code (any shape)."""
    table = jnp.stack([jnp.asarray(r._value) for r in _STATUS_RESULTS])
    return eqx.tree_at(lambda r: r._value, RESULTS.successful, table[status])


def _status_of_result(result) -> Int[Array, "..."]:
    status = jnp.zeros(jnp.shape(result._value), jnp.int32)
    for code in range(1, len(_STATUS_RESULTS)):
        status = jnp.where(result == _STATUS_RESULTS[code], code, status)
    # any other failure (`invalid_parameters`) is code 3, "integration failed"
    return jnp.where((status == 0) & (result != RESULTS.successful), 3, status)


def __getattr__(name):
    if name == "HOMEOSTASIS_STATUS":
        warnings.warn(
            "HOMEOSTASIS_STATUS is deprecated: a homeostasis solve reports a jaxrod.RESULTS item "
            "in `result` (RESULTS.stagnation_point, RESULTS.loss_of_stretch, "
            "RESULTS.integration_failed); `RESULTS[sol.result]` is its message.",
            DeprecationWarning,
            stacklevel=3,
        )
        return ("success",) + tuple(RESULTS[r] for r in _STATUS_RESULTS[1:])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


def _series_coefficients(k, rho, mu, n_star, n0, sigma_w):
    h0 = heaviside(n_star - n0)
    g0 = 1.0 + mu * (n0 - n_star) * h0
    a = rho / (rho + g0)
    c = g0 / (rho + g0)
    g2 = mu * h0 * k * c / 2.0 - 1.0 / sigma_w**2
    v3 = (-g2 - g0 * k * c / (1.0 + n0)) / 3.0
    p3 = rho * c * v3 / (g0 * (3.0 * g0 + rho))
    g4 = 0.5 / sigma_w**4 - mu * h0 * k * p3 / 4.0
    return h0, g0, a, c, g2, v3, p3, g4


def homeostasis_series(s, k, rho, mu, n_star, n0, sigma_w=0.16):
    """Series solution `(n, p, v)` of (4.53)-(4.57) near the singular point `s = 0`.

    Accurate to `O(s^5)` in `p`, `v` and `O(s^6)` in `n` (see the module docstring). Uses
    `H(n* - n) = H(n* - n0)` near `s = 0`, valid for `n0 != n*`.
    """
    s, k, rho, mu, n_star, n0 = (_f(x) for x in (s, k, rho, mu, n_star, n0))
    _, g0, a, c, _, v3, p3, _ = _series_coefficients(k, rho, mu, n_star, n0, sigma_w)
    n = n0 + k * c * s**2 / 2.0 - k * p3 * s**4 / 4.0
    p = a * s + p3 * s**3
    v = -g0 * s + v3 * s**3
    return n, p, v


def _g0(mu, n_star, n0):
    # g(0) = W(0) + mu (n0 - n*) H(n* - n0), W(0) = 1.
    return 1.0 + mu * (n0 - n_star) * heaviside(n_star - n0)


def _series_state(s, k, rho, mu, n_star, n0, sigma_w):
    """`(n, p, v, I)` near `s = 0`: `homeostasis_series` plus the growth exponent
    `I = g2 s^2 / (2 g0) + (g4 / g0 + g2 v3 / g0^2) s^4 / 4` (from `(g0 - g)/v = g2 s / g0 +
    (g4 / g0 + g2 v3 / g0^2) s^3 + O(s^5)`)."""
    _, g0, _, _, g2, v3, _, g4 = _series_coefficients(k, rho, mu, n_star, n0, sigma_w)
    n, p, v = homeostasis_series(s, k, rho, mu, n_star, n0, sigma_w)
    i = g2 * s**2 / (2.0 * g0) + (g4 / g0 + g2 * v3 / g0**2) * s**4 / 4.0
    return jnp.stack([n, p, v, i], axis=-1)


class HomeostasisSolution(eqx.Module):
    """Homeostatic Eulerian profiles on the grid `s` (from `solve_homeostasis`).

    Fields `s, n, p, v, g` are arrays on the grid `s` (by default `linspace(0, 1, num)`; exact
    values `p(0) = v(0) = 0`, `n(0) = n0` at `s = 0`), `growth_exponent` is
    `I(s) = int_0^s (g(0) - g) / v ds'` (so that `gamma(s, t) = gamma0 e^{g(0) t + I(s)}`,
    (4.68)). `y1` is the state `(n, p, v, I)` at `s = 1` whatever the grid. The parameters are
    kept as 0-d arrays, with `g0 = g(0)`. `s_cross` is the point where `n` crosses `n*`
    (the kink of `g`; NaN if it does not). `result` is a [`jaxrod.RESULTS`][] item and
    `successful = (result == RESULTS.successful)` (`status`, the integer code 0-3 of
    `successful`, `stagnation_point`, `loss_of_stretch`, `integration_failed`, and `success`
    remain as deprecated aliases): on failure the solve stopped at `s_end < 1` because the solution
    became physically inconsistent (a stagnation point `v -> 0`, or `1 + n -> 0`) or the
    integration failed, and the profiles (and `y1`) are `inf`/`nan` beyond `s_end`.
    """

    s: Float[Array, " num"]
    n: Float[Array, " num"]
    p: Float[Array, " num"]
    v: Float[Array, " num"]
    g: Float[Array, " num"]
    growth_exponent: Float[Array, " num"]
    y1: Float[Array, " 4"]
    k: Float[Array, ""]
    rho: Float[Array, ""]
    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    n0: Float[Array, ""]
    sigma_w: Float[Array, ""]
    g0: Float[Array, ""]
    s_cross: Float[Array, ""]
    s_end: Float[Array, ""]
    result: RESULTS
    successful: Bool[Array, ""]

    @property
    def status(self) -> Int[Array, ""]:
        """The integer status code (0 success, 1 stagnation point, 2 loss of stretch, 3
        integration failed); prefer `result`."""
        return _status_of_result(self.result)

    @property
    def success(self) -> Bool[Array, ""]:
        """Deprecated alias of `successful`."""
        warnings.warn("HomeostasisSolution.success is deprecated; use .successful.",
                      DeprecationWarning, stacklevel=3)
        return self.successful


def _parameter_checks(k, rho, mu, n_star, n0, sigma_w):
    """`(failed, message)` pairs for the admissible parameters of (4.53)-(4.58)."""
    g0 = _g0(mu, n_star, n0)
    return [
        (jnp.logical_not(k >= 0.0), "need k >= 0 (foundation stiffness)"),
        (jnp.logical_not(rho > 0.0), "need rho > 0 (foundation remodelling rate)"),
        (jnp.logical_not(mu >= 0.0), "need mu >= 0 (feedback strength)"),
        (jnp.logical_not(sigma_w > 0.0), "need sigma_w > 0 (Wnt width)"),
        (jnp.logical_not(1.0 + n0 > 0.0), "need 1 + n0 > 0 (positive elastic stretch at s = 0)"),
        (
            jnp.logical_not(g0 > 0.0),
            "need g(0) = W(0) + mu (n0 - n*) H(n* - n0) > 0, i.e. n0 > n* - 1/mu "
            "(the left inequality of (4.58)); v'(0) = -g(0) must be < 0",
        ),
        (jnp.logical_not(jnp.isfinite(k + rho + mu + n_star + n0 + sigma_w)), "non-finite input"),
    ]


def _check_parameters(k, rho, mu, n_star, n0, sigma_w):
    """ValueError for concrete bad parameters (`eqx.error_if` in the caller's trace otherwise)."""
    if not _is_concrete(k, rho, mu, n_star, n0, sigma_w):
        return
    checks = _parameter_checks(k, rho, mu, n_star, n0, sigma_w)
    values = dict(k=k, rho=rho, mu=mu, n_star=n_star, n0=n0, sigma_w=sigma_w)
    for failed, message in checks:
        if bool(jnp.any(failed)):
            got = ", ".join(f"{name} = {np.asarray(x)}" for name, x in values.items())
            if "g(0)" in message:
                got += f"; g(0) = {np.asarray(_g0(mu, n_star, n0))}"
                got += f", n* - 1/mu = {np.asarray(n_star - 1.0 / mu)}"
            raise ValueError(f"solve_homeostasis: {message}; got {got}")


def solve_homeostasis(
    k: ArrayLike,
    rho: ArrayLike,
    mu: ArrayLike,
    n_star: ArrayLike,
    n0: ArrayLike,
    sigma_w: ArrayLike = 0.16,
    num: int = 201,
    *,
    s: Float[ArrayLike, " grid"] | None = None,
    s0: float = 5e-4,
    rtol: float = 1e-11,
    atol: float = 1e-12,
    max_steps: int = 16384,
    v_tol: float = 1e-6,
    throw: bool = True,
) -> HomeostasisSolution:
    """Solve the homeostasis system (4.53)-(4.57) on `s in [0, 1]`.

    Series start (`homeostasis_series`, plus the growth exponent) at `s = s0`, then diffrax
    `Dopri8` with a PID step-size controller (`rtol`, `atol`), saving on the grid `s` (any
    non-decreasing array in `[0, 1]`; default `linspace(0, 1, num)`; points `<= s0` take the
    series values, which are exact to `O(s0^5)`), split at the point where `n` crosses `n*` (the
    kink of `g`, see the module docstring). Differentiable in all array arguments (reverse mode
    through diffrax's default checkpointed adjoint) and `vmap`-able; `num`, `s0`, tolerances,
    `max_steps`, `v_tol` and `throw` are static.

    The solution is physically consistent only while `1 + n > 0` and `v < 0` (material flows
    towards `s = 1`, where it is sloughed). For weak foundations the growth `g` turns negative
    far from the base and `v` tends to 0 at a stagnation point inside `(0, 1)` (together with
    `p = s`; e.g. `k = 50, rho = 35` with the defaults `mu = 10, n* = -0.5, n0 = -0.55`, at
    `s ~ 0.33`): the solve stops once `-v <= v_tol s` (a diffrax `Event`) with status 1 instead
    of creeping into the singularity of `p' = -rho (s - p)/v` and reports
    `result = RESULTS.stagnation_point` (see [`jaxrod.RESULTS`][]).

    Errors: bad parameters (`rho <= 0`, `k < 0`, `mu < 0`, `sigma_w <= 0`, `1 + n0 <= 0`, or
    `g(0) = 1 + mu (n0 - n*) H(n* - n0) <= 0`, i.e. `n0 <= n* - 1/mu`, the left side of (4.58))
    raise a `ValueError` naming the condition (under `jit`/`vmap`/`grad`: an `eqx.error_if`
    runtime error with `throw=True`; with `throw=False` the solve reports
    `result = RESULTS.invalid_parameters` with NaN outputs, and the checks add no host callback
    to the caller's program, which JAX's persistent compilation cache could not store). `n0 >=
    n*` (feedback off at the base, outside the right side of (4.58)) is allowed: then
    `g(0) = 1` and `g''(0) = W''(0) < 0`. With `throw=True` (default) a failed solve
    raises a [`jaxrod.SolverError`][] naming the failed condition and where it happened (its
    `partial` is the [`jaxrod.HomeostasisSolution`][], valid up to `s_end`); with `throw=False`
    (needed under `vmap` when some solves may fail) the outcome is reported in `result` /
    `successful`.
    """
    params = tuple(_f(x) for x in (k, rho, mu, n_star, n0, sigma_w))
    _check_parameters(*params)
    invalid = None
    if not _is_concrete(*params):
        if throw:
            # Inside the user's own jit/vmap/grad: the checks become runtime errors there (the
            # compiled core `_solve` holds no callbacks, so it stays cacheable).
            k = params[0]
            for failed, message in _parameter_checks(*params):
                k = eqx.error_if(k, failed, f"solve_homeostasis: {message}")
            params = (k,) + params[1:]
        else:
            # Reported, not raised: no host callback in the caller's program either (so a
            # fit's jitted residuals and Jacobian stay cacheable). The solve runs at valid
            # stand-in parameters and its outputs are NaN.
            invalid = jnp.zeros((), bool)
            for failed, _ in _parameter_checks(*params):
                invalid = invalid | jnp.any(failed)
            params = tuple(jnp.where(invalid, stand_in, x)
                           for x, stand_in in zip(params, _STAND_IN, strict=True))
    s0 = float(s0)
    if not 0.0 < s0 < 0.01:
        raise ValueError(f"solve_homeostasis: need 0 < s0 < 0.01, got s0 = {s0}")
    if s is None:
        num = int(num)
        if num < 2:
            raise ValueError(f"solve_homeostasis: need num >= 2, got num = {num}")
        grid = jnp.linspace(0.0, 1.0, num)
    else:
        grid = _f(s)
        if grid.ndim != 1 or grid.shape[0] < 1:
            raise ValueError(f"solve_homeostasis: s must be a non-empty 1D grid, got {grid.shape}")
        if _is_concrete(grid):
            g_np = np.asarray(grid)
            if not (np.all(np.diff(g_np) >= 0.0) and g_np[0] >= 0.0 and g_np[-1] <= 1.0):
                raise ValueError("solve_homeostasis: s must be non-decreasing within [0, 1]")
        else:  # in the caller's trace, as the parameter checks (`_solve` has no callbacks)
            bad = jnp.any(jnp.diff(grid) < 0.0) | (grid[0] < 0.0) | (grid[-1] > 1.0)
            if throw:
                grid = eqx.error_if(grid, bad,
                                    "solve_homeostasis: s must be non-decreasing within [0, 1]")
            else:
                invalid = bad if invalid is None else invalid | bad
                grid = jnp.where(bad, jnp.linspace(0.0, 1.0, grid.shape[0]), grid)
    sol = _solve(
        *params,
        grid,
        s0=s0,
        rtol=float(rtol),
        atol=float(atol),
        max_steps=int(max_steps),
        v_tol=float(v_tol),
    )
    if invalid is not None:
        sol = _invalidated(sol, invalid)
    if throw:
        sol = _raise_on_failure(sol)
    return sol


# Parameters inside the domain of (4.53)-(4.57) at which a traced solve with bad parameters runs
# (`throw=False`) before its outputs are replaced by NaN: k, rho, mu, n*, n0, sigma_W.
_STAND_IN = (1.0, 1.0, 0.0, 0.0, 0.0, 0.16)


def _invalidated(sol: HomeostasisSolution, invalid) -> HomeostasisSolution:
    """`sol` with NaN outputs and `result = RESULTS.invalid_parameters` where `invalid`."""
    nan = lambda x: jnp.where(invalid, jnp.nan, x)
    fields = ("n", "p", "v", "g", "growth_exponent", "y1", "g0", "s_cross", "s_end")
    sol = eqx.tree_at(lambda t: [getattr(t, f) for f in fields], sol,
                      [nan(getattr(sol, f)) for f in fields])
    result = RESULTS.where(invalid, RESULTS.invalid_parameters, sol.result)
    return eqx.tree_at(lambda t: (t.result, t.successful), sol,
                       (result, sol.successful & jnp.logical_not(invalid)))


def _raise_on_failure(sol: HomeostasisSolution) -> HomeostasisSolution:
    detail = ""
    if _is_concrete(sol.s_end, sol.k, sol.rho, sol.mu, sol.n_star, sol.n0):
        detail = (
            f" (stopped at s = {float(np.max(sol.s_end)):.6g}; k = {np.asarray(sol.k)}, "
            f"rho = {np.asarray(sol.rho)}, mu = {np.asarray(sol.mu)}, "
            f"n* = {np.asarray(sol.n_star)}, n0 = {np.asarray(sol.n0)})"
        )
    return raise_if_failed(sol, sol.result, where="solve_homeostasis", detail=detail)


def _bad_state(y, s, v_tol):
    return (y[2] >= -v_tol * s) | (1.0 + y[0] <= 0.0) | jnp.logical_not(jnp.all(jnp.isfinite(y)))


def _inconsistent(t, y, args, **kwargs):
    """Terminating event: stagnation (`-v <= v_tol s`), loss of stretch (`1 + n <= 0`) or a
    non-finite state."""
    return _bad_state(y, t, args[7])


def _crossing(t, y, args, **kwargs):
    """Continuous event: `n - n*` changes sign (the kink of the threshold law); only while the
    feedback is on."""
    return jnp.where(args[5] > 0.0, y[0] - args[3], 1.0)


def _phase_rhs(s, y, args):
    """(4.53)-(4.55) and `I' = (g(0) - g)/v`, with the switch `H(n* - n)` frozen to `args[5]`
    (smooth within a phase); `args = (k, rho, mu, n*, sigma_w, switch, g0, v_tol)`."""
    k, rho, mu, n_star, sigma_w, switch, g0, _ = args
    n, p, v = y[0], y[1], y[2]
    q = s - p
    g = wnt(s, sigma_w) + mu * (n - n_star) * switch
    return jnp.stack([k * q, -rho * q / v, -g + v * k * q / (1.0 + n), (g0 - g) / v])


def _status_of(result, bad_event, y):
    ok = result == diffrax.RESULTS.successful
    finite = jnp.all(jnp.isfinite(y))
    code = jnp.where(bad_event & finite, jnp.where(1.0 + y[0] <= 0.0, 2, 1), 3)
    return jnp.where(ok, 0, code).astype(jnp.int32)


def _locate_crossing(s_e, y_e, args, s_lo, iterations=8):
    """The crossing `n(s_c) = n*` inside the step that ended at `s_e` (past it, state `y_e`):
    Newton's method on `n(s) - n*`, each iterate's state by one `Dopri8` step of the phase's
    own (smooth) dynamics back from `s_e`, with `n' = k (s - p)`.

    Written here rather than as diffrax's event root finder (optimistix's Newton with its
    implicit adjoint), whose derivative solves with lineax, which compiles its checks on those
    solves as host callbacks: a differentiated solve would not be cacheable. The fixed number
    of iterations is differentiated directly; Newton converges quadratically from within one
    integrator step, so the derivative of the last iterate is the implicit one."""
    solver, term = diffrax.Dopri8(), diffrax.ODETerm(_phase_rhs)

    def state_at(s):
        st = solver.init(term, s_e, s, y_e, args)
        return solver.step(term, s_e, s, y_e, args, st, made_jump=False)[0]

    def newton(_, s):
        y = state_at(s)
        slope = args[0] * (s - y[1])
        step = jnp.where(slope != 0.0, (y[0] - args[3]) / jnp.where(slope != 0.0, slope, 1.0),
                         0.0)
        return jnp.clip(s - step, s_lo, s_e)

    s = jax.lax.fori_loop(0, iterations, newton, s_e)
    return s, state_at(s)


@cached_jit  # static: the keyword options (Python values)
@checks_as_nan()  # diffrax's own `saveat` checks: the caller checked `s` (clipped per phase here)
def _solve(k, rho, mu, n_star, n0, sigma_w, ts, *, s0, rtol, atol, max_steps, v_tol):
    # The threshold switch H(n* - n) is piecewise constant in s: n' = k (s - p) > 0 while p < s,
    # so n crosses n* at most once (upwards, feedback on -> off). Phase 1 integrates from the
    # series start with the switch frozen at its value at s = 0 until n = n* (located by a root
    # finder) or s = 1; phase 2 continues from the crossing with the feedback off. Each phase is
    # smooth, so both the solution and its reverse-mode derivative keep the integrator's
    # accuracy (integrating straight through the kink costs ~1e-5 relative in gradients).
    y0 = _series_state(s0, k, rho, mu, n_star, n0, sigma_w)
    h0 = heaviside(n_star - n0)
    g0 = _g0(mu, n_star, n0)
    vt = jnp.asarray(v_tol)
    controller = diffrax.PIDController(rtol=rtol, atol=atol)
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
        args=(k, rho, mu, n_star, sigma_w, h0, g0, vt),
        saveat=diffrax.SaveAt(
            subs=[diffrax.SubSaveAt(ts=jnp.clip(ts, s0, 1.0)), diffrax.SubSaveAt(t1=True)]
        ),
        event=diffrax.Event([_crossing, _inconsistent]),
        **common,
    )
    crossed = sol1.event_mask[0] & (h0 > 0.0)
    y_e1 = sol1.ys[1][-1]
    status1 = jnp.where(crossed, 0, _status_of(sol1.result, sol1.event_mask[1], y_e1))
    s_e1 = sol1.ts[1][-1]
    args1 = (k, rho, mu, n_star, sigma_w, h0, g0, vt)
    # Without a crossing the location runs on the series start (s0, y0), where it stays (its
    # bracket is [s0, s0]): a finite zero-length step, so no NaN reaches a derivative.
    s_loc, y_loc = _locate_crossing(jnp.where(crossed, s_e1, s0),
                                    jnp.where(crossed, y_e1, y0), args1, s0)
    s_c = jnp.where(crossed, s_loc, 1.0)
    y_c = jnp.where(crossed, y_loc, y0)
    # Phase 2 (a zero-length solve at s = 1 when there is no crossing).
    sol2 = diffrax.diffeqsolve(
        t0=s_c,
        dt0=None,
        y0=y_c,
        args=(k, rho, mu, n_star, sigma_w, jnp.zeros_like(h0), g0, vt),
        saveat=diffrax.SaveAt(
            subs=[diffrax.SubSaveAt(ts=jnp.clip(ts, s_c, 1.0)), diffrax.SubSaveAt(t1=True)]
        ),
        event=diffrax.Event(_inconsistent),
        **common,
    )
    y_e2 = sol2.ys[1][-1]
    status2 = _status_of(sol2.result, sol2.event_mask, y_e2)
    status = jnp.where(status1 != 0, status1, jnp.where(crossed, status2, 0)).astype(jnp.int32)
    s_end = jnp.where(status1 != 0, s_e1, jnp.where(crossed, sol2.ts[1][-1], s_e1))
    s_end = jnp.where(status == 0, 1.0, s_end)
    y1 = jnp.where(crossed, y_e2, y_e1)
    y1 = jnp.where(status == 0, y1, jnp.inf)
    ys = jnp.where((crossed & (ts > s_c))[:, None], sol2.ys[0], sol1.ys[0])
    near = ts <= s0
    ys = jnp.where(
        near[:, None], _series_state(jnp.where(near, ts, 0.0), k, rho, mu, n_star, n0, sigma_w), ys
    )
    n, p, v, i = ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3]
    g = homeostasis_growth(ts, n, mu, n_star, sigma_w)
    return HomeostasisSolution(
        s=ts,
        n=n,
        p=p,
        v=v,
        g=g,
        growth_exponent=i,
        y1=y1,
        k=k,
        rho=rho,
        mu=mu,
        n_star=n_star,
        n0=n0,
        sigma_w=sigma_w,
        g0=g0,
        s_cross=jnp.where(crossed, s_c, jnp.nan),
        s_end=s_end,
        result=_result_of(status),
        successful=status == 0,
    )


def is_bimodal(result: HomeostasisSolution) -> Bool[Array, ""]:
    """Whether `g` has a local minimum at `s = 0` on the grid (`g(s_1) > g(0)`), Fig. 4.13.

    Numerical counterpart of `bimodality_condition` (decided from the first grid interval, where
    `g(s) - g(0) ~ g''(0) s^2 / 2`). Profiles that are maximal away from the base without a
    local minimum at `s = 0` (the thesis's exception `k = 600, rho = 45`) are not counted; see
    `HomeostasisMap.bimodal` for that classification.
    """
    return result.g[1] > result.g[0]


def bimodality_threshold(mu, n_star, n0, rho, sigma_w=0.16):
    """Critical stiffness `k_c` of (4.60)-(4.61): `g''(0) > 0` (bimodal) iff `k > k_c`.

    Near `s = 0`, `g''(0) = W''(0) + mu H(n* - n0) n''(0)` with
    `n''(0) = k (1 - p'(0)) = k g0 / (rho + g0)` (4.59), so

        k_c = -W''(0) / (mu H(n* - n0)) * (rho / g0 + 1),   W''(0) = -2 / sigma_W^2,
        g0 = g(0) = W(0) + mu (n0 - n*) H(n* - n0).

    With the feedback on at the base (`n0 < n*`) this is the thesis's (4.61)
    `2 / (sigma_W^2 mu) * (rho / (1 + mu (n0 - n*)) + 1)`: the analytic phase boundary `k(rho)`
    of Fig. 4.13. If `n0 >= n*` the feedback is off at the base, `g''(0) = W''(0) < 0` and
    `k_c = inf`. Needs `g0 > 0`, i.e. (4.58) `n* - 1/mu < n0`.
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
    """The constant sloughing rate in homeostasis (4.76): `mu_dot = -v(1) / (1 + n(1))`.

    Equal to `int_0^1 g(s) / (1 + n(s)) ds`, since `(v / (1 + n))' = -g / (1 + n)` by (4.53)-(4.55)
    and `v(0) = 0`. Uses the state at `s = 1` (`result.y1`), whatever the grid; `inf` if the
    solve failed.
    """
    return -result.y1[2] / (1.0 + result.y1[0])


# ---------------------------------------------------------------------------------------------
# Growth, sloughing boundary and material points in homeostasis (4.62)-(4.77), Fig. 4.17
# ---------------------------------------------------------------------------------------------


def homeostasis_gamma0(result: HomeostasisSolution) -> Float[Array, ""]:
    """The growth constant `gamma0` fixed by `L_mu(0) = 1` (4.77).

    `gamma0 = int_0^1 e^{-I(s)} / (1 + n(s)) ds = -v(1) e^{-I(1)} / (g(0) (1 + n(1)))`, the
    closed form of the integral (see the module docstring), from the state at `s = 1`.
    """
    n1, v1, i1 = result.y1[0], result.y1[2], result.y1[3]
    return -v1 * jnp.exp(-i1) / (result.g0 * (1.0 + n1))


def _gamma0_or(result, gamma0):
    return homeostasis_gamma0(result) if gamma0 is None else _f(gamma0)


def growth_stretch(
    result: HomeostasisSolution, t: ArrayLike, gamma0: ArrayLike | None = None
) -> Float[Array, "*t num"]:
    """Growth `gamma(s, t) = gamma0 exp(g(0) t + int_0^s (g(0) - g)/v ds')` (4.68) on the grid.

    `t` may be an array (the result has shape `t.shape + (num,)`); `gamma0` defaults to
    `homeostasis_gamma0(result)` (`L_mu(0) = 1`). The integrand's limit `g''(0) s/(2 g(0))` at
    `s -> 0` is built into `result.growth_exponent`.
    """
    t = _f(t)[..., None]
    return _gamma0_or(result, gamma0) * jnp.exp(result.g0 * t + result.growth_exponent)


def material_label(
    result: HomeostasisSolution, t: ArrayLike, gamma0: ArrayLike | None = None
) -> Float[Array, "*t num"]:
    """The Lagrangian label `S0(s, t) = int_0^s ds' / ((1 + n) gamma(s', t))` on the grid.

    Closed form `-v(s) e^{-I(s)} e^{-g(0) t} / (g(0) (1 + n(s)) gamma0)` (module docstring):
    increasing in `s`, `0` at `s = 0`, and `L_mu(t)` at `s = 1`. Shape `t.shape + (num,)`.
    """
    t = _f(t)[..., None]
    f = -result.v * jnp.exp(-result.growth_exponent) / (result.g0 * (1.0 + result.n))
    return f * jnp.exp(-result.g0 * t) / _gamma0_or(result, gamma0)


def sloughing_boundary(
    result: HomeostasisSolution, t: ArrayLike, gamma0: ArrayLike | None = None
) -> Float[Array, "*t"]:
    """The sloughing boundary `L_mu(t) = int_0^1 ds / ((1 + n) gamma(s, t))` (4.72).

    Equals `homeostasis_gamma0(result) / gamma0 * e^{-g(0) t}`: with the default `gamma0`
    (`L_mu(0) = 1`) exactly `e^{-g(0) t}`, the exponential decay of (4.72)-(4.73).
    """
    t = _f(t)
    return homeostasis_gamma0(result) / _gamma0_or(result, gamma0) * jnp.exp(-result.g0 * t)


def material_positions(
    result: HomeostasisSolution, labels: Float[ArrayLike, " m"], t: Float[ArrayLike, " nt"]
) -> Float[Array, "nt m"]:
    """Current positions `s(S0, t)` of the material points with labels `S0` (Fig. 4.17).

    Inverts the increasing map `s -> S0(s, t)` of `material_label` (with `L_mu(0) = 1`, so the
    labels `S0 in [0, 1]` are the initial positions' Lagrangian coordinates at `t = 0`):
    `S0(s, t) = F(s) e^{-g(0) t}`, so `s = F^{-1}(S0 e^{g(0) t})`. `F` is interpolated by
    piecewise cubic Hermite polynomials on the solution's grid, with the exact slopes
    `F' = e^{-I} / ((1 + n) gamma0)`, and each cubic is inverted by Newton's method (error
    `O(h^4)` for grid spacing `h`; use a fine grid, e.g. `num = 401`). The grid must span
    `[0, 1]` and the solve must have succeeded. A point is sloughed once `S0 > L_mu(t)`
    (`S0 e^{g(0) t} > 1`): its position is then `nan`. Returns shape `(len(t), len(labels))`.
    """
    labels, t = _f(labels), _f(t)
    if labels.ndim != 1 or t.ndim != 1:
        raise ValueError("material_positions: labels and t must be 1D arrays")
    if _is_concrete(result.s, result.successful):
        if not bool(result.successful):
            raise ValueError(
                f"material_positions: the homeostasis solve failed ({RESULTS[result.result]})"
            )
        if float(result.s[0]) != 0.0 or float(result.s[-1]) != 1.0:
            raise ValueError("material_positions: the solution grid must span [0, 1]")
    gamma0 = homeostasis_gamma0(result)
    f = material_label(result, 0.0)
    df = jnp.exp(-result.growth_exponent) / ((1.0 + result.n) * gamma0)
    target = labels[None, :] * jnp.exp(result.g0 * t)[:, None]
    s = result.s
    j = jnp.clip(jnp.searchsorted(f, target) - 1, 0, s.shape[0] - 2)
    h = s[j + 1] - s[j]
    f0, f1, d0, d1 = f[j], f[j + 1], df[j] * h, df[j + 1] * h

    def hermite(x):
        return hermite_cell(x, f0, f1, d0, d1)

    x = jnp.clip((target - f0) / jnp.where(f1 > f0, f1 - f0, 1.0), 0.0, 1.0)
    for _ in range(8):
        val, der = hermite(x)
        x = jnp.clip(x - (val - target) / der, 0.0, 1.0)
    pos = s[j] + x * h
    return jnp.where(target <= f[-1] * (1.0 + 1e-14), pos, jnp.nan)


# ---------------------------------------------------------------------------------------------
# The (k, rho) phase diagram, Fig. 4.13
# ---------------------------------------------------------------------------------------------

# Dormand-Prince 5(4) tableau (FSAL).
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_DP_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0)
_DP_B4 = (5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40)
_DP_E = tuple(b - b4 for b, b4 in zip(_DP_B, _DP_B4, strict=True))


def _dormand_prince_step(rhs, s, y, h):
    """One Dormand-Prince 5(4) step of `y' = rhs(s, y)` from `(s, y)` with step `h`: returns
    the fifth-order solution and the embedded error estimate `(y5, err)`.

    Shared by the homeostasis integrators ([`jaxrod.homeostasis_map`][]'s points and
    [`jaxrod.solve_homeostasis_2d`][]), which step inside their own `lax.while_loop` (they
    clip steps to a grid and to the threshold kink, which diffrax's `diffeqsolve` does not
    offer per step). The stages are unrolled: a `lax.fori_loop` over them traces the
    right-hand side once instead of seven times, but its per-iteration overhead made a 2D
    solve 3.4x slower to run (0.24 s against 0.07 s warm) for a 40 % shorter compile."""
    ks = [rhs(s, y)]
    for i in range(1, 7):
        yi = y + h * sum(a * kk for a, kk in zip(_DP_A[i], ks, strict=False))
        ks.append(rhs(s + _DP_C[i] * h, yi))
    y5 = y + h * sum(b * kk for b, kk in zip(_DP_B, ks, strict=True))
    err = h * sum(e * kk for e, kk in zip(_DP_E, ks, strict=True))
    return y5, err


def _map_point(k, rho, mu, n_star, n0, sigma_w, ts, s0, rtol, atol, v_tol, max_steps):
    """One point of the map: adaptive Dormand-Prince 5(4) from the series start, with steps
    clipped to land on the grid `ts` (no interpolation) and the stopping rules of
    `solve_homeostasis`. The threshold switch `H(n* - n)` is frozen within a step; a step over
    which `n` crosses `n*` is rejected and retried to end just past the crossing (secant
    estimate, overshoot `<= 1e-10` in `s`), after which the switch flips, so each step sees a
    smooth right-hand side (as in the two phases of `solve_homeostasis`). Returns
    `(status, states (n, p, v) on ts, shape (num, 3))`."""

    def rhs(s, y, sw):
        n, p, v = y[0], y[1], y[2]
        q = s - p
        g = wnt(s, sigma_w) + mu * (n - n_star) * sw
        return jnp.stack([k * q, -rho * q / v, -g + v * k * q / (1.0 + n)])

    y0 = jnp.stack(homeostasis_series(s0, k, rho, mu, n_star, n0, sigma_w))
    near = ts <= s0
    series = jnp.stack(
        homeostasis_series(jnp.where(near, ts, 0.0), k, rho, mu, n_star, n0, sigma_w), axis=-1
    )
    out = jnp.where(near[:, None], series, jnp.inf)
    j0 = jnp.sum(near).astype(jnp.int32)
    num = ts.shape[0]
    eps_s = 1e-10

    def cond(c):
        s, y, sw, h, j, out, status, it = c
        return (j < num) & (status == 0)

    def body(c):
        s, y, sw, h, j, out, status, it = c
        target = ts[jnp.minimum(j, num - 1)]
        gap = target - s
        clipped = h >= gap
        he = jnp.where(clipped, gap, h)
        y5, err = _dormand_prince_step(lambda t, x: rhs(t, x, sw), s, y, he)
        scale = atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y5))
        errn = jnp.sqrt(jnp.mean((err / scale) ** 2))
        finite = jnp.all(jnp.isfinite(y5)) & jnp.isfinite(errn)
        accept = (errn <= 1.0) & finite
        fac = jnp.where(
            finite, jnp.clip(0.9 * jnp.where(errn > 0, errn, 1e-10) ** -0.2, 0.2, 5.0), 0.2
        )
        h_new = he * fac
        # the kink: n crossing n* upwards while the feedback is on
        crossing = accept & (sw > 0.0) & (y5[0] > n_star)
        theta = jnp.clip((n_star - y[0]) / jnp.where(crossing, y5[0] - y[0], 1.0), 0.0, 1.0)
        overshoot = (1.0 - theta) * he
        retry = crossing & (overshoot > eps_s)
        accept = accept & jnp.logical_not(retry)
        h_new = jnp.where(retry, theta * he + 0.5 * eps_s, h_new)
        sw_new = jnp.where(accept & crossing, 0.0, sw)
        s_new = jnp.where(accept, jnp.where(clipped, target, s + he), s)
        y_new = jnp.where(accept, y5, y)
        land = accept & clipped
        out = jnp.where(land, out.at[j].set(y5), out)
        j_new = jnp.where(land, j + 1, j)
        h_new = jnp.where(land, jnp.maximum(h, h_new), h_new)
        bad = accept & ((y5[2] >= -v_tol * s_new) | (1.0 + y5[0] <= 0.0))
        stuck = (it + 1 >= max_steps) | (h_new < 1e-14)
        status = jnp.where(bad, jnp.where(1.0 + y5[0] <= 0.0, 2, 1), jnp.where(stuck, 3, 0)).astype(
            jnp.int32
        )
        return s_new, y_new, sw_new, h_new, j_new, out, status, it + 1

    c0 = (
        jnp.asarray(s0),
        y0,
        heaviside(n_star - n0),
        jnp.asarray(0.1 * s0),
        j0,
        out,
        jnp.asarray(0, jnp.int32),
        jnp.asarray(0, jnp.int32),
    )
    _, _, _, _, _, out, status, _ = jax.lax.while_loop(cond, body, c0)
    return status, out


class HomeostasisMap(eqx.Module):
    """The `(k, rho)` phase diagram of homeostatic growth profiles (Figs. 4.13, 4.16).

    Grid fields have shape `(len(k), len(rho))` (index `[i, j]` is `k[i], rho[j]`):

    - `result` (a [`jaxrod.RESULTS`][] item per point) and `successful` (`status`, the
      integer codes, and `success` remain as deprecated aliases);
    - `bimodal`: the numerical classification of Fig. 4.13, `g` maximal away from the base
      (`classify_profile` code 2 on the grid `s`): this includes profiles with a local maximum
      at `s = 0` but a higher maximum further up (the thesis's exception, `k = 600, rho = 45`);
    - `local_min_at_base`: `g(s_1) > g(0)` on the first grid interval (`is_bimodal`), the
      numerical counterpart of the inequality;
    - `predicted`: the inequality (4.60)-(4.61), `k > boundary_k(rho)`;
    - `n1 = n(1)`, `v1_abs = |v(1)|` (Fig. 4.16), `slough_rate = -v(1)/(1 + n(1))`, `s_gmax`
      (where `g` is maximal) and `g_max`; `nan` where the solve failed;
    - `g`: the profiles `g(s)` on the grid `s`, shape `(len(k), len(rho), num)`.

    `boundary_k` is the analytic boundary `k_c(rho)` of (4.61) on the `rho` values.
    """

    k: Float[Array, " nk"]
    rho: Float[Array, " nr"]
    s: Float[Array, " num"]
    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    n0: Float[Array, ""]
    sigma_w: Float[Array, ""]
    result: RESULTS
    successful: Bool[Array, "nk nr"]
    bimodal: Bool[Array, "nk nr"]
    local_min_at_base: Bool[Array, "nk nr"]
    predicted: Bool[Array, "nk nr"]
    n1: Float[Array, "nk nr"]
    v1_abs: Float[Array, "nk nr"]
    slough_rate: Float[Array, "nk nr"]
    s_gmax: Float[Array, "nk nr"]
    g_max: Float[Array, "nk nr"]
    g: Float[Array, "nk nr num"]
    boundary_k: Float[Array, " nr"]

    @property
    def status(self) -> Int[Array, "nk nr"]:
        """The integer status codes (see `HomeostasisSolution.status`); prefer `result`."""
        return _status_of_result(self.result)

    @property
    def success(self) -> Bool[Array, "nk nr"]:
        """Deprecated alias of `successful`."""
        warnings.warn("HomeostasisMap.success is deprecated; use .successful.",
                      DeprecationWarning, stacklevel=3)
        return self.successful


@cached_jit  # static: the keyword options
def _map_batch(k, rho, mu, n_star, n0, sigma_w, *, num, s0, rtol, atol, v_tol, max_steps):
    ts = jnp.linspace(0.0, 1.0, num)

    def point(kk, rr):
        status, ys = _map_point(
            kk, rr, mu, n_star, n0, sigma_w, ts, s0, rtol, atol, v_tol, max_steps
        )
        n, v = ys[:, 0], ys[:, 2]
        g = homeostasis_growth(ts, n, mu, n_star, sigma_w)
        ok = status == 0
        tol = 1e-10 * jnp.max(jnp.abs(g))
        gmax = jnp.max(g)
        nan = jnp.nan
        return dict(
            status=status,
            successful=ok,
            bimodal=ok & (g[0] < gmax - tol),
            local_min_at_base=ok & (g[1] > g[0]),
            predicted=bimodality_condition(kk, rr, mu, n_star, n0, sigma_w),
            n1=jnp.where(ok, n[-1], nan),
            v1_abs=jnp.where(ok, jnp.abs(v[-1]), nan),
            slough_rate=jnp.where(ok, -v[-1] / (1.0 + n[-1]), nan),
            s_gmax=jnp.where(ok, ts[jnp.argmax(g)], nan),
            g_max=jnp.where(ok, gmax, nan),
            g=jnp.where(ok, g, nan),
        )

    return map_batches(point, k, rho)


def homeostasis_map(
    k_values: Float[ArrayLike, " nk"],
    rho_values: Float[ArrayLike, " nr"],
    *,
    mu: ArrayLike = 10.0,
    n_star: ArrayLike = -0.5,
    n0: ArrayLike = -0.55,
    sigma_w: ArrayLike = 0.16,
    num: int = 101,
    s0: float = 5e-4,
    rtol: float = 1e-9,
    atol: float = 1e-11,
    v_tol: float = 1e-6,
    max_steps: int = 20000,
) -> HomeostasisMap:
    """Solve (4.53)-(4.57) on the grid `k_values x rho_values` and classify (Fig. 4.13).

    One batched call (tiles of 16 points, spread over `jax.devices()`) over the flattened grid of
    a dedicated integrator (adaptive Dormand-Prince
    5(4) from the series start, steps landing on `linspace(0, 1, num)`, live threshold switch,
    the stopping rules of `solve_homeostasis`): diffrax under `vmap` pays for its general
    machinery on every step of the slowest lane, and stiff lanes (`rho / |v|` large near a
    stagnation point) take ~10^3 steps. Agrees with `solve_homeostasis` to ~1e-8 at the default
    tolerances. See
    `HomeostasisMap` for the outputs; not differentiable (use `solve_homeostasis` for gradients).
    Raises `ValueError` on bad parameters, naming the condition (as `solve_homeostasis`).
    """
    ks, rs = _f(k_values), _f(rho_values)
    if ks.ndim != 1 or rs.ndim != 1 or ks.size == 0 or rs.size == 0:
        raise ValueError("homeostasis_map: k_values and rho_values must be non-empty 1D arrays")
    if int(num) < 3:
        raise ValueError(f"homeostasis_map: need num >= 3, got {num}")
    mu, n_star, n0, sigma_w = _f(mu), _f(n_star), _f(n0), _f(sigma_w)
    kk, rr = jnp.meshgrid(ks, rs, indexing="ij")
    kk, rr = kk.ravel(), rr.ravel()
    _check_parameters(kk, rr, mu, n_star, n0, sigma_w)
    total = kk.shape[0]
    out = _map_batch(
        kk,
        rr,
        mu,
        n_star,
        n0,
        sigma_w,
        num=int(num),
        s0=float(s0),
        rtol=float(rtol),
        atol=float(atol),
        v_tol=float(v_tol),
        max_steps=int(max_steps),
    )
    shape = (ks.shape[0], rs.shape[0])
    out = {name: x[:total].reshape(shape + x.shape[1:]) for name, x in out.items()}
    out["result"] = _result_of(out.pop("status"))
    return HomeostasisMap(
        k=ks,
        rho=rs,
        s=jnp.linspace(0.0, 1.0, int(num)),
        mu=mu,
        n_star=n_star,
        n0=n0,
        sigma_w=sigma_w,
        boundary_k=bimodality_threshold(mu, n_star, n0, rs, sigma_w),
        **out,
    )
