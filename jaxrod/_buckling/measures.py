"""Energies, stresses and shape measures of Chapter 2 rod solutions."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp.solution import Solution
from .._cache import cached_jit
from .._custom_types import Array, Float
from .._interpolation import hermite_cell, quintic_cell
from .rod import NX, NY, THETA, AbstractPlanarRod


class RodEnergies(eqx.Module):
    """Bending, stretching and foundation energies (A.51)-(A.57) of a rod solution."""

    bending: Float[Array, ""]
    stretching: Float[Array, ""]
    foundation: Float[Array, ""]

    @property
    def total(self):
        """Sum of the three energies."""
        return self.bending + self.stretching + self.foundation


def _simpson(rod: AbstractPlanarRod, sol: Solution, density):
    """`int_0^L0 density(S0, z) dS0` by Simpson's rule with Hermite midpoints (O(h^4))."""
    mesh = sol.mesh
    mid = 0.5 * (mesh[:-1] + mesh[1:])
    zm = sol.evaluate(mid)
    length = rod.length
    gn = jax.vmap(lambda u, z: density(length * u, z))(mesh, sol.values)
    gm = jax.vmap(lambda u, z: density(length * u, z))(mid, zm)
    h = jnp.diff(mesh)
    return length * jnp.sum(h * (gn[:-1] + 4 * gm + gn[1:]) / 6)


def _floats_as_arrays(tree):
    """Python floats in `tree` as 0-d arrays, so that a jitted measure traces them (one
    compilation for every value) rather than compiling again for each (`eqx.filter_jit`
    treats them as static)."""
    return jax.tree_util.tree_map(
        lambda x: np.asarray(x, np.float64) if type(x) is float else x, tree
    )


def energies(rod: AbstractPlanarRod, sol: Solution) -> RodEnergies:
    """Energies of a rod solution, each `int U gamma dS0` with (A.51)-(A.57):

    `U_B = (E/2)(theta'/gamma)^2 = m^2 / (2 E^2)`, `U_S = (E/2)(alpha - 1)^2`,
    `U_F = (k / (2 gamma)) [(x - S0)^2 + (y - eps_imp xi)^2]`.

    Jitted (one compiled program instead of one compilation per eager operation).
    """
    return _energies(*_floats_as_arrays((rod, sol)))


@cached_jit
def _energies(rod, sol):
    length = rod.length

    def parts(s0, z):
        x, y, theta, nx, ny, m = z
        e = rod.stiffness(s0, length)
        k = rod.foundation_stiffness(s0, length)
        g = rod.local_growth(s0)
        n3 = nx * jnp.cos(theta) + ny * jnp.sin(theta)
        alpha = rod.stretch(n3, e)
        yi = y - rod.imperfection * rod.imperfection_shape(s0, length)
        return (
            0.5 * e * (m / e) ** 2 * g,
            0.5 * e * (alpha - 1) ** 2 * g,
            0.5 * k * ((x - s0) ** 2 + yi**2),
        )

    bend = _simpson(rod, sol, lambda s, z: parts(s, z)[0])
    stretch = _simpson(rod, sol, lambda s, z: parts(s, z)[1])
    found = _simpson(rod, sol, lambda s, z: parts(s, z)[2])
    return RodEnergies(bending=bend, stretching=stretch, foundation=found)


def axial_stress(sol: Solution, u=None):
    """`n3 = n_x cos(theta) + n_y sin(theta)` at the nodes (or at `u`)."""
    z = sol.values if u is None else sol.evaluate(u)
    return z[..., NX] * jnp.cos(z[..., THETA]) + z[..., NY] * jnp.sin(z[..., THETA])


def net_axial_stress(rod: AbstractPlanarRod, sol: Solution):
    """The net axial stress (2.50), `n3_bar = |(1/L0) int_0^L0 n3 dS0|`."""
    return _net_axial_stress(*_floats_as_arrays((rod, sol)))


@cached_jit
def _net_axial_stress(rod, sol):

    def n3(s0, z):
        return z[NX] * jnp.cos(z[THETA]) + z[NY] * jnp.sin(z[THETA])

    return jnp.abs(_simpson(rod, sol, n3) / rod.length)


@cached_jit
def max_abs_component(sol: Solution, index: int):
    """`max_u |z_index(u)|` of the solution's interpolant (cubic Hermite, or quintic for a
    [`jaxrod.MIRK6`][] solution), located to the interpolant's order.

    The largest nodal value is refined by Newton iterations on the interpolant's derivative in
    the two neighbouring intervals.
    """
    vals = sol.values[:, index]
    ders = sol.derivatives[:, index]
    seconds = None if sol.second_derivatives is None else sol.second_derivatives[:, index]
    mesh = sol.mesh
    i = jnp.argmax(jnp.abs(vals))

    def refine(j):
        j = jnp.clip(j, 0, mesh.shape[0] - 2)
        h = mesh[j + 1] - mesh[j]
        y0, y1, d0, d1 = vals[j], vals[j + 1], ders[j] * h, ders[j + 1] * h

        def interpolant(t):
            if seconds is not None:
                return quintic_cell(t, y0, y1, d0, d1, seconds[j] * h * h,
                                    seconds[j + 1] * h * h)
            return hermite_cell(t, y0, y1, d0, d1)[0]

        d1f = jax.grad(interpolant)
        d2f = jax.grad(d1f)

        def step(t, _):
            curv = d2f(t)
            safe = jnp.where(jnp.abs(curv) > 1e-300, curv, 1.0)
            t = jnp.clip(t - d1f(t) / safe, 0.0, 1.0)
            return t, None

        t, _ = jax.lax.scan(step, jnp.asarray(0.5), None, length=30)
        candidates = jnp.abs(jnp.stack([interpolant(t), y0, y1]))
        return jnp.max(jnp.where(h > 0, candidates, jnp.abs(y0)))

    return jnp.maximum(refine(i - 1), refine(i))


def max_deflection(sol: Solution):
    """`A = max_S0 |y(S0)|`, the amplitude plotted as `||y||` in the thesis's bifurcation
    diagrams."""
    return max_abs_component(sol, 1)


@cached_jit
def shape(sol: Solution, num: int = 400):
    """The centreline `(x, y)` sampled at `num` equally spaced `u` (for plotting)."""
    u = jnp.linspace(0.0, 1.0, num)
    z = sol.evaluate(u)
    return z[:, 0], z[:, 1]
