"""Damped Newton iteration on block-banded discretisations."""

import jax
import jax.lax as lax
import jax.numpy as jnp

from .._results import RESULTS
from .block_banded import solve
from .discretise import factorise_at, residual

_MAX_HALVINGS = 10


def _scaled_norm(dx, x, rtol, atol):
    return jnp.max(jnp.abs(dx) / (atol + rtol * jnp.abs(x)))


def damped_newton(solver, model, args, mesh, x0, n):
    """Solve the discrete BVP by damped Newton.

    This is written here rather than taken from optimistix because the Jacobian must stay in its
    block-banded form: optimistix's `Newton` hands a (dense or matrix-free) lineax operator to a
    generic solver, whereas every step here factorises the blocks once with
    [`jaxrod.factorise`][] and reuses that factorisation for the step and for the line search.

    The damping uses Deuflhard's affine-invariant natural monotonicity test: a trial step
    `x + lam dx` is accepted when the simplified Newton correction `J^{-1} F(x + lam dx)` (with
    the factorisation at `x`) is smaller than `(1 - lam/2) |dx|`; otherwise `lam` is halved. The
    iteration stops when a Newton step, or the simplified correction after a full step, is below
    the tolerance `max |dx| / (atol + rtol |x|) <= 1`.

    Returns `(x, num_steps, result)`, `result` a [`jaxrod.RESULTS`][]: `successful`,
    `singular`, `nonfinite` or `max_steps_reached`.
    """
    rtol, atol, max_steps = solver.rtol, solver.atol, solver.max_steps

    def cond(carry):
        _, step, done, _ = carry
        return (~done) & (step < max_steps)

    def body(carry):
        x, step, _, _ = carry
        r, rb = residual(solver, model, args, mesh, x, n)
        fact = factorise_at(solver, model, args, mesh, x, n)
        dx = solve(fact, -r, -rb)
        norm_dx = _scaled_norm(dx, x, rtol, atol)
        finite_x = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(r)) & jnp.all(jnp.isfinite(rb))
        singular = ~jnp.all(jnp.isfinite(dx))

        def ls_cond(ls):
            lam, accepted, _, _ = ls
            return (~accepted) & (lam > 2.0**-_MAX_HALVINGS)

        def ls_body(ls):
            lam, _, _, _ = ls
            xt = x + lam * dx
            rt, rbt = residual(solver, model, args, mesh, xt, n)
            dxt = solve(fact, -rt, -rbt)
            ok = jnp.all(jnp.isfinite(dxt)) & (
                _scaled_norm(dxt, x, rtol, atol) <= (1 - 0.5 * lam) * norm_dx + 1.0
            )
            return jnp.where(ok, lam, 0.5 * lam), ok, xt, dxt

        # A step already below tolerance is taken in full without a line search.
        small = norm_dx <= 1.0
        lam0 = jnp.asarray(1.0, x.dtype)
        skip = small | singular | ~finite_x
        lam, accepted, xt, dxt = lax.while_loop(
            ls_cond, ls_body, (lam0, skip, x + dx, jnp.zeros_like(dx))
        )
        # Deuflhard's termination: after a full step, a simplified Newton correction below
        # tolerance means the iterate has converged; apply it and stop without refactorising.
        done = (~skip) & accepted & (lam == 1.0) & (_scaled_norm(dxt, xt, rtol, atol) <= 1.0)
        xt = jnp.where(done, xt + dxt, xt)
        x_new = jnp.where(singular | ~finite_x, x, xt)
        stop = small | done | singular | ~finite_x
        result = RESULTS.where(singular, RESULTS.singular, RESULTS.successful)
        result = RESULTS.where(~finite_x, RESULTS.nonfinite, result)
        return x_new, step + 1, stop, result

    carry = (x0, jnp.asarray(0), jnp.asarray(False), RESULTS.successful)
    x, steps, stop, result = lax.while_loop(cond, body, carry)
    result = RESULTS.where(stop, result, RESULTS.max_steps_reached)
    return jax.lax.stop_gradient(x), steps, result
