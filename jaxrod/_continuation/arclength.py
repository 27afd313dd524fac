"""Pseudo-arclength continuation of BVP solutions in a scalar parameter."""

import sys
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.discretise import factorise_at
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._geometry import self_intersection


def _interp_rows(mesh, values, u):
    return jax.vmap(lambda col: jnp.interp(u, mesh, col), in_axes=1)(values)


class ArclengthProblem(AbstractBVP):
    """A model with one scalar parameter freed and fixed by the pseudo-arclength condition.

    With `lam` the parameter selected by `where`, `(z0, lam0)` the last point of the branch and
    `(dz, dlam)` the unit tangent there, the extra unknown `lam = q[0]` is fixed by

        int_0^1 dz(u) . (z(u) - z0(u)) du + dlam (lam - lam0) = step,

    imposed through an auxiliary state `w' = dz . (z - z0)`, `w(0) = 0`. That keeps the bordered
    Newton system block-banded: the same solver and factorisation as every other jaxrod solve.
    """

    model: AbstractBVP
    where: Callable = eqx.field(static=True)
    mesh: jax.Array
    z0: jax.Array
    lam0: jax.Array
    dz: jax.Array
    dlam: jax.Array
    step: jax.Array

    def bind(self, lam):
        return eqx.tree_at(self.where, self.model, lam)

    def vector_field(self, u, z, q, args):
        n = self.z0.shape[1]
        f = self.bind(q[0]).vector_field(u, z[:n], q[1:], args)
        z0 = _interp_rows(self.mesh, self.z0, u)
        dz = _interp_rows(self.mesh, self.dz, u)
        return jnp.concatenate([f, jnp.stack([jnp.dot(dz, z[:n] - z0)])])

    def boundary_residual(self, za, zb, q, args):
        n = self.z0.shape[1]
        inner = self.bind(q[0]).boundary_residual(za[:n], zb[:n], q[1:], args)
        arc = zb[n] + self.dlam * (q[0] - self.lam0) - self.step
        return jnp.concatenate([inner, jnp.stack([za[n], arc])])

    def check(self, args):
        return self


@eqx.filter_jit
def _corrector(problem, guess, solver, args):
    return solve_bvp(problem, solver, guess, args, throw=False)


@eqx.filter_jit
def _sign_det(problem, solver, sol, args):
    """Sign of the determinant of the bordered (arclength) Jacobian at a corrected point: it
    changes sign at branch points but not at folds (Keller's test function)."""
    n = sol.values.shape[1]
    params = jnp.broadcast_to(sol.parameters, (sol.values.shape[0],) + sol.parameters.shape)
    x = jnp.concatenate([sol.values, params], axis=1)
    fact = factorise_at(solver, problem, args, sol.mesh, x, n, determinant_only=True)
    return fact.sign_det


@eqx.filter_jit
def _tangent_at(model, where, solver, sol, args):
    """`d(solution)/d(lam)` at fixed `lam` by implicit differentiation (the natural tangent)."""

    def solve_at(lam):
        return solve_bvp(eqx.tree_at(where, model, lam), solver, sol, args, throw=False).values

    lam = where(model)
    _, dz = jax.jvp(solve_at, (lam,), (jnp.ones_like(lam),))
    return dz


class Branch(eqx.Module):
    """A branch traced by [`jaxrod.continue_branch`][].

    **Attributes:** `parameter` (values of the continued parameter, shape `(K,)`), `amplitude`
    (the `measure` of each point), `values` (node values, `(K, N + 1, n)`), `mesh`, `folds`
    (parameter values of the located folds, where the parameter direction reverses), `fold_index`
    (indices of the points just past each fold), `branch_points` (parameter values at the
    midpoints of the steps over which the bordered Jacobian's determinant changed sign, i.e.
    where another branch crosses), `branch_index`, `reason` (why the continuation stopped), and
    `solutions` (the [`jaxrod.Solution`][]s).
    """

    parameter: np.ndarray
    amplitude: np.ndarray
    values: np.ndarray
    mesh: np.ndarray
    folds: np.ndarray
    fold_index: np.ndarray
    branch_points: np.ndarray
    branch_index: np.ndarray
    solutions: list
    reason: str = eqx.field(static=True)


def _norm2(mesh, dz, dlam):
    return float(np.trapezoid(np.sum(dz**2, axis=1), mesh) + dlam**2)


def _point(sol, n):
    return Solution(
        mesh=sol.mesh, values=sol.values[:, :n], derivatives=sol.derivatives[:, :n],
        parameters=sol.parameters[1:], result=sol.result, num_steps=sol.num_steps,
        residual_norm=sol.residual_norm, defect=sol.defect,
    )


def _corrector_step(model, where, solver, args, mesh, z, lam, q, dz, dlam, ds):
    return _corrector(*_corrector_inputs(model, where, mesh, z, lam, q, dz, dlam, ds), solver,
                      args)


def _corrector_inputs(model, where, mesh, z, lam, q, dz, dlam, ds):
    w = np.zeros((mesh.shape[0], 1))
    guess = Guess(mesh, np.concatenate([z + ds * dz, w], axis=1),
                  jnp.concatenate([jnp.asarray([lam + ds * dlam]), q]))
    problem = ArclengthProblem(
        model, where, jnp.asarray(mesh), jnp.asarray(z), jnp.asarray(lam), jnp.asarray(dz),
        jnp.asarray(dlam), jnp.asarray(ds),
    )
    return problem, guess


def _locate_fold(model, where, solver, args, mesh, sol, lam, dz, dlam, ds, tol, n):
    """Re-trace from the last point before a turn with shrinking steps until the turning point
    is bracketed to `tol` in arclength; returns the largest-|excursion| parameter value."""
    z, q = np.asarray(sol.values), sol.parameters
    sign = np.sign(dlam)
    best = lam
    while ds > tol:
        ds = ds / 4
        for _ in range(12):
            new = _corrector_step(model, where, solver, args, mesh, z, lam, q, dz, dlam, ds)
            if not bool(new.converged):
                break
            new_z, new_lam = np.asarray(new.values[:, :n]), float(new.parameters[0])
            sec_z, sec_lam = new_z - z, new_lam - lam
            scale = np.sqrt(_norm2(mesh, sec_z, sec_lam))
            if np.sign(sec_lam) != sign:
                best = lam if sign * lam > sign * new_lam else new_lam
                break
            z, lam, dz, dlam = new_z, new_lam, sec_z / scale, sec_lam / scale
            best = lam
    return best


def continue_branch(
    model: AbstractBVP,
    where: Callable,
    start: Solution,
    args=None,
    *,
    step: float = 0.05,
    min_step: float = 1e-6,
    max_step: float = 0.5,
    max_points: int = 200,
    bounds: tuple[float, float] = (-np.inf, np.inf),
    measure: Callable | None = None,
    max_measure: float = np.inf,
    direction: float = 1.0,
    fold_tol: float = 1e-4,
    solver: AbstractBVPSolver = LobattoIIIA(),
    curve: Callable | None = None,
    progress: bool = False,
) -> Branch:
    """Trace a solution branch of `model` in the scalar parameter selected by `where`.

    Pseudo-arclength continuation: secant predictor (the implicit-function-theorem tangent for
    the first step), corrector [`jaxrod.ArclengthProblem`][] solved by the usual block-banded
    Newton, adaptive steps (grown after easy corrections, halved after failures). It stops on
    leaving `bounds` for the parameter, when `measure(solution)` (e.g. [`jaxrod.max_deflection`][])
    exceeds `max_measure`, after `max_points`, or when the step collapses below `min_step`
    (reported in `reason`, never silently). Folds (limit points) are detected as sign changes of
    the parameter component of the secant and located by re-tracing the turn with steps shrunk
    until they are below `fold_tol` (in arclength). Branch points are detected as sign changes
    of the determinant of the bordered Jacobian (which does not change sign at a fold), and
    reported rather than followed: the secant predictor keeps to the branch being traced. Every
    point already computed is returned, whatever stops the run.

    With `curve(solution) -> (x, y)` (e.g. [`jaxrod.shape`][] for a rod) the run also stops,
    before recording it, at the first point whose planar curve crosses itself
    ([`jaxrod.self_intersection`][]): past that point the rod would pass through itself, which
    the model without contact does not forbid.

    **Arguments:** `start` is a converged solution of `model` at its current parameter value;
    `direction` (+1 or -1) the initial sense in the parameter; `measure(solution) -> float`;
    `progress` prints one line per point to stderr.
    """
    if not step > 0 or not min_step > 0 or not max_step >= step:
        raise ValueError("need 0 < min_step, 0 < step <= max_step.")
    if not bool(start.converged):
        raise ValueError("continue_branch needs a converged start solution.")
    measure = measure if measure is not None else (lambda s: float(jnp.max(jnp.abs(s.values))))
    mesh = np.asarray(start.mesh)
    n = start.values.shape[1]
    lam = float(where(model))
    dz = np.asarray(_tangent_at(model, where, solver, start, args))
    dlam = 1.0
    scale = np.sqrt(_norm2(mesh, dz, dlam))
    dz, dlam = direction * dz / scale, direction * dlam / scale
    params, amps, sols = [lam], [measure(start)], [start]
    folds, fold_index = [], []
    z = np.asarray(start.values)
    reason = f"reached max_points = {max_points}"
    ds = step
    branch_points, branch_index = [], []
    last_sign = None
    while len(params) < max_points:
        problem, guess = _corrector_inputs(model, where, mesh, z, lam, start.parameters, dz,
                                           dlam, ds)
        sol = _corrector(problem, guess, solver, args)
        if not bool(sol.converged):
            ds *= 0.5
            if ds < min_step:
                reason = (f"step size collapsed below min_step = {min_step} at parameter "
                          f"{lam:.8g}: the corrector failed to converge (singular point or a too "
                          "coarse mesh)")
                break
            continue
        new_z, new_lam = np.asarray(sol.values[:, :n]), float(sol.parameters[0])
        sec_z, sec_lam = new_z - z, new_lam - lam
        scale = np.sqrt(_norm2(mesh, sec_z, sec_lam))
        point = _point(sol, n)
        if curve is not None:
            crossed, pair = self_intersection(*(np.asarray(c) for c in curve(point)))
            if crossed:
                reason = (f"self-intersection: the curve crosses itself (segments {pair}) at "
                          f"parameter {new_lam:.8g}; stopped at the last point without contact")
                break
        sign = float(_sign_det(problem, solver, sol, args))
        crossed = last_sign is not None and sign != last_sign
        last_sign = sign
        if crossed:
            branch_points.append(0.5 * (lam + new_lam))
            branch_index.append(len(params))
        elif np.sign(sec_lam) != np.sign(dlam) and sec_lam != 0:
            folds.append(_locate_fold(model, where, solver, args, mesh, sols[-1], lam, dz, dlam,
                                      ds, fold_tol, n))
            fold_index.append(len(params))
        dz, dlam = sec_z / scale, sec_lam / scale
        z, lam = new_z, new_lam
        params.append(lam)
        amps.append(measure(point))
        sols.append(point)
        if progress:
            print(f"  point {len(params):4d}: parameter {lam:.8g}, measure {amps[-1]:.6g}, "
                  f"step {ds:.3g}", file=sys.stderr)
        if int(sol.num_steps) <= 3:
            ds = min(1.5 * ds, max_step)
        if not bounds[0] <= lam <= bounds[1]:
            reason = f"left the parameter bounds {bounds}"
            break
        if amps[-1] > max_measure:
            reason = f"measure exceeded max_measure = {max_measure}"
            break
    return Branch(
        parameter=np.asarray(params),
        amplitude=np.asarray(amps),
        values=np.stack([np.asarray(s.values) for s in sols]),
        mesh=mesh,
        folds=np.asarray(folds),
        fold_index=np.asarray(fold_index, dtype=int),
        branch_points=np.asarray(branch_points),
        branch_index=np.asarray(branch_index, dtype=int),
        solutions=sols,
        reason=reason,
    )
