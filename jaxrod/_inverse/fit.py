"""Gradient-based fitting of heterogeneity profiles to target rod shapes (thesis Fig. 2.10, A.6).

Three ingredients:

- parameterisations of a profile on `[0, L0]` ([`jaxrod.BSplineProfile`][],
  [`jaxrod.FourierProfile`][]): coefficients -> node values of an [`jaxrod.Interpolated`][]
  profile, positive by construction (`exp` or `softplus`), with a smoothness penalty;
- parametrisation-independent shape losses ([`jaxrod.ShapeTarget`][]): curves are compared after
  resampling by arc length (differentiably), or by symmetric point-to-curve distances (robust to
  noisy, unevenly sampled targets);
- a fitting driver ([`jaxrod.fit_profile`][]): Levenberg-Marquardt (Jacobian by forward-mode
  implicit differentiation of the BVP solve) or Adam (optax, reverse mode). Every forward solve
  is warm-started from the previous iterate's solution so the fit stays on one branch; the first
  solve is reached by homotopy ([`jaxrod.homotopy_solve`][]) from the homogeneous buckled rod;
  each accepted step is checked for a branch jump ([`jaxrod.branch_jump`][]). Multi-start fits are
  batched with `vmap` ([`jaxrod.fit_multistart`][]);
- for a handful of scalar parameters of any differentiable simulation (the Chapter 4
  homeostasis solve, the Chapter 3 growing rod), a small dense Levenberg-Marquardt driver
  ([`jaxrod.least_squares`][]) that also reports the Jacobian's singular values
  (identifiability).
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._buckling.rod import AbstractPlanarRod
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._continuation.arclength import continue_branch
from .._profiles import Interpolated

FIELDS = ("foundation_stiffness", "stiffness", "growth_profile")
_SOLVER = LobattoIIIA()


# --------------------------------------------------------------------------------------------
# (a) parameterisations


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
    if kind not in ("exp", "softplus", "none"):
        raise ValueError(f"positivity must be 'exp', 'softplus' or 'none', got {kind!r}.")


# --------------------------------------------------------------------------------------------
# (b) shape losses


def curve(sol: Solution, num: int | None = None):
    """The centreline `(x, y)` of a rod solution at `num` uniform `u` (default 4 per interval),
    from the Hermite interpolant (differentiable)."""
    num = 4 * (sol.mesh.shape[0] - 1) + 1 if num is None else num
    z = sol.evaluate(jnp.linspace(0.0, 1.0, num))
    return z[:, 0], z[:, 1]


def resample_by_arclength(x, y, num: int):
    """Resample the polyline `(x, y)` at `num` points equally spaced in arc length.

    Differentiable in `x, y` (linear interpolation in the cumulative chord length). Returns
    `(xs, ys, total_length)`."""
    seg = jnp.sqrt(jnp.diff(x) ** 2 + jnp.diff(y) ** 2 + 1e-30)
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    total = s[-1]
    t = jnp.linspace(0.0, 1.0, num) * total
    return jnp.interp(t, s, x), jnp.interp(t, s, y), total


def _point_to_polyline(px, py, x, y):
    """Distances of the points `(px, py)` to the polyline `(x, y)` (exact, per segment)."""
    ax, ay, bx, by = x[:-1], y[:-1], x[1:], y[1:]
    dx, dy = bx - ax, by - ay
    ll = dx**2 + dy**2 + 1e-30
    t = jnp.clip(((px[:, None] - ax) * dx + (py[:, None] - ay) * dy) / ll, 0.0, 1.0)
    qx, qy = ax + t * dx, ay + t * dy
    d2 = (px[:, None] - qx) ** 2 + (py[:, None] - qy) ** 2
    return jnp.sqrt(jnp.min(d2, axis=1) + 1e-30)


class ShapeTarget(eqx.Module):
    """A target centreline, validated and prepared for parametrisation-independent comparison.

    Build it with [`jaxrod.ShapeTarget.from_points`][]. `kind = "arclength"` compares the two
    curves point by point after resampling both at `num_samples` points equally spaced in arc
    length; `kind = "distance"` uses symmetric point-to-curve distances (target points to the
    model curve and model samples to the target polyline), which does not assume that the
    target points are evenly spaced or noise-free.
    """

    points: jax.Array
    samples: jax.Array
    length: float = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    curve_points: int = eqx.field(static=True, default=401)

    @classmethod
    def from_points(cls, points, length, *, num_samples: int = 200, kind: str = "arclength",
                    rel_tol: float = 0.05, min_points: int = 8, curve_points: int = 401
                    ) -> "ShapeTarget":
        """Validate target `points` (shape `(P, 2)`, ordered from `S0 = 0` to `L0`) against a
        rod of reference length `length`: raises `ValueError` on NaN/inf, fewer than
        `min_points` points, or end points farther than `rel_tol * length` from the clamped
        ends `(0, 0)` and `(L0, 0)`. Model curves are sampled at `curve_points` points (the
        polyline's chord error is part of the loss floor)."""
        if kind not in ("arclength", "distance"):
            raise ValueError(f"kind must be 'arclength' or 'distance', got {kind!r}.")
        p = np.asarray(points, float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"target points must have shape (P, 2), got {p.shape}.")
        if not np.all(np.isfinite(p)):
            raise ValueError("target points contain NaN or inf.")
        if p.shape[0] < min_points:
            raise ValueError(f"target needs at least {min_points} points, got {p.shape[0]}.")
        length = float(length)
        if not length > 0:
            raise ValueError(f"rod length must be > 0, got {length}.")
        ends = np.array([[0.0, 0.0], [length, 0.0]])
        gap = np.max(np.linalg.norm(p[[0, -1]] - ends, axis=1))
        if gap > rel_tol * length:
            raise ValueError(
                f"target end points {p[0].tolist()} .. {p[-1].tolist()} are inconsistent with a "
                f"clamped rod of length L0 = {length:g} (ends at (0, 0) and (L0, 0); off by "
                f"{gap:.3g} > {rel_tol:g} L0): wrong length or units?")
        xs, ys, _ = resample_by_arclength(jnp.asarray(p[:, 0]), jnp.asarray(p[:, 1]),
                                          num_samples)
        return cls(points=jnp.asarray(p), samples=jnp.stack([xs, ys], axis=1), length=length,
                   kind=kind, curve_points=int(curve_points))

    @classmethod
    def from_solution(cls, sol: Solution, length, *, num: int = 401, noise: float = 0.0,
                      seed: int = 0, **kw) -> "ShapeTarget":
        """A target from a rod solution's centreline at `num` points, plus Gaussian noise of
        standard deviation `noise` (in units of length) on both coordinates."""
        x, y = curve(sol, num)
        p = np.stack([np.asarray(x), np.asarray(y)], axis=1)
        if noise > 0:
            p = p + noise * np.random.default_rng(seed).standard_normal(p.shape)
        return cls.from_points(p, length, curve_points=num, **kw)

    def residuals(self, sol: Solution):
        """Residual vector whose squared sum is the mean squared shape mismatch."""
        x, y = curve(sol, self.curve_points)
        if self.kind == "arclength":
            n = self.samples.shape[0]
            xs, ys, _ = resample_by_arclength(x, y, n)
            return jnp.concatenate([xs - self.samples[:, 0], ys - self.samples[:, 1]]) / np.sqrt(n)
        px, py = self.points[:, 0], self.points[:, 1]
        d1 = _point_to_polyline(px, py, x, y)
        d2 = _point_to_polyline(x, y, px, py)
        return jnp.concatenate([d1 / np.sqrt(2 * d1.size), d2 / np.sqrt(2 * d2.size)])


def shape_rmse(sol: Solution, reference, num: int = 400):
    """RMS distance between the arc-length resamplings of `sol`'s centreline and `reference`
    (a Solution or `(P, 2)` points)."""
    x, y = curve(sol, 401)
    xs, ys, _ = resample_by_arclength(x, y, num)
    if isinstance(reference, Solution):
        rx, ry = curve(reference, 401)
    else:
        r = jnp.asarray(reference)
        rx, ry = r[:, 0], r[:, 1]
    rxs, rys, _ = resample_by_arclength(rx, ry, num)
    return jnp.sqrt(jnp.mean((xs - rxs) ** 2 + (ys - rys) ** 2))


class BranchCheck(eqx.Module):
    """Result of [`jaxrod.branch_jump`][]: `jumped` (bool), `shape_change` (RMS change of the
    arc-length-resampled centreline, relative to the reference's max |y|), `correlation`
    (`int y y_ref / int y_ref^2`; about -1 for the mirror branch)."""

    jumped: jax.Array
    shape_change: jax.Array
    correlation: jax.Array


def branch_jump(reference: Solution, sol: Solution, threshold: float = 0.5) -> BranchCheck:
    """Whether `sol` left the branch of `reference`: the relative shape change exceeds
    `threshold`, the deflection anti-correlates (`correlation < 0`: e.g. the mirror branch
    `y -> -y`), or `sol` did not converge."""
    yr = reference.values[:, 1]
    y = sol.values[:, 1]
    corr = jnp.sum(y * yr) / (jnp.sum(yr * yr) + 1e-30)
    amp = jnp.max(jnp.abs(yr)) + 1e-30
    change = shape_rmse(sol, reference, 200) / amp
    jumped = (change > threshold) | (corr < 0) | ~sol.converged | ~jnp.isfinite(change)
    return BranchCheck(jumped=jumped, shape_change=change, correlation=corr)


def mirror(sol: Solution) -> Guess:
    """The mirror image `y -> -y` of a rod solution (theta, n_y, m change sign) as a guess."""
    s = jnp.asarray([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
    return Guess(sol.mesh, sol.values * s, sol.parameters)


# --------------------------------------------------------------------------------------------
# starting points and homotopy


def buckled_start(rod: AbstractPlanarRod, num_intervals: int = 64, *, amplitude: float = 1.0,
                  offset: float = 0.03, steps: int = 12, direction: int = 1) -> Solution:
    """A buckled solution of a *homogeneous* extensible `rod` at `rod.growth` on the primary
    branch (`direction = +1`: positive mid deflection; `-1` its mirror), cheaply: the analytic
    mode (2.24) at amplitude `amplitude` is corrected at `gamma* + offset`, then the growth is
    stepped to `rod.growth` in `steps` warm-started solves (one compiled solve). Raises
    `RuntimeError` if a solve fails or the rod falls back to the flat state."""
    from .._buckling.dispersion import buckling_mode, critical_growth

    k = float(rod.foundation_stiffness(0.0, rod.length))
    length, target = float(rod.length), float(rod.growth)
    gs = float(critical_growth(k, length))
    if not target > gs + offset:
        raise ValueError(f"growth {target} is not above gamma* + offset = {gs + offset:.6g}.")
    mode = buckling_mode(k, length, gs)
    u = np.linspace(0.0, 1.0, num_intervals + 1)
    s0 = u * length
    y, dy, d2y, _ = (np.asarray(a) for a in mode.derivatives(s0))
    a = direction * amplitude
    g1 = gs + offset
    vals = np.stack([s0, a * y, np.arctan(a * dy), np.full_like(s0, 1 / g1 - 1), 0 * s0,
                     a * d2y / g1], axis=1)
    sol = Guess(u, vals)
    for g in np.linspace(g1, target, steps + 1):
        sol = _solve(rod.with_growth(jnp.asarray(g)), Guess(sol.mesh, sol.values))
        if not bool(sol.converged):
            raise RuntimeError(f"buckled_start: the solve at growth {g:.6g} failed.")
    if not float(jnp.max(jnp.abs(sol.values[:, 1]))) > 1e-3 * length:
        raise RuntimeError("buckled_start: fell back to the flat state; raise amplitude/offset.")
    return sol



class Homotopy(AbstractBVP):
    """The BVP of `(1 - t) a + t b` for two models `a`, `b` of the same pytree structure
    (every floating-point leaf interpolated linearly): `t = 0` is `a`, `t = 1` is `b`."""

    a: AbstractBVP
    b: AbstractBVP
    t: jax.Array

    def model(self):
        da, static = eqx.partition(self.a, eqx.is_inexact_array)
        db, _ = eqx.partition(self.b, eqx.is_inexact_array)
        mix = jax.tree_util.tree_map(lambda p, q: (1 - self.t) * p + self.t * q, da, db)
        return eqx.combine(mix, static)

    def vector_field(self, u, z, q, args):
        return self.model().vector_field(u, z, q, args)

    def boundary_residual(self, za, zb, q, args):
        return self.model().boundary_residual(za, zb, q, args)

    def check(self, args):
        return self


@eqx.filter_jit
def _solve(model, guess):
    return solve_bvp(model, _SOLVER, guess, throw=False)


def homotopy_solve(a: AbstractBVP, b: AbstractBVP, start: Solution, *, method="arclength",
                   steps: int = 10, step: float = 0.5, max_points: int = 400) -> Solution:
    """Carry the solution `start` of model `a` over to model `b` along `(1 - t) a + t b`.

    `method = "arclength"`: pseudo-arclength continuation in `t` ([`jaxrod.continue_branch`][],
    passes folds), then a solve of `b` from the point nearest `t = 1`; `"steps"`: `steps`
    warm-started solves at `t = 1/steps, ..., 1` (jit/vmap friendly). Raises `RuntimeError` if
    `t = 1` is not reached by a converged solve.
    """
    if method == "steps":
        sol = _homotopy_steps(a, b, start, steps)
        if not bool(jnp.all(sol.converged)):
            raise RuntimeError("homotopy_solve: a warm-started step failed; use more steps or "
                               "method='arclength'.")
        return sol
    h = Homotopy(a, b, jnp.asarray(0.0))
    br = continue_branch(h, lambda m: m.t, start, step=step, max_step=8 * step,
                         max_points=max_points, bounds=(-0.5, 1.0),
                         measure=lambda s: float(jnp.max(jnp.abs(s.values[:, 1]))))
    i = int(np.argmin(np.abs(br.parameter - 1.0)))
    if not br.parameter.max() >= 1.0 - 1e-9 and abs(br.parameter[i] - 1) > 0.05:
        raise RuntimeError(f"homotopy_solve: continuation stopped at t = {br.parameter[i]:.4g} "
                           f"({br.reason}).")
    sol = _solve(b, Guess(br.mesh, br.values[i]))
    if not bool(sol.converged):
        raise RuntimeError("homotopy_solve: the final solve at t = 1 failed.")
    return sol


def _homotopy_steps_impl(a, b, start, steps):
    def body(sol, t):
        new = solve_bvp(Homotopy(a, b, t), _SOLVER, Guess(sol.mesh, sol.values), throw=False)
        return new, new.converged

    ts = jnp.linspace(0.0, 1.0, steps + 1)[1:]
    sol, ok = jax.lax.scan(body, start, ts)
    return sol


_homotopy_steps = eqx.filter_jit(_homotopy_steps_impl)


# --------------------------------------------------------------------------------------------
# (c) fitting


class FitProblem(eqx.Module):
    """What to fit: the `field` of `rod` (one of `"foundation_stiffness"`, `"stiffness"`,
    `"growth_profile"`) given by `parameterisation(c)`, optionally the net growth too
    (`fit_growth`: the last coefficient is `log(gamma0)`), to `target`, with residual weight
    `smoothness` (`>= 0`, an array leaf: changing it does not recompile) on the
    parameterisation's roughness and optional extra residuals
    `extra(rod, sol)` (e.g. stress or energy terms).

    With `field = "growth_profile"` and `fit_growth = True` the parameterisation must not
    contain the constant profile (`gamma = gamma0 * profile`: its level and `log gamma0` would
    be one parameter); use e.g. `FourierProfile(..., constant=False)`. Raises `ValueError`
    for that, for an unknown `field`, and for a target built for another rod length."""

    rod: AbstractPlanarRod
    parameterisation: _BasisProfile
    target: ShapeTarget
    field: str = eqx.field(static=True)
    fit_growth: bool = eqx.field(static=True, default=False)
    smoothness: jax.Array = eqx.field(default=0.0, converter=lambda w: jnp.asarray(w, float))
    extra: Callable | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.field not in FIELDS:
            raise ValueError(f"field must be one of {FIELDS}, got {self.field!r}.")
        try:
            w = float(self.smoothness)
        except Exception:  # traced
            w = 0.0
        if not w >= 0:
            raise ValueError(f"smoothness must be >= 0, got {w}.")
        if (self.fit_growth and self.field == "growth_profile"
                and self.parameterisation.positivity in ("exp", "none")):
            basis = np.asarray(self.parameterisation.basis)
            ones = np.ones(basis.shape[0])
            fit = basis @ np.linalg.lstsq(basis, ones, rcond=None)[0]
            if np.max(np.abs(fit - ones)) < 1e-8:
                raise ValueError(
                    "FitProblem: with field='growth_profile' and fit_growth=True the "
                    "parameterisation must not contain the constant profile (gamma = gamma0 * "
                    "profile: the constant term and log(gamma0) are one and the same parameter, "
                    "the Jacobian is singular); use e.g. FourierProfile(..., constant=False).")
        if abs(float(self.rod.length) - self.target.length) > 1e-9 * self.target.length:
            raise ValueError(f"target was built for L0 = {self.target.length:g} but the rod has "
                             f"L0 = {float(self.rod.length):g}.")

    def split(self, theta):
        if self.fit_growth:
            return theta[:-1], jnp.exp(theta[-1])
        return theta, self.rod.growth

    def model(self, theta) -> AbstractPlanarRod:
        """The rod with the fitted field (and growth) set from `theta`."""
        c, g = self.split(theta)
        rod = eqx.tree_at(lambda r: getattr(r, self.field), self.rod,
                          self.parameterisation.profile(c))
        return eqx.tree_at(lambda r: r.growth, rod, jnp.asarray(g, float))

    def initial(self, value=None):
        """Coefficients of the homogeneous profile (`value`, default the parameterisation's
        scale) and the rod's own growth."""
        c = self.parameterisation.constant(value)
        if self.fit_growth:
            c = jnp.concatenate([c, jnp.log(jnp.atleast_1d(self.rod.growth))])
        return c

    def residuals(self, theta, sol):
        """Shape residuals, then the smoothness and extra residuals."""
        c, _ = self.split(theta)
        parts = [self.target.residuals(sol)]
        # Always present (zero weight: zero residuals), so that fits with different weights
        # share one compilation.
        parts.append(jnp.sqrt(self.smoothness) * self.parameterisation.smoothness(c))
        if self.extra is not None:
            parts.append(jnp.atleast_1d(self.extra(self.model(theta), sol)))
        return jnp.concatenate(parts)

    def solve(self, theta, guess):
        return solve_bvp(self.model(theta), _SOLVER, Guess(guess.mesh, guess.values),
                         throw=False)

    def loss(self, theta, guess):
        """`(sum residuals^2, solution)` at `theta`, warm-started from `guess`."""
        sol = self.solve(theta, guess)
        r = self.residuals(theta, sol)
        return jnp.sum(r**2), sol


class FitResult(eqx.Module):
    """Outcome of [`jaxrod.fit_profile`][]: `theta` (fitted coefficients), `profile` (node
    values of the fitted field on `[0, L0]`), `growth` (net growth), `solution`, `rod`,
    `history` (loss after each iteration), `mismatch` (final RMS shape residual),
    `branch_jumps` (number of trial steps rejected by the branch check), `jumped` (whether the
    *final* solution failed the branch check against the start), `iterations`, `converged`."""

    theta: jax.Array
    profile: jax.Array
    growth: jax.Array
    solution: Solution
    rod: AbstractPlanarRod
    history: np.ndarray
    mismatch: float
    branch_jumps: int
    jumped: bool
    iterations: int
    converged: bool


def _residual_and_jacobian(problem, theta, guess):
    def f(th):
        sol = problem.solve(th, guess)
        return problem.residuals(th, sol), sol

    r, sol = f(theta)
    jac = jax.jacfwd(lambda th: f(th)[0])(theta)
    return r, jac, sol


@eqx.filter_jit
def _value_and_grad(problem, theta, guess):
    return eqx.filter_value_and_grad(problem.loss, has_aux=True)(theta, guess)


@eqx.filter_jit
def _loss_only(problem, theta, guess):
    return problem.loss(theta, guess)


class _LMState(eqx.Module):
    theta: jax.Array
    sol: Solution
    loss: jax.Array
    lam: jax.Array
    jumps: jax.Array


def _lm_step(problem, state: _LMState, threshold, reference):
    """One Levenberg-Marquardt step with accept/reject (pure; vmap-able)."""
    r, jac, _ = _residual_and_jacobian(problem, state.theta, state.sol)
    jtj = jac.T @ jac
    g = jac.T @ r
    d = jnp.diag(jtj) + 1e-12 * jnp.max(jnp.diag(jtj)) + 1e-14
    dtheta = -jnp.linalg.solve(jtj + state.lam * jnp.diag(d), g)
    # Cap the step (a crude trust region: a profile changing by more than e^2 in one step is
    # never trusted) and never hand the solver a non-finite or absurd profile.
    big = jnp.max(jnp.abs(dtheta))
    dtheta = jnp.where(big > 2.0, dtheta * 2.0 / big, dtheta)
    trial = state.theta + dtheta
    c_trial, g_trial = problem.split(trial)
    raw = problem.parameterisation.basis @ c_trial
    bad = ~jnp.all(jnp.isfinite(raw)) | (jnp.max(jnp.abs(raw)) > 10) | ~jnp.isfinite(g_trial)
    trial = jnp.where(bad, state.theta, trial)
    new_loss, new_sol = problem.loss(trial, state.sol)
    check = branch_jump(state.sol if reference is None else reference, new_sol, threshold)
    ok = (new_sol.converged & ~check.jumped & jnp.isfinite(new_loss) & (new_loss < state.loss)
          & ~bad)
    sel = lambda a, b: jax.tree_util.tree_map(lambda p, q: jnp.where(ok, p, q), a, b)
    return _LMState(
        theta=jnp.where(ok, trial, state.theta),
        sol=sel(new_sol, state.sol),
        loss=jnp.where(ok, new_loss, state.loss),
        lam=jnp.where(ok, state.lam / 3, state.lam * 4),
        jumps=state.jumps + (check.jumped & jnp.isfinite(new_loss)).astype(int),
    ), jnp.linalg.norm(dtheta)


_lm_step_jit = eqx.filter_jit(_lm_step)


def fit_profile(problem: FitProblem, theta0, start: Solution, *, method: str = "lm",
                max_iter: int = 30, tol: float = 1e-12, learning_rate: float = 0.05,
                jump_threshold: float = 0.5, homotopy: str = "arclength",
                start_model: AbstractPlanarRod | None = None, progress: bool = False
                ) -> FitResult:
    """Fit `problem` from coefficients `theta0`.

    `start` is a converged solution on the wanted branch, either of `problem.model(theta0)` or
    (if `start_model` is given, typically the homogeneous buckled rod) of `start_model`, from
    which the first solve is reached by [`jaxrod.homotopy_solve`][] (`homotopy`). Each iterate is
    warm-started from the last accepted solution; a trial step whose solve fails or that jumps
    branch ([`jaxrod.branch_jump`][] with `jump_threshold`, against the previous accepted
    solution) is rejected and counted in `branch_jumps`.

    `method = "lm"`: Levenberg-Marquardt (Jacobian by forward-mode implicit differentiation);
    `"adam"`: optax Adam on the loss (reverse mode), with the learning rate halved after a
    rejected step. Stops after `max_iter` iterations (rejected trial steps count), when the
    loss falls below `tol`, when the LM damping exceeds `1e8` (no acceptable step), or when
    four accepted steps in a row each lower the loss by less than a relative `1e-6`.
    """
    if method not in ("lm", "adam"):
        raise ValueError(f"method must be 'lm' or 'adam', got {method!r}.")
    theta = jnp.asarray(theta0, float)
    if start_model is not None:
        start = homotopy_solve(start_model, problem.model(theta), start, method=homotopy)
    first = _solve(problem.model(theta), Guess(start.mesh, start.values))
    if not bool(first.converged):
        raise RuntimeError("fit_profile: the first forward solve did not converge from `start`; "
                           "give start_model for a homotopy.")
    start_sol = first
    loss, sol = _loss_only(problem, theta, first)
    history = [float(loss)]
    jumps = 0
    if method == "lm":
        state = _LMState(theta, sol, loss, jnp.asarray(1e-3), jnp.asarray(0))
        it = 0
        stall = 0
        for it in range(1, max_iter + 1):
            state, _ = _lm_step_jit(problem, state, jnp.asarray(jump_threshold, float), None)
            prev = history[-1]
            history.append(float(state.loss))
            if progress:
                print(f"  lm {it:3d}: loss {history[-1]:.4e} lambda {float(state.lam):.2e}")
            if history[-1] < tol or float(state.lam) > 1e8:
                break
            # A rejected step (loss unchanged) only raises the damping: it is not a stall.
            if history[-1] < prev:
                stall = stall + 1 if prev - history[-1] <= 1e-6 * prev else 0
            if stall >= 4:
                break
        theta, sol, jumps = state.theta, state.sol, int(state.jumps)
    else:
        opt = optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)
        # optax's step count is int32 (bias correction `decay ** count`): allow the promotion
        # even under `jax_numpy_dtype_promotion = "strict"`.
        with jax.numpy_dtype_promotion("standard"):
            opt_state = opt.init(theta)
        best = (float(loss), theta, sol)
        it = 0
        for it in range(1, max_iter + 1):
            (loss, sol_now), g = _value_and_grad(problem, theta, sol)
            with jax.numpy_dtype_promotion("standard"):
                updates, new_state = opt.update(g, opt_state, theta)
                trial = optax.apply_updates(theta, updates)
            t_loss, t_sol = _loss_only(problem, trial, sol_now)
            check = branch_jump(sol_now, t_sol, jump_threshold)
            if bool(check.jumped) or not np.isfinite(float(t_loss)):
                jumps += int(bool(check.jumped))
                opt_state.hyperparams["learning_rate"] = opt_state.hyperparams[
                    "learning_rate"] * 0.5
                history.append(best[0])
                continue
            theta, sol, opt_state = trial, t_sol, new_state
            history.append(float(t_loss))
            if history[-1] < best[0]:
                best = (history[-1], theta, sol)
            if progress:
                print(f"  adam {it:3d}: loss {history[-1]:.4e}")
            if history[-1] < tol:
                break
        _, theta, sol = best
    final_check = branch_jump(start_sol, sol, np.inf)
    c, g = problem.split(theta)
    shape_part = problem.target.residuals(sol)
    return FitResult(
        theta=theta,
        profile=problem.parameterisation.values(c),
        growth=jnp.asarray(g),
        solution=sol,
        rod=problem.model(theta),
        history=np.asarray(history),
        mismatch=float(jnp.sqrt(jnp.sum(shape_part**2))),
        branch_jumps=jumps,
        jumped=bool(final_check.jumped),
        iterations=it,
        converged=bool(sol.converged),
    )


class MultiStartResult(eqx.Module):
    """Outcome of [`jaxrod.fit_multistart`][]: per start `theta` `(B, P)`, `loss` `(B,)`,
    `history` `(iterations + 1, B)`, `branch_jumps` `(B,)`, and `best` (index of the lowest
    loss)."""

    theta: jax.Array
    loss: jax.Array
    history: np.ndarray
    branch_jumps: jax.Array
    solutions: Solution
    best: int


@eqx.filter_jit
def _batched_lm(problem, states, threshold):
    return jax.vmap(lambda s: _lm_step(problem, s, threshold, None)[0])(states)


@eqx.filter_jit
def _batched_steps(a_models, b_models, start, steps):
    return jax.vmap(lambda a, b: _homotopy_steps_impl(a, b, start, steps))(
        a_models, b_models)


def fit_multistart(problem: FitProblem, thetas, start: Solution,
                   start_model: AbstractPlanarRod | None = None, *, max_iter: int = 20,
                   jump_threshold: float = 0.5, homotopy_steps: int = 8) -> MultiStartResult:
    """Batched Levenberg-Marquardt fits from the rows of `thetas` (shape `(B, P)`), all
    `vmap`ped.

    `start` is a converged solution of `start_model` (default: the homogeneous model
    `problem.model(problem.initial())`); `start_model` must have the pytree structure of
    `problem.model(theta)` (e.g. `problem.model(theta_ref)` for a reference `theta_ref`, or an
    equivalent rod with the same [`jaxrod.Interpolated`][] node count). Each start's first
    solution comes from a batched `homotopy_steps`-step homotopy
    ([`jaxrod.homotopy_solve`][] with `method="steps"`) from `start_model` to
    `problem.model(theta_b)`; starts whose homotopy fails get loss `inf` and do not move.
    """
    thetas = jnp.asarray(thetas, float)
    if thetas.ndim != 2:
        raise ValueError(f"thetas must have shape (B, P), got {thetas.shape}.")
    b = thetas.shape[0]
    models = jax.vmap(problem.model)(thetas)
    base = problem.model(problem.initial()) if start_model is None else start_model
    ref = problem.model(problem.initial())
    s_ref = jax.tree_util.tree_structure(eqx.filter(ref, eqx.is_inexact_array))
    s_base = jax.tree_util.tree_structure(eqx.filter(base, eqx.is_inexact_array))
    shapes = lambda m: [jnp.shape(x) for x in jax.tree_util.tree_leaves(
        eqx.filter(m, eqx.is_inexact_array))]
    if s_ref != s_base or shapes(ref) != shapes(base):
        raise ValueError("fit_multistart: start_model must have the same pytree structure as "
                         "problem.model(theta) (e.g. problem.model(theta_ref)).")
    a_models = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)) if eqx.is_inexact_array(x) else x,
        base)
    sols = _batched_steps(a_models, models, start, homotopy_steps)
    losses, sols = jax.vmap(lambda th, s: problem.loss(th, s))(thetas, sols)
    losses = jnp.where(sols.converged, losses, jnp.inf)
    states = _LMState(thetas, sols, losses, jnp.full(b, 1e-3), jnp.zeros(b, int))
    hist = [np.asarray(losses)]
    for _ in range(max_iter):
        states = _batched_lm(problem, states, jump_threshold)
        hist.append(np.asarray(states.loss))
    best = int(jnp.argmin(states.loss))
    return MultiStartResult(theta=states.theta, loss=states.loss, history=np.stack(hist),
                            branch_jumps=states.jumps, solutions=states.sol, best=best)


# --------------------------------------------------------------------------------------------
# small dense least-squares problems (a few scalar parameters)


class LeastSquaresResult(eqx.Module):
    """Outcome of [`jaxrod.least_squares`][]: `x` (fitted parameters), `residuals` at `x`,
    `loss` (`sum residuals^2`), `history` (loss after each iteration, first entry at `x0`),
    `jacobian` at `x`, `singular_values` of the Jacobian (largest first: a tiny ratio
    `s_min / s_max` means a direction in parameter space that the data do not determine),
    `iterations`, and `converged` (the loss reached `tol` or the relative decrease stalled with
    a finite loss)."""

    x: jax.Array
    residuals: jax.Array
    loss: float
    history: np.ndarray
    jacobian: jax.Array
    singular_values: np.ndarray
    iterations: int
    converged: bool


def least_squares(fun: Callable, x0, args=None, *, max_iter: int = 30, tol: float = 1e-28,
                  lam: float = 1e-3, max_step: float = 1.0, jacobian: str = "fwd",
                  progress: bool = False) -> LeastSquaresResult:
    """Minimise `sum(fun(x)^2)` for a small parameter vector `x` by Levenberg-Marquardt.

    `fun` maps `x` (1-D, float64) to a residual vector: `fun(x)`, or `fun(x, args)` when
    `args` is given (a pytree passed through `jit` as an argument, so its arrays are traced
    rather than baked in as constants: pass the simulation's model there). The Jacobian is
    `jax.jacfwd(fun)` (`jacobian="fwd"`, one tangent per parameter: cheap for a handful of
    parameters whatever the number of residuals; needs forward-mode-differentiable code,
    e.g. diffrax with `adjoint=diffrax.ForwardMode()`) or `jax.jacrev(fun)` (`"rev"`, one
    cotangent per residual, batched; for code with a custom VJP such as diffrax's default
    `RecursiveCheckpointAdjoint`). Parameterise `x` so that its components are of order one
    (e.g. logs of positive parameters): the damping is Marquardt's (`diag(J^T J)`) and each
    step is capped at `max_step` in the max norm. A trial step whose residuals are not finite
    is rejected (the damping grows). Stops after `max_iter` iterations, when the loss is
    below `tol`, when no step lowers it (damping above `1e10`), or when it stalls (relative
    decrease below
    `1e-10` four times in a row).
    """
    if jacobian not in ("fwd", "rev"):
        raise ValueError(f"least_squares: jacobian must be 'fwd' or 'rev', got {jacobian!r}.")
    x = jnp.asarray(x0, jnp.float64)
    if x.ndim != 1:
        raise ValueError(f"least_squares: x0 must be a 1-D array, got shape {x.shape}.")

    call = (lambda x_, a_: fun(x_)) if args is None else fun

    @eqx.filter_jit
    def lin(x, a):
        f = lambda x_: call(x_, a)
        if jacobian == "fwd":
            r, tangent = jax.linearize(f, x)
            return r, jax.vmap(tangent, out_axes=1)(jnp.eye(x.shape[0], dtype=x.dtype))
        r, cotangent = jax.vjp(f, x)
        return r, jax.vmap(lambda e: cotangent(e)[0])(jnp.eye(r.shape[0], dtype=r.dtype))

    f_jit = eqx.filter_jit(call)
    r, jac = lin(x, args)
    loss = float(jnp.sum(r**2))
    if not np.isfinite(loss):
        raise RuntimeError("least_squares: the residuals at x0 are not finite.")
    history = [loss]
    stall, it = 0, 0
    for it in range(1, max_iter + 1):
        jtj, g = jac.T @ jac, jac.T @ r
        d = jnp.diag(jtj) + 1e-12 * jnp.max(jnp.diag(jtj)) + 1e-300
        while True:
            dx = -jnp.linalg.solve(jtj + lam * jnp.diag(d), g)
            big = float(jnp.max(jnp.abs(dx)))
            if big > max_step:
                dx = dx * (max_step / big)
            r_new = f_jit(x + dx, args)
            new = float(jnp.sum(r_new**2))
            if np.isfinite(new) and new < loss:
                lam = max(lam / 3, 1e-12)
                break
            lam *= 4
            if lam > 1e10:
                break
        if lam > 1e10:
            break
        x = x + dx
        r, jac = lin(x, args)
        prev, loss = loss, float(jnp.sum(r**2))
        history.append(loss)
        if progress:
            print(f"  lm {it:3d}: loss {loss:.4e} lambda {lam:.2e}")
        if loss < tol:
            break
        stall = stall + 1 if prev - loss <= 1e-10 * prev else 0
        if stall >= 4:
            break
    sv = np.linalg.svd(np.asarray(jac), compute_uv=False)
    converged = np.isfinite(loss) and (loss < tol or stall >= 4 or lam > 1e10
                                       or it < max_iter)
    return LeastSquaresResult(x=x, residuals=r, loss=loss, history=np.asarray(history),
                              jacobian=jac, singular_values=sv, iterations=it,
                              converged=bool(converged))
