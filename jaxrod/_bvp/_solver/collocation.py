"""Fourth-order Lobatto IIIA (Hermite-Simpson) collocation."""

import jax
import jax.numpy as jnp

from ..._interpolation import hermite_basis, hermite_derivative_basis
from .base import AbstractBVPSolver

# Interior Lobatto points of the 5-point rule on [0, 1] (the midpoint, where the collocation
# conditions hold exactly, is left out).
_DEFECT_POINTS = (0.5 - 21**0.5 / 14, 0.5 + 21**0.5 / 14)


def matmul(a, b):
    """Batched small matrix product `a @ b` written as a sum of outer products (only
    elementwise operations, one loop fusion), which XLA:CPU vectorises over the batch where a
    batched `dot` or a reduction runs one small matrix at a time."""
    if a.shape[-1] > 16:
        return jnp.einsum("...ij,...jk->...ik", a, b)
    out = a[..., :, 0, None] * b[..., None, 0, :]
    for j in range(1, a.shape[-1]):
        out = out + a[..., :, j, None] * b[..., None, j, :]
    return out


def _midpoint(h, z0, z1, f0, f1):
    """The collocation cubic at the interval's midpoint, `(z0 + z1)/2 + h (f0 - f1)/8`."""
    return 0.5 * (z0 + z1) + h * (f0 - f1) / 8


def _simpson_residual(h, z0, z1, f0, fm, f1):
    """The compressed Lobatto IIIA residual `z1 - z0 - h (f0 + 4 fm + f1)/6`."""
    return z1 - z0 - h * (f0 + 4 * fm + f1) / 6


def field(model, args, u, z, q):
    """The vector field at the points `(u[i], z[i], q[i])`."""
    return jax.vmap(lambda uu, zz, qq: model.vector_field(uu, zz, qq, args))(u, z, q)


def field_and_jacobians(model, args, u, z, q):
    """The vector field and its Jacobians in `z` and `q` at the points `(u[i], z[i], q[i])`."""

    def one(uu, zz, qq):
        def f(zz, qq):
            out = model.vector_field(uu, zz, qq, args)
            return out, out

        (jz, jq), value = jax.jacfwd(f, argnums=(0, 1), has_aux=True)(zz, qq)
        return value, jz, jq

    return jax.vmap(one)(u, z, q)


def end_fields(model, args, mesh, z, q):
    """The vector field at both ends of every interval, each with the interval's parameters
    `q[i]` (as `interval_residual`): `(f0, f1)`, shapes `(N, n)`. Without parameters (p = 0) the
    two ends of neighbouring intervals are the same point, so the field is evaluated once per
    node."""
    num = mesh.shape[0] - 1
    if q.shape[1] == 0:
        f = field(model, args, mesh, z, q)
        return f[:-1], f[1:]
    u = jnp.concatenate([mesh[:-1], mesh[1:]])
    f = field(model, args, u, jnp.concatenate([z[:-1], z[1:]]),
               jnp.concatenate([q[:-1], q[:-1]]))
    return f[:num], f[num:]


def end_fields_and_jacobians(model, args, mesh, z, q):
    """As [`end_fields`][], with the field's Jacobians in `z` and `q`:
    `((f0, J0, K0), (f1, J1, K1))`."""
    num = mesh.shape[0] - 1
    if q.shape[1] == 0:
        out = field_and_jacobians(model, args, mesh, z, q)
        return tuple(v[:-1] for v in out), tuple(v[1:] for v in out)
    u = jnp.concatenate([mesh[:-1], mesh[1:]])
    zz = jnp.concatenate([z[:-1], z[1:]])
    out = field_and_jacobians(model, args, u, zz, jnp.concatenate([q[:-1], q[:-1]]))
    return tuple(v[:num] for v in out), tuple(v[num:] for v in out)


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
        zm = _midpoint(h, z0, z1, f0, f1)
        fm = model.vector_field(u0 + 0.5 * h, zm, q, args)
        return _simpson_residual(h, z0, z1, f0, fm, f1)

    def interval_residuals(self, model, args, mesh, z, q):
        """`interval_residual` on every interval, with the field evaluated once per node (or, with
        parameters, once per interval end) and once per midpoint: two batched evaluations, so
        the compiled program holds two copies of the vector field instead of three, and a
        residual costs `2N + 1` field evaluations instead of `3N`."""
        h = (mesh[1:] - mesh[:-1])[:, None]
        f0, f1 = end_fields(model, args, mesh, z, q)
        zm = _midpoint(h, z[:-1], z[1:], f0, f1)
        fm = field(model, args, mesh[:-1] + 0.5 * h[:, 0], zm, q[:-1])
        return _simpson_residual(h, z[:-1], z[1:], f0, fm, f1)

    native_scheme = "hermite_simpson"

    def stage_jacobians(self, model, args, mesh, z, q):
        """What the Jacobian blocks are formed from: the interval lengths `h` `(N,)` and the
        field's Jacobians `J = df/dz` `(N, n, n)` and `K = df/dq` `(N, n, p)` at the left ends,
        the right ends and the midpoints of the intervals (batched over all of them):
        `(h, (J0, J1, Jm), (K0, K1, Km))`. The native kernel forms and factorises the blocks from
        these in one launch (`BlockBanded.factorise_stages`)."""
        h1 = (mesh[1:] - mesh[:-1])[:, None]
        (f0, j0, k0), (f1, j1, k1) = end_fields_and_jacobians(model, args, mesh, z, q)
        zm = _midpoint(h1, z[:-1], z[1:], f0, f1)
        _, jm, km = field_and_jacobians(model, args, mesh[:-1] + 0.5 * h1[:, 0], zm, q[:-1])
        return h1[:, 0], (j0, j1, jm), (k0, k1, km)

    def interval_jacobians(self, model, args, mesh, z, q):
        """The Jacobian blocks in closed form from the field's Jacobians at the nodes and the
        midpoints (`stage_jacobians`): with `J = df/dz`, `K = df/dq`,
        `dzm/dz0 = I/2 + h J0/8`, `dzm/dz1 = I/2 - h J1/8`, `dzm/dq = h (K0 - K1)/8` and
        `dr/dz0 = -I - h (J0 + 4 Jm dzm/dz0)/6`, `dr/dz1 = I - h (J1 + 4 Jm dzm/dz1)/6`,
        `dr/dq = -h (K0 + 4 (Km + Jm dzm/dq) + K1)/6`. The small products are written
        elementwise (they stay vectorised under `vmap`)."""
        n = z.shape[1]
        h, (j0, j1, jm), (k0, k1, km) = self.stage_jacobians(model, args, mesh, z, q)
        h = h[:, None, None]
        eye = jnp.eye(n, dtype=z.dtype)
        dzm0 = 0.5 * eye + h * j0 / 8
        dzm1 = 0.5 * eye - h * j1 / 8
        dzmq = h * (k0 - k1) / 8
        jz0 = -eye - h * (j0 + 4 * matmul(jm, dzm0)) / 6
        jz1 = eye - h * (j1 + 4 * matmul(jm, dzm1)) / 6
        jq = -h * (k0 + 4 * (km + matmul(jm, dzmq)) + k1) / 6
        return jz0, jz1, jq

    def defect(self, model, args, mesh, values, derivatives, q):
        u, s, ds = _defect_points(mesh, values, derivatives)
        f = field(model, args, u, s, jnp.broadcast_to(q, (u.shape[0],) + q.shape))
        return _defect(mesh, ds, f)

    def residual_norm_and_defect(self, model, args, mesh, values, derivatives, q):
        """The residual's midpoints and the defect's Lobatto points in one batched evaluation of
        the vector field (the node values of the field are `derivatives`)."""
        num = mesh.shape[0] - 1
        h = (mesh[1:] - mesh[:-1])[:, None]
        z0, z1, f0, f1 = values[:-1], values[1:], derivatives[:-1], derivatives[1:]
        zm = _midpoint(h, z0, z1, f0, f1)
        u_d, s_d, ds_d = _defect_points(mesh, values, derivatives)
        u = jnp.concatenate([mesh[:-1] + 0.5 * h[:, 0], u_d])
        f = field(model, args, u, jnp.concatenate([zm, s_d]),
                   jnp.broadcast_to(q, (u.shape[0],) + q.shape))
        r = _simpson_residual(h, z0, z1, f0, f[:num], f1)
        rb = model.boundary_residual(values[0], values[-1], q, args)
        norm = jnp.maximum(jnp.max(jnp.abs(r)), jnp.max(jnp.abs(rb)))
        return norm, _defect(mesh, ds_d, f[num:])


def _defect_points(mesh, values, derivatives):
    """Both interior Lobatto points of every interval (`2N` points): their `u`, and the Hermite
    interpolant of the solution and its derivative there in closed form."""
    h = mesh[1:] - mesh[:-1]
    safe_h = jnp.where(h > 0, h, 1.0)
    z0, z1 = values[:-1], values[1:]
    f0, f1 = derivatives[:-1], derivatives[1:]
    us, ss, dss = [], [], []
    for t in _DEFECT_POINTS:
        h00, h10, h01, h11 = hermite_basis(t)
        dh00, dh10, dh01, dh11 = hermite_derivative_basis(t)
        us.append(mesh[:-1] + t * h)
        ss.append(h00 * z0 + h01 * z1 + h[:, None] * (h10 * f0 + h11 * f1))
        dss.append((dh00 * z0 + dh01 * z1) / safe_h[:, None] + dh10 * f0 + dh11 * f1)
    return tuple(jnp.concatenate(v) for v in (us, ss, dss))


def _defect(mesh, ds, f):
    """The relative residual `|S' - f| / (1 + |f|)` of the interpolant, the larger of the two
    Lobatto points of each interval."""
    h = mesh[1:] - mesh[:-1]
    rel = jnp.max(jnp.abs(ds - f) / (1 + jnp.abs(f)), axis=1)
    num = h.shape[0]
    return jnp.where(h > 0, jnp.maximum(rel[:num], rel[num:]), 0.0)
