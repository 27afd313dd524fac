"""Pitchfork type at the first buckling (Fig. 2.1: k = 0.15 super-, k = 0.625 subcritical)."""

import helpers
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod


@pytest.mark.slow
@pytest.mark.parametrize("k, kind", [(0.15, "supercritical"), (0.625, "subcritical")])
def test_pitchfork_type_and_finite_amplitude_fit(k, kind, critical_growth):
    rod = helpers.rod(k)
    critical = critical_growth(k)  # the session's, on the default mesh
    p = jaxrod.pitchfork(rod, critical=critical)
    assert p.kind == kind
    # (gamma - gamma*) / A^2 at a finite amplitude, with A = max|y| of the solution, tends to
    # gamma2 like A^2.
    mode = critical.mode
    iy = int(np.argmax(np.abs(np.asarray(mode.values[:, 1]))))
    amp = 0.02
    guess = jaxrod.Guess(mode.mesh, critical.flat.values + amp * mode.values / mode.values[iy, 1],
                         jnp.stack([critical.growth]))
    sol = jaxrod.solve_for_growth(rod, jnp.asarray(amp), guess, at=p.at)
    a = float(jaxrod.max_deflection(sol))
    ratio = (float(sol.parameters[0]) - float(critical.growth)) / a**2
    assert abs(ratio - float(p.gamma2)) < 2e-3 * abs(float(p.gamma2))
