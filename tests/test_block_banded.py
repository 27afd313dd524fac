"""The block-bidiagonal factorisation `jaxrod.internal.factorise` / `jaxrod.internal.solve` against
dense algebra.

The system is `A_i X_i + B_i X_{i+1} = r_i` (i = 0..N-1) closed by `C_a X_0 + C_b X_N = r_bc`;
`dense_matrix` assembles it as an `((N+1) m, (N+1) m)` matrix with the unknowns ordered node by
node and the boundary rows last.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod
import jaxrod.internal


def dense_matrix(a, b, ca, cb):
    num, m = a.shape[0], a.shape[1]
    out = np.zeros(((num + 1) * m, (num + 1) * m))
    for i in range(num):
        out[i * m : (i + 1) * m, i * m : (i + 1) * m] = a[i]
        out[i * m : (i + 1) * m, (i + 1) * m : (i + 2) * m] = b[i]
    out[num * m :, :m] = ca
    out[num * m :, num * m :] = cb
    return out


def random_system(seed, num, m, max_cond=1e4):
    """Random blocks shaped like a shooting/collocation Jacobian, with a well-conditioned system."""
    rng = np.random.default_rng(seed)
    for _ in range(100):
        a = np.eye(m) + 0.5 * rng.standard_normal((num, m, m)) / np.sqrt(m)
        b = -np.eye(m) + 0.5 * rng.standard_normal((num, m, m)) / np.sqrt(m)
        ca = rng.standard_normal((m, m))
        cb = rng.standard_normal((m, m))
        dense = dense_matrix(a, b, ca, cb)
        if np.linalg.cond(dense) < max_cond:
            return a, b, ca, cb, dense
    raise AssertionError("no well-conditioned random system found")


@jax.jit
def factorise_and_solve(a, b, ca, cb, r, r_bc):
    fact = jaxrod.internal.factorise(a, b, ca, cb)
    return jaxrod.internal.solve(fact, r, r_bc), fact.log_abs_det, fact.sign_det


# N = 1 (no reduction level), a power of two, and sizes that are padded to one (4, 8, 16); block
# sizes 1 to 4. Every reduction level costs compile time, so the sizes stay small.
SHAPES = [(1, 3), (2, 2), (3, 1), (5, 4), (12, 2)]


@pytest.mark.parametrize("num,m", SHAPES)
def test_solve_matches_dense(num, m):
    a, b, ca, cb, dense = random_system(num * 10 + m, num, m)
    rng = np.random.default_rng(1000 + num)
    r = rng.standard_normal((num, m))
    r_bc = rng.standard_normal(m)
    x, log_abs_det, sign_det = factorise_and_solve(a, b, ca, cb, r, r_bc)
    assert x.shape == (num + 1, m)
    expected = np.linalg.solve(dense, np.concatenate([r.ravel(), r_bc])).reshape(num + 1, m)
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-11 * np.max(np.abs(expected)))
    # The residual of the block system itself is at rounding level.
    x = np.asarray(x)
    res = np.einsum("nij,nj->ni", a, x[:-1]) + np.einsum("nij,nj->ni", b, x[1:])
    np.testing.assert_allclose(res, r, atol=1e-12)
    np.testing.assert_allclose(ca @ x[0] + cb @ x[-1], r_bc, atol=1e-12)
    # |det| is exact (padding to a power of two must not change it).
    _, dense_logdet = np.linalg.slogdet(dense)
    np.testing.assert_allclose(log_abs_det, dense_logdet, rtol=0, atol=1e-10)
    assert abs(float(sign_det)) == 1.0


def test_sign_det_tracks_dense_sign_along_path():
    """Along `S(t) = cos(pi t) S0 + sin(pi t) S1`, `sign_det` flips exactly when det(S(t)) does.

    `S(1) = -S0` and the system size `(N + 1) m = 21` is odd, so the dense determinant changes
    sign an odd number of times on `[0, 1]`; `N = 6` also exercises the padding.
    """
    num, m = 6, 3
    s0 = random_system(1, num, m)[:4]
    s1 = random_system(2, num, m)[:4]
    ts = np.linspace(0.0, 1.0, 201)

    def blocks(t):
        return [np.cos(np.pi * t) * x0 + np.sin(np.pi * t) * x1 for x0, x1 in zip(s0, s1)]

    path = [np.stack(xs) for xs in zip(*[blocks(t) for t in ts])]

    @jax.jit
    @jax.vmap
    def slogdet_blocks(a, b, ca, cb):
        fact = jaxrod.internal.factorise(a, b, ca, cb)
        return fact.sign_det, fact.log_abs_det

    sign, logdet = map(np.asarray, slogdet_blocks(*path))
    dense = np.stack([dense_matrix(*blocks(t)) for t in ts])
    dense_sign, dense_logdet = np.linalg.slogdet(dense)
    # Leave out samples within rounding of a root, where the dense sign itself is unreliable.
    keep = np.linalg.cond(dense) < 1e10
    assert np.sum(keep) > 190
    np.testing.assert_allclose(logdet[keep], dense_logdet[keep], atol=1e-9)
    assert len(np.unique(dense_sign[keep])) == 2, "the path should cross det = 0"
    # sign_det agrees with the dense sign up to one factor fixed by (N, m).
    relative = sign[keep] * dense_sign[keep]
    assert np.all(relative == relative[0])


def test_linear_transpose_is_dense_transposed_solve():
    """`solve` is linear in its right-hand side, and its transpose is the adjoint solve."""
    num, m = 3, 2
    a, b, ca, cb, dense = random_system(3, num, m)

    @jax.jit
    def transposed_solve(a, b, ca, cb, cot):
        fact = jaxrod.internal.factorise(a, b, ca, cb)
        solve = lambda r, r_bc: jaxrod.internal.solve(fact, r, r_bc)
        return jax.linear_transpose(solve, jnp.zeros((num, m)), jnp.zeros(m))(cot)

    cot = np.random.default_rng(4).standard_normal((num + 1, m))
    ct_r, ct_rbc = transposed_solve(a, b, ca, cb, cot)
    expected = np.linalg.solve(dense.T, cot.ravel())
    np.testing.assert_allclose(ct_r, expected[: num * m].reshape(num, m), atol=1e-12)
    np.testing.assert_allclose(ct_rbc, expected[num * m :], atol=1e-12)


def test_stable_for_stiff_problem():
    """z'' = c^2 z, c = 60, z(0) = z(1) = 1: growing and decaying modes like exp(+-60 u).

    The exact solution cosh(c (u - 1/2)) / cosh(c / 2) falls to ~2e-13 at u = 1/2.

    The blocks are the exact flow over each interval (multiple shooting with an exact integrator),
    so the discrete solution is the exact one at the nodes. Condensing the system onto `X_0` and
    marching forward (single shooting) amplifies rounding by exp(60) ~ 1e26; the structured QR
    reduction must not.
    """
    c, num = 60.0, 12
    h = 1.0 / num
    phi = np.array([[np.cosh(c * h), np.sinh(c * h) / c], [c * np.sinh(c * h), np.cosh(c * h)]])
    a = np.broadcast_to(phi, (num, 2, 2))
    b = np.broadcast_to(-np.eye(2), (num, 2, 2))
    ca = np.array([[1.0, 0.0], [0.0, 0.0]])
    cb = np.array([[0.0, 0.0], [1.0, 0.0]])
    r, r_bc = np.zeros((num, 2)), np.array([1.0, 1.0])
    x, _, _ = factorise_and_solve(a, b, ca, cb, r, r_bc)
    u = np.linspace(0.0, 1.0, num + 1)
    exact = np.stack(
        [np.cosh(c * (u - 0.5)) / np.cosh(c / 2), c * np.sinh(c * (u - 0.5)) / np.cosh(c / 2)],
        axis=1,
    )
    np.testing.assert_allclose(x[:, 0], exact[:, 0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(x[:, 1], exact[:, 1], rtol=0, atol=1e-13 * c)

    # Condensation on the same system: accurate X_0, then hopeless forward.
    x0 = np.linalg.solve(ca + cb @ np.linalg.matrix_power(phi, num), r_bc)
    marched = np.stack([np.linalg.matrix_power(phi, i) @ x0 for i in range(num + 1)])
    assert np.max(np.abs(marched[:, 0] - exact[:, 0])) > 1e3
