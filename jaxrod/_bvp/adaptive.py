"""Mesh refinement to a requested tolerance (a Python loop around the jitted solve)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._results import RESULTS, SolverError
from ._solver.base import AbstractBVPSolver
from ._solver.collocation import LobattoIIIA
from .problem import AbstractBVP
from .solution import Guess, Solution, map_second, replace_nodes
from .solve import solve_bvp

_BUCKET = 64


def _pad(mesh: np.ndarray, values: np.ndarray, bucket: int):
    """Pad with zero-length intervals at u = 1 up to a multiple of `bucket` nodes, so meshes of
    similar size share one compilation."""
    size = -(-mesh.shape[0] // bucket) * bucket
    extra = size - mesh.shape[0]
    mesh = np.concatenate([mesh, np.ones(extra)])
    values = np.concatenate([values, np.repeat(values[-1:], extra, axis=0)])
    return mesh, values


def _trim(sol: Solution, nodes: int) -> Solution:
    return replace_nodes(
        sol,
        lambda s: (s.mesh, s.values, s.derivatives, s.defect, s.second_derivatives),
        (sol.mesh[:nodes], sol.values[:nodes], sol.derivatives[:nodes], sol.defect[: nodes - 1],
         map_second(lambda d: d[:nodes], sol.second_derivatives)),
    )


def solve_bvp_adaptive(
    model: AbstractBVP,
    guess: Guess | Solution,
    args=None,
    *,
    solver: AbstractBVPSolver = LobattoIIIA(),
    tol: float = 1e-6,
    max_nodes: int = 20000,
    max_refinements: int = 12,
    throw: bool = True,
) -> Solution:
    """Solve a BVP to a tolerance by refining the mesh, the way scipy's `solve_bvp` does.

    After each solve the per-interval relative defect `|S' - f| / (1 + |f|)` of the interpolant
    (the collocation solver's error estimate, see [`jaxrod.LobattoIIIA`][]) is compared with
    `tol`: intervals above it are split in two (in three where it is above `100 tol`), and the
    problem is solved again from the interpolated previous solution. Meshes are padded with
    zero-length intervals to multiples of 64 nodes so that successive solves reuse compilations.

    Not jittable (the mesh size changes); use [`jaxrod.solve_bvp`][] on a fixed mesh under
    `jit`/`vmap`. Gradients of the returned solution still go through the final fixed-mesh solve.

    **Returns:** the [`jaxrod.Solution`][] on the final mesh. If the tolerance is not met within
    `max_nodes`, raises a [`jaxrod.SolverError`][] with `result = RESULTS.mesh_too_coarse` and
    the last solution as `partial` (or, with `throw=False`, returns that solution with
    `result = RESULTS.mesh_too_coarse`); a failed fixed-mesh solve raises as
    [`jaxrod.solve_bvp`][] does.
    """
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol}.")
    mesh = np.asarray(guess.mesh, float)
    values = np.asarray(guess.values, float)
    params = guess.parameters
    sol = None
    for _ in range(max_refinements + 1):
        nodes = mesh.shape[0]
        pmesh, pvalues = _pad(mesh, values, _BUCKET)
        padded = solve_bvp(model, solver, Guess(pmesh, pvalues, params), args, throw=throw)
        sol = _trim(padded, nodes)
        if not bool(sol.successful):
            return sol
        defect = np.asarray(sol.defect)
        if defect.max() <= tol:
            return sol
        insert = []
        for i in np.nonzero(defect > tol)[0]:
            a, b = mesh[i], mesh[i + 1]
            pieces = 3 if defect[i] > 100 * tol else 2
            insert.extend(a + (b - a) * np.arange(1, pieces) / pieces)
        new_mesh = np.sort(np.concatenate([mesh, insert]))
        if new_mesh.shape[0] > max_nodes:
            break
        values = np.asarray(sol.evaluate(jnp.asarray(new_mesh)))
        params = sol.parameters
        mesh = new_mesh
    message = (
        f"solve_bvp_adaptive: the tolerance {tol} was not met with at most {max_nodes} nodes "
        f"(max defect {float(sol.max_defect):.3g} on {sol.mesh.shape[0]} nodes): raise "
        "max_nodes or loosen tol."
    )
    sol = eqx.tree_at(lambda s: s.result, sol, RESULTS.mesh_too_coarse)
    if throw:
        raise SolverError(message, result=RESULTS.mesh_too_coarse, partial=sol)
    return sol
