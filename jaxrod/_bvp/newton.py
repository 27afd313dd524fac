"""Damped Newton iteration with chord steps on block-banded discretisations."""

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp

from .._results import RESULTS
from .discretise import factorise_jacobian, residual
from .linear import BlockBanded, resolve_backend

_MAX_HALVINGS = 10
# A chord step (reusing the last factorisation) is kept while it contracts at least this fast.
CHORD_CONTRACTION = 0.25


def _refactorise_where(factorise, need, x, state, dynamic):
    """`factorise(x, dynamic)` where `need`, else `state`. Under `vmap` the Jacobian and its
    factorisation are skipped for the whole batch when no lane needs them (a `vmap`ped
    `lax.cond` would compute both branches for every lane); lanes that do not need them keep
    their own factorisation, so every lane is exactly what it would be alone."""

    @jax.custom_batching.custom_vmap
    def pick(need, x, state, dynamic):
        return lax.cond(need, lambda: factorise(x, dynamic), lambda: state)

    @pick.def_vmap
    def _(axis_size, in_batched, need, x, state, dynamic):
        need_b, x_b, state_b, dynamic_b = in_batched
        axes = jax.tree_util.tree_map(lambda b: 0 if b else None, (x_b, dynamic_b))

        def batched(tree, flags):
            return jax.tree_util.tree_map(
                lambda v, b: v if b else jnp.broadcast_to(v, (axis_size,) + v.shape), tree, flags
            )

        need_all = need if need_b else jnp.broadcast_to(need, (axis_size,))

        def fresh():
            new = jax.vmap(factorise, in_axes=axes, axis_size=axis_size)(x, dynamic)
            return jax.tree_util.tree_map(
                lambda a, b: jnp.where(need_all.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                new,
                batched(state, state_b),
            )

        out = lax.cond(jnp.any(need_all), fresh, lambda: batched(state, state_b))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return pick(need, x, state, dynamic)


def damped_newton(solver, model, args, mesh, x0, n, linear_solver=BlockBanded(), *,
                  return_factorisation=False):
    """Solve the discrete BVP by damped Newton, reusing factorisations in chord steps.

    This is written here rather than taken from optimistix because the Jacobian must stay in its
    block-banded form: optimistix's `Newton` hands a (dense or matrix-free) lineax operator to a
    generic solver, whereas here the blocks are factorised by `linear_solver` (a
    [`jaxrod.BlockBanded`][]) and the factorisation is reused for the step, the line search and
    the chord steps that follow.

    **Newton steps.** The damping uses Deuflhard's affine-invariant natural monotonicity test: a
    trial step `x + lam dx` is accepted when the simplified Newton correction
    `J(x)^{-1} F(x + lam dx)` (with the factorisation at `x`) is smaller than `(1 - lam/2) |dx|`;
    otherwise `lam` is halved.

    **Chord steps.** After a full (undamped) step whose simplified correction contracts by
    `theta = |dx_next| / |dx| <= 1/4`, the next step reuses the factorisation (a chord step, as
    in COLNEW) and is taken in full while it keeps contracting that fast; a chord step that does
    not is discarded and the iteration refactorises at the same iterate and takes a Newton step.
    Every lane of a `vmap` makes these decisions for itself. With the native kernel (CPU) a
    `vmap` runs the lanes one after the other (`jax.custom_batching.sequential_vmap`): each lane
    is then exactly the single solve, its loops stop when it converges and its conditionals
    take one branch, where a batched iteration runs every lane until the slowest converges and
    computes both branches of every conditional (measured on the Chapter 2 rod: 2.5x the
    throughput of tiles of 16 vmapped lanes). With the pure-JAX solver (the default on GPU/TPU,
    where batching pays) the lanes are batched, and the Jacobian is evaluated only when some
    lane of the batch needs it.

    The iteration stops when a step is below the tolerance `max |dx| / (atol + rtol |x|) <= 1`,
    or when the simplified correction after a full step is (it is applied before stopping).

    Returns `(x, num_steps, result, num_factorisations)`, `result` a [`jaxrod.RESULTS`][]:
    `successful`, `singular`, `nonfinite` or `max_steps_reached`; `num_steps` counts Newton and
    chord steps alike. With `return_factorisation`, a converged iteration ends with one more
    pass through the loop that only factorises the Jacobian at the solution, returned last
    (for drivers that solve with `J` at the solution, e.g. a warm-start prediction: the
    Jacobian is evaluated at the loop's one call site rather than at a second one in the
    caller's program).
    """
    if resolve_backend(linear_solver.backend) != "native":
        return _damped_newton(solver, model, args, mesh, x0, n, linear_solver,
                              return_factorisation)
    dynamic, static = eqx.partition((solver, model, args, mesh, x0), eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)

    @jax.custom_batching.sequential_vmap
    def one_lane(*leaves):
        parts = eqx.combine(jax.tree_util.tree_unflatten(treedef, list(leaves)), static)
        return _damped_newton(*parts, n, linear_solver, return_factorisation)

    return one_lane(*leaves)


def _damped_newton(solver, model, args, mesh, x0, n, linear_solver, return_factorisation):
    rtol, atol, max_steps = solver.rtol, solver.atol, solver.max_steps
    # Everything the Jacobian depends on travels explicitly into the batching rule below.
    dynamic, static = eqx.partition((solver, model, args, mesh), eqx.is_array)

    def factorise(x, dynamic):
        solver_, model_, args_, mesh_ = eqx.combine(dynamic, static)
        return factorise_jacobian(solver_, model_, args_, mesh_, x, n, linear_solver)

    def correction(state, r, rb, xa, xb):
        # dx = -J^{-1} (r, rb), its scaled sizes against xa and xb, and whether it is finite:
        # one kernel launch with the native backend.
        return linear_solver.newton_correction(state, r, rb, xa, xb, rtol, atol)

    def finite(*xs):
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in xs]))

    def cond(carry):
        step, stop, finishing = carry[5], carry[6], carry[12]
        return (~stop) & ((step < max_steps) | finishing)

    def body(carry):
        (x, state, dx_next, norm_next, finite_next, step, _, chord, result, nfact, r, rb,
         finishing) = carry
        if not return_factorisation:
            return iterate(x, state, dx_next, norm_next, finite_next, step, chord, nfact, r, rb)
        state = _refactorise_where(factorise, ~chord | finishing, x, state, dynamic)
        nfact = nfact + (~chord | finishing).astype(nfact.dtype)
        return lax.cond(
            finishing,
            lambda: (x, state, dx_next, norm_next, finite_next, step, jnp.asarray(True), chord,
                     result, nfact, r, rb, jnp.asarray(False)),
            lambda: iterate(x, state, dx_next, norm_next, finite_next, step, chord, nfact, r, rb,
                            factorised=True),
        )

    def iterate(x, state, dx_next, norm_next, finite_next, step, chord, nfact, r, rb,
                factorised=False):
        if not factorised:
            need = ~chord
            state = _refactorise_where(factorise, need, x, state, dynamic)
            nfact = nfact + need.astype(nfact.dtype)

        # The residual at x is carried from the line search that found x (or the start).
        def newton_direction():
            dx, norm, _, finite_dx = correction(state, r, rb, x, x)
            return dx, norm, finite_dx, finite(x, r, rb)

        # A chord step is the simplified correction already computed at this iterate (with its
        # size, scaled by this iterate).
        dx, norm_dx, finite_dx, finite_x = lax.cond(
            chord, lambda: (dx_next, norm_next, finite_next, jnp.asarray(True)), newton_direction
        )
        singular = ~finite_dx
        # A step already below tolerance is taken in full without a line search.
        small = norm_dx <= 1.0
        skip = small | singular | ~finite_x

        def ls_cond(ls):
            lam, accepted = ls[:2]
            return (~accepted) & (lam > 2.0**-_MAX_HALVINGS)

        def ls_body(ls):
            lam = ls[0]
            xt = x + lam * dx
            rt, rbt = residual(solver, model, args, mesh, xt, n)
            dxt, norm_t, norm_xt, finite_t = correction(state, rt, rbt, x, xt)
            ok = finite_t & (norm_t <= (1 - 0.5 * lam) * norm_dx + 1.0)
            # A chord step is tried once, in full; whether it is kept is decided below.
            return jnp.where(ok, lam, 0.5 * lam), ok | chord, xt, dxt, rt, rbt, norm_xt, finite_t

        zero = jnp.zeros((), x.dtype)
        ls0 = (jnp.asarray(1.0, x.dtype), skip, x + dx, jnp.zeros_like(dx), r, rb, zero,
               jnp.asarray(True))
        lam, accepted, xt, dxt, rt, rbt, norm_next, finite_t = lax.while_loop(
            ls_cond, ls_body, ls0
        )
        full = (~skip) & accepted & (lam == 1.0)
        contracting = finite_t & (norm_next <= CHORD_CONTRACTION * norm_dx)
        # A chord step that does not contract is discarded: refactorise at x next time.
        discard = chord & ~skip & ~contracting
        # Deuflhard's termination: after a full step, a simplified correction below tolerance
        # means the iterate has converged; apply it and stop.
        done = full & ~discard & (norm_next <= 1.0)
        xt = jnp.where(done, xt + dxt, xt)
        keep = singular | ~finite_x | discard
        x_new = jnp.where(keep, x, xt)
        r_new, rb_new = jnp.where(keep, r, rt), jnp.where(keep, rb, rbt)
        stop = small | done | ((singular | ~finite_x) & ~chord)
        # A chord step that fails (singular or non-finite) is retried as a Newton step.
        new_chord = full & ~done & contracting
        result = RESULTS.where(singular & ~chord, RESULTS.singular, RESULTS.successful)
        result = RESULTS.where(~finite_x & ~chord, RESULTS.nonfinite, result)
        # With `return_factorisation`, a converged iteration factorises at x_new once more.
        finish = jnp.asarray(return_factorisation) & (small | done)
        return (x_new, state, dxt, norm_next, finite_t, step + 1, stop & ~finish, new_chord,
                result, nfact, r_new, rb_new, finish)

    state0 = jax.eval_shape(lambda: factorise(x0, dynamic))
    state0 = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), state0)
    carry = (
        x0,
        state0,
        jnp.zeros_like(x0),
        jnp.zeros((), x0.dtype),
        jnp.asarray(True),
        jnp.asarray(0),
        jnp.asarray(False),
        jnp.asarray(False),
        RESULTS.successful,
        jnp.asarray(0),
        *residual(solver, model, args, mesh, x0, n),
        jnp.asarray(False),
    )
    x, state, _, _, _, steps, stop, _, result, nfact, _, _, _ = lax.while_loop(cond, body, carry)
    result = RESULTS.where(stop, result, RESULTS.max_steps_reached)
    if return_factorisation:
        return jax.lax.stop_gradient(x), steps, result, nfact, jax.lax.stop_gradient(state)
    return jax.lax.stop_gradient(x), steps, result, nfact
