"""The Newton iteration with chord steps (`jaxrod._bvp.newton.damped_newton`).

Bratu's problem `y'' = -lam exp(y)`, `y(0) = y(1) = 0` on 50 intervals: chord steps must give the
discrete solution plain Newton gives (within the Newton tolerance), with fewer factorisations,
every lane of a `vmap` must be exactly the single solve (same iterates, steps and
factorisations), and both linear-algebra backends must agree.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod
from jaxrod import BlockBanded
from jaxrod._bvp import newton  # white-box: the iteration, its chord threshold monkeypatched

BRATU = jaxrod.BVP(
    lambda u, z, q, lam: jnp.stack([z[1], -lam * jnp.exp(z[0])]),
    lambda za, zb, q, lam: jnp.stack([za[0], zb[0]]),
)
SOLVER = jaxrod.LobattoIIIA()
MESH = jnp.linspace(0.0, 1.0, 51)
LAMS = (0.5, 1.0, 2.0, 3.0)


def run(lam, linear_solver=BlockBanded()):
    x0 = jnp.zeros((51, 2))
    return newton.damped_newton(SOLVER, BRATU, lam, MESH, x0, 2, linear_solver)


@pytest.fixture(scope="module")
def chord_and_newton():
    chord = [jax.jit(run)(jnp.asarray(lam)) for lam in LAMS]
    saved = newton.CHORD_CONTRACTION
    newton.CHORD_CONTRACTION = 0.0  # never keep a factorisation: plain damped Newton
    try:
        plain = [jax.jit(lambda lam: run(lam))(jnp.asarray(lam)) for lam in LAMS]
    finally:
        newton.CHORD_CONTRACTION = saved
    return chord, plain


def test_chord_steps_save_factorisations_not_accuracy(chord_and_newton):
    chord, plain = chord_and_newton
    for (x, steps, result, nfact), (xp, steps_p, result_p, nfact_p) in zip(chord, plain):
        assert result == jaxrod.RESULTS.successful and result_p == jaxrod.RESULTS.successful
        # Plain Newton factorises at every step; the chord iteration far less often.
        assert int(nfact_p) == int(steps_p)
        assert int(nfact) < int(nfact_p)
        # Both stop with a correction below tolerance (rtol = atol = 1e-10): same solution.
        scale = 1e-10 * (1 + np.abs(np.asarray(xp)))
        assert np.all(np.abs(np.asarray(x) - np.asarray(xp)) <= scale)
    assert sum(int(c[3]) for c in chord) < sum(int(p[3]) for p in plain)


def test_every_lane_is_its_own_solve(chord_and_newton):
    chord, _ = chord_and_newton
    lams = jnp.asarray((*LAMS, 5.0))  # lam = 5 has no solution: that lane fails alone
    x, steps, result, nfact = jax.jit(jax.vmap(run))(lams)
    for i, single in enumerate(chord):
        np.testing.assert_array_equal(x[i], single[0])
        assert int(steps[i]) == int(single[1]) and int(nfact[i]) == int(single[3])
    assert int(result._value[-1]) == jaxrod.RESULTS.max_steps_reached._value


def test_backends_agree():
    lam = jnp.asarray(2.0)
    x_native = jax.jit(lambda lam: run(lam, BlockBanded("native")))(lam)[0]
    x_jax = jax.jit(lambda lam: run(lam, BlockBanded("jax")))(lam)[0]
    np.testing.assert_allclose(x_native, x_jax, rtol=0, atol=1e-10)


def test_implicit_adjoint_linear_solver_is_used():
    """`ImplicitAdjoint(linear_solver=...)` picks the tangent/adjoint solver: the native and
    pure-JAX block solvers and a dense `lineax.LU` give the same gradient, which matches a
    central finite difference."""
    import lineax as lx

    guess = jaxrod.Guess(MESH, jnp.zeros((51, 2)))

    def peak(lam, linear_solver):
        adjoint = jaxrod.ImplicitAdjoint(linear_solver=linear_solver)
        sol = jaxrod.solve_bvp(BRATU, SOLVER, guess, lam, adjoint=adjoint, throw=False)
        return sol.values[25, 0]

    lam = jnp.asarray(1.5)
    grads = [
        jax.grad(peak)(lam, solver)
        for solver in (BlockBanded("native"), BlockBanded("jax"), lx.LU())
    ]
    eps = 1e-5
    fd = (peak(lam + eps, BlockBanded()) - peak(lam - eps, BlockBanded())) / (2 * eps)
    np.testing.assert_allclose(grads, float(grads[0]), rtol=1e-10)
    np.testing.assert_allclose(float(grads[0]), float(fd), rtol=1e-6)
    forward = jax.jvp(lambda lam: peak(lam, BlockBanded()), (lam,), (jnp.asarray(1.0),))[1]
    np.testing.assert_allclose(float(forward), float(grads[0]), rtol=1e-10)


def test_kernel_forms_the_collocation_blocks():
    """The native kernel forms the Lobatto IIIA Jacobian blocks itself from the field's
    Jacobians (`jaxrod.internal.collocation_factorise`): the same factorisation as the blocks
    formed in JAX, without unknown parameters (Bratu, one problem) and with one (batched, two
    lanes); and the Newton correction in one launch (`newton_correction`) agrees with the
    pure-JAX composition."""
    from jaxrod.internal import (
        collocation_factorise,
        collocation_jacobian_blocks,
        collocation_residual,
    )

    # y'' = -q exp(y) + u, y(0) = y(1) = 0, y'(0) = 1 with q unknown (p = 1).
    with_q = jaxrod.BVP(
        lambda u, z, q, _: jnp.stack([z[1], -q[0] * jnp.exp(z[0]) + u]),
        lambda za, zb, q, _: jnp.stack([za[0], zb[0], za[1] - 1.0]),
    )
    u = MESH[:, None]
    native, pure = BlockBanded("native"), BlockBanded("jax")

    def both(model, args, x):
        kernel = collocation_factorise(SOLVER, model, args, MESH, x, 2, linear_solver=native)
        operator = jaxrod.BlockBandedOperator(
            *collocation_jacobian_blocks(SOLVER, model, args, MESH, x, 2))
        formed, jstate = native.init(operator, {}), pure.init(operator, {})
        r, rb = collocation_residual(SOLVER, model, args, MESH, x, 2)
        corrections = [
            s.newton_correction(st, r, rb, x, 2 * x, 1e-6, 1e-8)
            for s, st in ((native, kernel), (native, formed), (pure, jstate))
        ]
        return corrections, kernel, formed

    x_bratu = jnp.concatenate([jnp.sin(3 * u), jnp.cos(2 * u)], axis=1)
    x_q = jnp.concatenate([u * (1 - u), 1 - 2 * u, 0.7 + 0 * u], axis=1)
    lanes = [jax.jit(lambda x: both(BRATU, jnp.asarray(2.0), x))(x_bratu)]
    batched = jax.jit(jax.vmap(lambda x: both(with_q, None, x)))(jnp.stack([x_q, 1.1 * x_q]))
    lanes += [jax.tree_util.tree_map(lambda v: v[i], batched) for i in (0, 1)]
    for corrections, kernel, formed in lanes:
        (dx, na, nb, ok), (dx_formed, *_), (dx_jax, na_jax, nb_jax, ok_jax) = corrections
        assert bool(ok) and bool(ok_jax) and np.all(np.isfinite(dx_formed))
        np.testing.assert_allclose(dx, dx_formed, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dx, dx_jax, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose([na, nb], [na_jax, nb_jax], rtol=1e-10)
        np.testing.assert_allclose(kernel.log_abs_det, formed.log_abs_det, rtol=1e-13)
        assert float(kernel.sign_det) == float(formed.sign_det)
