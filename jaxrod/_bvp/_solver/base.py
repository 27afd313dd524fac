"""The interface every BVP discretisation implements."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from ..._custom_types import (
    Args,
    Float,
    Mesh,
    NodeValues,
    ParameterVector,
    Scalar,
    StateVector,
)
from ..problem import AbstractBVP


class AbstractBVPSolver(eqx.Module):
    """Base class of BVP discretisations.

    A discretisation supplies one residual per mesh interval, `interval_residual`, relating the
    node values at the two ends of the interval. Every jaxrod solver shares the same damped Newton
    iteration, block-banded linear algebra ([`jaxrod.internal.factorise`][]) and implicit
    differentiation; a new discretisation only implements the methods below.

    Fields shared by all solvers: `rtol`, `atol` (Newton converges when the scaled step
    `max |dX| / (atol + rtol |X|)` falls below 1) and `max_steps` (Newton iterations).
    """

    rtol: eqx.AbstractVar[float]
    atol: eqx.AbstractVar[float]
    max_steps: eqx.AbstractVar[int]

    #: Whether `interval_residual` can be linearised and transposed by JAX (no while loops).
    #: Solvers whose residual integrates an ODE adaptively set this to `False`, and parameter
    #: tangents are then formed from a materialised Jacobian.
    residual_is_transposable = True

    #: The scheme whose Jacobian blocks jaxrod's native kernel forms itself (a key of
    #: `jaxrod._bvp.linear.NATIVE_SCHEMES`), from the field's Jacobians at its stages returned
    #: by the solver's `stage_jacobians(model, args, mesh, z, q) -> (h, js, ks)`; `None`: the
    #: blocks are formed in JAX (`interval_jacobians`) and then factorised.
    native_scheme = None

    @abc.abstractmethod
    def interval_residual(
        self,
        model: AbstractBVP,
        args: Args,
        u0: Scalar,
        u1: Scalar,
        z0: StateVector,
        z1: StateVector,
        q: ParameterVector,
    ) -> StateVector:
        """Residual of the discretisation on `[u0, u1]`; zero at a discrete solution."""

    def interval_residuals(self, model: AbstractBVP, args: Args, mesh: Mesh, z, q):
        """`interval_residual` on every interval at once, shape `(N, n)`.

        `z` holds the node states `(N + 1, n)` and `q` the parameters carried at every node
        `(N + 1, p)`; interval `i` uses `q[i]`. A discretisation may override this (and
        `interval_jacobians`) to share work between neighbouring intervals, e.g. the vector
        field at a node.
        """

        def one(u0, u1, z0, z1, q0):
            return self.interval_residual(model, args, u0, u1, z0, z1, q0)

        return jax.vmap(one)(mesh[:-1], mesh[1:], z[:-1], z[1:], q[:-1])

    def interval_jacobians(self, model: AbstractBVP, args: Args, mesh: Mesh, z, q):
        """The Jacobians of `interval_residuals` with respect to the left node state, the right
        node state and the interval's parameters: shapes `(N, n, n)`, `(N, n, n)`, `(N, n, p)`.
        By default forward-mode autodiff of `interval_residual`, interval by interval."""

        def one(u0, u1, z0, z1, q0):
            return self.interval_residual(model, args, u0, u1, z0, z1, q0)

        return jax.vmap(jax.jacfwd(one, argnums=(2, 3, 4)))(
            mesh[:-1], mesh[1:], z[:-1], z[1:], q[:-1]
        )

    def node_derivatives(self, model: AbstractBVP, args: Args, mesh: Mesh, z: NodeValues,
                         q: ParameterVector):
        """What the solution's interpolant is built from besides the node values: `(dz/du,
        None)` at the nodes, the vector field, for the cubic Hermite interpolant. A solver of
        higher order returns `(dz/du, d^2z/du^2)` for the quintic Hermite interpolant
        ([`jaxrod.Solution`][])."""
        derivs = jax.vmap(lambda u, zz: model.vector_field(u, zz, q, args))(mesh, z)
        return derivs, None

    def residual_norm_and_defect(
        self,
        model: AbstractBVP,
        args: Args,
        mesh: Mesh,
        values: NodeValues,
        derivatives: NodeValues,
        q: ParameterVector,
    ):
        """`(max |residual|, defect)` at a discrete solution: the largest interval or boundary
        residual and the per-interval error estimate, given the node `derivatives` (the vector
        field at the nodes). A discretisation may override this to evaluate the vector field
        for both in one batch (one copy of it in the compiled program). A solver whose
        `node_derivatives` returns second derivatives is also passed them, as the keyword
        `second_derivatives`."""
        qn = jnp.broadcast_to(q, (values.shape[0],) + q.shape)
        r = self.interval_residuals(model, args, mesh, values, qn)
        rb = model.boundary_residual(values[0], values[-1], q, args)
        norm = jnp.maximum(jnp.max(jnp.abs(r)), jnp.max(jnp.abs(rb)))
        return norm, self.defect(model, args, mesh, values, derivatives, q)

    def defect(
        self,
        model: AbstractBVP,
        args: Args,
        mesh: Mesh,
        values: NodeValues,
        derivatives: NodeValues,
        q: ParameterVector,
    ) -> Float[jnp.ndarray, " intervals"]:
        """Per-interval error estimate used for mesh refinement (zeros if not meaningful)."""
        return jnp.zeros(mesh.shape[0] - 1, values.dtype)
