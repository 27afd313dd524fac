"""Fourth-order Lobatto IIIA (Hermite-Simpson) collocation."""

import jax
import jax.numpy as jnp

from ..._interpolation import hermite_derivative_basis, hermite_evaluate
from .base import AbstractBVPSolver

# Interior Lobatto points of the 5-point rule on [0, 1] (the midpoint, where the collocation
# conditions hold exactly, is left out).
_DEFECT_POINTS = (0.5 - 21**0.5 / 14, 0.5 + 21**0.5 / 14)


class LobattoIIIA(AbstractBVPSolver):
    """Three-stage Lobatto IIIA collocation (Hermite-Simpson), order 4 at the nodes.

    On each interval `[u_i, u_{i+1}]` with `h = u_{i+1} - u_i`, the collocation cubic is
    eliminated analytically (the "compressed" form also used by scipy's `solve_bvp`):

        z_mid = (z_i + z_{i+1}) / 2 + h (f_i - f_{i+1}) / 8
        r_i   = z_{i+1} - z_i - h (f_i + 4 f(z_mid) + f_{i+1}) / 6

    The solution is the piecewise cubic Hermite interpolant, accurate to O(h^4) everywhere. The
    error estimate `defect` is the relative residual `|S' - f| / (1 + |f|)` of that interpolant at
    the two interior Lobatto points of each interval, which falls like O(h^3).

    **Fields:** `rtol = 1e-10`, `atol = 1e-10`, `max_steps = 50` (Newton).
    """

    rtol: float = 1e-10
    atol: float = 1e-10
    max_steps: int = 50

    def interval_residual(self, model, args, u0, u1, z0, z1, q):
        h = u1 - u0
        f0 = model.vector_field(u0, z0, q, args)
        f1 = model.vector_field(u1, z1, q, args)
        zm = 0.5 * (z0 + z1) + h * (f0 - f1) / 8
        fm = model.vector_field(u0 + 0.5 * h, zm, q, args)
        return z1 - z0 - h * (f0 + 4 * fm + f1) / 6

    def defect(self, model, args, mesh, values, derivatives, q):
        h = mesh[1:] - mesh[:-1]
        safe_h = jnp.where(h > 0, h, 1.0)
        out = []
        for t in _DEFECT_POINTS:
            u = mesh[:-1] + t * h
            s = hermite_evaluate(mesh, values, derivatives, u)
            # Derivative of the cubic Hermite interpolant on each interval, in closed form.
            z0, z1 = values[:-1], values[1:]
            f0, f1 = derivatives[:-1], derivatives[1:]
            dh00, dh10, dh01, dh11 = hermite_derivative_basis(t)
            ds = (dh00 * z0 + dh01 * z1) / safe_h[:, None] + dh10 * f0 + dh11 * f1
            f = jax.vmap(lambda uu, zz: model.vector_field(uu, zz, q, args))(u, s)
            rel = jnp.abs(ds - f) / (1 + jnp.abs(f))
            out.append(jnp.max(rel, axis=1))
        return jnp.where(h > 0, jnp.maximum(*out), 0.0)
