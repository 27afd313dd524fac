"""Homotopy between two models of one pytree structure, and a cheap buckled starting point.

A heterogeneous rod's buckled shape is only reachable "as the result of numerical path
continuation from a known solution" (thesis Appendix A.6): [`jaxrod.Homotopy`][] is the BVP of
`(1 - t) a + t b`, and [`jaxrod.homotopy_solve`][] carries a solution of `a` (typically the
homogeneous rod from [`jaxrod.buckled_start`][], built on the analytic mode (2.24)) to `b`
by pseudo-arclength continuation in `t` ([`jaxrod.continue_branch`][]) or by warm-started
steps ([`jaxrod.internal.homotopy_steps`][], pure: `jit`/`vmap` friendly).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._buckling.dispersion import buckling_mode, critical_growth
from .._buckling.rod import AbstractPlanarRod
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._cache import cached_jit
from .arclength import continue_branch

__all__ = ["Homotopy", "buckled_start", "homotopy_solve", "homotopy_steps", "warm_solve"]

_SOLVER = LobattoIIIA()


@cached_jit
def warm_solve(model: AbstractBVP, guess: Guess | Solution) -> Solution:
    """`solve_bvp(model, LobattoIIIA(), guess, throw=False)`, jitted: the warm-started solve
    that the homotopy and the fitting drivers repeat (one compilation per model structure,
    guess type and mesh size). Check `converged` on the result."""
    return solve_bvp(model, _SOLVER, guess, throw=False)


def buckled_start(rod: AbstractPlanarRod, num_intervals: int = 64, *, amplitude: float = 1.0,
                  offset: float = 0.03, steps: int = 12, direction: int = 1) -> Solution:
    """A buckled solution of a *homogeneous* extensible `rod` at `rod.growth` on the primary
    branch (`direction = +1`: positive mid deflection; `-1` its mirror), cheaply: the analytic
    mode (2.24) at amplitude `amplitude` is corrected at `gamma* + offset` (`gamma*` the
    critical growth of Section 2.3.1), then the growth is stepped to `rod.growth` in `steps`
    warm-started solves (one compiled solve). Raises `ValueError` if `rod.growth` is not above
    `gamma* + offset`, `RuntimeError` if a solve fails or the rod falls back to the flat
    state."""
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
        sol = warm_solve(rod.with_growth(jnp.asarray(g)), Guess(sol.mesh, sol.values))
        if not bool(sol.successful):
            raise RuntimeError(f"buckled_start: the solve at growth {g:.6g} failed.")
    if not float(jnp.max(jnp.abs(sol.values[:, 1]))) > 1e-3 * length:
        raise RuntimeError("buckled_start: fell back to the flat state; raise amplitude/offset.")
    return sol


class Homotopy(AbstractBVP):
    """The BVP of `(1 - t) a + t b` for two models `a`, `b` of the same pytree structure
    (every floating-point leaf interpolated linearly): `t = 0` is `a`, `t = 1` is `b`.

    [`jaxrod.Homotopy.check`][] runs both models' own parameter checks, so an invalid rod at
    either end is reported as clearly as when it is solved alone.
    """

    a: AbstractBVP
    b: AbstractBVP
    t: jax.Array

    def model(self):
        """The mixed model at `t`."""
        da, static = eqx.partition(self.a, eqx.is_inexact_array)
        db, _ = eqx.partition(self.b, eqx.is_inexact_array)
        mix = jax.tree_util.tree_map(lambda p, q: (1 - self.t) * p + self.t * q, da, db)
        return eqx.combine(mix, static)

    def vector_field(self, u, z, q, args):
        return self.model().vector_field(u, z, q, args)

    def boundary_residual(self, za, zb, q, args):
        return self.model().boundary_residual(za, zb, q, args)

    def check(self, args):
        """Both end models, checked (their runtime checks attached), in a new homotopy."""
        return eqx.tree_at(lambda h: (h.a, h.b), self, (self.a.check(args), self.b.check(args)))


def homotopy_steps(a: AbstractBVP, b: AbstractBVP, start: Solution, steps: int) -> Solution:
    """`steps` warm-started solves of [`jaxrod.Homotopy`][] at `t = 1/steps, ..., 1` from the
    solution `start` of `a` (pure and unjitted: `jit`/`vmap` it). Returns the solution at
    `t = 1` (its `converged` flag is that of the last solve only)."""

    def body(sol, t):
        new = solve_bvp(Homotopy(a, b, t), _SOLVER, Guess(sol.mesh, sol.values), throw=False)
        return new, new.successful

    ts = jnp.linspace(0.0, 1.0, steps + 1)[1:]
    sol, _ = jax.lax.scan(body, start, ts)
    return sol


_homotopy_steps = eqx.filter_jit(homotopy_steps)


def homotopy_solve(a: AbstractBVP, b: AbstractBVP, start: Solution, *, method="arclength",
                   steps: int = 10, step: float = 0.5, max_points: int = 400) -> Solution:
    """Carry the solution `start` of model `a` over to model `b` along `(1 - t) a + t b`.

    `method = "arclength"`: pseudo-arclength continuation in `t` ([`jaxrod.continue_branch`][],
    passes folds), then a solve of `b` from the point nearest `t = 1`; `"steps"`: `steps`
    warm-started solves at `t = 1/steps, ..., 1` (jit/vmap friendly). Raises `RuntimeError` if
    `t = 1` is not reached by a converged solve, `ValueError` for an unknown `method`.
    """
    if method not in ("arclength", "steps"):
        raise ValueError(f"homotopy_solve: method must be 'arclength' or 'steps', got "
                         f"{method!r}.")
    if method == "steps":
        sol = _homotopy_steps(a, b, start, steps)
        if not bool(jnp.all(sol.successful)):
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
    sol = warm_solve(b, Guess(br.mesh, br.values[i]))
    if not bool(sol.successful):
        raise RuntimeError("homotopy_solve: the final solve at t = 1 failed.")
    return sol
