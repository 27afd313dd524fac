"""Boundary value problems on the normalised coordinate u in [0, 1]."""

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Args, ParameterVector, Scalar, StateVector
from .solution import map_second, replace_nodes


class AbstractBVP(eqx.Module):
    """A two-point boundary value problem `dz/du = vector_field(u, z, q, args)` on `u in [0, 1]`.

    `z` is the state (size `n`), `q` a vector of `p` unknown scalar parameters (free growth,
    eigenvalue-like unknowns, Lagrange multipliers; `p` may be 0). The problem is closed by
    `boundary_residual(z(0), z(1), q, args) = 0`, which returns `n + p` residuals. Boundary
    conditions may be separated or coupled.

    Physical lengths (such as the rod length `L0`) are parameters of the model, not mesh sizes: a
    model on `S0 in [0, L0]` returns `L0 * f(L0 u, z)`. Everything in the model is a pytree, so
    solves can be `jit`-ed, `vmap`-ed and differentiated with respect to any floating-point field.
    """

    @abc.abstractmethod
    def vector_field(
        self, u: Scalar, z: StateVector, q: ParameterVector, args: Args
    ) -> StateVector:
        """Right-hand side `dz/du` at `u`."""

    @abc.abstractmethod
    def boundary_residual(
        self, za: StateVector, zb: StateVector, q: ParameterVector, args: Args
    ) -> StateVector:
        """The `n + p` boundary residuals, zero at a solution."""

    def check(self, args: Args) -> "AbstractBVP":
        """Return the model, with runtime checks on its parameters attached (no-op by default)."""
        return self


class BVP(AbstractBVP):
    """A BVP built from two plain functions.

    **Arguments:**

    - `vector_field`: `(u, z, q, args) -> dz/du`.
    - `boundary_residual`: `(za, zb, q, args) -> residuals` (`n + p` of them).

    ```python
    # y'' = -exp(y) (Bratu), y(0) = y(1) = 0
    bratu = jaxrod.BVP(
        lambda u, z, q, args: jnp.stack([z[1], -args * jnp.exp(z[0])]),
        lambda za, zb, q, args: jnp.stack([za[0], zb[0]]),
    )
    ```
    """

    vector_field_fn: Callable
    boundary_residual_fn: Callable

    def __init__(self, vector_field: Callable, boundary_residual: Callable):
        self.vector_field_fn = vector_field
        self.boundary_residual_fn = boundary_residual

    def vector_field(self, u, z, q, args):
        return self.vector_field_fn(u, z, q, args)

    def boundary_residual(self, za, zb, q, args):
        return self.boundary_residual_fn(za, zb, q, args)


class FreeParameter(AbstractBVP):
    """Make a scalar field of a model an unknown, fixed by one extra condition.

    This is the "prescribe an amplitude, solve for the growth" formulation (and the building block
    of natural-parameter continuation): the field selected by `where` becomes the first unknown
    parameter `q[0]`, and `condition(model, za, zb, q_rest, args)` supplies the extra scalar
    equation (for example `za[5] - m0` prescribes the moment `m(0)`).

    **Arguments:**

    - `model`: any [`jaxrod.AbstractBVP`][].
    - `where`: `model -> field`, the scalar field to free (as for `eqx.tree_at`).
    - `condition`: `(model, za, zb, q_rest, args) -> scalar`.
    """

    model: AbstractBVP
    where: Callable = eqx.field(static=True)
    condition: Callable = eqx.field(static=True)

    def bind(self, q: ParameterVector) -> AbstractBVP:
        """The underlying model with the freed field set to `q[0]`."""
        return eqx.tree_at(self.where, self.model, q[0])

    def vector_field(self, u, z, q, args):
        return self.bind(q).vector_field(u, z, q[1:], args)

    def boundary_residual(self, za, zb, q, args):
        model = self.bind(q)
        inner = model.boundary_residual(za, zb, q[1:], args)
        extra = jnp.reshape(self.condition(model, za, zb, q[1:], args), (1,))
        return jnp.concatenate([inner, extra])

    def check(self, args):
        """The wrapped model's own checks (on its parameters as given: the freed field at its
        placeholder value), in a new `FreeParameter` around the checked model."""
        return eqx.tree_at(lambda s: s.model, self, self.model.check(args))


class InteriorSplit(AbstractBVP):
    """Split `[0, 1]` at an interior point `u_c`, so conditions can be imposed there.

    The states on `[0, u_c]` and on `[u_c, 1]` are both mapped onto `[0, 1]` and stacked, so the
    split problem has state size `2n`; continuity `z_left(u_c) = z_right(u_c)` becomes `n` coupled
    boundary rows. In the split problem `zb[:n]` (equivalently `za[n:]`) is the state at `u_c`, so
    wrapping the result in [`jaxrod.FreeParameter`][] prescribes an interior value, e.g. the
    deflection `y(u_c) = A` with the growth left free. Solutions map back to the original
    coordinate with [`jaxrod.InteriorSplit.unsplit`][].
    """

    model: AbstractBVP
    split: float

    def vector_field(self, u, z, q, args):
        n = z.shape[0] // 2
        uc = self.split
        fl = uc * self.model.vector_field(uc * u, z[:n], q, args)
        fr = (1 - uc) * self.model.vector_field(uc + (1 - uc) * u, z[n:], q, args)
        return jnp.concatenate([fl, fr])

    def boundary_residual(self, za, zb, q, args):
        n = za.shape[0] // 2
        outer = self.model.boundary_residual(za[:n], zb[n:], q, args)
        return jnp.concatenate([outer, zb[:n] - za[n:]])

    def check(self, args):
        return eqx.tree_at(lambda s: s.model, self, self.model.check(args))

    def split_mesh(self, mesh):
        """The points of the original `[0, 1]` that a mesh of the split problem stands for."""
        uc = self.split
        return jnp.concatenate([uc * mesh, (uc + (1 - uc) * mesh)[1:]])

    def split_values(self, fn, mesh):
        """Node values of the split problem from a function `u -> z(u)` on the original domain."""
        uc = self.split
        left = jax.vmap(fn)(uc * mesh)
        right = jax.vmap(fn)(uc + (1 - uc) * mesh)
        return jnp.concatenate([left, right], axis=1)

    def unsplit(self, sol, args=None):
        """Map a [`jaxrod.Solution`][] of the split problem back to the original `[0, 1]`.

        The derivatives are the split solution's own, rescaled by the chain rule
        (`dz/du = z_left'/u_c` on the left, `z_right'/(1 - u_c)` on the right): they are the
        vector field of the problem actually solved, including any field a wrapper such as
        [`jaxrod.FreeParameter`][] set from the unknowns (`args` is not needed and ignored).
        """
        del args
        n = sol.values.shape[1] // 2
        uc = self.split
        mesh = self.split_mesh(sol.mesh)
        values = jnp.concatenate([sol.values[:, :n], sol.values[1:, n:]])
        derivs = jnp.concatenate([sol.derivatives[:, :n] / uc,
                                  sol.derivatives[1:, n:] / (1 - uc)])
        second = map_second(lambda d: jnp.concatenate([d[:, :n] / uc**2,
                                                        d[1:, n:] / (1 - uc) ** 2]),
                            sol.second_derivatives)
        return replace_nodes(
            sol,
            lambda s: (s.mesh, s.values, s.derivatives, s.defect, s.second_derivatives),
            (mesh, values, derivs, jnp.concatenate([sol.defect, sol.defect]), second),
        )
