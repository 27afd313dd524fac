"""Solutions of boundary value problems and their result codes."""

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp

from .._custom_types import Array, Float, Int, Mesh, NodeValues, ParameterVector
from .._interpolation import hermite_evaluate


class RESULTS(eqxi.Enumeration):
    """Outcome of a BVP solve. `RESULTS.successful` means converged."""

    successful = ""
    max_steps_reached = (
        "The Newton iteration did not converge within `max_steps` iterations. Help it with a "
        "better initial guess (e.g. warm-start from a nearby solution or continue in a parameter), "
        "a finer mesh, or a larger `max_steps`."
    )
    singular = (
        "The collocation Jacobian is singular or ill-conditioned at the current iterate: the "
        "problem may be at a bifurcation/fold point, or the boundary conditions do not determine "
        "the solution. Move the parameter slightly, or pose the problem with a free parameter and "
        "an extra condition."
    )
    nonfinite = (
        "Non-finite values (inf or NaN) appeared during the solve: check the inputs for NaN and "
        "the initial guess; a damped step may have left the domain where the model is defined."
    )
    mesh_too_coarse = (
        "The requested tolerance was not reached before `max_nodes`: raise `max_nodes` or loosen "
        "`tol`."
    )


class Guess(eqx.Module):
    """An initial guess: a mesh on `[0, 1]`, node values, and unknown parameters.

    **Arguments:**

    - `mesh`: increasing nodes with `mesh[0] = 0` and `mesh[-1] = 1`, shape `(N + 1,)`.
    - `values`: the state at the nodes, shape `(N + 1, n)`.
    - `parameters`: the unknown parameters, shape `(p,)` (default: none).
    """

    mesh: Mesh
    values: NodeValues
    parameters: ParameterVector

    def __init__(self, mesh, values, parameters=None):
        self.mesh = jnp.asarray(mesh, float)
        self.values = jnp.asarray(values, float)
        if parameters is None:
            parameters = jnp.zeros((0,), float)
        self.parameters = jnp.atleast_1d(jnp.asarray(parameters, float))

    @classmethod
    def from_function(cls, fn, num_intervals: int = 200, parameters=None, mesh=None):
        """Build a guess by evaluating `fn(u) -> state` on a uniform mesh (or the given one)."""
        if mesh is None:
            mesh = jnp.linspace(0.0, 1.0, num_intervals + 1)
        values = jax.vmap(fn)(jnp.asarray(mesh, float))
        return cls(mesh, values, parameters)


class Solution(eqx.Module):
    """The solution of a BVP on a mesh over `u in [0, 1]`.

    **Attributes:**

    - `mesh`: the nodes, shape `(N + 1,)`.
    - `values`: the state at the nodes, shape `(N + 1, n)`.
    - `derivatives`: `dz/du` at the nodes (for the cubic Hermite interpolant).
    - `parameters`: the unknown parameters, shape `(p,)`.
    - `result`: a [`jaxrod.RESULTS`][]; `converged` is `result == RESULTS.successful`.
    - `num_steps`: Newton iterations taken.
    - `residual_norm`: max-norm of the discrete residual at the returned iterate.
    - `defect`: the per-interval relative defect of the interpolant (the error estimate used for
      mesh refinement), shape `(N,)`; `max_defect` is its maximum.

    A `Solution` can be passed back to [`jaxrod.solve_bvp`][] as the next guess (warm start).
    """

    mesh: Mesh
    values: NodeValues
    derivatives: NodeValues
    parameters: ParameterVector
    result: RESULTS
    num_steps: Int[Array, ""]
    residual_norm: Float[Array, ""]
    defect: Float[Array, " intervals"]

    @property
    def converged(self):
        """Boolean array: did Newton converge?"""
        return self.result == RESULTS.successful

    @property
    def max_defect(self):
        """The largest per-interval relative defect (the error estimate)."""
        return jnp.max(self.defect, axis=-1)

    def components(self, columns: slice) -> "Solution":
        """The solution restricted to some state components (e.g. one block of a stacked
        problem), keeping mesh, result and statistics."""
        return eqx.tree_at(
            lambda s: (s.values, s.derivatives, s.parameters),
            self,
            (self.values[:, columns], self.derivatives[:, columns], self.parameters[:0]),
        )

    def evaluate(self, u):
        """The state at `u` (scalar or array) from the cubic Hermite interpolant, O(h^4)."""
        return hermite_evaluate(self.mesh, self.values, self.derivatives, u)
