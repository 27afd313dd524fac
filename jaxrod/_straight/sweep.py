"""Parameter sweeps of the growing 1D rod over `(k, mu)` and the phase diagrams of Figs. 4.11-4.12.

`growth_sweep` runs [`jaxrod.grow1d`][] for every point of a `(k, mu)` grid in one batched
(`jax.vmap`) call, sharded over the devices when there are several, and classifies the final
incremental-growth profile (`classify_profile`); [`jaxrod.plot_growth_phase_diagram`][] draws
the result like the thesis's Figs. 4.11 (ever-present feedback) and 4.12 (threshold feedback,
`n* = -0.4`).
"""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Bool, Float, Int
from .._misc import shard_batch
from .rod import LAW_KINDS, _canonical, grow1d, make_growth_law

__all__ = ["GrowthSweep", "default_k_values", "default_mu_values", "growth_sweep"]


def default_k_values(num: int = 24) -> Float[Array, " num"]:
    """Log grid of foundation stiffnesses `k` from 1 to 1e4 (Figs. 4.11-4.12)."""
    return jnp.logspace(0.0, 4.0, num)


def default_mu_values(num: int = 24) -> Float[Array, " num"]:
    """Log grid of feedback strengths `mu` from 0.1 to 100 (Figs. 4.11-4.12)."""
    return jnp.logspace(-1.0, 2.0, num)


class GrowthSweep(eqx.Module):
    """Output of [`jaxrod.growth_sweep`][]; grid axes are `(k, mu)`.

    **Attributes:** `law_kind`, `k_values (nk,)`, `mu_values (nmu,)`, `n_star`, `rho`,
    `sigma_w`, `t`; `regime (nk, nmu)` (int32 codes into `PROFILE_CLASSES`); `s`,
    `incremental_growth` `(nk, nmu, points)`: the final profile `gamma_dot / gamma` against
    the final position `s`;
    `s_argmax (nk, nmu)`: where it is maximal; `successful (nk, nmu)`: whether each simulation
    succeeded (failed points have regime `-1`).
    """

    law_kind: str = eqx.field(static=True)
    k_values: Float[Array, " nk"]
    mu_values: Float[Array, " nmu"]
    n_star: Float[Array, ""]
    rho: Float[Array, ""]
    sigma_w: Float[Array, ""]
    t: Float[Array, ""]
    regime: Int[Array, "nk nmu"]
    s: Float[Array, "nk nmu points"]
    incremental_growth: Float[Array, "nk nmu points"]
    s_argmax: Float[Array, "nk nmu"]
    successful: Bool[Array, "nk nmu"]


def growth_sweep(
    law_kind: Literal["everpresent", "threshold", "wnt"],
    k_values: Float[ArrayLike, " nk"] | None = None,
    mu_values: Float[ArrayLike, " nmu"] | None = None,
    *,
    t: ArrayLike = 5.0,
    n_star: ArrayLike = -0.4,
    rho: ArrayLike = 10.0,
    sigma_w: ArrayLike = 0.16,
    num_intervals: int = 32,
    grading: ArrayLike = 2.0,
    method: Literal["euler", "tsit5", "bosh3"] = "tsit5",
    dt: float = 0.05,
    rtol: float = 1e-7,
    atol: float = 1e-9,
    classify_rtol: float = 1e-3,
    smoothing: float | None = None,
    max_steps: int = 4096,
) -> GrowthSweep:
    """Simulate the rod to time `t` on the `(k, mu)` grid and classify the growth profiles.

    **Arguments:**

    - `law_kind`: `"everpresent"` (4.14), `"threshold"` (4.23) or `"wnt"` (4.11).
    - `k_values`, `mu_values`: 1-D positive grids (default: `default_k_values()` =
      `logspace(0, 4, 24)` and `default_mu_values()` = `logspace(-1, 2, 24)`).
    - `t`, `n_star`, `rho`, `sigma_w`: final time and model parameters (defaults of thesis
      Section 4.3: `t = 5`, `n* = -0.4`, `rho = 10`, `sigma_W = 0.16`).
    - `num_intervals`, `grading`, `method`, `dt`, `rtol`, `atol`, `classify_rtol`,
      `smoothing`, `max_steps`: numerics, passed to [`jaxrod.grow1d`][]. The defaults are
      chosen so that the classification is right (an under-resolved run classified the
      ever-present law as `maximal_away_from_base` at large `k`, `mu`, contradicting the
      thesis), for two reasons:

      - at large `mu` growth is nearly arrested by `t = 5` (`|g| ~ 1e-3`), and an ODE error
        `d gamma / gamma ~ rtol` appears in `g = W + mu (n - n*)` amplified to `~ mu rtol`
        (measured at `k = 1e4`, `mu = 100`: `g = 4.6e-3` at the top with `rtol = 1e-4`,
        `1.2e-4` with `1e-6`, `1.6e-7` with `1e-8`, against `g(0) = 7.8e-4`); `rtol = 1e-7`
        keeps this below 2% of `g(0)` for `mu <= 100`;
      - the stress has a boundary layer of width `~ 1 / sqrt(k)` at the base, which a uniform
        16- or 32-interval mesh does not resolve at `k = 1e4`: it produced a spurious maximum
        1.3% above `g(0)` at the first node (`s = 0.016`). The default mesh is graded,
        `S0 = (j / 32)^2` (first interval `1e-3`), which resolves it.

      The thesis's forward Euler with `dt = 0.05` (`method="euler"`) is unstable for
      `mu (1 + n*) dt > 2` (large `mu`) and for stiff foundations at large compression (it
      fails at `k = 1e4`, small `mu`).

    One jitted call: `jax.vmap` over the `k` values, `jax.lax.map` over the `mu` values (the
    step count of an adaptive solve grows with `mu`, and a batched solve runs as long as its
    slowest member, so batching points of equal `mu` wastes least). With several devices the
    `k` axis is sharded across them (`jax.sharding`, padded to a multiple of the device
    count). Returns a [`jaxrod.GrowthSweep`][].
    """
    if law_kind not in LAW_KINDS:
        raise ValueError(f"law_kind must be one of {LAW_KINDS}, got {law_kind!r}")
    ks = default_k_values() if k_values is None else jnp.asarray(k_values, float)
    mus = default_mu_values() if mu_values is None else jnp.asarray(mu_values, float)
    if ks.ndim != 1 or mus.ndim != 1 or ks.size == 0 or mus.size == 0:
        raise ValueError("k_values and mu_values must be non-empty 1-D arrays")
    if not (bool(jnp.all(ks >= 0)) and bool(jnp.all(mus >= 0))):
        raise ValueError("k_values and mu_values must be >= 0")
    t, n_star, rho, sigma_w = (jnp.asarray(x, float) for x in (t, n_star, rho, sigma_w))
    # Every law in one pytree shape (the `_FeedbackLaw` form of `grow1d`) with array
    # parameters: one compilation serves all laws, grids of the same size and parameter values.
    law = _canonical(make_growth_law(law_kind, 1.0, n_star, smoothing))

    (k_in,), size = shard_batch(ks, axis_name="grid")

    out = _run_sweep(
        law, k_in, mus, rho, sigma_w, t, jnp.asarray(grading, float),
        num_intervals=int(num_intervals), method=method,
        dt=jnp.asarray(dt, float) if method == "euler" else None, rtol=float(rtol),
        atol=float(atol), max_steps=int(max_steps), classify_rtol=float(classify_rtol),
    )
    # Outputs are (nmu, nk, ...): put k first.
    regime, s, g, s_arg, ok = (jnp.swapaxes(x, 0, 1)[:size] for x in out)
    return GrowthSweep(
        law_kind=law_kind, k_values=ks, mu_values=mus, n_star=n_star, rho=rho,
        sigma_w=sigma_w, t=t, regime=regime, s=s, incremental_growth=g, s_argmax=s_arg,
        successful=ok,
    )


@eqx.filter_jit
def _run_sweep(law, k_in, mus, rho, sigma_w, t, grading, *, num_intervals, method, dt, rtol, atol,
               max_steps, classify_rtol):
    """`jax.lax.map` over `mus` of a `jax.vmap` over `k_in`; outputs `(nmu, nk, ...)`."""

    def one(k, mu):
        r = grow1d(
            eqx.tree_at(lambda lw: lw.mu, law, mu), k=k, rho=rho, sigma_w=sigma_w, t1=t,
            num_saves=2, num_intervals=num_intervals, grading=grading, method=method, dt=dt,
            rtol=rtol, atol=atol, max_steps=max_steps, classify_rtol=classify_rtol, throw=False,
        )
        ok = r.successful
        return (jnp.where(ok, r.regime, -1), r.s[-1], r.incremental_growth[-1], r.s_argmax, ok)

    return jax.lax.map(lambda mu: jax.vmap(lambda k: one(k, mu))(k_in), mus)
