"""Solutions of boundary value problems (their result codes are [`jaxrod.RESULTS`][])."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, Bool, Float, Int, Mesh, NodeValues, ParameterVector
from .._interpolation import hermite_evaluate, quintic_evaluate
from .._results import RESULTS

__all__ = ["RESULTS", "Guess", "Solution", "hermite_evaluate"]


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
    - `result`: a [`jaxrod.RESULTS`][]; `successful` is `result == RESULTS.successful`
      (`converged` is a deprecated alias).
    - `num_steps`: Newton iterations taken.
    - `residual_norm`: max-norm of the discrete residual at the returned iterate.
    - `defect`: the per-interval relative defect of the interpolant (the error estimate used for
      mesh refinement), shape `(N,)`; `max_defect` is its maximum.
    - `second_derivatives`: `d^2 z / du^2` at the nodes, from solvers of sixth order
      ([`jaxrod.MIRK6`][]), whose interpolant is then the quintic Hermite one (`None` for the
      fourth-order solvers, whose interpolant is the cubic Hermite one).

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
    second_derivatives: NodeValues | None = None

    @property
    def successful(self) -> Bool[Array, "..."]:
        """Boolean array: did the solve succeed (Newton converged to a finite solution)?"""
        return self.result == RESULTS.successful

    @property
    def converged(self) -> Bool[Array, "..."]:
        """Deprecated alias of `successful`."""
        warnings.warn(
            "Solution.converged is deprecated; use Solution.successful.",
            DeprecationWarning,
            stacklevel=3,
        )
        return self.successful

    @property
    def max_defect(self):
        """The largest per-interval relative defect (the error estimate)."""
        return jnp.max(self.defect, axis=-1)

    def components(self, columns: slice) -> "Solution":
        """The solution restricted to some state components (e.g. one block of a stacked
        problem), keeping mesh, result and statistics."""
        return eqx.tree_at(
            lambda s: (s.values, s.derivatives, s.parameters, s.second_derivatives),
            self,
            (self.values[:, columns], self.derivatives[:, columns], self.parameters[:0],
             map_second(lambda d: d[:, columns], self.second_derivatives)),
            is_leaf=_is_none,
        )

    def evaluate(self, u):
        """The state at `u` (scalar or array) from the solution's interpolant: the cubic Hermite
        one, O(h^4), or with `second_derivatives` the quintic Hermite one, O(h^6)."""
        if self.second_derivatives is not None:
            return quintic_evaluate(self.mesh, self.values, self.derivatives,
                                    self.second_derivatives, u)
        return hermite_evaluate(self.mesh, self.values, self.derivatives, u)


def _is_none(x) -> bool:
    return x is None


def map_second(fn, second):
    """`fn(second)`, or `None` where there are no second derivatives (a cubic interpolant)."""
    return None if second is None else fn(second)


def replace_nodes(sol: Solution, where, values) -> Solution:
    """`eqx.tree_at(where, sol, values)` where `where` may select `second_derivatives` even when
    it is `None` (and set it to `None`)."""
    return eqx.tree_at(where, sol, values, is_leaf=_is_none)


def with_nodes(sol: Solution, values, derivatives, second_derivatives=None) -> Solution:
    """`sol` with new node values and derivatives (and second derivatives, or none: the cubic
    interpolant), the mesh, parameters, result and statistics kept."""
    return Solution(mesh=sol.mesh, values=values, derivatives=derivatives,
                    parameters=sol.parameters, result=sol.result, num_steps=sol.num_steps,
                    residual_norm=sol.residual_norm, defect=sol.defect,
                    second_derivatives=second_derivatives)
