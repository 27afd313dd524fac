"""Evolving foundations of the Chapter 3 growing rod (thesis Section 3.3.1, (3.12)-(3.21)).

A foundation ties each material point `S0` of the rod (current position `r = (x, y)`) to an
attachment point `p(S0)` by a spring. Each foundation is a small, composable piece carrying its
own slow state on the rod's state grid (an array of shape `(points, components)`, possibly with
zero components) and exposing, pointwise:

- `tension(S0, r, state)`: the spring tension vector `T = (sigma / Delta) (r - p)`; the
  force on the rod (per unit current length) is `-T`, so the balance of forces reads
  `n' = gamma T` (3.3);
- `stress(S0, r, state)`: the scalar foundation stress `sigma` (used for the net stress
  (3.35));
- `rate(S0, r, state)`: the time derivative of its state.

Attachments start at `p = (S0, 0)`.
"""

import abc
import math

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float, Scalar
from .._misc import as_float as _f, concrete_float as _concrete

__all__ = [
    "AbstractFoundation",
    "ElasticFoundation",
    "RemodellingFoundation",
    "ViscoelasticFoundation",
]


def _check_positive(name: str, value, strict: bool = False):
    """Raise a `ValueError` for a concrete non-finite or negative (or zero) value."""
    v = _concrete(value)
    if v is None:  # a tracer: checked at run time by `check`
        return
    ok = v > 0 if strict else v >= 0
    if not (ok and math.isfinite(v)):
        raise ValueError(f"{name} must be finite and {'> 0' if strict else '>= 0'}, got {v}")


def _rest(s0: Scalar) -> Float[Array, " 2"]:
    return jnp.stack([s0, jnp.zeros_like(s0)])


class AbstractFoundation(eqx.Module):
    """A foundation with stiffness `k` and (possibly) an evolving state on the state grid.

    Subclasses implement `num_components` (static), `tension`, `stress`, `rate`, and
    optionally `initial_state` (default: zeros) and `check`.
    """

    k: eqx.AbstractVar[Float[Array, ""]]

    @property
    @abc.abstractmethod
    def num_components(self) -> int:
        """The number of state components per point (0 for a purely elastic foundation)."""

    def initial_state(self, s0: Float[Array, " points"]) -> Float[Array, "points c"]:
        """The state at the start (default: zeros)."""
        return jnp.zeros(s0.shape + (self.num_components,))

    @abc.abstractmethod
    def tension(self, s0: Scalar, r: Float[Array, " 2"], state: Float[Array, " c"]):
        """`T = (sigma / Delta)(r - p)`; the force on the rod is `-T` per current length."""

    @abc.abstractmethod
    def stress(self, s0: Scalar, r: Float[Array, " 2"], state: Float[Array, " c"]) -> Scalar:
        """The scalar foundation stress `sigma`."""

    @abc.abstractmethod
    def rate(self, s0: Scalar, r: Float[Array, " 2"], state: Float[Array, " c"]):
        """`d state / dt` at one point, shape `(c,)`."""

    def check(self) -> "AbstractFoundation":
        """Return the foundation with runtime checks on its parameters attached."""
        k = eqx.error_if(
            self.k, ~(self.k >= 0) | ~jnp.isfinite(self.k),
            "foundation: the stiffness k must be finite and >= 0.",
        )
        return eqx.tree_at(lambda f: f.k, self, k)


class ElasticFoundation(AbstractFoundation):
    """Linear elastic springs to fixed attachments: `sigma = k Delta`, `p = (S0, 0)`.

    No evolving state. **Field:** `k >= 0` (default 868 = k_f L0^4 / I, thesis Section 3.4).
    """

    k: Float[Array, ""]

    def __init__(self, k: ArrayLike = 868.0):
        _check_positive("ElasticFoundation: k", k)
        self.k = _f(k)

    @property
    def num_components(self):
        return 0

    def tension(self, s0, r, state):
        return self.k * (r - _rest(s0))

    def stress(self, s0, r, state):
        return self.k * jnp.sqrt(jnp.sum((r - _rest(s0)) ** 2) + 1e-300)

    def rate(self, s0, r, state):
        return jnp.zeros((0,))


class RemodellingFoundation(AbstractFoundation):
    """Remodelling attachments (3.21): `sigma = k Delta`, `p_dot = rho (r - p)`, `p(0) = (S0, 0)`.

    State: the attachment `p = (p_x, p_y)` at each point. **Fields:** `k >= 0` (default 868),
    remodelling rate `rho >= 0` (default 10; `rho = 0` is the elastic foundation).
    """

    k: Float[Array, ""]
    rho: Float[Array, ""]

    def __init__(self, rho: ArrayLike = 10.0, k: ArrayLike = 868.0):
        _check_positive("RemodellingFoundation: k", k)
        _check_positive("RemodellingFoundation: rho", rho)
        self.k, self.rho = _f(k), _f(rho)

    @property
    def num_components(self):
        return 2

    def initial_state(self, s0):
        return jnp.stack([s0, jnp.zeros_like(s0)], axis=-1)

    def tension(self, s0, r, state):
        return self.k * (r - state)

    def stress(self, s0, r, state):
        return self.k * jnp.sqrt(jnp.sum((r - state) ** 2) + 1e-300)

    def rate(self, s0, r, state):
        return self.rho * (r - state)

    def check(self):
        out = super().check()
        rho = eqx.error_if(
            out.rho, ~(out.rho >= 0) | ~jnp.isfinite(out.rho),
            "RemodellingFoundation: the remodelling rate rho must be finite and >= 0.",
        )
        return eqx.tree_at(lambda f: f.rho, out, rho)


class ViscoelasticFoundation(AbstractFoundation):
    """A standard-linear-solid foundation (3.16) with fixed attachments `p = (S0, 0)`.

    (3.16), `sigma_dot + beta nu sigma = k Delta_dot + beta (1 - beta) nu k Delta`, is written
    with the internal (dashpot-branch) stress `q = k Delta - sigma`, which needs no
    `Delta_dot` (unknown in a quasi-static setting):

        sigma = k Delta - q,     q_dot = beta nu (beta k Delta - q),     q(0) = 0.

    The instantaneous stiffness is `k` and the relaxed one `(1 - beta) k` (`beta = 0`: elastic,
    `beta = 1`: Maxwell fluid). To avoid the `0 / 0` of `sigma / Delta` where the rod has not
    moved (`Delta = 0`: at the clamped ends, and everywhere at `t = 0`) the law is applied to
    the displacement vector `D = r - p`, componentwise: `T = k D - Q`,
    `Q_dot = beta nu (beta k D - Q)`. This is exactly (3.16) whenever the direction of `D` does
    not rotate at a point (as in the thesis's simulations, where it hardly does); `sigma`
    is reported as `|T|`.

    State: `Q = (Q_x, Q_y)` at each point. **Fields:** `beta in [0, 1]` (default 0.5),
    relaxation rate `nu >= 0` (default 0.1), `k >= 0` (default 868).
    """

    k: Float[Array, ""]
    beta: Float[Array, ""]
    nu: Float[Array, ""]

    def __init__(self, beta: ArrayLike = 0.5, nu: ArrayLike = 0.1, k: ArrayLike = 868.0):
        _check_positive("ViscoelasticFoundation: k", k)
        _check_positive("ViscoelasticFoundation: nu", nu)
        _check_positive("ViscoelasticFoundation: beta", beta)
        try:
            if float(beta) > 1:
                raise ValueError(f"ViscoelasticFoundation: beta must be in [0, 1], got {beta}")
        except TypeError:
            pass
        self.k, self.beta, self.nu = _f(k), _f(beta), _f(nu)

    @property
    def num_components(self):
        return 2

    def tension(self, s0, r, state):
        return self.k * (r - _rest(s0)) - state

    def stress(self, s0, r, state):
        return jnp.sqrt(jnp.sum(self.tension(s0, r, state) ** 2) + 1e-300)

    def rate(self, s0, r, state):
        return self.beta * self.nu * (self.beta * self.k * (r - _rest(s0)) - state)

    def check(self):
        out = super().check()
        beta = eqx.error_if(
            out.beta, ~((out.beta >= 0) & (out.beta <= 1)),
            "ViscoelasticFoundation: beta must be in [0, 1].",
        )
        nu = eqx.error_if(
            out.nu, ~(out.nu >= 0) | ~jnp.isfinite(out.nu),
            "ViscoelasticFoundation: the relaxation rate nu must be finite and >= 0.",
        )
        return eqx.tree_at(lambda f: (f.beta, f.nu), out, (beta, nu))
