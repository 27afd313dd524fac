"""Pitchfork classification of the first buckling of the rod (from the normal form)."""

import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .critical import CriticalGrowth, numerical_critical_growth
from .normal_form import normal_form
from .rod import AbstractPlanarRod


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
    num_intervals: int = 200,
    solver: AbstractBVPSolver = LobattoIIIA(),
) -> Pitchfork:
    """Classify the pitchfork at the first critical growth: `gamma2 = lim (gamma - gamma*)/A^2`.

    `gamma2` comes from the weakly nonlinear reduction [`jaxrod.normal_form`][] (`> 0`
    supercritical, `< 0` subcritical); `at` is the `u` of the mode's peak, where the amplitude
    `A` is measured to leading order. Differentiable with respect to the rod's parameters.
    """
    if critical is None:
        critical = numerical_critical_growth(rod, num_intervals=num_intervals, solver=solver)
    nf = normal_form(rod, critical=critical, solver=solver)
    at = jnp.asarray(critical.mode.mesh[critical.peak()])
    kind = "supercritical" if float(nf.gamma2) > 0 else "subcritical"
    return Pitchfork(critical_growth=critical.growth, gamma2=nf.gamma2, at=at, kind=kind)
