"""Dynamic stability of rod equilibria (thesis Appendix A.4)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp.solution import Solution
from .._cache import cached_jit
from .rod import NX, NY, AbstractPlanarRod, X, Y


class Stability(eqx.Module):
    """The result of [`jaxrod.dynamic_stability`][].

    **Attributes:** `stable` (no perturbation grows), `unstable_modes` (how many eigenvalues
    `sigma^2 < 0`), `eigenvalues` (the real parts of the smallest few `sigma^2`, ascending).
    """

    stable: bool = eqx.field(static=True)
    unstable_modes: int = eqx.field(static=True)
    eigenvalues: np.ndarray


def dynamic_stability(
    rod: AbstractPlanarRod,
    sol: Solution,
    *,
    num_intervals: int = 100,
    num_eigenvalues: int = 6,
    tol: float = 1e-8,
    extrapolate: bool = True,
) -> Stability:
    """Dynamic stability of an equilibrium `sol` of `rod` by the test of thesis Appendix A.4.

    Adding inertia, `n_x' = k (x - S0) + gamma x_TT`, `n_y' = k (y - eps xi) + gamma y_TT`, and
    perturbing the equilibrium as `e^{i sigma T}` gives the linear eigenproblem
    `dz' = (df/dz + sigma^2 G) dz` with the linearised boundary conditions, `G` putting
    `-gamma` on the `(n_x, x)` and `(n_y, y)` entries. The equilibrium is unstable when some
    eigenvalue `sigma^2` is negative (a perturbation grows like `e^{|sigma| T}`).

    The eigenproblem is discretised by the implicit midpoint rule on `num_intervals` uniform
    intervals (second order, and linear in `sigma^2`, so it is a generalised eigenproblem
    `J v = sigma^2 M v`), with `df/dz` from `jax.jacfwd` of the rod's own vector field (so any
    heterogeneity is included), and solved densely as the eigenvalues `mu = 1/sigma^2` of
    `J^{-1} M` (infinite `sigma^2`, from the rows without inertia, become `mu = 0`; as `M` is
    non-zero only in the `x`, `y` columns, the eigenvalues are those of `J^{-1} M` restricted to
    the `x`, `y` rows and columns). This is a dense O((N n)^3) check for a single solution, not
    part of the solver's banded path.

    Near a bifurcation the smallest `|sigma^2|` is small (it vanishes there) and the O(h^2)
    error of the midpoint rule can flip its sign. With `extrapolate` (default) the eigenvalues
    are computed on `num_intervals / 2` and `num_intervals` intervals and Richardson-
    extrapolated, `(4 s(h) - s(2h)) / 3`, which is O(h^4) (the lowest eigenvalues are paired in
    ascending order); classification is then reliable much closer to critical points.
    """
    n = sol.values.shape[1]
    if n != 6:
        raise ValueError(f"dynamic_stability expects a 6-component rod solution, got {n}.")
    if extrapolate:
        if num_intervals < 8 or num_intervals % 2:
            raise ValueError("dynamic_stability with extrapolate=True needs an even "
                             f"num_intervals >= 8, got {num_intervals}.")
        fine = _eigenvalues(rod, sol, num_intervals)
        coarse = _eigenvalues(rod, sol, num_intervals // 2)
        size = min(fine.shape[0], coarse.shape[0], max(num_eigenvalues, 8))
        values = np.sort((4 * fine[:size] - coarse[:size]) / 3)
    else:
        values = _eigenvalues(rod, sol, num_intervals)
    unstable = int(np.sum(values < -tol))
    return Stability(
        stable=unstable == 0, unstable_modes=unstable, eigenvalues=values[:num_eigenvalues]
    )


@cached_jit
def _linearisation(rod, sol, um):
    """`df/dz` and the local growth at the midpoints `um`, and the boundary Jacobians (one
    compiled program, not op-by-op dispatch: this runs at every point of a branch)."""
    q = jnp.zeros((0,))
    zm = sol.evaluate(um)
    a = jax.vmap(jax.jacfwd(lambda z, u: rod.vector_field(u, z, q, None)))(zm, um)
    gamma = jax.vmap(rod.local_growth)(um * rod.length)
    z0 = sol.evaluate(jnp.asarray(0.0))
    z1 = sol.evaluate(jnp.asarray(1.0))
    ba, bb = jax.jacfwd(rod.boundary_residual, argnums=(0, 1))(z0, z1, q, None)
    return a, gamma, ba, bb


def _eigenvalues(rod, sol, num_intervals):
    """Ascending real eigenvalues `sigma^2` of the midpoint-rule discretisation.

    `M` is nonzero only in the columns of `x` and `y` (the inertia terms), `M = M_c P^T` with
    `P` selecting those `2 (N + 1)` columns, so the nonzero eigenvalues of `J^{-1} M` are those
    of the `2 (N + 1)`-square `P^T J^{-1} M_c` (`AB` and `BA` share their nonzero eigenvalues):
    a third of the size, 1/27 of the dense eigenvalue work.
    """
    n = sol.values.shape[1]
    mesh = np.linspace(0.0, 1.0, num_intervals + 1)
    h = np.diff(mesh)
    um = 0.5 * (mesh[:-1] + mesh[1:])
    a, gamma, ba, bb = (np.asarray(v) for v in _linearisation(rod, sol, jnp.asarray(um)))
    length = float(rod.length)
    g = np.zeros((num_intervals, n, n))
    g[:, NX, X] = -gamma * length
    g[:, NY, Y] = -gamma * length
    size = (num_intervals + 1) * n
    jmat = np.zeros((size, size))
    mmat = np.zeros((size, size))
    eye = np.eye(n)
    for i in range(num_intervals):
        rows = slice(i * n, (i + 1) * n)
        half = 0.5 * h[i]
        jmat[rows, i * n : (i + 1) * n] = -eye - half * a[i]
        jmat[rows, (i + 1) * n : (i + 2) * n] = eye - half * a[i]
        mmat[rows, i * n : (i + 2) * n] = np.tile(half * g[i], (1, 2))
    jmat[num_intervals * n :, :n] = np.asarray(ba)
    jmat[num_intervals * n :, num_intervals * n :] = np.asarray(bb)
    cols = (np.arange(num_intervals + 1)[:, None] * n + np.asarray([X, Y])[None, :]).ravel()
    mu = np.linalg.eigvals(np.linalg.solve(jmat, mmat[:, cols])[cols])
    finite = np.abs(mu) > 1e-12 * max(1.0, np.max(np.abs(mu)))
    sigma2 = 1.0 / mu[finite]
    real = np.abs(sigma2.imag) <= 1e-6 * np.maximum(1.0, np.abs(sigma2.real))
    return np.sort(sigma2.real[real])
