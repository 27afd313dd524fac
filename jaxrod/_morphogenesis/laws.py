"""Growth, stiffness and sloughing laws of the Chapter 3 growing rod (thesis Section 3.3,
(3.26)-(3.40)).

Each law is a small `eqx.Module` of parameters with one pure method, evaluated on the rod's
state grid (mesh nodes and interval midpoints of `S0 in [0, 1]`):

- an [`jaxrod.AbstractGrowthLaw2D`][] gives `gamma_dot` from the [`jaxrod.RodFields`][] (material
  point `S0`, current arc length `s`, total length `l`, growth `gamma`, age `A`, rod state);
- an [`jaxrod.AbstractStiffness`][] gives the bending stiffness `E_b(S0, s, l)`, pointwise, in
  the material (Lagrangian, `S0`) or current (Eulerian, `s`) frame (3.26), (3.37);
- an [`jaxrod.AbstractSloughing`][] gives the sloughing rate `mu_dot` that shrinks the
  reference domain `[1 - L_mu, L_mu]` (3.27)-(3.28), (3.39)-(3.40).

Both frames of a profile share one compiled simulation (the frame is stored as a number).
The frames: `s` is measured from the left end of the current domain, `s(S0) = int_{1-L_mu}^{S0}
gamma`, and the centre of a Gaussian profile is `S0 = 1/2` (Lagrangian) or `s = l / 2`
(Eulerian).
"""

import abc
import math

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float, Scalar
from .._interpolation import smooth_interp
from .._misc import as_float as _f, concrete_float as _concrete, frame_flag, frame_name

__all__ = [
    "AbstractGrowthLaw2D",
    "AbstractSloughing",
    "AbstractStiffness",
    "AgeSloughing",
    "ConstantStiffness",
    "GaussianStiffness",
    "NoSloughing",
    "RodFields",
    "TimedSloughing",
    "UniformGrowth",
    "WntSignalGrowth",
]



def _require(name: str, value, *, low=None, high=None, strict_low=False, strict_high=False):
    """Raise a `ValueError` for a concrete value outside the allowed range."""
    v = _concrete(value)
    if v is None:
        return
    ok = math.isfinite(v)
    if low is not None:
        ok &= v > low if strict_low else v >= low
    if high is not None:
        ok &= v < high if strict_high else v <= high
    if not ok:
        lo = "" if low is None else f"{'>' if strict_low else '>='} {low}"
        hi = "" if high is None else f"{'<' if strict_high else '<='} {high}"
        allowed = " and ".join(p for p in (lo, hi) if p)
        raise ValueError(f"{name} must be finite{' and ' + allowed if allowed else ''}, got {v}")


def _gaussian(q, centre, width):
    return jnp.exp(-(((q - centre) / width) ** 2))


class RodFields(eqx.Module):
    """What a law may depend on, on the state grid (arrays of shape `(points,)` unless said).

    - `s0`: the material point `S0`; `gamma`: the growth stretch; `age`: the age `A` (3.29);
    - `s`: the current arc length from the left end of the domain (negative left of it);
    - `length`: the total current length `l` of the domain (a scalar);
    - `z`: the rod state `(x, y, theta, n_x, n_y, m)` at each point, shape `(points, 6)`
      (clamped to the domain's ends outside it);
    - `active`: whether the point is inside the (sloughing) domain `[1 - L_mu, L_mu]`;
    - `boundary`: `L_mu` (a scalar; 1 without sloughing).
    """

    s0: Float[Array, " points"]
    gamma: Float[Array, " points"]
    age: Float[Array, " points"]
    s: Float[Array, " points"]
    length: Float[Array, ""]
    z: Float[Array, "points 6"]
    active: Float[Array, " points"]
    boundary: Float[Array, ""]


# ------------------------------------------------------------------------------------ growth


class AbstractGrowthLaw2D(eqx.Module):
    """A growth law of the Chapter 3 rod: `gamma_dot` on the state grid (thesis (3.37)).

    The planar (2D) counterpart of the straight rod's [`jaxrod.AbstractGrowthLaw`][]; the
    former name `AbstractGrowth` is a deprecated alias.

    Subclasses implement `rate(t, fields) -> (points,)`, where `fields` is a
    [`jaxrod.RodFields`][]; optionally `initial(t0, s0)` (default `gamma = 1`), `jump_times()`
    (times where the rate jumps, stepped onto exactly by [`jaxrod.grow`][]) and `errors()`.
    """

    @abc.abstractmethod
    def rate(self, t: Scalar, fields: RodFields) -> Float[Array, " points"]:
        """`gamma_dot` at every grid point."""

    def initial(self, t0: Scalar, s0: Float[Array, " points"]) -> Float[Array, " points"]:
        """`gamma(S0, t0)` (default: 1)."""
        return jnp.ones_like(s0)

    def jump_times(self) -> Float[Array, " jumps"] | None:
        """Times where `rate` jumps (passed to the step-size controller); default none."""
        return None

    def errors(self) -> tuple:
        """Run-time checks of traced parameters: `((bad, message), ...)` (default: none)."""
        return ()


class UniformGrowth(AbstractGrowthLaw2D):
    """Homogeneous growth `gamma_dot = rate` (default 1, the thesis's) until the time `stop`
    (default `inf`) and `gamma_dot = 0` after it, so `gamma = 1 + rate min(t, stop)`.

    The switch-off is a jump in time, reported by `jump_times` so that [`jaxrod.grow`][]
    steps exactly onto it.
    """

    rate_value: Float[Array, ""]
    stop: Float[Array, ""]

    def __init__(self, rate: ArrayLike = 1.0, stop: ArrayLike = jnp.inf):
        _require("UniformGrowth: rate", rate, low=0.0)
        v = _concrete(stop)
        if v is not None and not v >= 0:
            raise ValueError(f"UniformGrowth: stop must be >= 0 (or inf), got {v}")
        self.rate_value = _f(rate)
        self.stop = _f(stop)

    def rate(self, t, fields):
        on = jnp.where(t < self.stop, 1.0, 0.0)
        return on * self.rate_value * jnp.ones_like(fields.gamma)

    def jump_times(self):
        stop = _concrete(self.stop)
        if stop is not None and not math.isfinite(stop):
            return None
        return jnp.reshape(self.stop, (1,))

    def initial(self, t0, s0):
        return 1.0 + self.rate_value * jnp.minimum(t0, self.stop) * jnp.ones_like(s0)

    def errors(self):
        return ((~(self.rate_value >= 0), "UniformGrowth: the growth rate must be >= 0."),)


class WntSignalGrowth(AbstractGrowthLaw2D):
    """Wnt-driven growth (3.25), (3.37): `gamma_dot / gamma = rate W`, with the Gaussian signal

        W(S0) = exp(-((S0 - 1/2) / sigma_w)^2)        (frame="lagrangian": fixed to material)
        W(s)  = exp(-((s - l/2) / sigma_w)^2)          (frame="eulerian": fixed in space)

    where `s` and `l` come from the current solution (arc length from the domain's left end).

    **Arguments:** `sigma_w > 0` (default 0.16, the thesis's), `frame` (default
    `"eulerian"`), `rate >= 0` (default 1), `stop`: the time growth stops (default `inf`).
    """

    sigma_w: Float[Array, ""]
    rate_value: Float[Array, ""]
    stop: Float[Array, ""]
    eulerian: Float[Array, ""]

    def __init__(self, sigma_w: ArrayLike = 0.16, frame: str = "eulerian",
                 rate: ArrayLike = 1.0, stop: ArrayLike = jnp.inf):
        _require("WntSignalGrowth: sigma_w", sigma_w, low=0.0, strict_low=True)
        _require("WntSignalGrowth: rate", rate, low=0.0)
        v = _concrete(stop)
        if v is not None and not v >= 0:
            raise ValueError(f"WntSignalGrowth: stop must be >= 0 (or inf), got {v}")
        self.sigma_w, self.rate_value, self.stop = _f(sigma_w), _f(rate), _f(stop)
        self.eulerian = frame_flag(frame)

    @property
    def frame(self) -> str:
        """`"lagrangian"` or `"eulerian"` (stored as the number `eulerian`, 0 or 1)."""
        return frame_name(self.eulerian)

    def signal(self, fields: RodFields) -> Float[Array, " points"]:
        """The signal `W` at every grid point."""
        lagrangian = _gaussian(fields.s0, 0.5, self.sigma_w)
        eulerian = _gaussian(fields.s, 0.5 * fields.length, self.sigma_w)
        return self.eulerian * eulerian + (1.0 - self.eulerian) * lagrangian

    def rate(self, t, fields):
        on = jnp.where(t < self.stop, 1.0, 0.0)
        return on * self.rate_value * self.signal(fields) * fields.gamma

    def initial(self, t0, s0):
        """`gamma = exp(rate W(S0) min(t0, stop))`: exact for the Lagrangian signal, and to
        first order in `t0` for the Eulerian one (`s = S0` at `t = 0`)."""
        w = _gaussian(s0, 0.5, self.sigma_w)
        return jnp.exp(self.rate_value * w * jnp.minimum(t0, self.stop))

    def jump_times(self):
        stop = _concrete(self.stop)
        if stop is not None and not math.isfinite(stop):
            return None
        return jnp.reshape(self.stop, (1,))

    def errors(self):
        return (
            (~(self.sigma_w > 0), "WntSignalGrowth: the signal width sigma_w must be > 0."),
            (~(self.rate_value >= 0), "WntSignalGrowth: the growth rate must be >= 0."),
        )


# --------------------------------------------------------------------------------- stiffness


class AbstractStiffness(eqx.Module):
    """A bending stiffness profile `E_b(S0, s, l) > 0`, evaluated pointwise (broadcasting).

    Subclasses implement `__call__(s0, s, length)` and optionally `errors()`.
    """

    @abc.abstractmethod
    def __call__(self, s0, s, length):
        """`E_b` at material point `s0`, current arc length `s`, total length `length`."""

    def errors(self) -> tuple:
        """Run-time checks of traced parameters: `((bad, message), ...)` (default: none)."""
        return ()


class ConstantStiffness(AbstractStiffness):
    """A homogeneous bending stiffness `E_b = value > 0` (default 1: the scaling of (3.11))."""

    value: Float[Array, ""]

    def __init__(self, value: ArrayLike = 1.0):
        _require("bending stiffness E_b", value, low=0.0, strict_low=True)
        self.value = _f(value)

    def __call__(self, s0, s, length):
        return self.value * jnp.ones_like(s0)

    def errors(self):
        return ((~(self.value > 0), "the bending stiffness E_b must be > 0."),)


class GaussianStiffness(AbstractStiffness):
    """A softened centre (3.26): `E_b = 1 - b exp(-((q - c) / sigma_b)^2)`, with `q = S0`,
    `c = 1/2` (frame="lagrangian") or `q = s`, `c = l / 2` (frame="eulerian").

    **Arguments:** `b in [0, 1)` (depth of the softening; `b >= 1` would make `E_b <= 0`),
    `sigma_b > 0` (default 0.08), `frame` (default `"lagrangian"`).
    """

    b: Float[Array, ""]
    sigma_b: Float[Array, ""]
    eulerian: Float[Array, ""]

    def __init__(self, b: ArrayLike = 0.5, sigma_b: ArrayLike = 0.08,
                 frame: str = "lagrangian"):
        _require("GaussianStiffness: b", b, low=0.0, high=1.0, strict_high=True)
        _require("GaussianStiffness: sigma_b", sigma_b, low=0.0, strict_low=True)
        self.b, self.sigma_b = _f(b), _f(sigma_b)
        self.eulerian = frame_flag(frame)

    @property
    def frame(self) -> str:
        """`"lagrangian"` or `"eulerian"` (stored as the number `eulerian`, 0 or 1)."""
        return frame_name(self.eulerian)

    def __call__(self, s0, s, length):
        lagrangian = _gaussian(s0, 0.5, self.sigma_b)
        eulerian = _gaussian(s, 0.5 * length, self.sigma_b)
        return 1.0 - self.b * (self.eulerian * eulerian + (1.0 - self.eulerian) * lagrangian)

    def errors(self):
        return (
            (~((self.b >= 0) & (self.b < 1)),
             "GaussianStiffness: need 0 <= b < 1 (E_b = 1 - b ... must stay > 0)."),
            (~(self.sigma_b > 0), "GaussianStiffness: the width sigma_b must be > 0."),
        )


# --------------------------------------------------------------------------------- sloughing


class AbstractSloughing(eqx.Module):
    """A sloughing law: the rate `mu_dot >= 0` at which material is shed at both ends.

    The domain `[1 - L_mu, L_mu]` then shrinks by (3.28),

        mu_dot = -L_mu_dot (gamma(1 - L_mu) + gamma(L_mu)) + int_outside gamma_dot dS0,

    (the shed material keeps growing in the bookkeeping of (3.27)). Subclasses implement
    `rate(t, fields) -> scalar` and optionally `errors()`.
    """

    @abc.abstractmethod
    def rate(self, t: Scalar, fields: RodFields) -> Scalar:
        """`mu_dot` at time `t`."""

    def errors(self) -> tuple:
        """Run-time checks of traced parameters: `((bad, message), ...)` (default: none)."""
        return ()


class NoSloughing(AbstractSloughing):
    """No turnover: the domain stays `[0, 1]` (`L_mu = 1`)."""

    def rate(self, t, fields):
        return jnp.zeros((), jnp.float64)


def _switch(value, steepness):
    return 0.5 * (1.0 + jnp.tanh(steepness * value))


class TimedSloughing(AbstractSloughing):
    """Sloughing switched on at a time (3.39): `mu_dot = (rate / 2)(1 + tanh(steepness (t - T)))`.

    **Arguments:** `onset` `T >= 0` (default 2.5), `rate >= 0` (default 1: with
    `gamma_dot = 1` it balances growth, so `l` stops growing), `steepness > 0` (default 10).
    """

    onset: Float[Array, ""]
    rate_value: Float[Array, ""]
    steepness: Float[Array, ""]

    def __init__(self, onset: ArrayLike = 2.5, rate: ArrayLike = 1.0,
                 steepness: ArrayLike = 10.0):
        _require("TimedSloughing: onset", onset, low=0.0)
        _require("TimedSloughing: rate", rate, low=0.0)
        _require("TimedSloughing: steepness", steepness, low=0.0, strict_low=True)
        self.onset, self.rate_value, self.steepness = _f(onset), _f(rate), _f(steepness)

    def rate(self, t, fields):
        return self.rate_value * _switch(t - self.onset, self.steepness)

    def errors(self):
        return ((~(self.rate_value >= 0), "TimedSloughing: the sloughing rate must be >= 0."),)


class AgeSloughing(AbstractSloughing):
    """Age-dependent sloughing (3.40):
    `mu_dot = (rate / 2)(1 + tanh(steepness (A(L_mu) - threshold)))`, `A(L_mu)` the age at the
    right end of the domain (the rod is symmetric).

    **Arguments:** `threshold` `A* >= 0` (default 1.5), `rate >= 0` (default 1),
    `steepness > 0` (default 10).
    """

    threshold: Float[Array, ""]
    rate_value: Float[Array, ""]
    steepness: Float[Array, ""]

    def __init__(self, threshold: ArrayLike = 1.5, rate: ArrayLike = 1.0,
                 steepness: ArrayLike = 10.0):
        _require("AgeSloughing: threshold", threshold, low=0.0)
        _require("AgeSloughing: rate", rate, low=0.0)
        _require("AgeSloughing: steepness", steepness, low=0.0, strict_low=True)
        self.threshold, self.rate_value, self.steepness = (
            _f(threshold), _f(rate), _f(steepness))

    def rate(self, t, fields):
        age_end = smooth_interp(fields.boundary, fields.s0, fields.age)
        return self.rate_value * _switch(age_end - self.threshold, self.steepness)

    def errors(self):
        return ((~(self.rate_value >= 0), "AgeSloughing: the sloughing rate must be >= 0."),)
