"""Pitchfork classification of the first buckling of the rod, by differentiating the branch."""

import equinox as eqx
import jax
import jax.numpy as jnp

from ._buckle import solve_for_growth
from ._collocation import LobattoIIIA
from ._linear_stability import CriticalGrowth, numerical_critical_growth
from ._rod import AbstractPlanarRod
from ._solver_base import AbstractBVPSolver


class Pitchfork(eqx.Module):
    """The result of [`jaxrod.pitchfork`][]: `critical_growth` (gamma*), `gamma2`,
    `kind` ("supercritical" if `gamma2 > 0`, else "subcritical") and `at` (the `u` of the
    mode's peak, where the amplitude is measured)."""

    critical_growth: jax.Array
    gamma2: jax.Array
    at: jax.Array
    kind: str = eqx.field(static=True)


def pitchfork(
    rod: AbstractPlanarRod,
    *,
    critical: CriticalGrowth | None = None,
    amplitude: float = 0.05,
    num_intervals: int = 200,
    solver: AbstractBVPSolver = LobattoIIIA(),
) -> Pitchfork:
    """Classify the pitchfork at the first critical growth: `gamma2 = lim (gamma - gamma*)/A^2`.

    On the primary branch parametrised by the deflection `A = y(u_c)` at the mode's peak
    `u_c` (the growth left free, [`jaxrod.solve_for_growth`][]), the growth is an even, smooth
    function `gamma(A) = gamma* + gamma2 A^2 + gamma4 A^4 + ...` (to leading order
    `|y(u_c)| = max |y|`, the thesis's amplitude). Two solves at `A = a` and `A = 2a` give
    `gamma2` by Richardson extrapolation with an O(a^4) error. `gamma2 > 0` is a supercritical
    pitchfork, `gamma2 < 0` subcritical. Differentiable (first order) with respect to the rod's
    parameters through the implicit differentiation of the two solves.

    (This is a finite-amplitude reduction; the normal-form coefficients K1, K2 of (2.37) are
    not computed here.)
    """
    if critical is None:
        critical = numerical_critical_growth(rod, num_intervals=num_intervals, solver=solver)
    at = jnp.asarray(critical.mode.mesh[critical.peak()])

    def excess(a):
        sol = solve_for_growth(rod, jnp.asarray(a), critical.guess(a), at=at, solver=solver)
        return sol.parameters[0] - critical.growth

    g1, g2 = excess(amplitude), excess(2 * amplitude)
    gamma2 = (16 * g1 - g2) / (12 * amplitude**2)
    kind = "supercritical" if float(gamma2) > 0 else "subcritical"
    return Pitchfork(critical_growth=critical.growth, gamma2=gamma2, at=at, kind=kind)
