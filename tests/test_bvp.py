"""Core tests of `jaxrod.solve_bvp` with `LobattoIIIA` collocation and `MultipleShooting`.

Compilation dominates the run time, so the tests reuse a handful of compiled solves: every solve
of `CoefBratu` on an 8-interval (collocation) or 4-interval (shooting) mesh with `throw=False`
hits the same `eqx.filter_jit` cache entry, and convergence studies solve all their meshes in a
single `vmap`-ed call (see `padded_mesh`).
"""

import collections

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import bratu_exact

import jaxrod

COLLOCATION = jaxrod.LobattoIIIA()
SHOOTING = jaxrod.MultipleShooting()
# Mesh sizes of the shared compiled solves: accuracy of shooting is set by the ODE tolerances.
NUM = {COLLOCATION: 8, SHOOTING: 4}
SOLVERS = pytest.mark.parametrize("solver", [COLLOCATION, SHOOTING], ids=["lobatto", "shooting"])

LAM = 1.0
LADDER = (8, 16, 32, 64)
COEF = np.array([1.0, 1.3, 0.7, 1.2, 0.9])
ONES = np.ones(5)

# Counts how often JAX traces `CoefBratu.vector_field` (it is plain Python, run only at trace time).
TRACES = collections.Counter()


class CoefBratu(jaxrod.AbstractBVP):
    """y'' = -lam c(u) exp(y), y(0) = y(1) = 0, with `lam = args`.

    `c` is piecewise linear through the node values `coef` on uniform knots; `c = 1` is Bratu's
    problem. `coef` is the array field the gradient tests differentiate.
    """

    coef: jax.Array

    def vector_field(self, u, z, q, args):
        TRACES["CoefBratu"] += 1
        knots = jnp.linspace(0.0, 1.0, self.coef.shape[0])
        c = jnp.interp(u, knots, self.coef)
        return jnp.stack([z[1], -args * c * jnp.exp(z[0])])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0]])


def f64(x):
    # An explicit dtype gives strongly typed arrays, so every call has the same jit signature.
    return jnp.asarray(x, jnp.float64)


def zero_guess(num, n=2):
    return jaxrod.Guess(jnp.linspace(0.0, 1.0, num + 1), jnp.zeros((num + 1, n)))


def solve_bratu(solver, coef=ONES, lam=LAM, guess=None, throw=False):
    """The shared compiled solve of `CoefBratu` (one cache entry per solver and `throw`)."""
    guess = zero_guess(NUM[solver]) if guess is None else guess
    return jaxrod.solve_bvp(CoefBratu(f64(coef)), solver, guess, f64(lam), throw=throw)


def padded_mesh(num, total):
    """The uniform `num`-interval mesh, padded to `total` intervals by repeating the node u = 1.

    A zero-length interval is an exact identity row (`z_{i+1} = z_i`), so the padded mesh has the
    same discrete solution as the plain one (checked in `test_collocation_bratu_order`), while
    meshes of different sizes share one shape and are solved in a single compiled `vmap`.
    """
    return np.concatenate([np.linspace(0.0, 1.0, num + 1), np.ones(total - num)])


def fitted_order(sizes, errors):
    return -np.polyfit(np.log(sizes), np.log(errors), 1)[0]


def take(tree, k):
    return jax.tree_util.tree_map(lambda x: x[k], tree)


@jax.jit
@jax.vmap
def batched_bratu(mesh, coef, lam):
    """Collocation solves of `CoefBratu` on `LADDER[-1]`-interval (padded) meshes, batched."""
    guess = jaxrod.Guess(mesh, jnp.zeros((LADDER[-1] + 1, 2)))
    return solve_bratu(COLLOCATION, coef, lam, guess)


@pytest.fixture(scope="module")
def bratu_ladder():
    """Collocation solutions of Bratu's problem (lam = 1) on 8, 16, 32 and 64 intervals."""
    meshes = np.stack([padded_mesh(num, LADDER[-1]) for num in LADDER])
    coefs = np.broadcast_to(ONES, (len(LADDER), ONES.shape[0]))
    return batched_bratu(f64(meshes), f64(coefs), f64(np.full(len(LADDER), LAM)))


def nodal_errors(sols, exact):
    errors = []
    for k, num in enumerate(LADDER):
        mesh = np.asarray(sols.mesh[k, : num + 1])
        errors.append(np.max(np.abs(np.asarray(sols.values[k, : num + 1]) - exact(mesh))))
    return np.array(errors)


# --- 1. Accuracy against closed forms ------------------------------------------------------------


def test_collocation_bratu_order(bratu_ladder):
    sols = bratu_ladder
    assert np.all(sols.successful)
    errors = nodal_errors(sols, lambda u: bratu_exact(u, LAM))
    order = fitted_order(LADDER, errors)
    print(f"Bratu nodal errors {errors}, order {order:.3f}")
    assert 3.8 <= order <= 4.3
    assert errors[-1] < 1e-9
    # Padding with zero-length intervals is exact: the same as the plain 8-interval solve.
    plain = solve_bratu(COLLOCATION)
    np.testing.assert_allclose(sols.values[0, :9], plain.values, rtol=0, atol=1e-13)
    np.testing.assert_allclose(sols.values[0, 9:], plain.values[-1:].repeat(56, 0), atol=1e-13)


def test_collocation_linear_order():
    """y'' = k^2 y, y(0) = 1, y'(1) = 0: y = cosh(k (1 - u)) / cosh(k), k = 3."""
    k = 3.0
    model = jaxrod.BVP(
        lambda u, z, q, args: jnp.stack([z[1], args**2 * z[0]]),
        lambda za, zb, q, args: jnp.stack([za[0] - 1.0, zb[1]]),
    )

    def exact(u):
        return np.stack([np.cosh(k * (1 - u)), -k * np.sinh(k * (1 - u))], -1) / np.cosh(k)

    meshes = f64(np.stack([padded_mesh(num, LADDER[-1]) for num in LADDER]))
    solve = lambda mesh: jaxrod.solve_bvp(
        model, COLLOCATION, jaxrod.Guess(mesh, jnp.zeros((mesh.shape[0], 2))), f64(k), throw=False
    )
    sols = jax.vmap(solve)(meshes)
    assert np.all(sols.successful)
    # Newton on a linear problem: one step, then a second that confirms convergence.
    assert np.all(sols.num_steps <= 2)
    errors = nodal_errors(sols, exact)
    order = fitted_order(LADDER, errors)
    print(f"linear nodal errors {errors}, order {order:.3f}")
    assert 3.8 <= order <= 4.3


def test_shooting_bratu(bratu_ladder):
    sol = solve_bratu(SHOOTING)
    assert sol.successful
    mesh = np.asarray(sol.mesh)
    error = np.max(np.abs(np.asarray(sol.values) - bratu_exact(mesh, LAM)))
    print(f"shooting Bratu error {error:.2e}")
    assert error < 1e-8
    # Agrees with collocation on 64 intervals (whose error is ~1e-10) at the shooting nodes.
    fine = np.asarray(bratu_ladder.values[-1, :: LADDER[-1] // NUM[SHOOTING]])
    np.testing.assert_allclose(sol.values, fine, rtol=0, atol=1e-9)


# --- 2. Unknown parameters and non-separated boundary conditions ---------------------------------

# y'' + lam y = 0, y(0) = y(1) = 0, y'(0) = 1: lam = pi^2, y = sin(pi u) / pi.
DIRICHLET_EIGEN = jaxrod.BVP(
    lambda u, z, q, args: jnp.stack([z[1], -q[0] * z[0]]),
    lambda za, zb, q, args: jnp.stack([za[0], zb[0], za[1] - 1.0]),
)
# The same equation with y(0) = 0, y'(0) = 1 and the coupled condition y'(1) + y'(0) / 2 = 0:
# cos(sqrt(lam)) = -1/2, so lam = (2 pi / 3)^2 and y = sin(w u) / w with w = 2 pi / 3.
COUPLED_EIGEN = jaxrod.BVP(
    lambda u, z, q, args: jnp.stack([z[1], -q[0] * z[0]]),
    lambda za, zb, q, args: jnp.stack([za[0], za[1] - 1.0, zb[1] + 0.5 * za[1]]),
)


def eigen_guess(mesh, lam):
    """A rough guess: y = u (1 - u) and the eigenvalue `lam`."""
    mesh = f64(mesh)
    values = jnp.stack([mesh * (1 - mesh), 1 - 2 * mesh], axis=1)
    return jaxrod.Guess(mesh, values, parameters=[lam])


def test_collocation_eigenvalue_order():
    sizes = (8, 16)
    meshes = f64(np.stack([padded_mesh(num, sizes[-1]) for num in sizes]))
    sols = jax.vmap(
        lambda mesh: jaxrod.solve_bvp(
            DIRICHLET_EIGEN, COLLOCATION, eigen_guess(mesh, 8.0), throw=False
        )
    )(meshes)
    assert np.all(sols.successful)
    errors = np.abs(np.asarray(sols.parameters[:, 0]) - np.pi**2)
    order = np.log2(errors[0] / errors[1])
    print(f"eigenvalue errors {errors}, order {order:.3f}")
    assert 3.8 <= order <= 4.3
    assert errors[1] < 1e-4
    u = np.asarray(sols.mesh[1])
    np.testing.assert_allclose(sols.values[1, :, 0], np.sin(np.pi * u) / np.pi, atol=1e-5)


@SOLVERS
def test_coupled_eigenvalue(solver):
    num = NUM[solver]
    sol = jaxrod.solve_bvp(COUPLED_EIGEN, solver, eigen_guess(np.linspace(0, 1, num + 1), 3.0))
    w = 2 * np.pi / 3
    u = np.asarray(sol.mesh)
    lam_error = abs(float(sol.parameters[0]) - w**2)
    error = np.max(np.abs(np.asarray(sol.values) - np.stack([np.sin(w * u) / w, np.cos(w * u)], 1)))
    print(f"coupled eigenvalue error {lam_error:.2e}, state error {error:.2e}")
    tol = 1e-4 if solver is COLLOCATION else 1e-9  # O(h^4) on 8 intervals; ODE tolerances
    assert lam_error < tol and error < tol


def test_collocation_periodic():
    """y'' = k^2 y + cos(2 pi u), periodic: y = -cos(2 pi u) / (4 pi^2 + k^2)."""
    model = jaxrod.BVP(
        lambda u, z, q, args: jnp.stack([z[1], args**2 * z[0] + jnp.cos(2 * jnp.pi * u)]),
        lambda za, zb, q, args: za - zb,
    )
    num = 16
    sol = jaxrod.solve_bvp(model, COLLOCATION, zero_guess(num), f64(1.0))
    u = np.asarray(sol.mesh)
    d = 4 * np.pi**2 + 1.0
    exact = np.stack([-np.cos(2 * np.pi * u) / d, 2 * np.pi * np.sin(2 * np.pi * u) / d], axis=1)
    error = np.max(np.abs(np.asarray(sol.values) - exact))
    print(f"periodic error {error:.2e}")
    assert error < 3e-6


# --- 3. Derivatives ------------------------------------------------------------------------------


def _objective(solver):
    num = NUM[solver]

    def objective(model, lam):
        sol = jaxrod.solve_bvp(model, solver, zero_guess(num), lam, throw=False)
        return sol.values[0, 1] + sol.values[num // 2, 0]  # y'(0) + y(1/2)

    return objective


def _finite_differences(solver, coef, lam, eps=1e-4):
    num = NUM[solver]

    def value(coef, lam):
        sol = solve_bratu(solver, coef, lam)
        assert sol.successful
        return float(sol.values[0, 1] + sol.values[num // 2, 0])

    d_lam = (value(coef, lam + eps) - value(coef, lam - eps)) / (2 * eps)
    d_coef = []
    for i in range(coef.shape[0]):
        step = eps * np.eye(coef.shape[0])[i]
        d_coef.append((value(coef + step, lam) - value(coef - step, lam)) / (2 * eps))
    return np.array(d_coef), d_lam


def _check_derivatives(solver, model_grads, lam_grads):
    """Each of `model_grads`, `lam_grads` holds the (reverse, forward) derivatives."""
    fd_coef, fd_lam = _finite_differences(solver, COEF, LAM)
    for model_grad, lam_grad in zip(model_grads, lam_grads):
        np.testing.assert_allclose(lam_grad, fd_lam, rtol=1e-6)
        scale = np.max(np.abs(fd_coef))
        np.testing.assert_allclose(model_grad.coef, fd_coef, rtol=0, atol=1e-6 * scale)
    (rev_model, fwd_model), (rev_lam, fwd_lam) = model_grads, lam_grads
    np.testing.assert_allclose(fwd_model.coef, rev_model.coef, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fwd_lam, rev_lam, rtol=1e-12)


def _derivatives(objective):
    """Reverse- and forward-mode derivatives of `objective(model, lam)` in `model.coef` and `lam`,
    from one `jax.linearize` (one compiled program with one forward solve): the forward-mode
    Jacobian is the linearised map on the basis tangents (`jax.jacfwd` is `vmap` of the same
    JVP) and the gradient is its `jax.linear_transpose` (which is how `jax.grad` computes a
    VJP). Returns `((rev_model, fwd_model), (rev_lam, fwd_lam))`."""

    @jax.jit
    def derivatives(model, lam):
        _, jvp = jax.linearize(objective, model, lam)
        rev_model, rev_lam = jax.linear_transpose(jvp, model, lam)(jnp.ones(()))
        basis = jnp.eye(model.coef.shape[0])
        fwd_coef = jax.vmap(lambda t: jvp(CoefBratu(t), jnp.zeros(())))(basis)
        fwd_lam = jvp(CoefBratu(jnp.zeros_like(model.coef)), jnp.ones(()))
        return (rev_model, CoefBratu(fwd_coef)), (rev_lam, fwd_lam)

    return derivatives


def test_collocation_gradients_match_finite_differences():
    """Reverse and forward mode (`_derivatives`) with respect to the model's array field `coef`
    and to `args` agree with central differences."""
    model_grads, lam_grads = _derivatives(_objective(COLLOCATION))(CoefBratu(f64(COEF)), f64(LAM))
    _check_derivatives(COLLOCATION, model_grads, lam_grads)


@pytest.mark.slow
def test_shooting_gradients_match_finite_differences():
    """As for collocation, for multiple shooting (whose residual runs diffrax's while loops and is
    differentiated through a materialised parameter Jacobian).

    Compiling a shooting solve's derivatives is expensive (diffrax), so both modes come from one
    `jax.linearize` (`_derivatives`).
    """
    model_grads, lam_grads = _derivatives(_objective(SHOOTING))(CoefBratu(f64(COEF)), f64(LAM))
    _check_derivatives(SHOOTING, model_grads, lam_grads)


# --- 4. jit and vmap -----------------------------------------------------------------------------


def test_vmap_matches_loop():
    """`vmap` over `args` and a model field equals single solves, including a failing member.

    The batched solve is the one of `bratu_ladder` (compiled once), here on the 8-interval mesh
    padded to 64 intervals; the single solves are on the plain 8-interval mesh.
    """
    lams = [0.5, 2.0, 3.0, 5.0]  # no solution for lam = 5 > 3.5138...; batch size as the ladder's
    coefs = np.stack([COEF * (1 + 0.05 * i) for i in range(len(lams))])
    meshes = np.broadcast_to(padded_mesh(8, LADDER[-1]), (len(lams), LADDER[-1] + 1))
    batched = batched_bratu(f64(meshes), f64(coefs), f64(lams))
    np.testing.assert_array_equal(batched.successful, [True, True, True, False])
    for i in range(len(lams)):
        single = solve_bratu(COLLOCATION, coefs[i], lams[i])
        assert single.result == take(batched.result, i)
        assert single.num_steps == batched.num_steps[i]
        if single.successful:
            np.testing.assert_allclose(batched.values[i, :9], single.values, rtol=0, atol=1e-14)
            np.testing.assert_allclose(batched.derivatives[i, :9], single.derivatives, atol=1e-14)


def test_same_shapes_do_not_retrace():
    solve_bratu(COLLOCATION, COEF, 1.0)
    before = TRACES["CoefBratu"]
    other_guess = jaxrod.Guess(jnp.linspace(0.0, 1.0, 9) ** 2, jnp.full((9, 2), 0.1))
    for coef, lam, guess in [(COEF * 1.1, 0.7, None), (ONES, 2.0, None), (COEF, 1.0, other_guess)]:
        assert solve_bratu(COLLOCATION, coef, lam, guess).successful
    assert TRACES["CoefBratu"] == before
    # The counter does see a trace (abstract evaluation for a new mesh size, nothing compiled).
    jax.eval_shape(lambda: solve_bratu(COLLOCATION, guess=zero_guess(9)))
    assert TRACES["CoefBratu"] > before


# --- 5. Failure reporting ------------------------------------------------------------------------


def test_no_solution_reported():
    sol = solve_bratu(COLLOCATION, lam=5.0)  # beyond the fold at lam = 3.5138...
    assert not sol.successful
    assert sol.result != jaxrod.RESULTS.successful
    assert sol.result == jaxrod.RESULTS.max_steps_reached
    assert sol.num_steps == COLLOCATION.max_steps


def test_no_solution_raises_with_advice():
    with pytest.raises(eqx.EquinoxRuntimeError) as info:
        jax.block_until_ready(solve_bratu(COLLOCATION, lam=5.0, throw=True))
    message = str(info.value)
    assert "did not converge within `max_steps`" in message
    assert "better initial guess" in message
    # A solvable problem passes through the same compiled solve without raising.
    assert solve_bratu(COLLOCATION, lam=1.0, throw=True).successful


def test_nonfinite_inputs_reported():
    for coef, lam in [(COEF, np.nan), (np.where(np.arange(5) == 2, np.inf, COEF), LAM)]:
        sol = solve_bratu(COLLOCATION, coef, lam)
        assert not sol.successful
        assert sol.result == jaxrod.RESULTS.nonfinite
    nan_guess = jaxrod.Guess(jnp.linspace(0.0, 1.0, 9), jnp.full((9, 2), jnp.nan))
    assert solve_bratu(COLLOCATION, guess=nan_guess).result == jaxrod.RESULTS.nonfinite


def test_shooting_failure_reported_without_raising():
    for lam in [5.0, np.nan]:
        sol = jax.block_until_ready(solve_bratu(SHOOTING, lam=lam))
        assert not sol.successful


def test_bad_shapes_raise_value_error():
    model = CoefBratu(f64(ONES))
    mesh = jnp.linspace(0.0, 1.0, 9)
    with pytest.raises(ValueError, match=r"guess.values must have shape \(nodes, state\) = \(9"):
        jaxrod.solve_bvp(model, COLLOCATION, jaxrod.Guess(mesh, jnp.zeros((8, 2))), f64(LAM))
    with pytest.raises(ValueError, match="guess.mesh must be 1-D with at least 2 nodes"):
        jaxrod.solve_bvp(model, COLLOCATION, jaxrod.Guess(mesh[:1], jnp.zeros((1, 2))), f64(LAM))
    three_bcs = jaxrod.BVP(model.vector_field, lambda za, zb, q, args: jnp.stack([*za, zb[0]]))
    with pytest.raises(ValueError, match=r"boundary_residual returned shape \(3,\).*n \+ p = 2"):
        jaxrod.solve_bvp(three_bcs, COLLOCATION, zero_guess(8), f64(LAM))
    # An eigenvalue problem given no initial eigenvalue: 3 residuals for n + p = 2.
    with pytest.raises(ValueError, match=r"p = 0 unknown parameters needs n \+ p = 2"):
        jaxrod.solve_bvp(DIRICHLET_EIGEN, COLLOCATION, zero_guess(8))
    with pytest.raises(ValueError, match=r"vector_field returned shape \(3,\), expected \(2,\)"):
        wide = jaxrod.BVP(lambda u, z, q, args: jnp.zeros(3), model.boundary_residual)
        jaxrod.solve_bvp(wide, COLLOCATION, zero_guess(8), f64(LAM))


def test_bad_mesh_raises():
    values = jnp.zeros((9, 2))
    decreasing = jnp.array([0.0, 0.1, 0.3, 0.2, 0.5, 0.6, 0.7, 0.9, 1.0])
    not_to_one = jnp.linspace(0.0, 0.9, 9)
    for mesh in [decreasing, not_to_one]:
        with pytest.raises(eqx.EquinoxRuntimeError, match="non-decreasing from 0 to 1"):
            jax.block_until_ready(solve_bratu(COLLOCATION, guess=jaxrod.Guess(mesh, values)))


# --- 6. Interpolant and error estimate -----------------------------------------------------------


def test_interpolant_and_defect_orders(bratu_ladder):
    sols = bratu_ladder
    points = np.random.default_rng(0).uniform(0.0, 1.0, 200)

    @jax.jit
    @jax.vmap
    def evaluate(sol):
        return sol.evaluate(points), sol.evaluate(sol.mesh), sol.evaluate(0.5)

    between, at_nodes, scalar = evaluate(sols)
    assert between.shape == (len(LADDER), 200, 2) and scalar.shape == (len(LADDER), 2)
    np.testing.assert_allclose(at_nodes, sols.values, rtol=0, atol=1e-15)
    errors = np.max(np.abs(np.asarray(between) - bratu_exact(points, LAM)), axis=(1, 2))
    order = fitted_order(LADDER, errors)
    print(f"interpolant errors {errors}, order {order:.3f}")
    assert 3.7 <= order <= 4.4
    defects = np.asarray(sols.max_defect)
    defect_order = fitted_order(LADDER, defects)
    print(f"defects {defects}, order {defect_order:.3f}")
    assert 2.7 <= defect_order <= 3.3
    # On this problem the (relative, derivative-based) estimate bounds the interpolant's error.
    assert np.all(defects > errors)


def test_collocation_jacobian_blocks_match_autodiff():
    """LobattoIIIA's closed-form Jacobian blocks (from the field's Jacobians at the nodes and the
    midpoints) equal forward-mode autodiff of its interval residual, with and without unknown
    parameters (parameters differing from node to node, as in a Newton iterate)."""
    def field(u, z, q, args):
        return jnp.stack([z[1] * (1 + u), -q[0] * jnp.sin(z[0]) + q[1] * z[1] ** 2 + args])

    model = jaxrod.BVP(field, lambda za, zb, q, args: jnp.stack([za[0], zb[0], za[1], zb[1]]))
    mesh = jnp.linspace(0.0, 1.0, 12) ** 1.5
    key1, key2 = jax.random.split(jax.random.PRNGKey(3))
    z = jax.random.normal(key1, (12, 2))
    for q in (jax.random.normal(key2, (12, 2)), jnp.zeros((12, 0))):
        m = model if q.shape[1] else jaxrod.BVP(
            lambda u, z, q, args: field(u, z, jnp.array([1.3, 0.4]), args),
            lambda za, zb, q, args: jnp.stack([za[0], zb[0]]),
        )
        closed = COLLOCATION.interval_jacobians(m, 0.7, mesh, z, q)
        auto = jaxrod.AbstractBVPSolver.interval_jacobians(COLLOCATION, m, 0.7, mesh, z, q)
        for c, a in zip(closed, auto, strict=True):
            assert c.shape == a.shape
            scale = 1 + float(jnp.max(jnp.abs(a), initial=0))
            np.testing.assert_allclose(c, a, rtol=0, atol=1e-14 * scale)
        assert float(jnp.max(jnp.abs(closed[0]))) > 0.5  # not vacuous
