"""The time-dependent growing 1D rod of thesis chapter 4 (thesis Sections 4.2-4.3).

On the material coordinate `S0 in [0, 1]` the unknowns are the current position `s` and the
stress `n`; the slow states are the growth stretch `gamma(S0, t)` and the foundation
attachments `p(S0, t)`:

    s' = (1 + n) gamma,    n' = k (1 + n) gamma (s - p),    s(0) = 0,  s(1) = 1,     (4.7)-(4.9)
    p_dot = rho (s - p),   p(S0, 0) = S0,
    gamma_dot = gamma G(W, n),  gamma(S0, 0) = 1,                                  (4.10)

with one of the growth laws of [`jaxrod._growth1d`] (`WntGrowth` (4.11), `EverPresentFeedback`
(4.14), `ThresholdFeedback` (4.23)) and the Wnt signal `W = exp(-(x / sigma_W)^2)` (4.12)
evaluated at the current position `x = s(S0, t)` (Eulerian, the thesis's choice) or at the
material point `x = S0` (Lagrangian variant).

Discretisation: the mechanics is solved by [`jaxrod.LobattoIIIA`][] collocation on a mesh of
`num_intervals` intervals, `S0 = (j / N)^grading` (uniform by default). The slow states live on
the `2 num_intervals + 1` mesh nodes and interval midpoints, which are exactly the
points where the collocation evaluates the vector field, so the BVP sees them without
interpolation error (linear interpolation is used in between, only for the error estimate).
Their rates use the collocation cubic at the midpoints. The time integration is
[`jaxrod.evolve`][] (diffrax).
"""

import math
from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution
from .._custom_types import Array, ArrayLike, Float, Int
from .._evolution.quasistatic import AbstractQuasiStaticModel, QuasiStaticSolution, evolve
from .._misc import as_float as _f, frame_flag, frame_name, is_concrete as _concrete
from .laws import (
    PROFILE_CLASSES,
    AbstractGrowthLaw,
    EverPresentFeedback,
    ThresholdFeedback,
    WntGrowth,
    classify_profile,
    heaviside,
    wnt,
)

__all__ = [
    "LAW_KINDS",
    "Grow1DResult",
    "Grow1DState",
    "GrowingRod1D",
    "Rod1DMechanics",
    "grow1d",
    "make_growth_law",
]

"""Where the Wnt signal is evaluated: at the current position `s` or the material point `S0`."""

LAW_KINDS = ("wnt", "everpresent", "threshold")
"""Growth-law names accepted by `make_growth_law` (and the CLI)."""


def make_growth_law(
    kind: str, mu: ArrayLike = 10.0, n_star: ArrayLike = -0.4, smoothing: float | None = None
) -> AbstractGrowthLaw:
    """A growth law by name: `"wnt"` (4.11), `"everpresent"` (4.14) or `"threshold"` (4.23).

    `mu` is the feedback strength and `n_star` the homeostatic stress (ignored by `"wnt"`);
    `smoothing = eps > 0` replaces the threshold law's exact Heaviside by a logistic switch of
    width `eps` (see `ThresholdFeedback`).
    """
    if kind == "wnt":
        return WntGrowth()
    if kind == "everpresent":
        return EverPresentFeedback(mu, n_star)
    if kind == "threshold":
        return ThresholdFeedback(mu, n_star, smoothing=smoothing)
    raise ValueError(f"unknown growth law {kind!r}; expected one of {LAW_KINDS}")


class _FeedbackLaw(AbstractGrowthLaw):
    """`W + mu (n - n*) (a + b H(n* - n))`: the three laws of `_growth1d` in one pytree shape.

    `(a, b) = (0, 0)` is `WntGrowth`, `(1, 0)` `EverPresentFeedback`, `(0, 1)`
    `ThresholdFeedback`; `eps > 0` is the logistic smoothing of `H`, `eps = 0` the exact step.
    `grow1d` converts the built-in laws to this form so that switching between them (or their
    parameters) reuses one compiled simulation; the rates are identical.
    """

    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    a: Float[Array, ""]
    b: Float[Array, ""]
    eps: Float[Array, ""]

    def rate(self, w, n):
        n = _f(n)
        x = self.n_star - n
        eps_safe = jnp.where(self.eps > 0, self.eps, 1.0)
        switch = jnp.where(self.eps > 0, jax.nn.sigmoid(x / eps_safe), heaviside(x))
        return _f(w) + self.mu * (n - self.n_star) * (self.a + self.b * switch)


def _canonical(law: AbstractGrowthLaw) -> AbstractGrowthLaw:
    if isinstance(law, WntGrowth):
        return _FeedbackLaw(_f(0.0), _f(0.0), _f(0.0), _f(0.0), _f(0.0))
    if isinstance(law, EverPresentFeedback):
        return _FeedbackLaw(law.mu, law.n_star, _f(1.0), _f(0.0), _f(0.0))
    if isinstance(law, ThresholdFeedback):
        eps = 0.0 if law.smoothing is None else law.smoothing
        return _FeedbackLaw(law.mu, law.n_star, _f(0.0), _f(1.0), _f(eps))
    return law


class Grow1DState(eqx.Module):
    """Slow state of the 1D rod on the state grid: `gamma` and `p`, each `(2 N + 1,)`."""

    gamma: Float[Array, " points"]
    p: Float[Array, " points"]


class Rod1DMechanics(AbstractBVP):
    """Quasi-static force balance (4.8)-(4.9) at a given `gamma(S0)`, `p(S0)`.

    State `z = (s, n)` on `u = S0 in [0, 1]`; `gamma`, `p` are sampled on `grid` and linearly
    interpolated; boundary conditions `s(0) = 0`, `s(1) = 1` (4.7).
    """

    grid: Float[Array, " points"]
    gamma: Float[Array, " points"]
    p: Float[Array, " points"]
    k: Float[Array, ""]

    def vector_field(self, u, z, q, args):
        s, n = z[0], z[1]
        g = jnp.interp(u, self.grid, self.gamma)
        p = jnp.interp(u, self.grid, self.p)
        ds = (1.0 + n) * g
        return jnp.stack([ds, self.k * ds * (s - p)])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0] - 1.0])


class GrowingRod1D(AbstractQuasiStaticModel):
    """The chapter 4 growing rod as an [`jaxrod.AbstractQuasiStaticModel`][].

    **Fields:** `law` (an `AbstractGrowthLaw`), foundation stiffness `k >= 0`, remodelling rate
    `rho > 0`, Wnt width `sigma_w > 0`, `eulerian` (`1.0`: `W` at the current position `s`,
    `0.0`: at the material point `S0`; the same flag as the Chapter 3 laws), mesh
    `grading >= 1` (0-d float64 arrays; switching frame or grading does not recompile) and
    `num_intervals` (static). The constructor takes `frame="eulerian"` / `"lagrangian"`.
    """

    law: AbstractGrowthLaw
    k: Float[Array, ""]
    rho: Float[Array, ""]
    sigma_w: Float[Array, ""]
    eulerian: Float[Array, ""]
    grading: Float[Array, ""]
    num_intervals: int = eqx.field(static=True)

    def __init__(self, law, k=1000.0, rho=10.0, sigma_w=0.16, num_intervals=32,
                 frame="eulerian", grading=1.0):
        if not isinstance(law, AbstractGrowthLaw):
            raise ValueError(f"law must be an AbstractGrowthLaw, got {type(law).__name__}")
        eulerian = frame_flag(frame)
        if int(num_intervals) != num_intervals or int(num_intervals) < 2:
            raise ValueError(f"num_intervals must be an integer >= 2, got {num_intervals!r}")
        if _concrete(grading) and not (math.isfinite(float(grading)) and float(grading) >= 1):
            raise ValueError(f"grading must be finite and >= 1, got {float(grading)}")
        self.law = law
        self.k, self.rho, self.sigma_w = _f(k), _f(rho), _f(sigma_w)
        self.eulerian = eulerian
        self.grading = _f(grading)
        self.num_intervals = int(num_intervals)

    @property
    def frame(self) -> str:
        """`"eulerian"` or `"lagrangian"` (`"traced"` under a transform)."""
        return frame_name(self.eulerian)

    @property
    def mesh(self) -> Float[Array, " nodes"]:
        """The collocation mesh `S0 = (j / N)^grading`, `j = 0 .. N` (uniform for
        `grading = 1`; `grading > 1` clusters nodes at the base, where a boundary layer of
        width ~ `1 / sqrt(k)` forms at large `k`)."""
        return jnp.linspace(0.0, 1.0, self.num_intervals + 1) ** self.grading

    @property
    def grid(self) -> Float[Array, " points"]:
        """The state grid: the mesh nodes and the interval midpoints, `(2 N + 1,)`."""
        mesh = self.mesh
        mid = 0.5 * (mesh[1:] + mesh[:-1])
        return jnp.concatenate([jnp.stack([mesh[:-1], mid], axis=1).reshape(-1), mesh[-1:]])

    def initial_state(self) -> Grow1DState:
        """`gamma = 1`, `p = S0` (the unstressed rod)."""
        grid = self.grid
        return Grow1DState(gamma=jnp.ones_like(grid), p=grid)

    def mechanics(self, t, state):
        return Rod1DMechanics(self.grid, state.gamma, state.p, self.k)

    def guess(self, t, state):
        """The `k = 0` solution: `s = int_0^S0 gamma / int_0^1 gamma`, `n = 1 / int gamma - 1`.

        Exact at `t = 0`; with `warm_start="predict"` (default) it is used only there.
        """
        grid, g = self.grid, state.gamma
        cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(0.5 * (g[1:] + g[:-1]) * jnp.diff(grid))])
        total = cum[-1]
        s = (cum / total)[::2]
        n = jnp.full_like(s, 1.0 / total - 1.0)
        return Guess(self.mesh, jnp.stack([s, n], axis=1))

    def profiles(self, state, solution: Solution):
        """`(s, n)` on the state grid from the collocation cubic."""
        z = solution.evaluate(self.grid)
        return z[:, 0], z[:, 1]

    def incremental_growth(self, state, solution: Solution) -> Float[Array, " points"]:
        """`gamma_dot / gamma = G(W, n)` on the state grid."""
        s, n = self.profiles(state, solution)
        x = s + (1.0 - self.eulerian) * (self.grid - s)
        return self.law.rate(wnt(x, self.sigma_w), n)

    def rates(self, t, state, solution):
        s, _ = self.profiles(state, solution)
        g = self.incremental_growth(state, solution)
        return Grow1DState(gamma=state.gamma * g, p=self.rho * (s - state.p))

    def admissible(self, t, state, solution):
        """The elastic stretch `1 + n` must stay positive (on the whole state grid)."""
        _, n = self.profiles(state, solution)
        return jnp.all(1.0 + n > 0.0)

    def check(self, state):
        gamma = eqx.error_if(
            state.gamma,
            ~(self.k >= 0) | ~jnp.isfinite(self.k),
            "grow1d: the foundation stiffness k must be finite and >= 0.",
        )
        gamma = eqx.error_if(
            gamma, ~(self.rho > 0) | ~jnp.isfinite(self.rho),
            "grow1d: the remodelling rate rho must be finite and > 0.",
        )
        gamma = eqx.error_if(
            gamma, ~(self.sigma_w > 0), "grow1d: the Wnt width sigma_W must be > 0."
        )
        return Grow1DState(gamma=gamma, p=state.p)


class Grow1DResult(eqx.Module):
    """Output of [`jaxrod.grow1d`][].

    **Attributes** (`points = 2 num_intervals + 1` state-grid points `S0`):

    - `ts`: save times `(saves,)`; `S0`: the state grid `(points,)`.
    - `gamma`, `p`, `s`, `n`: profiles at the save times, `(saves, points)`.
    - `incremental_growth`: `gamma_dot / gamma` at the save times, `(saves, points)`; the final
      one, as a function of the final `s[-1]`, is the profile that is classified.
    - `regime`: `classify_profile` code of the final profile (int32; names in
      `PROFILE_CLASSES`); `s_argmax`: the position `s` of its maximum.
    - `law`: the growth law used (built-in laws in a common internal form, same rates).
    - `successful`, `evolution`: the outcome, and the underlying
      [`jaxrod.QuasiStaticSolution`][] (statistics, result codes, BVP solutions).
    """

    ts: Float[Array, " saves"]
    S0: Float[Array, " points"]
    gamma: Float[Array, "saves points"]
    p: Float[Array, "saves points"]
    s: Float[Array, "saves points"]
    n: Float[Array, "saves points"]
    incremental_growth: Float[Array, "saves points"]
    regime: Int[Array, ""]
    s_argmax: Float[Array, ""]
    law: AbstractGrowthLaw
    evolution: QuasiStaticSolution

    @property
    def successful(self):
        """Whether the evolution succeeded (every BVP converged, integrator finished)."""
        return self.evolution.successful

    @property
    def regime_name(self) -> str:
        """The name of `regime` in `PROFILE_CLASSES` (not jit-able)."""
        return PROFILE_CLASSES[int(self.regime)]


def grow1d(
    law: AbstractGrowthLaw,
    *,
    k: ArrayLike = 1000.0,
    rho: ArrayLike = 10.0,
    sigma_w: ArrayLike = 0.16,
    t1: ArrayLike = 5.0,
    saveat_times: Float[ArrayLike, " saves"] | None = None,
    num_saves: int = 6,
    num_intervals: int = 32,
    grading: ArrayLike = 1.0,
    frame: Literal["eulerian", "lagrangian"] = "eulerian",
    method: Literal["tsit5", "bosh3", "euler"] = "tsit5",
    dt: float | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_steps: int = 4096,
    warm_start: Literal["predict", "fixed"] = "predict",
    classify_rtol: float = 1e-3,
    progress=None,
    throw: bool = True,
) -> Grow1DResult:
    """Simulate the growing 1D rod (thesis Sections 4.2-4.3) from `t = 0` to `t1`.

    **Arguments:**

    - `law`: the growth law (`WntGrowth`, `EverPresentFeedback(mu, n_star)`,
      `ThresholdFeedback(mu, n_star, smoothing=None)`; see `make_growth_law`). The threshold
      law's Heaviside is exact unless it was built with `smoothing = eps > 0`.
    - `k`, `rho`, `sigma_w`: foundation stiffness (>= 0), remodelling rate (> 0), Wnt width.
      Defaults `k = 1000`, `rho = 10`, `sigma_W = 0.16` (thesis section 4.3).
    - `t1`: final time (> 0, default 5).
    - `saveat_times`: save times in `[0, t1]`; default `num_saves` equally spaced times from 0
      to `t1`.
    - `num_intervals`: collocation intervals in `S0` (the states live on `2 num_intervals + 1`
      points).
    - `grading`: mesh grading `>= 1`; the collocation nodes are `S0 = (j / N)^grading`
      (default 1: uniform). At large `k` the stress has a boundary layer of width
      `~ 1 / sqrt(k)` at the base, where the growth profile is classified; `grading = 2`
      resolves it with few intervals (see `growth_sweep`).
    - `frame`: `"eulerian"` (default; `W` at the current position `s`) or `"lagrangian"`
      (`W` at `S0`).
    - `method`: `"tsit5"` (default) or `"bosh3"` adaptive with a PID controller (`rtol`,
      `atol`), or `"euler"`: forward Euler with constant step `dt` (default 0.05, the thesis's
      scheme).
    - `classify_rtol`: relative tolerance of `classify_profile` for the final profile
      (default `1e-3`: rises smaller than 0.1% of `max |gamma_dot / gamma|`, e.g. the
      negligible ones where the Wnt signal has already decayed, do not count as
      non-monotone; the thesis classified by eye).
    - `max_steps`, `warm_start`, `progress`, `throw`: passed to [`jaxrod.evolve`][].

    Note that forward Euler with `dt = 0.05` is unstable for strong feedback (the feedback
    relaxes `gamma` at a rate ~ `mu (1 + n*)`, so Euler needs `dt < 2 / (mu (1 + n*))`) and
    for stiff foundations at large compression (`k = 1e4`, `t > 3`); the adaptive methods have
    no such problem and are usually cheaper.

    **Returns:** a [`jaxrod.Grow1DResult`][].

    Every float argument may be a JAX array (no recompilation for new values; `vmap`-able with
    `throw=False`) and the result is differentiable with respect to `k`, `rho`, `sigma_w`, `t1`
    and the law's parameters. Bad values raise `ValueError` (or, inside `jit`/`vmap`, a runtime
    error) saying what is allowed.
    """
    frame_flag(frame)
    if method not in ("tsit5", "bosh3", "euler"):
        raise ValueError(f"method must be 'tsit5', 'bosh3' or 'euler', got {method!r}")
    for name, value, ok, allowed in (
        ("k", k, lambda v: v >= 0, ">= 0"),
        ("rho", rho, lambda v: v > 0, "> 0"),
        ("sigma_w", sigma_w, lambda v: v > 0, "> 0"),
        ("t1", t1, lambda v: v > 0, "> 0"),
    ):
        if _concrete(value):
            v = float(value)
            if not (ok(v) and math.isfinite(v)):
                raise ValueError(f"grow1d: {name} must be finite and {allowed}, got {v}")
    law_mu = getattr(law, "mu", None)
    if law_mu is not None and _concrete(law_mu) and not float(law_mu) >= 0:
        raise ValueError(f"grow1d: the feedback strength mu must be >= 0, got {float(law_mu)}")
    if not isinstance(num_saves, int) or num_saves < 1:
        raise ValueError(f"num_saves must be a positive integer, got {num_saves!r}")
    model = GrowingRod1D(_canonical(law), k, rho, sigma_w, num_intervals, frame, grading)
    t1 = _f(t1)
    if saveat_times is None:
        saves = t1 * jnp.linspace(0.0, 1.0, num_saves)
    else:
        saves = _f(saveat_times)
        if saves.ndim != 1 or saves.shape[0] < 1:
            raise ValueError(f"saveat_times must be a 1-D array of times, got shape {saves.shape}")
    if method == "euler":
        dt = 0.05 if dt is None else dt
        solver = diffrax.Euler()
    else:
        solver = diffrax.Tsit5() if method == "tsit5" else diffrax.Bosh3()
    evo = evolve(
        model,
        model.initial_state(),
        0.0,
        t1,
        saveat=saves,
        solver=solver,
        dt0=dt,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        warm_start=warm_start,
        progress=progress,
        throw=throw,
    )
    return _summarise(model, evo, float(classify_rtol))


@eqx.filter_jit
def _summarise(model: GrowingRod1D, evo: QuasiStaticSolution, rtol: float) -> Grow1DResult:
    st = evo.states

    def one(state, sol):
        s, n = model.profiles(state, sol)
        return s, n, model.incremental_growth(state, sol)

    s, n, g = jax.vmap(one)(st, evo.mechanics)
    regime = classify_profile(s[-1], g[-1], rtol=rtol)
    s_argmax = s[-1][jnp.argmax(g[-1])]
    return Grow1DResult(
        ts=evo.ts,
        S0=model.grid,
        gamma=st.gamma,
        p=st.p,
        s=s,
        n=n,
        incremental_growth=g,
        regime=regime,
        s_argmax=s_argmax,
        law=model.law,
        evolution=evo,
    )
