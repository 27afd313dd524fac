"""Parameterisations of a heterogeneity profile on `[0, L0]` (thesis Section 2.4.3, (2.39)).

The thesis prescribes heterogeneities of the form `p(S0) = p0 (1 + eps xi(S0))` (2.39) with a
hand-picked shape `xi`; an inverse problem (thesis Appendix A.6) needs the shape as unknowns.
[`jaxrod.BSplineProfile`][] and [`jaxrod.FourierProfile`][] map a coefficient vector `c` to
node values `scale * positive(B c)` of an [`jaxrod.Interpolated`][] profile, positive by
construction (`exp` or `softplus`), with a smoothness penalty for regularised fits.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._profiles import Interpolated

__all__ = ["BSplineProfile", "FourierProfile"]

POSITIVITY = ("exp", "softplus", "none")


def _positive(kind, v):
    if kind == "exp":
        return jnp.exp(v)
    if kind == "softplus":
        return jax.nn.softplus(v)
    return v


def _inv_positive(kind, v):
    v = np.asarray(v, float)
    if kind == "exp":
        return np.log(v)
    if kind == "softplus":
        return np.log(np.expm1(v))
    return v


def _bspline_basis(num_coefficients, u, degree=3):
    """Clamped uniform B-spline basis (Cox-de Boor) on [0, 1], shape (len(u), n)."""
    n = num_coefficients
    inner = np.linspace(0.0, 1.0, n - degree + 1)
    t = np.concatenate([np.zeros(degree), inner, np.ones(degree)])
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    b = np.zeros((u.size, len(t) - 1))
    for i in range(len(t) - 1):
        b[:, i] = (t[i] <= u) & (u < t[i + 1])
    last = np.nonzero(t[:-1] < t[1:])[0][-1]
    b[u >= 1.0, :] = 0.0
    b[u >= 1.0, last] = 1.0
    for p in range(1, degree + 1):
        nb = np.zeros((u.size, len(t) - 1 - p))
        for i in range(len(t) - 1 - p):
            d1, d2 = t[i + p] - t[i], t[i + p + 1] - t[i + 1]
            a = (u - t[i]) / d1 * b[:, i] if d1 > 0 else 0.0
            c = (t[i + p + 1] - u) / d2 * b[:, i + 1] if d2 > 0 else 0.0
            nb[:, i] = a + c
        b = nb
    return b


class _BasisProfile(eqx.Module):
    """Shared machinery: `values(c) = scale * positive(basis @ c)` at `num_nodes` nodes."""

    basis: jax.Array
    scale: float = eqx.field(static=True)
    positivity: str = eqx.field(static=True)

    @property
    def num_coefficients(self) -> int:
        return self.basis.shape[1]

    @property
    def num_nodes(self) -> int:
        return self.basis.shape[0]

    def values(self, c):
        """Node values on the uniform grid of `num_nodes` points over `[0, L0]`."""
        return self.scale * _positive(self.positivity, self.basis @ c)

    def profile(self, c) -> Interpolated:
        """The [`jaxrod.Interpolated`][] profile of coefficients `c`."""
        return Interpolated(self.values(c))

    def fit_values(self, values):
        """Least-squares coefficients whose profile approximates node `values` (numpy)."""
        v = _inv_positive(self.positivity, np.asarray(values, float) / self.scale)
        return jnp.asarray(np.linalg.lstsq(np.asarray(self.basis), v, rcond=None)[0])

    def constant(self, value=None):
        """Coefficients of the constant profile `value` (default `scale`)."""
        value = self.scale if value is None else value
        return self.fit_values(np.full(self.num_nodes, float(value)))

    def smoothness(self, c):
        """Residuals whose squared sum is `int_0^1 (v'')^2 du` (finite differences), `v` the
        profile before the positivity transform (e.g. `log(k / scale)`) as a function of
        `u = S0 / L0`: about 450 for `log(1 + 0.75 cos(2 pi u))`."""
        v = self.basis @ c
        h = 1.0 / (self.num_nodes - 1)
        return jnp.diff(v, 2) * h ** -1.5


class BSplineProfile(_BasisProfile):
    """A profile from `num_coefficients` clamped cubic B-spline coefficients.

    `values(c) = scale * positive(B c)` on `num_nodes` uniform nodes of `[0, L0]`, with
    `positivity` in `{"exp", "softplus", "none"}`. Since the B-splines sum to one, `c = 0` with
    `exp` is the constant profile `scale`.
    """

    def __init__(self, num_coefficients: int = 12, *, scale: float = 1.0, positivity="exp",
                 num_nodes: int = 129):
        if num_coefficients < 4:
            raise ValueError(f"need num_coefficients >= 4 for cubic B-splines, got "
                             f"{num_coefficients}.")
        _check_positivity(positivity)
        u = np.linspace(0.0, 1.0, num_nodes)
        self.basis = jnp.asarray(_bspline_basis(int(num_coefficients), u))
        self.scale = float(scale)
        self.positivity = positivity


class FourierProfile(_BasisProfile):
    """A profile from a Fourier series in `S0 / L0`: coefficients `[a0, a1..aM, b1..bM]` of
    `a0 + sum_j a_j cos(2 pi j S0/L0) + b_j sin(2 pi j S0/L0)` (`symmetric=True`: cosines only,
    profiles symmetric about the mid-point), then `scale * positive(.)`.

    `constant=False` drops `a0`: a pure *shape* (zero-mean before the positivity transform),
    whose overall level is `scale`. Use it when the level is fitted separately, e.g. the
    relative growth profile together with the net growth `gamma0` (`FitProblem(...,
    field="growth_profile", fit_growth=True)`), where `a0` and `log gamma0` would be the same
    parameter (`gamma = gamma0 exp(a0 + ...)`) and the least-squares problem singular.
    """

    def __init__(self, num_modes: int = 4, *, scale: float = 1.0, positivity="exp",
                 symmetric: bool = False, constant: bool = True, num_nodes: int = 129):
        if num_modes < 0:
            raise ValueError(f"num_modes must be >= 0, got {num_modes}.")
        if not constant and num_modes == 0:
            raise ValueError("constant=False needs num_modes >= 1 (no coefficients left).")
        _check_positivity(positivity)
        u = np.linspace(0.0, 1.0, num_nodes)
        cols = [np.ones_like(u)] if constant else []
        cols += [np.cos(2 * np.pi * j * u) for j in range(1, num_modes + 1)]
        if not symmetric:
            cols += [np.sin(2 * np.pi * j * u) for j in range(1, num_modes + 1)]
        self.basis = jnp.asarray(np.stack(cols, axis=1))
        self.scale = float(scale)
        self.positivity = positivity


def _check_positivity(kind):
    if kind not in POSITIVITY:
        raise ValueError(f"positivity must be 'exp', 'softplus' or 'none', got {kind!r}.")
