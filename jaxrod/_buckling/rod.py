"""The Chapter 2 rod: a planar, growing rod on a Winkler foundation (thesis Section 2.2)."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp.problem import AbstractBVP
from .._custom_types import Array, Float, Scalar
from .._profiles import AbstractProfile, Constant, as_profile

#: Order of the state vector of planar rod models.
STATE_NAMES = ("x", "y", "theta", "n_x", "n_y", "m")
X, Y, THETA, NX, NY, M = range(6)
_CHECK_POINTS = 257


def _scalar(v):
    return jnp.asarray(v, float)


class AbstractPlanarRod(AbstractBVP):
    """A clamped planar rod on a Winkler foundation, grown by `gamma(S0)` (thesis (2.9)-(2.13)).

    State `z = (x, y, theta, n_x, n_y, m)` as functions of `u = S0 / L0 in [0, 1]`:

        x' = alpha gamma cos(theta)      y' = alpha gamma sin(theta)
        n_x' = k (x - S0)                n_y' = k (y - eps_imp xi(S0))       (2.10), (2.47)
        theta' = gamma m / E             m' = alpha gamma (n_x sin(theta) - n_y cos(theta))

    with `' = d/dS0`, `gamma(S0) = growth * growth_profile(S0)`, clamped ends
    `x(0) = y(0) = theta(0) = 0`, `x(L0) = L0`, `y(L0) = theta(L0) = 0`. The elastic stretch
    `alpha` is where the extensible and inextensible rods differ (`stretch`); the fields and
    constructor arguments are shared and documented on [`jaxrod.ExtensibleRod`][].
    """

    length: Float[Array, ""]
    growth: Float[Array, ""]
    foundation_stiffness: AbstractProfile
    stiffness: AbstractProfile
    growth_profile: AbstractProfile
    imperfection: Float[Array, ""]
    imperfection_shape: AbstractProfile

    def __init__(self, length=20.0, growth=1.0, foundation_stiffness=0.15, stiffness=1.0,
                 growth_profile=1.0, imperfection=0.0, imperfection_shape=0.0):
        self.length = _scalar(length)
        self.growth = _scalar(growth)
        self.foundation_stiffness = as_profile(foundation_stiffness)
        self.stiffness = as_profile(stiffness)
        self.growth_profile = as_profile(growth_profile)
        self.imperfection = _scalar(imperfection)
        self.imperfection_shape = as_profile(imperfection_shape)

    @abc.abstractmethod
    def stretch(self, n3: Scalar, stiffness: Scalar) -> Scalar:
        """Elastic stretch `alpha` given the axial stress `n3` and the stiffness `E`."""

    def local_growth(self, s0):
        """`gamma(S0)`."""
        return self.growth * self.growth_profile(s0, self.length)

    def vector_field(self, u, z, q, args):
        length = self.length
        s0 = length * u
        x, y, theta, nx, ny, m = z
        k = self.foundation_stiffness(s0, length)
        e = self.stiffness(s0, length)
        gamma = self.local_growth(s0)
        c, s = jnp.cos(theta), jnp.sin(theta)
        n3 = nx * c + ny * s
        alpha = self.stretch(n3, e)
        ag = alpha * gamma
        imperfection = self.imperfection * self.imperfection_shape(s0, length)
        dz = jnp.stack(
            [
                ag * c,
                ag * s,
                gamma * m / e,
                k * (x - s0),
                k * (y - imperfection),
                ag * (nx * s - ny * c),
            ]
        )
        return length * dz

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack(
            [za[X], za[Y], za[THETA], zb[X] - self.length, zb[Y], zb[THETA]]
        )

    def check(self, args):
        s0 = jnp.linspace(0.0, 1.0, _CHECK_POINTS) * self.length
        k = jax.vmap(lambda s: self.foundation_stiffness(s, self.length))(s0)
        e = jax.vmap(lambda s: self.stiffness(s, self.length))(s0)
        g = jax.vmap(self.local_growth)(s0)
        length = self.length
        length = eqx.error_if(
            length, ~(length > 0), "The rod length L0 must be positive (and not NaN)."
        )
        length = eqx.error_if(
            length,
            ~jnp.all(jnp.isfinite(k)) | ~jnp.all(jnp.isfinite(e)) | ~jnp.all(jnp.isfinite(g))
            | ~jnp.isfinite(self.imperfection),
            "Rod parameters contain NaN or inf (foundation stiffness, stiffness, growth or "
            "imperfection).",
        )
        length = eqx.error_if(
            length,
            jnp.any(k < 0),
            "The foundation stiffness k(S0) must be >= 0 everywhere on [0, L0].",
        )
        length = eqx.error_if(
            length,
            jnp.any(e <= 0),
            "The rod stiffness E(S0) must be > 0 everywhere on [0, L0] (a heterogeneity "
            "amplitude |eps| >= 1 makes E(S0) = E0 (1 + eps xi) vanish somewhere).",
        )
        length = eqx.error_if(
            length,
            jnp.any(g <= 0),
            "The growth gamma(S0) must be > 0 everywhere on [0, L0].",
        )
        return eqx.tree_at(lambda r: r.length, self, length)

    def with_growth(self, growth) -> "AbstractPlanarRod":
        """A copy of the rod with the net growth `gamma0` replaced."""
        return eqx.tree_at(lambda r: r.growth, self, _scalar(growth))


class ExtensibleRod(AbstractPlanarRod):
    """The extensible rod of Chapter 2: `alpha = 1 + n3 / E(S0)` (2.12).

    **Arguments** (all keyword-able; the defaults are Fig. 2.1(b)):

    - `length`: the slenderness `L0` (default 20).
    - `growth`: the net growth `gamma0` (default 1, unbuckled).
    - `foundation_stiffness`: `k`, a number, node values, a callable of `S0` or a profile
      (default 0.15).
    - `stiffness`: `E` (default 1); multiplies bending and stretching stiffness.
    - `growth_profile`: relative growth, `gamma(S0) = gamma0 * growth_profile(S0)` (default 1).
    - `imperfection`, `imperfection_shape`: the additive foundation imperfection
      `eps_imp xi(S0)` of (2.47) (default 0).

    Heterogeneity (2.39) is `jaxrod.Multiplicative(mu0, eps, jaxrod.Cosine())`.
    """

    def stretch(self, n3, stiffness):
        return 1 + n3 / stiffness


class InextensibleRod(AbstractPlanarRod):
    """The inextensible limit (Fig. 2.7): `alpha = 1`. The flat state does not exist for
    `gamma > 1`. Same arguments as [`jaxrod.ExtensibleRod`][]."""

    def stretch(self, n3, stiffness):
        return jnp.ones_like(n3)


def is_homogeneous(rod: AbstractPlanarRod) -> bool:
    """Whether k, E and the growth profile are all [`jaxrod.Constant`][] (static check)."""
    return (
        isinstance(rod.foundation_stiffness, Constant)
        and isinstance(rod.stiffness, Constant)
        and isinstance(rod.growth_profile, Constant)
    )
