"""Parametrisation-independent shape losses and branch checks for inverse problems (thesis
Appendix A.6).

The thesis matched candidate shapes (Fig. 2.10) by eye; here a rod solution's centreline
`(x(S0), y(S0))` (from the state of (2.9)-(2.13)) is compared with a target curve either point
by point after resampling both by arc length, or by symmetric point-to-curve distances
([`jaxrod.ShapeTarget`][]), differentiably. [`jaxrod.branch_jump`][] detects a solve that left
the branch of a reference solution (e.g. for the mirror image `y -> -y`,
[`jaxrod.internal.mirror`][]), which a fit along one branch must reject.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp.solution import Guess, Solution

__all__ = ["BranchCheck", "ShapeTarget", "branch_jump", "curve", "mirror",
           "resample_by_arclength", "shape_rmse"]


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
    jumped = (change > threshold) | (corr < 0) | ~sol.successful | ~jnp.isfinite(change)
    return BranchCheck(jumped=jumped, shape_change=change, correlation=corr)


def mirror(sol: Solution) -> Guess:
    """The mirror image `y -> -y` of a rod solution (theta, n_y, m change sign) as a guess."""
    s = jnp.asarray([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
    return Guess(sol.mesh, sol.values * s, sol.parameters)
