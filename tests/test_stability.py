"""Dynamic stability (thesis A.4): one more unstable mode of the flat rod per critical growth, and
the block-banded eigenproblem against its dense assembly."""

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod

K, L0 = 0.1, 9.0


@pytest.mark.parametrize("interval", [0, 1, 2])
def test_flat_state_unstable_modes_count_critical_growths(interval):
    roots = np.asarray(jaxrod.critical_growths(K, L0, 3))
    edges = np.concatenate([[1.0 + 0.5 * (roots[0] - 1.0)], roots])
    gamma = 0.5 * (edges[interval] + edges[interval + 1])
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=gamma)
    result = jaxrod.dynamic_stability(rod, jaxrod.flat_state(rod), num_intervals=80)
    assert result.unstable_modes == interval
    assert result.stable == (interval == 0)


def test_rejects_non_rod_solution():
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=1.5)
    flat = jaxrod.flat_state(rod)
    with pytest.raises(ValueError, match="6-component"):
        jaxrod.dynamic_stability(rod, flat.components(slice(0, 2)))


def dense_sigma2(rod, sol, num):
    """The midpoint-rule eigenproblem `J v = sigma^2 M v` of thesis (A.4) assembled densely
    and solved by numpy (`J^{-1} M` restricted to the x, y unknowns): the reference for the
    block-banded path inside `dynamic_stability`."""
    x, y, n_x, n_y, n = 0, 1, 3, 4, 6  # z = (x, y, theta, n_x, n_y, m)
    mesh = np.linspace(0.0, 1.0, num + 1)
    h, um = np.diff(mesh), 0.5 * (mesh[:-1] + mesh[1:])
    q = jnp.zeros((0,))
    a = np.asarray(jax.vmap(jax.jacfwd(lambda z, u: rod.vector_field(u, z, q, None)))(
        sol.evaluate(jnp.asarray(um)), jnp.asarray(um)))
    gamma = np.asarray(jax.vmap(rod.local_growth)(jnp.asarray(um) * rod.length))
    ends = sol.evaluate(jnp.asarray(0.0)), sol.evaluate(jnp.asarray(1.0))
    ba, bb = (np.asarray(v) for v in jax.jacfwd(rod.boundary_residual, argnums=(0, 1))(
        *ends, q, None))
    size = (num + 1) * n
    jmat, mmat = np.zeros((size, size)), np.zeros((size, size))
    for i in range(num):
        rows = slice(i * n, (i + 1) * n)
        jmat[rows, i * n:(i + 1) * n] = -np.eye(n) - 0.5 * h[i] * a[i]
        jmat[rows, (i + 1) * n:(i + 2) * n] = np.eye(n) - 0.5 * h[i] * a[i]
        for j in (i, i + 1):
            mmat[i * n + n_x, j * n + x] = mmat[i * n + n_y, j * n + y] = (
                -0.5 * h[i] * gamma[i] * float(rod.length))
    jmat[num * n:, :n], jmat[num * n:, num * n:] = ba, bb
    mu = np.linalg.eigvals(np.linalg.solve(jmat, mmat))
    mu = mu[np.abs(mu) > 1e-12 * np.max(np.abs(mu))]
    sigma2 = 1.0 / mu
    return np.sort(sigma2.real[np.abs(sigma2.imag) <= 1e-6 * np.maximum(1.0, np.abs(sigma2.real))])


def test_block_banded_eigenproblem_is_the_dense_one(subcritical_diagram):
    """The lowest eigenvalues `sigma^2` of the flat and of a buckled (k = 0.625, past the
    first fold) state agree with the dense assembly to round-off."""
    rod = helpers.rod(helpers.SUBCRITICAL_K, growth=4.5)
    branch = subcritical_diagram.branches[1]
    i = len(branch.parameter) // 2
    buckled = rod.with_growth(branch.parameter[i])
    for model, sol in ((rod, jaxrod.flat_state(rod)), (buckled, branch.solutions[i])):
        banded = jaxrod.dynamic_stability(model, sol, num_intervals=40, num_eigenvalues=12,
                                          extrapolate=False).eigenvalues
        reference = dense_sigma2(model, sol, 40)[:12]
        np.testing.assert_allclose(banded, reference, rtol=1e-10, atol=1e-12)
        assert np.any(reference < 0.1)  # the low spectrum, where stability is decided
