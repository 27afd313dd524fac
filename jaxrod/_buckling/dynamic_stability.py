"""Dynamic stability of rod equilibria (thesis Appendix A.4)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp.linear import BlockBanded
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
    heterogeneity is included), and solved as the eigenvalues `mu = 1/sigma^2` of `J^{-1} M`
    (infinite `sigma^2`, from the rows without inertia, become `mu = 0`; as `M` is non-zero only
    in the `x`, `y` columns, the eigenvalues are those of `J^{-1} M` restricted to the `x`, `y`
    rows and columns). `J` is block-bidiagonal with the boundary rows last, so `J^{-1}` is
    applied by the BVP engine's block-banded solver ([`jaxrod.BlockBanded`][]); the eigenvalues
    of the remaining dense `2 (N + 1)`-square matrix cost O(N^3) and most of the check (one core:
    about 6 ms of the 9.5 ms a call takes at the default `N = 100` with extrapolation).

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
def _reduced_inertia_operator(rod, sol, mesh):
    """`P^T J^{-1} M_c` of `_eigenvalues` on `mesh`, in one compiled program (this runs at every
    point of a branch): `df/dz` at the midpoints by `jax.jacfwd` of the rod's vector field, the
    boundary Jacobians, and `J^{-1}` applied to the `2 (N + 1)` columns of `M_c` by the
    block-banded solver of the BVP engine (one factorisation, the columns as one batched
    solve): `J` is block-bidiagonal with the boundary rows last, exactly the structure
    [`jaxrod.BlockBanded`][] factorises, so the dense `O((N n)^3)` solve is not needed."""
    n = sol.values.shape[1]
    q = jnp.zeros((0,), mesh.dtype)
    h = mesh[1:] - mesh[:-1]
    um = 0.5 * (mesh[:-1] + mesh[1:])
    a = jax.vmap(jax.jacfwd(lambda z, u: rod.vector_field(u, z, q, None)))(sol.evaluate(um), um)
    z0 = sol.evaluate(jnp.asarray(0.0, mesh.dtype))
    z1 = sol.evaluate(jnp.asarray(1.0, mesh.dtype))
    ba, bb = jax.jacfwd(rod.boundary_residual, argnums=(0, 1))(z0, z1, q, None)
    half = 0.5 * h[:, None, None]
    eye = jnp.eye(n, dtype=mesh.dtype)
    solver = BlockBanded()
    state = solver.factorise(-eye - half * a, eye - half * a, ba, bb)
    # Column (node l, component X or Y) of M_c: the inertia -gamma L on the n_x (n_y) row of
    # the two intervals touching node l, times the midpoint rule's h_i / 2.
    num = um.shape[0]
    weight = -0.5 * h * jax.vmap(rod.local_growth)(um * rod.length) * rod.length
    nodes = jnp.arange(num + 1)
    spread = (jax.nn.one_hot(nodes - 1, num, dtype=mesh.dtype)
              + jax.nn.one_hot(nodes, num, dtype=mesh.dtype)) * weight  # (N + 1, N)
    rows = jnp.zeros((2, n), mesh.dtype).at[0, NX].set(1.0).at[1, NY].set(1.0)
    rhs = (spread[:, None, :, None] * rows[None, :, None, :]).reshape(2 * (num + 1), num, n)

    def apply_inverse(r):
        return solver.compute(state, (r, jnp.zeros((n,), mesh.dtype)), {})[0]

    columns = jax.vmap(apply_inverse)(rhs)[:, :, jnp.asarray([X, Y])]  # (2 (N + 1), N + 1, 2)
    # Row j is J^{-1} M_c[:, j] restricted to the x, y unknowns: this is C^T, with C's
    # eigenvalues.
    return columns.reshape(2 * (num + 1), 2 * (num + 1))


def _eigenvalues(rod, sol, num_intervals):
    """Ascending real eigenvalues `sigma^2` of the midpoint-rule discretisation.

    `M` is nonzero only in the columns of `x` and `y` (the inertia terms), `M = M_c P^T` with
    `P` selecting those `2 (N + 1)` columns, so the nonzero eigenvalues of `J^{-1} M` are those
    of the `2 (N + 1)`-square `P^T J^{-1} M_c` (`AB` and `BA` share their nonzero eigenvalues):
    a third of the size, 1/27 of the dense eigenvalue work. `J^{-1} M_c` comes from the
    block-banded factorisation of `J` (`_reduced_inertia_operator`); the eigenvalues of the
    small dense matrix are numpy's.
    """
    mesh = jnp.linspace(0.0, 1.0, num_intervals + 1)
    mu = np.linalg.eigvals(np.asarray(_reduced_inertia_operator(rod, sol, mesh)))
    finite = np.abs(mu) > 1e-12 * max(1.0, np.max(np.abs(mu)))
    sigma2 = 1.0 / mu[finite]
    real = np.abs(sigma2.imag) <= 1e-6 * np.maximum(1.0, np.abs(sigma2.real))
    return np.sort(sigma2.real[real])
