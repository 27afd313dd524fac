"""Spatial profiles of material parameters (heterogeneity) on the reference rod S0 in [0, L0]."""

import abc
import inspect
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array, ArrayLike, Float, Scalar


class AbstractProfile(eqx.Module):
    """A material parameter as a function of the reference arc length `S0 in [0, L0]`.

    Subclasses implement `__call__(s0, length)`; every floating-point field is differentiable,
    so heterogeneity profiles can be fitted by gradient descent.
    """

    @abc.abstractmethod
    def __call__(self, s0: Scalar, length: Scalar) -> Scalar:
        """The value at reference arc length `s0` on a rod of reference length `length`."""


class Constant(AbstractProfile):
    """A homogeneous parameter."""

    value: Float[Array, ""]

    def __init__(self, value: float | ArrayLike):
        self.value = jnp.asarray(value, float)

    def __call__(self, s0, length):
        return self.value


class Function(AbstractProfile):
    """A profile given by a Python callable `fn(s0)` or `fn(s0, length)`.

    Parameters captured in the closure are not differentiable; put them in an `eqx.Module` with
    a `__call__` (which is then a pytree) if you need their gradients.
    """

    fn: Callable
    takes_length: bool = eqx.field(static=True)

    def __init__(self, fn: Callable):
        self.fn = fn
        try:
            nargs = len(inspect.signature(fn).parameters)
        except (TypeError, ValueError):
            nargs = 1
        self.takes_length = nargs >= 2

    def __call__(self, s0, length):
        out = self.fn(s0, length) if self.takes_length else self.fn(s0)
        return jnp.asarray(out, float)


class Cosine(AbstractProfile):
    """`xi(S0) = cos(2 pi j S0 / L0)`, the heterogeneity shape of thesis Figs. 2.4-2.9 (j = 1)."""

    wavenumber: float = 1.0

    def __call__(self, s0, length):
        return jnp.cos(2 * jnp.pi * self.wavenumber * s0 / length)


class Multiplicative(AbstractProfile):
    """Multiplicative heterogeneity (2.39): `mu(S0) = base (1 + amplitude xi(S0))`.

    **Arguments:**

    - `base`: the homogeneous value `mu0`.
    - `amplitude`: `eps`.
    - `shape`: `xi`, any profile (default [`jaxrod.Cosine`][]`()`).
    """

    base: Float[Array, ""]
    amplitude: Float[Array, ""]
    shape: AbstractProfile

    def __init__(self, base, amplitude, shape=None):
        self.base = jnp.asarray(base, float)
        self.amplitude = jnp.asarray(amplitude, float)
        self.shape = Cosine() if shape is None else as_profile(shape)

    def __call__(self, s0, length):
        return self.base * (1 + self.amplitude * self.shape(s0, length))


class Interpolated(AbstractProfile):
    """Node values on a uniform grid over `[0, L0]`, interpolated piecewise linearly.

    The node values are an ordinary array field, so a shape-dependent loss can be differentiated
    with respect to them (heterogeneity fitting). `values` has shape `(M,)`, `M >= 2`.
    """

    values: Float[Array, " M"]

    def __init__(self, values: ArrayLike):
        values = jnp.asarray(values, float)
        if values.ndim != 1 or values.shape[0] < 2:
            raise ValueError(
                f"Interpolated profile needs a 1-D array of at least 2 node values, got shape "
                f"{values.shape}."
            )
        self.values = values

    def __call__(self, s0, length):
        m = self.values.shape[0]
        t = jnp.clip(s0 / length, 0.0, 1.0) * (m - 1)
        i = jnp.clip(jnp.floor(t).astype(int), 0, m - 2)
        w = t - i.astype(t.dtype)
        return (1 - w) * self.values[i] + w * self.values[i + 1]


def as_profile(value) -> AbstractProfile:
    """Convert a number, a 1-D array of node values, a callable or a profile to a profile."""
    if isinstance(value, AbstractProfile):
        return value
    if callable(value):
        return Function(value)
    arr = jnp.asarray(value, float)
    if arr.ndim == 0:
        return Constant(arr)
    if arr.ndim == 1:
        return Interpolated(arr)
    raise ValueError(
        f"Cannot interpret an array of shape {arr.shape} as a profile: give a scalar, a 1-D array "
        "of node values on [0, L0], a callable of S0, or an AbstractProfile."
    )
