"""Numerical linear stability of the flat rod: the flat state and the critical growth."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.block_banded import solve
from .._bvp.discretise import factorise_at
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution, with_nodes
from .._bvp.solve import solve_bvp
from .._cache import cached_jit
from .._results import RESULTS, check_inputs, is_traced, raise_if
from .rod import NX, AbstractPlanarRod, ExtensibleRod, X, Y, is_homogeneous

_EMPTY = jnp.zeros((0,))


def _uniform(num_intervals):
    return jnp.linspace(0.0, 1.0, num_intervals + 1)


class _FlatRod(AbstractBVP):
    """The rod restricted to the invariant subspace `y = theta = n_y = m = 0`."""

    rod: AbstractPlanarRod

    def vector_field(self, u, z, q, args):
        full = jnp.zeros(6, z.dtype).at[X].set(z[0]).at[NX].set(z[1])
        f = self.rod.vector_field(u, full, q, args)
        return jnp.stack([f[X], f[NX]])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0] - self.rod.length])

    def check(self, args):
        return eqx.tree_at(lambda s: s.rod, self, self.rod.check(args))


def flat_state(
    rod: AbstractPlanarRod,
    mesh=None,
    *,
    solver: AbstractBVPSolver = LobattoIIIA(),
    throw: bool = True,
) -> Solution:
    """The unbuckled state of an extensible rod (2.15) as a 6-component [`jaxrod.Solution`][].

    Homogeneous rods have the closed form `x = S0`, `n_x = E (1/gamma - 1)`; with heterogeneity
    in `gamma` or `E` the flat state is not uniform, so it is always computed as a BVP (for the
    2 components `x`, `n_x`; the others vanish). `mesh` defaults to 200 uniform intervals.
    """
    if not isinstance(rod, ExtensibleRod):
        raise ValueError(
            "The flat state exists only for the extensible rod: an inextensible rod cannot stay "
            "straight once it grows (gamma > 1)."
        )
    mesh = _uniform(200) if mesh is None else jnp.asarray(mesh, float)
    s0 = mesh * rod.length
    e0 = jax.vmap(lambda s: rod.stiffness(s, rod.length))(s0)
    g0 = jax.vmap(rod.local_growth)(s0)
    guess = Guess(mesh, jnp.stack([s0, e0 * (1 / g0 - 1)], axis=1))
    red = solve_bvp(_FlatRod(rod), solver, guess, throw=throw)
    values = jnp.zeros((mesh.shape[0], 6)).at[:, X].set(red.values[:, 0])
    values = values.at[:, NX].set(red.values[:, 1])
    derivs = jax.vmap(lambda u, z: rod.vector_field(u, z, _EMPTY, None))(mesh, values)
    return with_nodes(red, values, derivs)


class CriticalGrowthProblem(AbstractBVP):
    """The linearised eigenproblem about the flat state, with the growth `gamma0 = q[0]` free.

    State `(z0, dz, w)`: `z0` the (flat) base solution of the full rod equations, `dz` the
    perturbation obeying the linearised equations and boundary conditions (by `jax.jvp` of the
    rod's own vector field, so it holds for any heterogeneity), and `w' = dy^2` with
    `w(0) = 0, w(1) = 1` normalising the mode. Solutions are the critical growths and modes.
    """

    rod: AbstractPlanarRod

    def vector_field(self, u, z, q, args):
        rod = self.rod.with_growth(q[0])
        z0, dz = z[:6], z[6:12]
        f0, df = jax.jvp(lambda zz: rod.vector_field(u, zz, _EMPTY, args), (z0,), (dz,))
        return jnp.concatenate([f0, df, dz[Y : Y + 1] ** 2])

    def boundary_residual(self, za, zb, q, args):
        rod = self.rod.with_growth(q[0])
        bc = lambda a, b: rod.boundary_residual(a, b, _EMPTY, args)
        b0, db = jax.jvp(bc, (za[:6], zb[:6]), (za[6:12], zb[6:12]))
        return jnp.concatenate([b0, db, jnp.stack([za[12], zb[12] - 1])])

    def check(self, args):
        return eqx.tree_at(lambda s: s.rod, self, self.rod.check(args))


class CriticalGrowth(eqx.Module):
    """The result of [`jaxrod.numerical_critical_growth`][].

    **Attributes:** `growth` (the critical net growth `gamma*`), `mode` (a 6-component
    [`jaxrod.Solution`][] of the perturbation, normalised `int_0^1 y^2 du = 1`, with its largest
    deflection positive), `flat` (the base state at `gamma*`), `bracket` (the interval of the
    determinant sign change that isolated `gamma*`), `result`.
    """

    growth: jax.Array
    mode: Solution
    flat: Solution
    bracket: jax.Array
    result: RESULTS

    def peak(self) -> int:
        """Index of the mesh node where the mode's deflection `|y|` is largest (host-side)."""
        i = int(np.argmax(np.abs(np.asarray(self.mode.values[:, Y]))))
        return min(max(i, 1), self.mode.mesh.shape[0] - 2)

    def guess(self, amplitude) -> Guess:
        """Flat state plus the mode scaled to deflection `amplitude` at its peak, with the
        growth guess `[gamma*]`: the starting point of buckled-branch solves."""
        return _critical_guess(self, self.peak(), jnp.asarray(amplitude, jnp.float64))


@cached_jit
def _critical_guess(critical, i, amplitude):
    unit = critical.mode.values / critical.mode.values[i, Y]
    return Guess(critical.flat.mesh, critical.flat.values + amplitude * unit,
                 jnp.stack([critical.growth]))


def _default_range(rod):
    """A scan window from the local infinite-rod thresholds (2.28) over the rod."""
    s0 = jnp.linspace(0.0, 1.0, 257) * rod.length
    k = jax.vmap(lambda s: rod.foundation_stiffness(s, rod.length))(s0)
    e = jax.vmap(lambda s: rod.stiffness(s, rod.length))(s0)
    rel = jax.vmap(lambda s: rod.growth_profile(s, rod.length))(s0)
    g_inf = lambda kk: 1 + 2 * kk + 2 * jnp.sqrt(kk + kk**2)
    lo = g_inf(jnp.min(k / e)) / jnp.max(rel)
    hi = g_inf(jnp.max(k / e)) / jnp.min(rel) + 12 * jnp.pi**2 / rod.length**2 + 0.1
    return lo, hi


def _flat_values(rod, mesh, solver):
    if is_homogeneous(rod):
        s0 = mesh * rod.length
        e = rod.stiffness(0.0, rod.length)
        gamma = rod.local_growth(0.0)
        values = jnp.zeros((mesh.shape[0], 6)).at[:, X].set(s0)
        return values.at[:, NX].set(e * (1 / gamma - 1)), jnp.asarray(True)
    flat = flat_state(rod, mesh, solver=solver, throw=False)
    return flat.values, flat.successful


def _sign_det(rod, gamma, mesh, solver):
    r = rod.with_growth(gamma)
    values, ok = _flat_values(r, mesh, solver)
    fact = factorise_at(solver, r, None, mesh, values, 6, determinant_only=True)
    return fact.sign_det, ok


def numerical_critical_growth(
    rod: AbstractPlanarRod,
    *,
    num_intervals: int = 200,
    growth_range=None,
    num_scan: int = 512,
    scan_intervals: int = 64,
    solver: AbstractBVPSolver = LobattoIIIA(),
    throw: bool = True,
) -> CriticalGrowth:
    """The smallest net growth `gamma0` at which the flat rod loses stability, computed numerically.

    Works for any heterogeneity in `k`, `E` and `gamma`. Three stages:

    1. scan `gamma0` over `growth_range` for the first sign change of the determinant of the
       discretised Jacobian at the flat state (the discrete problem is singular there), then
       rescan that bracket once at the same resolution. The default window runs from the
       smallest to past the largest local infinite-rod threshold (2.28) over the rod (for a
       homogeneous rod `gamma_inf` is a strict lower bound of `gamma*`);
    2. take the near-null vector of the Jacobian in the bracket (inverse iteration) as the
       mode guess;
    3. solve [`jaxrod.CriticalGrowthProblem`][] (flat state + linearised problem + normalisation,
       `gamma0` unknown) as a BVP. The result is differentiable with respect to all rod
       parameters by the implicit function theorem.

    The scan runs on a coarser mesh of `scan_intervals` (its eigenvalues are within O(h^4) of
    the fine ones, far less than the spacing of critical growths) and needs `num_scan` fine
    enough to separate the first two critical growths (at `k = 0.15, L0 = 20` they are 0.004
    apart; the default spacing there is about 8e-4). If no sign change is found, widen
    `growth_range`.
    """
    if not isinstance(rod, ExtensibleRod):
        raise ValueError(
            "numerical_critical_growth needs an ExtensibleRod: the inextensible rod has no flat "
            "state to lose stability."
        )
    if not is_traced(rod):
        check_inputs(rod.check, None)
    out, found, converged = _numerical_critical_growth(
        rod, num_intervals=num_intervals, growth_range=growth_range, num_scan=num_scan,
        scan_intervals=scan_intervals, solver=solver,
    )
    if throw:
        out = raise_if(
            out,
            ~found,
            "numerical_critical_growth found no loss of stability in growth_range: widen "
            "growth_range or raise num_scan.",
            out.result,
        )
        out = raise_if(
            out,
            found & ~converged,
            "numerical_critical_growth: the eigen-BVP for the critical growth did not converge "
            "inside the bracket found by the determinant scan; raise num_intervals (finer mesh) "
            "or num_scan.",
            out.result,
        )
    return out


@cached_jit
def _numerical_critical_growth(
    rod, *, num_intervals, growth_range, num_scan, scan_intervals, solver
):
    mesh = _uniform(num_intervals)
    lo, hi = _default_range(rod) if growth_range is None else map(jnp.asarray, growth_range)
    lo, hi = jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi)
    stopped = jax.lax.stop_gradient(rod)
    scan_mesh = _uniform(scan_intervals)
    batched = jax.vmap(lambda g: _sign_det(stopped, g, scan_mesh, solver))

    # Round 0 scans the whole window; each later round rescans the bracket of the first sign
    # change with the same number of points (one compiled batch, reused in the loop).
    def scan_round(_, carry):
        a, b, found = carry
        grid = a + (b - a) * jnp.linspace(0.0, 1.0, num_scan)
        signs, ok = batched(grid)
        changed = (signs != signs[0]) & ok
        hit = jnp.any(changed)
        j = jnp.maximum(jnp.argmax(changed), 1)
        keep = found & hit
        return jnp.where(keep, grid[j - 1], a), jnp.where(keep, grid[j], b), keep

    # Two rounds: the bracket is then ~(window / num_scan^2) wide (1.5e-6 by default), far
    # inside the eigen-BVP's basin and the `within` check below; a third round cost a third
    # of the whole computation for nothing the solve uses.
    a, b, found = jax.lax.fori_loop(0, 2, scan_round, (lo, hi, jnp.asarray(True)))
    gmid = 0.5 * (a + b)
    r = stopped.with_growth(gmid)
    scan_values, _ = _flat_values(r, scan_mesh, solver)
    fact = factorise_at(solver, r, None, scan_mesh, scan_values, 6)
    # Near a singular Jacobian, J^{-1} applied to a generic right-hand side is dominated by the
    # null vector: one step of inverse iteration gives the mode guess (on the scan mesh, then
    # interpolated to the solve mesh).
    rhs = jax.random.normal(jax.random.key(0), (scan_intervals, 6))
    v = solve(fact, rhs, jnp.zeros(6))
    v = jax.vmap(lambda col: jnp.interp(mesh, scan_mesh, col), in_axes=1, out_axes=1)(v)
    flat_values, _ = _flat_values(r, mesh, solver)
    v = v / jnp.sqrt(jnp.trapezoid(v[:, Y] ** 2, mesh))
    sign = jnp.sign(v[jnp.argmax(jnp.abs(v[:, Y])), Y])
    v = v * sign
    w = jnp.cumsum(0.5 * (v[1:, Y] ** 2 + v[:-1, Y] ** 2) * jnp.diff(mesh))
    w = jnp.concatenate([jnp.zeros(1), w])
    guess = Guess(mesh, jnp.concatenate([flat_values, v, w[:, None]], axis=1), jnp.stack([gmid]))
    sol = solve_bvp(CriticalGrowthProblem(rod), solver, guess, throw=False)
    gstar = sol.parameters[0]
    # The bracket comes from the coarser scan mesh, whose eigenvalues differ by O(h^4).
    tol = 1e-4 * (1 + jnp.abs(a))
    within = (gstar >= a - tol) & (gstar <= b + tol)
    result = RESULTS.where(sol.successful & within & found, RESULTS.successful, RESULTS.singular)
    result = RESULTS.where(sol.successful, result, sol.result)
    mode = sol.components(slice(6, 12))
    base = sol.components(slice(0, 6))
    out = CriticalGrowth(
        growth=gstar, mode=mode, flat=base, bracket=jnp.stack([a, b]), result=result
    )
    return out, found, sol.successful & within
