"""Mechanochemical growth of a straight 1D rod (thesis Chapter 4, (4.11)-(4.23)).

Contents:

- the Wnt profile `W(s) = exp(-(s / sigma_W)^2)` (4.12);
- the growth laws `gamma_dot / gamma = G(W, n)` as small `eqx.Module`s: Wnt only (4.11),
  ever-present feedback (4.14) and threshold feedback (4.23);
- closed-form solutions in the infinitely stiff foundation limit `k -> inf` (4.13)-(4.28), where
  `s = S0` and `n = 1/gamma - 1`, used as test oracles;
- `classify_profile`, the three-way classification of an incremental-growth profile used in the
  (k, mu) sweeps of Figs. 4.11-4.12.

Everything is a pure JAX function of float64 arrays and can be `jit`ted, `vmap`ped and
differentiated.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float, Int
from .._misc import as_float as _f

__all__ = [
    "PROFILE_CLASSES",
    "AbstractGrowthLaw",
    "EverPresentFeedback",
    "ThresholdFeedback",
    "WntGrowth",
    "classify_profile",
    "heaviside",
    "incremental_growth",
    "profile_class_name",
    "rigid_growth",
    "rigid_growth_everpresent",
    "rigid_growth_threshold",
    "wnt",
]


def wnt(s: ArrayLike, sigma_w: ArrayLike = 0.16) -> Float[Array, "..."]:
    """The Wnt signal `W(s) = exp(-(s / sigma_W)^2)` (4.12), maximal (= 1) at the base `s = 0`."""
    s = _f(s)
    return jnp.exp(-((s / sigma_w) ** 2))


def heaviside(x: ArrayLike) -> Float[Array, "..."]:
    """The exact Heaviside step `H(x)`: 1 for `x > 0`, 0 for `x <= 0` (float64).

    In the threshold law (4.23) it multiplies `mu (n - n*)`, which vanishes at `n = n*`, so the
    value chosen at `x = 0` does not matter: the growth rate is continuous, only its derivative
    with respect to `n` jumps.
    """
    return jnp.where(_f(x) > 0.0, 1.0, 0.0)


class AbstractGrowthLaw(eqx.Module):
    """A mechanochemical growth law of the straight (1D) rod, `gamma_dot / gamma = G(W, n)`
    (thesis (4.10)). The Chapter 3 rod's laws derive from [`jaxrod.AbstractGrowthLaw2D`][].

    Subclasses implement `rate(w, n)`: the incremental growth rate at Wnt level `w` and rod
    stress `n`.
    """

    @abc.abstractmethod
    def rate(self, w: ArrayLike, n: ArrayLike) -> Float[Array, "..."]:
        """The incremental growth `gamma_dot / gamma` at Wnt level `w` and stress `n`."""


class WntGrowth(AbstractGrowthLaw):
    """Purely chemical growth `gamma_dot / gamma = W(s)` (4.11); independent of the stress."""

    def rate(self, w, n):
        return _f(w) + 0.0 * _f(n)


class EverPresentFeedback(AbstractGrowthLaw):
    """Ever-present mechanical feedback `gamma_dot / gamma = W(s) + mu (n - n*)` (4.14).

    `mu` is the stress sensitivity and `n* < 0` the homeostatic stress.
    """

    mu: Float[Array, ""]
    n_star: Float[Array, ""]

    def __init__(self, mu: ArrayLike, n_star: ArrayLike):
        self.mu = _f(mu)
        self.n_star = _f(n_star)

    def rate(self, w, n):
        return _f(w) + self.mu * (_f(n) - self.n_star)


class ThresholdFeedback(AbstractGrowthLaw):
    """Threshold mechanical feedback `gamma_dot / gamma = W(s) + mu (n - n*) H(n* - n)` (4.23).

    Feedback acts only in relative compression (`n < n*`), where it slows growth. With
    `smoothing=None` (default) `H` is the exact Heaviside step; with `smoothing = eps > 0` it is
    replaced by the logistic switch `H(x) ~ 1 / (1 + exp(-x / eps))`, which makes the rate
    smooth in `n` (handy for gradient-based fitting; the exact law is recovered as `eps -> 0`).
    """

    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    smoothing: float | None = eqx.field(static=True)

    def __init__(self, mu: ArrayLike, n_star: ArrayLike, smoothing: float | None = None):
        self.mu = _f(mu)
        self.n_star = _f(n_star)
        if smoothing is not None and not smoothing > 0:
            raise ValueError(f"smoothing must be positive or None, got {smoothing}")
        self.smoothing = None if smoothing is None else float(smoothing)

    def switch(self, n: ArrayLike) -> Float[Array, "..."]:
        """`H(n* - n)`: exact, or logistic of width `smoothing`."""
        x = self.n_star - _f(n)
        if self.smoothing is None:
            return heaviside(x)
        return jax.nn.sigmoid(x / self.smoothing)

    def rate(self, w, n):
        n = _f(n)
        return _f(w) + self.mu * (n - self.n_star) * self.switch(n)


# ---------------------------------------------------------------------------------------------
# Infinitely stiff foundation, k -> inf (4.13)-(4.28)
# ---------------------------------------------------------------------------------------------


def _phi1(x: Float[Array, "..."]) -> Float[Array, "..."]:
    """`expm1(x) / x`, equal to 1 at `x = 0`; safe (no 0/0) in value and in gradient."""
    small = jnp.abs(x) < 1e-8
    x_safe = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 + x / 2.0 + x * x / 6.0, jnp.expm1(x_safe) / x_safe)


def _linear_growth(tau, gamma_start, lam, mu):
    """Solution of `gamma_dot = mu + lam gamma`, `gamma(0) = gamma_start`, at time `tau`.

    `gamma = gamma_start e^{lam tau} + mu tau (e^{lam tau} - 1) / (lam tau)`; the second term is
    written with `expm1` so that `lam = 0` (where `gamma = gamma_start + mu tau`) is exact.
    """
    return gamma_start * jnp.exp(lam * tau) + mu * tau * _phi1(lam * tau)


def rigid_growth_everpresent(
    t: ArrayLike, w: ArrayLike, mu: ArrayLike, n_star: ArrayLike
) -> Float[Array, "..."]:
    """Growth `gamma(S0, t)` for the ever-present law (4.14) with `k -> inf` (4.15)-(4.16).

    With `s = S0`, `n = 1/gamma - 1` (4.13) and `w = W(S0)`, the law becomes the linear ODE
    `gamma_dot = mu + (w - mu (1 + n*)) gamma` (4.15), `gamma(0) = 1`, whose solution is

        gamma = e^{lam t} + mu (e^{lam t} - 1) / lam,     lam = w - mu (1 + n*),

    i.e. (4.16) `gamma = (mu + (mu n* - w) e^{lam t}) / (mu (1 + n*) - w)`. The `lam = 0` case is
    handled with `expm1` (no division by zero). Broadcasts over all arguments.
    """
    t, w, mu, n_star = _f(t), _f(w), _f(mu), _f(n_star)
    lam = w - mu * (1.0 + n_star)
    return _linear_growth(t, 1.0, lam, mu)


def _threshold_time(w, n_star):
    """`t* = (1/w) log(1/(1 + n*))` (4.25), clipped at 0 (feedback on from the start if n* >= 0).

    `w = 0` gives `t* = inf` (never reached).
    """
    w_pos = w > 0.0
    w_safe = jnp.where(w_pos, w, 1.0)
    t_star = jnp.where(w_pos, -jnp.log1p(n_star) / w_safe, jnp.inf)
    return jnp.maximum(t_star, 0.0)


def rigid_growth_threshold(
    t: ArrayLike, w: ArrayLike, mu: ArrayLike, n_star: ArrayLike
) -> Float[Array, "..."]:
    """Growth `gamma(S0, t)` for the threshold law (4.23) with `k -> inf` (4.24)-(4.28).

    Starting from `gamma = 1`, `n = 0 > n*` (for `n* < 0`) the feedback is off and
    `gamma = e^{w t}` until `n = 1/gamma - 1` reaches `n*`, at `t* = (1/w) log(1/(1 + n*))`
    (4.25). Afterwards `n < n*` for all time (the feedback drives `n` towards `n* - w / mu`) and
    `gamma` solves the linear ODE of the ever-present law (4.15) from `gamma(t*) = 1/(1 + n*)`:

        gamma = gamma* e^{lam tau} + mu (e^{lam tau} - 1) / lam,   tau = t - t*,
        lam = w - mu (1 + n*),  gamma* = 1/(1 + n*).

    For `n* >= 0` the feedback is on from `t = 0` (`t* = 0`, `gamma* = 1`). Broadcasts.
    """
    t, w, mu, n_star = _f(t), _f(w), _f(mu), _f(n_star)
    lam = w - mu * (1.0 + n_star)
    t_star = _threshold_time(w, n_star)
    before = t <= t_star
    t_before = jnp.where(before, t, 0.0)
    # gamma(t*) = e^{w t*} = 1/(1 + n*) when t* > 0, and 1 when t* = 0.
    t_star_finite = jnp.where(jnp.isfinite(t_star), t_star, 0.0)
    gamma_star = jnp.exp(w * t_star_finite)
    tau = jnp.where(before, 0.0, t - t_star_finite)
    return jnp.where(before, jnp.exp(w * t_before), _linear_growth(tau, gamma_star, lam, mu))


def rigid_growth(law: AbstractGrowthLaw, t: ArrayLike, w: ArrayLike) -> Float[Array, "..."]:
    """Closed-form `gamma(S0, t)` with `k -> inf` for `law` (4.13)-(4.28), `w = W(S0)`.

    Wnt only (4.11): `gamma = e^{w t}`. Ever-present (4.14): `rigid_growth_everpresent`.
    Threshold (4.23) with the exact Heaviside: `rigid_growth_threshold`. The smoothed threshold
    law has no closed form (raises `NotImplementedError`).
    """
    if isinstance(law, WntGrowth):
        return jnp.exp(_f(w) * _f(t))
    if isinstance(law, EverPresentFeedback):
        return rigid_growth_everpresent(t, w, law.mu, law.n_star)
    if isinstance(law, ThresholdFeedback):
        if law.smoothing is not None:
            raise NotImplementedError("no closed form for the smoothed threshold law")
        return rigid_growth_threshold(t, w, law.mu, law.n_star)
    raise NotImplementedError(f"no closed form for {type(law).__name__}")


def incremental_growth(law: AbstractGrowthLaw, t: ArrayLike, w: ArrayLike) -> Float[Array, "..."]:
    """Incremental growth `gamma_dot / gamma` with `k -> inf`: `law.rate(w, 1/gamma - 1)`.

    `gamma` is the closed form `rigid_growth(law, t, w)` and `n = 1/gamma - 1` (4.13); for the
    ever-present law this is (4.17).
    """
    gamma = rigid_growth(law, t, w)
    return law.rate(w, 1.0 / gamma - 1.0)


# ---------------------------------------------------------------------------------------------
# Classification of incremental-growth profiles (Figs. 4.11-4.12)
# ---------------------------------------------------------------------------------------------

PROFILE_CLASSES = ("wnt_driven_monotone", "non_monotone_max_at_base", "maximal_away_from_base")
"""Names of the codes returned by `classify_profile`, indexed by code."""


def classify_profile(
    s: Float[ArrayLike, " grid"], g: Float[ArrayLike, " grid"], rtol: float = 1e-10
) -> Int[Array, ""]:
    """Classify an incremental-growth profile `g(s)` sampled on an increasing grid `s`.

    Returns an int32 code, an index into `PROFILE_CLASSES` (thesis Section 4.3, Figs. 4.11-4.12):

    - `0`, `wnt_driven_monotone`: maximal at the base `s = s[0]` and monotone non-increasing;
    - `1`, `non_monotone_max_at_base`: maximal at the base, but increasing somewhere;
    - `2`, `maximal_away_from_base`: the maximum is attained away from the base (this includes
      the bimodal profiles of the threshold law).

    Comparisons use the tolerance `rtol * max|g|`, so round-off ripples of a flat or monotone
    profile do not count. `s` only fixes the orientation (it must increase); jit-able.
    """
    g = _f(g)
    del s
    tol = rtol * jnp.max(jnp.abs(g))
    max_at_base = g[0] >= jnp.max(g) - tol
    monotone = jnp.all(jnp.diff(g) <= tol)
    return jnp.where(max_at_base, jnp.where(monotone, 0, 1), 2).astype(jnp.int32)


def profile_class_name(code: int | Int[ArrayLike, ""]) -> str:
    """The name in `PROFILE_CLASSES` of a code returned by `classify_profile` (not jit-able)."""
    return PROFILE_CLASSES[int(code)]
