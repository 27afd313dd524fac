"""Sixth-order mono-implicit Runge-Kutta (MIRK) discretisation."""

import jax
import jax.numpy as jnp

from ..._interpolation import quintic_basis
from .base import AbstractBVPSolver
from .collocation import end_fields, end_fields_and_jacobians, field, field_and_jacobians, matmul

# The five-stage sixth-order MIRK scheme of Cash & Singhal (1982): stage r sits at u0 + c_r h with
#   y_r = (1 - v_r) z0 + v_r z1 + h sum_j x_rj K_j,   K_r = f(u0 + c_r h, y_r),
# and the residual is z1 - z0 - h sum_r b_r K_r. Stages 1 and 2 are the interval's ends.
_C3, _C4, _C5 = 0.25, 0.75, 0.5
_V3, _V4 = 5 / 32, 27 / 32
_X31, _X32 = 9 / 64, -3 / 64
_X41, _X42 = 3 / 64, -9 / 64
_X51, _X52, _X53, _X54 = -5 / 24, 5 / 24, 2 / 3, -2 / 3
_B1 = _B2 = 7 / 90
_B3 = _B4 = 16 / 45
_B5 = 2 / 15
# Where the defect is measured: the extrema of the derivative of the quintic Hermite
# interpolant's leading error term t^3 (1 - t)^3, t = 1/2 +- 1/(2 sqrt 5).
_DEFECT_POINTS = (0.5 - 0.5 / 5**0.5, 0.5 + 0.5 / 5**0.5)


def _stages34(h, z0, z1, f0, f1):
    y3 = (1 - _V3) * z0 + _V3 * z1 + h * (_X31 * f0 + _X32 * f1)
    y4 = (1 - _V4) * z0 + _V4 * z1 + h * (_X41 * f0 + _X42 * f1)
    return y3, y4


def _stage5(h, z0, z1, f0, f1, k3, k4):
    return 0.5 * (z0 + z1) + h * (_X51 * f0 + _X52 * f1 + _X53 * k3 + _X54 * k4)


def _mirk_residual(h, z0, z1, f0, f1, k3, k4, k5):
    return z1 - z0 - h * (_B1 * f0 + _B2 * f1 + _B3 * k3 + _B4 * k4 + _B5 * k5)


def _interior(u0, h):
    """The `u` of stages 3 and 4 of every interval, stacked (`2N`)."""
    return jnp.concatenate([u0 + _C3 * h, u0 + _C4 * h])


def _through_stages(evaluate, mesh, z, q, f0, f1):
    """Stages 3, 4 (batched over all intervals) and 5 of every interval, given the field `f0`,
    `f1` at the interval ends: `evaluate(u, y, q)` returns a tuple whose first entry is the
    field at the points (the field alone, or with its Jacobians). Returns what it returns for
    stages 3 and 4 (stacked, `2N` points) and for stage 5."""
    num = mesh.shape[0] - 1
    h1 = mesh[1:] - mesh[:-1]
    h = h1[:, None]
    z0, z1 = z[:-1], z[1:]
    y3, y4 = _stages34(h, z0, z1, f0, f1)
    at34 = evaluate(_interior(mesh[:-1], h1), jnp.concatenate([y3, y4]),
                    jnp.concatenate([q[:-1], q[:-1]]))
    k34 = at34[0]
    y5 = _stage5(h, z0, z1, f0, f1, k34[:num], k34[num:])
    return at34, evaluate(mesh[:-1] + _C5 * h1, y5, q[:-1])


class MIRK6(AbstractBVPSolver):
    """Five-stage mono-implicit Runge-Kutta scheme of order 6 (Cash & Singhal).

    On each interval `[u_i, u_{i+1}]` with `h = u_{i+1} - u_i`, the stages are explicit in the
    two node values (no stage unknowns, so the Jacobian keeps the block-bidiagonal form of
    [`jaxrod.LobattoIIIA`][]):

        K1 = f(u_i, z_i),  K2 = f(u_{i+1}, z_{i+1}),
        K3 = f(u_i + h/4,  (27 z_i + 5 z_{i+1})/32 + h (9 K1 - 3 K2)/64),
        K4 = f(u_i + 3h/4, (5 z_i + 27 z_{i+1})/32 + h (3 K1 - 9 K2)/64),
        K5 = f(u_i + h/2,  (z_i + z_{i+1})/2 + h (-5 K1 + 5 K2 + 16 K3 - 16 K4)/24),
        r_i = z_{i+1} - z_i - h (7 K1 + 7 K2 + 32 K3 + 32 K4 + 12 K5) / 90.

    The node values are accurate to O(h^6). The solution carries the second derivatives
    `z'' = df/du + (df/dz) f` at the nodes ([`jaxrod.Solution`][]`.second_derivatives`), and
    its interpolant is the quintic Hermite one, O(h^6) everywhere: on a smooth problem it
    reaches the accuracy of [`jaxrod.LobattoIIIA`][] on about a quarter of the intervals (the
    buckled Chapter 2 rod of `benchmarks/bvp_vs_scipy.py`: 50 intervals against 200 for a
    6e-7 error in `y(u)`, solved in about 0.7x the time), and the gap grows as the tolerance
    tightens. Each interval costs four evaluations of the field (and of its Jacobian in a
    Newton step) instead of two, and the blocks take six small matrix products instead of two
    (formed in the native kernel on CPU, `stage_jacobians`).

    The error estimate `defect` is the relative residual `|S' - f| / (1 + |f|)` of the quintic
    interpolant at the two points `t = 1/2 +- 1/(2 sqrt 5)` of each interval (where the
    derivative of its leading error term peaks), O(h^5);
    [`jaxrod.solve_bvp_adaptive`][] refines on it.

    Reference: J. R. Cash and A. Singhal, "Mono-implicit Runge-Kutta formulae for the numerical
    integration of stiff differential systems", IMA J. Numer. Anal. 2 (1982).

    **Fields:** `rtol = 1e-10`, `atol = 1e-10`, `max_steps = 50` (Newton).
    """

    rtol: float = 1e-10
    atol: float = 1e-10
    max_steps: int = 50

    def interval_residual(self, model, args, u0, u1, z0, z1, q):
        h = u1 - u0
        f0 = model.vector_field(u0, z0, q, args)
        f1 = model.vector_field(u1, z1, q, args)
        y3, y4 = _stages34(h, z0, z1, f0, f1)
        k3 = model.vector_field(u0 + _C3 * h, y3, q, args)
        k4 = model.vector_field(u0 + _C4 * h, y4, q, args)
        k5 = model.vector_field(u0 + _C5 * h, _stage5(h, z0, z1, f0, f1, k3, k4), q, args)
        return _mirk_residual(h, z0, z1, f0, f1, k3, k4, k5)

    def interval_residuals(self, model, args, mesh, z, q):
        """`interval_residual` on every interval, the field batched over the nodes (once per
        node without parameters), over stages 3 and 4 of all intervals, and over stage 5: three
        copies of the vector field in the compiled program."""
        num = mesh.shape[0] - 1
        h = (mesh[1:] - mesh[:-1])[:, None]
        f0, f1 = end_fields(model, args, mesh, z, q)
        (k34,), (k5,) = _through_stages(lambda u, y, qq: (field(model, args, u, y, qq),),
                                        mesh, z, q, f0, f1)
        return _mirk_residual(h, z[:-1], z[1:], f0, f1, k34[:num], k34[num:], k5)

    native_scheme = "mirk6"

    def stage_jacobians(self, model, args, mesh, z, q):
        """What the Jacobian blocks are formed from: the interval lengths `h` `(N,)` and the
        field's Jacobians `J = df/dz` `(N, n, n)` and `K = df/dq` `(N, n, p)` at the five stages
        (left ends, right ends, `u0 + h/4`, `u0 + 3h/4`, midpoints): `(h, (J1..J5), (K1..K5))`.
        The native kernel forms and factorises the blocks from these in one launch
        (`BlockBanded.factorise_stages`)."""
        num = mesh.shape[0] - 1
        (f0, j0, q0), (f1, j1, q1) = end_fields_and_jacobians(model, args, mesh, z, q)
        (_, j34, q34), (_, j5, q5) = _through_stages(
            lambda u, y, qq: field_and_jacobians(model, args, u, y, qq), mesh, z, q, f0, f1)
        js = (j0, j1, j34[:num], j34[num:], j5)
        ks = (q0, q1, q34[:num], q34[num:], q5)
        return mesh[1:] - mesh[:-1], js, ks

    def interval_jacobians(self, model, args, mesh, z, q):
        """The Jacobian blocks in closed form from the field's Jacobians `J = df/dz`,
        `K = df/dq` at the five stages, by the chain rule through the stages
        (`dK_r = J_r dy_r (+ K_r for q)`); the small products are written elementwise (they
        stay vectorised under `vmap`)."""
        n = z.shape[1]
        h1, js, ks = self.stage_jacobians(model, args, mesh, z, q)
        (j0, j1, j3, j4, j5), (q0, q1, p3, p4, p5) = js, ks
        hh = h1[:, None, None]
        eye = jnp.eye(n, dtype=z.dtype)

        def through(jr, pr, dy0, dy1, dyq):
            return matmul(jr, dy0), matmul(jr, dy1), pr + matmul(jr, dyq)

        d3 = through(j3, p3, (1 - _V3) * eye + hh * _X31 * j0, _V3 * eye + hh * _X32 * j1,
                     hh * (_X31 * q0 + _X32 * q1))
        d4 = through(j4, p4, (1 - _V4) * eye + hh * _X41 * j0, _V4 * eye + hh * _X42 * j1,
                     hh * (_X41 * q0 + _X42 * q1))
        d5 = through(
            j5, p5,
            0.5 * eye + hh * (_X51 * j0 + _X53 * d3[0] + _X54 * d4[0]),
            0.5 * eye + hh * (_X52 * j1 + _X53 * d3[1] + _X54 * d4[1]),
            hh * (_X51 * q0 + _X52 * q1 + _X53 * d3[2] + _X54 * d4[2]),
        )
        jz0 = -eye - hh * (_B1 * j0 + _B3 * d3[0] + _B4 * d4[0] + _B5 * d5[0])
        jz1 = eye - hh * (_B2 * j1 + _B3 * d3[1] + _B4 * d4[1] + _B5 * d5[1])
        jq = -hh * (_B1 * q0 + _B2 * q1 + _B3 * d3[2] + _B4 * d4[2] + _B5 * d5[2])
        return jz0, jz1, jq

    def node_derivatives(self, model, args, mesh, z, q):
        """`(z', z'')` at the nodes: the field, and `df/du + (df/dz) f` by one forward-mode
        product, for the quintic Hermite interpolant."""

        def one(u, zz):
            fn = lambda uu, zv: model.vector_field(uu, zv, q, args)
            f = fn(u, zz)
            return f, jax.jvp(fn, (u, zz), (jnp.ones_like(u), f))[1]

        return jax.vmap(one)(mesh, z)

    def defect(self, model, args, mesh, values, derivatives, q):
        return self.residual_norm_and_defect(model, args, mesh, values, derivatives, q)[1]

    def residual_norm_and_defect(self, model, args, mesh, values, derivatives, q, *,
                                 second_derivatives=None):
        """The residual and the defect from the node values and their derivatives (the field at
        the nodes; `second_derivatives` computed here if not given): stages 3 and 4 of the
        residual and the defect's points in one batched evaluation of the field, stage 5 in a
        second."""
        if second_derivatives is None:
            second_derivatives = self.node_derivatives(model, args, mesh, values, q)[1]
        num = mesh.shape[0] - 1
        h1 = mesh[1:] - mesh[:-1]
        h = h1[:, None]
        safe_h = jnp.where(h > 0, h, 1.0)
        z0, z1, f0, f1 = values[:-1], values[1:], derivatives[:-1], derivatives[1:]
        # In the order of `quintic_basis`: the left node's value, slope, second derivative, then
        # the right node's.
        data = (z0, h * f0, h * h * second_derivatives[:-1],
                z1, h * f1, h * h * second_derivatives[1:])
        us, ss, dss = [], [], []
        for t in _DEFECT_POINTS:
            t = jnp.asarray(t, values.dtype)
            basis = quintic_basis(t)
            slope = jax.jvp(quintic_basis, (t,), (jnp.ones_like(t),))[1]
            us.append(mesh[:-1] + t * h1)
            ss.append(sum(w * d for w, d in zip(basis, data)))
            dss.append(sum(w * d for w, d in zip(slope, data)) / safe_h)
        y3, y4 = _stages34(h, z0, z1, f0, f1)
        u = jnp.concatenate([_interior(mesh[:-1], h1), *us])
        f = field(model, args, u, jnp.concatenate([y3, y4, *ss]),
                  jnp.broadcast_to(q, (u.shape[0],) + q.shape))
        k3, k4, fd = f[:num], f[num:2 * num], f[2 * num:]
        y5 = _stage5(h, z0, z1, f0, f1, k3, k4)
        k5 = field(model, args, mesh[:-1] + _C5 * h1, y5, jnp.broadcast_to(q, (num,) + q.shape))
        r = _mirk_residual(h, z0, z1, f0, f1, k3, k4, k5)
        rb = model.boundary_residual(values[0], values[-1], q, args)
        norm = jnp.maximum(jnp.max(jnp.abs(r)), jnp.max(jnp.abs(rb)))
        ds = jnp.concatenate(dss)
        rel = jnp.max(jnp.abs(ds - fd) / (1 + jnp.abs(fd)), axis=1)
        defect = jnp.where(h1 > 0, jnp.maximum(rel[:num], rel[num:]), 0.0)
        return norm, defect
