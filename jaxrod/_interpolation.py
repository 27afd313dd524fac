"""Fields on the state grid of a rod (mesh nodes and interval midpoints of `[0, 1]`):
cumulative integrals and smooth interpolation."""

import jax.numpy as jnp

from ._bvp.solution import hermite_evaluate
from ._custom_types import Array, Float

__all__ = ["cumulative_integral", "smooth_interp"]


def smooth_interp(x, grid: Float[Array, " points"], values: Float[Array, "points ..."]):
    """C^1 interpolation of `values` on the uniform `grid` at `x`: the cubic Hermite
    interpolant with finite-difference slopes (second order at the ends), third-order
    accurate.

    Linear interpolation would put kinks in the mechanics wherever a collocation point of a
    moving (sloughing) domain crosses a grid point, and the adaptive time stepper would
    crawl through each of them.
    """
    flat = values.reshape(values.shape[0], -1)
    if flat.shape[1] == 0:
        return jnp.zeros(jnp.shape(x) + values.shape[1:], values.dtype)
    slopes = _slopes(flat, grid[1] - grid[0])
    out = hermite_evaluate(grid, flat, slopes, x)
    return out.reshape(jnp.shape(x) + values.shape[1:])


def _slopes(flat, dh):
    inner = (flat[2:] - flat[:-2]) / (2 * dh)
    first = (-3 * flat[0] + 4 * flat[1] - flat[2]) / (2 * dh)
    last = (3 * flat[-1] - 4 * flat[-2] + flat[-3]) / (2 * dh)
    return jnp.concatenate([first[None], inner, last[None]], axis=0)


def cumulative_integral(values: Float[Array, " points"]) -> Float[Array, " points"]:
    """`C(S0) = int_0^S0 f` at the points of a uniform grid of `[0, 1]`, the exact integral of
    the [`smooth_interp`][] interpolant (so that, e.g., the length `int gamma` is exactly the
    arc length of the rod the mechanics solves for): per cell,
    `dh (f_i + f_{i+1}) / 2 + dh^2 (f'_i - f'_{i+1}) / 12`."""
    dh = 1.0 / (values.shape[0] - 1)
    d = _slopes(values, dh)
    cells = 0.5 * dh * (values[:-1] + values[1:]) + dh**2 / 12 * (d[:-1] - d[1:])
    return jnp.concatenate([jnp.zeros((1,), values.dtype), jnp.cumsum(cells)])


def _hermite(grid, c, dc, x):
    """`C(x)` from the cubic Hermite interpolant of values `c` and slopes `dc` on `grid`."""
    return hermite_evaluate(grid, c[:, None], dc[:, None], x)[..., 0]
