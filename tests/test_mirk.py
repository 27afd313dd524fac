"""`jaxrod.MIRK6`, the sixth-order discretisation: accuracy against closed forms with fitted
orders (node values, the quintic interpolant, the defect), its Jacobian (closed form against
autodiff, the native kernel's block formation against the blocks formed in JAX), derivatives
against finite differences, and `vmap`/no-retrace.

As in `test_bvp.py`, a convergence study is one `vmap`-ed solve on padded meshes (a zero-length
interval is an exact identity row for MIRK6 as for Lobatto IIIA).
"""

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import bratu_exact

import jaxrod

# Newton tolerance well below the discretisation errors the fitted orders are measured from.
MIRK = jaxrod.MIRK6(rtol=1e-13, atol=1e-13)
LAM = 1.0
LADDER = (4, 8, 16)
TRACES = collections.Counter()


class Bratu(jaxrod.AbstractBVP):
    """`y'' = -lam c exp(y)`, `y(0) = y(1) = 0`, with `c = coef[0] + coef[1] u` and `lam = args`."""

    coef: jax.Array

    def vector_field(self, u, z, q, args):
        TRACES["Bratu"] += 1
        c = self.coef[0] + self.coef[1] * u
        return jnp.stack([z[1], -args * c * jnp.exp(z[0])])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0]])


def f64(x):
    return jnp.asarray(x, jnp.float64)


def fitted_order(sizes, errors):
    return -np.polyfit(np.log(sizes), np.log(errors), 1)[0]


ONES = f64([1.0, 0.0])


def solve(coef, lam, mesh, solver=MIRK):
    guess = jaxrod.Guess(mesh, jnp.zeros((mesh.shape[0], 2)))
    return jaxrod.solve_bvp(Bratu(coef), solver, guess, lam, throw=False)


@jax.jit
@jax.vmap
def batched(mesh, coef, lam):
    return solve(coef, lam, mesh)


def padded_mesh(num, total):
    return np.concatenate([np.linspace(0.0, 1.0, num + 1), np.ones(total - num)])


@pytest.fixture(scope="module")
def ladder():
    meshes = np.stack([padded_mesh(num, LADDER[-1]) for num in LADDER])
    k = len(LADDER)
    return batched(f64(meshes), jnp.broadcast_to(ONES, (k, 2)), f64(np.full(k, LAM)))


def test_mirk6_orders_against_the_closed_form(ladder):
    """Node values at order 6, the quintic interpolant between nodes at order 6 (the cubic
    Hermite one through the same nodes only at order 4), the defect at order 5."""
    sols = ladder
    assert np.all(sols.successful)
    points = np.random.default_rng(1).uniform(0.0, 1.0, 300)
    exact_points = bratu_exact(points, LAM)
    node_err, dense_err, cubic_err = [], [], []
    for k, num in enumerate(LADDER):
        mesh = np.asarray(sols.mesh[k, : num + 1])
        values = np.asarray(sols.values[k, : num + 1])
        node_err.append(np.max(np.abs(values - bratu_exact(mesh, LAM))))
        sol_k = jax.tree_util.tree_map(lambda x, k=k: x[k], sols)
        dense_err.append(np.max(np.abs(np.asarray(sol_k.evaluate(points)) - exact_points)))
        cubic = jaxrod.internal.hermite_evaluate(sol_k.mesh, sol_k.values, sol_k.derivatives,
                                                 points)
        cubic_err.append(np.max(np.abs(np.asarray(cubic) - exact_points)))
    orders = [fitted_order(LADDER, e) for e in (node_err, dense_err, cubic_err)]
    defect_order = fitted_order(LADDER, np.asarray(sols.max_defect))
    print(f"MIRK6 node {node_err}, quintic {dense_err}, cubic {cubic_err}; orders {orders}, "
          f"defect order {defect_order:.2f}")
    assert 5.6 <= orders[0] <= 6.6
    assert 5.5 <= orders[1] <= 6.6
    assert 3.6 <= orders[2] <= 4.5
    assert 4.5 <= defect_order <= 5.6
    assert node_err[-1] < 1e-9 and dense_err[-1] < 5e-9
    # The estimate bounds the interpolant's error here, as Lobatto IIIA's does.
    assert np.all(np.asarray(sols.max_defect) > np.array(dense_err))
    # The interpolant passes through the nodes with the node derivatives.
    np.testing.assert_allclose(sol_k.evaluate(sol_k.mesh), sol_k.values, rtol=0, atol=1e-15)
    # Stage points of Lobatto IIIA on the same mesh: MIRK6 is far more accurate.
    lob = solve(ONES, f64(LAM), jnp.linspace(0.0, 1.0, LADDER[-1] + 1), jaxrod.LobattoIIIA())
    lob_err = np.max(np.abs(np.asarray(lob.values) - bratu_exact(np.asarray(lob.mesh), LAM)))
    assert node_err[-1] < lob_err / 100


def test_mirk6_eigenvalue_with_unknown_parameter():
    """`y'' = -lam y`, `y(0) = y(1) = 0`, `y'(0) = 1` with `lam` unknown: `lam = pi^2`. Runs the
    native kernel's block formation with parameter columns (p = 1)."""
    model = jaxrod.BVP(
        lambda u, z, q, args: jnp.stack([z[1], -q[0] * z[0]]),
        lambda za, zb, q, args: jnp.stack([za[0], zb[0], za[1] - 1.0]),
    )
    errors = []
    for num in (8, 16):
        mesh = jnp.linspace(0.0, 1.0, num + 1)
        guess = jaxrod.Guess(mesh, jnp.stack([jnp.sin(3 * mesh) / 3, jnp.cos(3 * mesh)], 1),
                             f64([9.0]))
        sol = jaxrod.solve_bvp(model, MIRK, guess)
        errors.append(abs(float(sol.parameters[0]) - np.pi**2))
    print(f"eigenvalue errors {errors}")
    assert errors[1] < 1e-7
    assert 5.5 <= np.log2(errors[0] / errors[1]) <= 6.6


def test_mirk6_jacobian_blocks_match_autodiff_and_the_native_kernel():
    """The closed-form blocks equal forward-mode autodiff of `interval_residual`, the batched
    residual equals the interval-by-interval one, and the native kernel's own block formation
    (`stage_jacobians`) gives the factorisation of those blocks (same solves, same determinant),
    with and without unknown parameters."""

    def field(u, z, q, args):
        return jnp.stack([z[1] * (1 + u), -q[0] * jnp.sin(z[0]) + q[1] * z[1] ** 2 + args])

    with_q = jaxrod.BVP(field, lambda za, zb, q, a: jnp.stack([za[0], zb[0], za[1], zb[1]]))
    without_q = jaxrod.BVP(lambda u, z, q, a: field(u, z, jnp.array([1.3, 0.4]), a),
                           lambda za, zb, q, a: jnp.stack([za[0], zb[0]]))
    mesh = jnp.linspace(0.0, 1.0, 12) ** 1.5
    key1, key2, key3 = jax.random.split(jax.random.PRNGKey(5), 3)
    z = jax.random.normal(key1, (12, 2))
    native = jaxrod.BlockBanded("native")

    def compare(model, q):
        # One compiled program per case (eagerly, the many small operations take seconds).
        p = q.shape[1]
        closed = MIRK.interval_jacobians(model, 0.7, mesh, z, q)
        auto = jaxrod.AbstractBVPSolver.interval_jacobians(MIRK, model, 0.7, mesh, z, q)
        batched = MIRK.interval_residuals(model, 0.7, mesh, z, q)
        single = jaxrod.AbstractBVPSolver.interval_residuals(MIRK, model, 0.7, mesh, z, q)
        x = jnp.concatenate([z, q], axis=1)
        formed = native.factorise(*jaxrod.internal.collocation_jacobian_blocks(
            MIRK, model, 0.7, mesh, x, 2))
        kernel = jaxrod.internal.collocation_factorise(MIRK, model, 0.7, mesh, x, 2)
        rhs = jax.random.normal(key3, (11, 2 + p)), jnp.arange(2.0 + p)
        solves = jaxrod.internal.solve(kernel, *rhs), jaxrod.internal.solve(formed, *rhs)
        dets = ((kernel.log_abs_det, kernel.sign_det), (formed.log_abs_det, formed.sign_det))
        return closed, auto, (batched, single), solves, dets

    for model, q in ((with_q, jax.random.normal(key2, (12, 2))), (without_q, jnp.zeros((12, 0)))):
        closed, auto, (batched, single), solves, dets = jax.jit(compare, static_argnums=0)(
            model, q)
        for c, a in zip(closed, auto, strict=True):
            scale = 1 + float(jnp.max(jnp.abs(a), initial=0))
            np.testing.assert_allclose(c, a, rtol=0, atol=1e-14 * scale)
        assert float(jnp.max(jnp.abs(closed[0]))) > 0.5  # not vacuous
        np.testing.assert_allclose(batched, single, rtol=0, atol=1e-14)
        np.testing.assert_allclose(solves[0], solves[1], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dets[0][0], dets[1][0], rtol=1e-13)
        assert dets[0][1] == dets[1][1]


def _objective(coef, lam):
    sol = solve(coef, lam, jnp.linspace(0.0, 1.0, 9))
    return sol.values[0, 1] + sol.evaluate(0.3)[0]  # y'(0) + y(0.3) (the quintic interpolant)


def test_mirk6_gradients_match_finite_differences():
    grad = jax.jit(jax.grad(_objective, argnums=(0, 1)))
    coef, lam = f64([1.0, 0.4]), f64(1.2)
    g_coef, g_lam = grad(coef, lam)
    value = jax.jit(_objective)
    eps = 1e-5
    fd_lam = (value(coef, lam + eps) - value(coef, lam - eps)) / (2 * eps)
    fd_coef = [(value(coef + eps * e, lam) - value(coef - eps * e, lam)) / (2 * eps)
               for e in jnp.eye(2)]
    np.testing.assert_allclose(g_lam, fd_lam, rtol=1e-7)
    np.testing.assert_allclose(g_coef, fd_coef, rtol=1e-7)
    # Forward mode agrees with reverse mode.
    fwd = jax.jit(jax.jacfwd(_objective))(coef, lam)
    np.testing.assert_allclose(fwd, g_coef, rtol=1e-12)


def test_mirk6_vmap_matches_loop_without_retracing(ladder):
    """The batched solve (`ladder`'s program) on the 4-interval mesh padded to 16 equals the single
    solve, including a member with no solution; new values of the same shapes do not retrace."""
    lams = [0.5, 2.0, 5.0]  # no solution for lam = 5 > 3.5138...
    meshes = np.broadcast_to(padded_mesh(4, LADDER[-1]), (3, LADDER[-1] + 1))
    coefs = np.stack([[1.0, 0.1 * i] for i in range(3)])
    out = batched(f64(meshes), f64(coefs), f64(lams))
    np.testing.assert_array_equal(out.successful, [True, True, False])
    mesh = jnp.linspace(0.0, 1.0, 5)
    for i in range(2):
        single = solve(f64(coefs[i]), f64(lams[i]), mesh)
        np.testing.assert_allclose(out.values[i, :5], single.values, rtol=0, atol=1e-13)
        np.testing.assert_allclose(out.second_derivatives[i, :5], single.second_derivatives,
                                   rtol=0, atol=1e-12)
    before = TRACES["Bratu"]
    for lam in (0.7, 1.4):
        assert solve(f64([1.0, 0.2]), f64(lam), mesh).successful
    assert TRACES["Bratu"] == before


def test_mirk6_adaptive_meets_the_tolerance():
    """`solve_bvp_adaptive` refines on MIRK6's defect; the returned solution (trimmed from its
    padded mesh, quintic interpolant included) is within the tolerance of the closed form."""
    guess = jaxrod.Guess(jnp.linspace(0.0, 1.0, 5), jnp.zeros((5, 2)))
    sol = jaxrod.solve_bvp_adaptive(Bratu(ONES), guess, f64(LAM), solver=MIRK, tol=1e-9)
    assert sol.successful and float(sol.max_defect) <= 1e-9
    assert sol.second_derivatives.shape == sol.values.shape
    u = np.linspace(0.0, 1.0, 101)
    err = np.max(np.abs(np.asarray(sol.evaluate(u)) - bratu_exact(u, LAM)))
    print(f"adaptive MIRK6: {sol.mesh.shape[0]} nodes, error {err:.2e}")
    assert err < 1e-9 and sol.mesh.shape[0] < 64


def test_mirk6_solutions_remapped_by_the_drivers_stay_consistent():
    """Solutions that jaxrod rebuilds from a MIRK6 solve keep a consistent interpolant: an
    `InteriorSplit` solution mapped back by `unsplit` (second derivatives rescaled by the chain
    rule) evaluates to the closed form at sixth-order accuracy, and the flat state of a rod
    (rebuilt from a reduced problem, so its interpolant is the cubic one) equals Lobatto IIIA's."""
    split = jaxrod.InteriorSplit(Bratu(ONES), f64(0.3))
    mesh = jnp.linspace(0.0, 1.0, 9)
    guess = jaxrod.Guess(mesh, jnp.zeros((9, 4)))
    sol = split.unsplit(jaxrod.solve_bvp(split, MIRK, guess, f64(LAM)))
    assert sol.second_derivatives.shape == sol.values.shape == (17, 2)
    u = np.linspace(0.0, 1.0, 201)
    err = np.max(np.abs(np.asarray(sol.evaluate(u)) - bratu_exact(u, LAM)))
    cubic = jaxrod.internal.hermite_evaluate(sol.mesh, sol.values, sol.derivatives, u)
    cubic_err = np.max(np.abs(np.asarray(cubic) - bratu_exact(u, LAM)))
    print(f"unsplit MIRK6: quintic error {err:.2e}, cubic {cubic_err:.2e}")
    assert err < 1e-8 and err < cubic_err / 30
    # The second derivative at the split point is y'' = -lam exp(y) from either side.
    np.testing.assert_allclose(sol.second_derivatives[:, 0],
                               -LAM * np.exp(np.asarray(sol.values[:, 0])), atol=1e-9)
    rod = jaxrod.ExtensibleRod(length=20.0, foundation_stiffness=0.15, growth=1.5,
                               stiffness=jaxrod.Multiplicative(1.0, 0.3))
    flat6 = jaxrod.flat_state(rod, mesh=jnp.linspace(0.0, 1.0, 33), solver=MIRK)
    flat4 = jaxrod.flat_state(rod, mesh=jnp.linspace(0.0, 1.0, 257))
    assert flat6.second_derivatives is None
    np.testing.assert_allclose(flat6.evaluate(u), flat4.evaluate(u), rtol=0, atol=1e-6)
