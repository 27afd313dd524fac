"""The interface every BVP discretisation implements."""

import abc

import equinox as eqx
import jax.numpy as jnp

from ..._custom_types import Args, Float, Mesh, NodeValues, ParameterVector, Scalar, StateVector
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
