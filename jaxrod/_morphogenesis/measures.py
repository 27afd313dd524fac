"""Morphology and stress measures of the Chapter 3 growing rod (Fig. 3.6, (3.34)-(3.35),
(3.38)), for one equilibrium or as time series of a run."""

import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp.solution import Solution
from .._custom_types import Array, ArrayLike, Float
from .._evolution.quasistatic import QuasiStaticSolution, first_valid
from .._interpolation import smooth_interp
from .rod import NX, NY, THETA, GrowingRod2D, MorphoState, X, Y

__all__ = [
    "MorphoMeasures",
    "morpho_measures",
    "morpho_series",
    "shape_difference",
    "tracked_points",
]


class MorphoMeasures(eqx.Module):
    """Morphology measures (Fig. 3.6) and net stresses (3.34)-(3.35) of a solution (or, with
    a leading time axis, of a run).

    - `depth`: `D_a = -min y`; `peak`: `P_a = max y`;
    - `width`: `W_a = 2 (1/2 - x_v)`, `x_v` the smallest `x` on the left half
      (`u <= 1/2`) with a vertical tangent (`cos theta = 0`; the widest point of an omega
      shape, not its neck), or `1` if none;
    - `aspect`: `A_a = W_a / D_a`;
    - `net_axial_stress`: `n3_bar = |int n3 dS0|`, `n3 = n_x cos theta + n_y sin theta`;
    - `net_foundation_stress`: `sigma_bar = |int sigma dS0|` (both over the current domain);
    - `length`: the total current length `l`; `boundary`: the sloughing boundary `L_mu`.
    """

    depth: Float[Array, "..."]
    peak: Float[Array, "..."]
    width: Float[Array, "..."]
    aspect: Float[Array, "..."]
    net_axial_stress: Float[Array, "..."]
    net_foundation_stress: Float[Array, "..."]
    length: Float[Array, "..."]
    boundary: Float[Array, "..."]


def morpho_measures(model: GrowingRod2D, state: MorphoState, solution: Solution,
                    num: int = 1025) -> MorphoMeasures:
    """The [`jaxrod.MorphoMeasures`][] of one equilibrium `solution` at slow state `state`.

    Depth, peak and width are taken over `num` samples of the collocation cubic
    (differentiable); the net stresses by Simpson's rule on the state grid.
    """
    if int(num) < 3:
        raise ValueError(f"num must be >= 3, got {num}")
    solution = model.shape(state, solution)
    zs = solution.evaluate(model.samples(jnp.linspace(0.0, 1.0, int(num))))
    depth = -jnp.min(zs[:, Y])
    peak = jnp.max(zs[:, Y])
    left = solution.evaluate(model.samples(jnp.linspace(0.0, 0.5, int(num))))
    cth = jnp.cos(left[:, THETA])
    # Every vertical tangent (cos theta changes sign, either way), x by linear interpolation;
    # the width is taken at the smallest such x (the widest point of an omega-shaped
    # invagination, not its neck).
    cross = (cth[:-1] > 0) != (cth[1:] > 0)
    has = jnp.any(cross)
    c0, c1 = cth[:-1], cth[1:]
    frac = c0 / jnp.where(cross, c0 - c1, 1.0)
    xs = left[:-1, X] + frac * (left[1:, X] - left[:-1, X])
    xv = jnp.min(jnp.where(cross, xs, jnp.inf))
    width = jnp.where(has, 2.0 * (0.5 - jnp.where(has, xv, 0.5)), 1.0)
    lower, upper = model.domain(state)
    u = model.grid  # the same points, read as u in [0, 1] on the current domain
    z = solution.evaluate(u)
    s0 = lower + (upper - lower) * u
    fs = smooth_interp(s0, model.grid, state.foundation)
    n3 = z[:, NX] * jnp.cos(z[:, THETA]) + z[:, NY] * jnp.sin(z[:, THETA])
    sigma = jax.vmap(model.foundation.stress)(s0, z[:, :2], fs)
    return MorphoMeasures(
        depth=depth,
        peak=peak,
        width=width,
        aspect=width / depth,
        net_axial_stress=jnp.abs((upper - lower) * model._integral(n3)),
        net_foundation_stress=jnp.abs((upper - lower) * model._integral(sigma)),
        length=model.length(state),
        boundary=state.boundary,
    )


@eqx.filter_jit
def morpho_series(model: GrowingRod2D, evolution: QuasiStaticSolution,
                  num: int = 1025) -> MorphoMeasures:
    """[`jaxrod.morpho_measures`][] at every save time of a run (leading axis: time); NaN at
    save times the run did not reach."""
    valid = evolution.valid
    # Unreached save times (NaN) as the first reached one, masked below: finite inputs, so
    # that reverse mode sees no NaN.
    out = jax.vmap(lambda st, sol: morpho_measures(model, st, sol, num))(
        *first_valid((evolution.states, evolution.mechanics), valid)
    )
    return jax.tree_util.tree_map(lambda x: jnp.where(valid, x, jnp.nan), out)


def shape_difference(a: Solution, b: Solution, num: int = 401) -> Float[Array, ""]:
    """The shape-difference norm `N = || r_a - r_b ||_2` (3.38) of two equilibria on the same
    reference domain: `(int_0^1 |r_a(u) - r_b(u)|^2 du)^(1/2)` by the trapezoidal rule on
    `num` samples of the collocation cubics (e.g. `E_b(s)` against `E_b(S0)` at `t = 1`,
    Fig. 3.15)."""
    if int(num) < 3:
        raise ValueError(f"num must be >= 3, got {num}")
    u = jnp.linspace(0.0, 1.0, int(num))
    d = a.evaluate(u)[:, :2] - b.evaluate(u)[:, :2]
    sq = jnp.sum(d**2, axis=1)
    return jnp.sqrt(jnp.sum(0.5 * (sq[1:] + sq[:-1])) / (int(num) - 1))


def tracked_points(model: GrowingRod2D, result: "GrowResult",  # noqa: F821
                   s0: Float[ArrayLike, " points"]) -> Float[Array, "saves points 2"]:
    """Current positions `(x, y)` of the material points `s0` at every save time of a run
    (Fig. 3.16's migrating points); NaN once a point has been sloughed (it lies outside
    `[1 - L_mu, L_mu]`) or after the run ended."""
    s0 = jnp.atleast_1d(jnp.asarray(s0, jnp.float64))
    if s0.ndim != 1 or bool(jnp.any((s0 < 0) | (s0 > 1))):
        raise ValueError("s0 must be material points in [0, 1]")

    def at(state, sol):
        lower, upper = model.domain(state)
        u = (s0 - lower) / (upper - lower)
        r = model.shape(state, sol).evaluate(jnp.clip(u, 0.0, 1.0))[:, :2]
        inside = (u >= 0) & (u <= 1)
        return jnp.where(inside[:, None], r, jnp.nan)

    out = jax.vmap(at)(result.states, result.evolution.mechanics)
    return jnp.where(result.valid[:, None, None], out, jnp.nan)
