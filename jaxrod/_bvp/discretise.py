"""Assembly of the discrete residual and its block-banded Jacobian.

The unknowns are stored node-wise as `X = [z_i, q]` of size `m = n + p` at each node; the
unknown parameters are carried as constant states (`q_{i+1} - q_i = 0`), which keeps every
Jacobian block-bidiagonal with square `m x m` blocks whatever the boundary conditions are.
"""

import jax
import jax.numpy as jnp

from .linear import BlockBanded, BlockBandedOperator, Determinant, resolve_backend


def split(x, n):
    return x[:, :n], x[0, n:]


def residual(solver, model, args, mesh, x, n):
    """Interval residuals `(N, m)` and boundary residual `(m,)` at node unknowns `x`."""
    z, q = x[:, :n], x[:, n:]
    r = solver.interval_residuals(model, args, mesh, z, q)
    r = jnp.concatenate([r, q[1:] - q[:-1]], axis=1)
    rb = model.boundary_residual(z[0], z[-1], q[0], args)
    return r, rb


def jacobian_blocks(solver, model, args, mesh, x, n):
    """The blocks `(A, B, C_a, C_b)` of the Jacobian of `residual` with respect to `x`."""
    z, q = x[:, :n], x[:, n:]
    p = q.shape[1]
    jz0, jz1, jq = solver.interval_jacobians(model, args, mesh, z, q)
    num = jz0.shape[0]
    eye_p = jnp.broadcast_to(jnp.eye(p, dtype=x.dtype), (num, p, p))
    zeros_pn = jnp.zeros((num, p, n), x.dtype)
    zeros_np = jnp.zeros((num, n, p), x.dtype)
    a = jnp.concatenate(
        [jnp.concatenate([jz0, jq], axis=2), jnp.concatenate([zeros_pn, -eye_p], axis=2)], axis=1
    )
    b = jnp.concatenate(
        [jnp.concatenate([jz1, zeros_np], axis=2), jnp.concatenate([zeros_pn, eye_p], axis=2)],
        axis=1,
    )
    return (a, b, *boundary_blocks(model, args, x, n))


def boundary_blocks(model, args, x, n):
    """The blocks `(C_a, C_b)` of the Jacobian of the boundary residual."""
    z, q = x[:, :n], x[:, n:]
    dza, dzb, dq = jax.jacfwd(model.boundary_residual, argnums=(0, 1, 2))(z[0], z[-1], q[0], args)
    ca = jnp.concatenate([dza, dq], axis=1)
    cb = jnp.concatenate([dzb, jnp.zeros_like(dq)], axis=1)
    return ca, cb


def jacobian_operator(solver, model, args, mesh, x, n) -> BlockBandedOperator:
    """The Jacobian of `residual` at `x` as a [`jaxrod.BlockBandedOperator`][]."""
    return BlockBandedOperator(*jacobian_blocks(solver, model, args, mesh, x, n))


def factorise_jacobian(solver, model, args, mesh, x, n, linear_solver):
    """The `linear_solver` state of the Jacobian of `residual` at `x`. For a solver whose blocks
    the native kernel forms itself (`native_scheme`: Lobatto IIIA, MIRK6) with the native
    backend, the kernel forms them from the solver's `stage_jacobians` (one launch, no block
    products in XLA); otherwise the blocks are formed (`jacobian_operator`) and factorised."""
    scheme = getattr(solver, "native_scheme", None)
    if scheme is not None and isinstance(linear_solver, BlockBanded) and (
        resolve_backend(linear_solver.backend) == "native"
    ):
        ca, cb = boundary_blocks(model, args, x, n)
        h, js, ks = solver.stage_jacobians(model, args, mesh, x[:, :n], x[:, n:])
        return linear_solver.factorise_stages(scheme, h, js, ks, ca, cb)
    return linear_solver.init(jacobian_operator(solver, model, args, mesh, x, n), {})


def factorise_at(
    solver, model, args, mesh, x, n, *, determinant_only=False, linear_solver=BlockBanded()
):
    """Factorised Jacobian at `x` (a [`jaxrod.BlockBanded`][] state: pass it to
    `block_banded.solve` or `linear.solve_state`; it has `log_abs_det` and `sign_det`). With
    `determinant_only`, only the determinant (a `linear.Determinant`)."""
    if determinant_only:
        operator = jacobian_operator(solver, model, args, mesh, x, n)
        sign, logdet = linear_solver.slogdet(operator)
        return Determinant(log_abs_det=logdet, sign_det=sign)
    return factorise_jacobian(solver, model, args, mesh, x, n, linear_solver)
