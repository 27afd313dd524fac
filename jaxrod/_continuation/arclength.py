"""Pseudo-arclength continuation of BVP solutions in a scalar parameter, with located folds and
branch points and step control that keeps to the branch being traced."""

import sys
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.block_banded import solve as _banded_solve
from .._bvp.discretise import factorise_at
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution, map_second, with_nodes
from .._bvp.solve import solve_bvp
from .._cache import cached_jit
from .._geometry import self_intersection
from .._interpolation import hermite_evaluate
from .._results import RESULTS

_DEBUG = False


def _interp_rows(mesh, values, u):
    return jax.vmap(lambda col: jnp.interp(u, mesh, col), in_axes=1)(values)


class ArclengthProblem(AbstractBVP):
    """A model with one scalar parameter freed and fixed by the pseudo-arclength condition.

    With `lam` the parameter selected by `where`, `(z0, lam0)` the last point of the branch and
    `(dz, dlam)` the unit tangent there, the extra unknown `lam = q[0]` is fixed by

        int_0^1 dz(u) . (z(u) - z0(u)) du + dlam (lam - lam0) = step,

    imposed through an auxiliary state `w' = dz . (z - z0)`, `w(0) = 0`. That keeps the bordered
    Newton system block-banded: the same solver and factorisation as every other jaxrod solve.
    Its Jacobian is Keller's bordered matrix `[[F_z, F_lam], [dz^T, dlam]]`, regular at folds
    and singular at branch points. `check` runs the wrapped model's own parameter checks.

    `z0_derivatives` (optional) are the node derivatives of the base point (its
    [`jaxrod.Solution`][]`.derivatives`): `z0(u)` between nodes is then its cubic Hermite
    interpolant, the collocation's own, so that the base point satisfies the condition with
    `step = 0` exactly. Interpolated linearly instead (without them), `z0` misses the base
    point's collocation cubic by `h^2 z''/8` at the collocation midpoints: the hyperplane is
    shifted along the branch by a fixed amount, which on strongly deformed states (large
    `z''`, e.g. the Chapter 2 rod past `gamma ~ 7`) reaches 1e-3 and blocks every step shorter
    than that.
    """

    model: AbstractBVP
    where: Callable = eqx.field(static=True)
    mesh: jax.Array
    z0: jax.Array
    lam0: jax.Array
    dz: jax.Array
    dlam: jax.Array
    step: jax.Array
    z0_derivatives: jax.Array | None = None

    def bind(self, lam):
        """The wrapped model with the continued parameter set to `lam`."""
        return eqx.tree_at(self.where, self.model, lam)

    def vector_field(self, u, z, q, args):
        n = self.z0.shape[1]
        f = self.bind(q[0]).vector_field(u, z[:n], q[1:], args)
        if self.z0_derivatives is None:
            z0 = _interp_rows(self.mesh, self.z0, u)
        else:
            z0 = hermite_evaluate(self.mesh, self.z0, self.z0_derivatives, u)
        dz = _interp_rows(self.mesh, self.dz, u)
        return jnp.concatenate([f, jnp.stack([jnp.dot(dz, z[:n] - z0)])])

    def boundary_residual(self, za, zb, q, args):
        n = self.z0.shape[1]
        inner = self.bind(q[0]).boundary_residual(za[:n], zb[:n], q[1:], args)
        arc = zb[n] + self.dlam * (q[0] - self.lam0) - self.step
        return jnp.concatenate([inner, jnp.stack([za[n], arc])])

    def check(self, args):
        return eqx.tree_at(lambda s: s.model, self, self.model.check(args))


def _weighted_norm(mesh, dz, dlam):
    """`sqrt(int |dz|^2 du + dlam^2)` by the trapezoidal rule (the arclength metric)."""
    w = jnp.diff(mesh)
    sq = jnp.sum(dz**2, axis=1)
    return jnp.sqrt(0.5 * jnp.sum(w * (sq[:-1] + sq[1:])) + dlam**2)


class _Corrected(eqx.Module):
    sol: Solution
    point: Solution
    ok: jax.Array
    dz: jax.Array
    dlam: jax.Array
    sign_det: jax.Array
    log_abs_det: jax.Array


@cached_jit(hot=True)  # once per trial point of a branch
def _correct(problem, guess, solver, args):
    """One corrector solve, then, from one more factorisation of the bordered Jacobian `J` at
    the converged point: the tangent `J^{-1} e` (`e` the arclength row; it is oriented so that
    its product with the previous tangent is positive, and normalised in the arclength metric)
    and `sign det J`, `log|det J|` (Keller's branch-point test function)."""
    sol = solve_bvp(problem, solver, guess, args, throw=False)
    n1 = sol.values.shape[1]
    params = jnp.broadcast_to(sol.parameters, (sol.values.shape[0],) + sol.parameters.shape)
    x = jnp.concatenate([sol.values, params], axis=1)
    fact = factorise_at(solver, problem, args, sol.mesh, x, n1)
    m = x.shape[1]
    r = jnp.zeros((x.shape[0] - 1, m), x.dtype)
    rb = jnp.zeros((m,), x.dtype).at[-1].set(1.0)
    t = _banded_solve(fact, r, rb)
    n = n1 - 1
    dz, dlam = t[:, :n], t[0, n1]
    scale = _weighted_norm(sol.mesh, dz, dlam)
    # The model's own solution and the convergence flag are formed here, in the compiled
    # program: op-by-op on the host they cost more than the solve on small meshes.
    return _Corrected(sol, _point(sol, n), sol.successful, dz / scale, dlam / scale,
                      fact.sign_det, fact.log_abs_det)


@cached_jit
def _null_vector(problem, sol, solver, args, seed_r, seed_rb):
    """A null vector of the (nearly singular) bordered Jacobian at a located branch point by
    two steps of inverse iteration; normalised in the arclength metric."""
    n1 = sol.values.shape[1]
    params = jnp.broadcast_to(sol.parameters, (sol.values.shape[0],) + sol.parameters.shape)
    x = jnp.concatenate([sol.values, params], axis=1)
    fact = factorise_at(solver, problem, args, sol.mesh, x, n1)
    v = _banded_solve(fact, seed_r, seed_rb)
    v = v / jnp.max(jnp.abs(v))
    v = _banded_solve(fact, v[:-1], v[-1])
    n = n1 - 1
    dz, dlam = v[:, :n], v[0, n1]
    scale = _weighted_norm(sol.mesh, dz, dlam)
    return dz / scale, dlam / scale


@cached_jit
def _tangent_at(model, where, solver, sol, args):
    """`d(solution)/d(lam)` at fixed `lam` by implicit differentiation (the natural tangent)."""

    def solve_at(lam):
        return solve_bvp(eqx.tree_at(where, model, lam), solver, sol, args, throw=False).values

    lam = where(model)
    _, dz = jax.jvp(solve_at, (lam,), (jnp.ones_like(lam),))
    return dz


class SpecialPoint(eqx.Module):
    """A fold or branch point located by [`jaxrod.continue_branch`][].

    **Attributes:** `kind` (`"fold"` or `"branch point"`), `parameter` (its parameter value,
    located to the continuation's `locate_tol`), `amplitude` (the branch's `measure` there),
    `index` (the index in the branch of the first point past it), `solution` (the
    [`jaxrod.Solution`][] there) and the unit tangent `(tangent_values, tangent_parameter)` of
    the traced branch there (in the arclength metric), which
    [`jaxrod.switch_at_branch_point`][] uses to leave it.
    """

    parameter: float
    amplitude: float
    index: int
    solution: Solution
    tangent_values: np.ndarray
    tangent_parameter: float
    kind: str = eqx.field(static=True)


class Branch(eqx.Module):
    """A branch traced by [`jaxrod.continue_branch`][].

    **Attributes:** `parameter` (values of the continued parameter, shape `(K,)`), `amplitude`
    (the `measure` of each point), `values` (node values, `(K, N + 1, n)`), `mesh`, `folds`
    (parameter values of the located folds, where the parameter component of the tangent
    changes sign, in the order met), `fold_amplitude` (the measure there), `fold_index`
    (indices of the points just past each fold), `branch_points` (located parameter values where
    the determinant of the bordered Jacobian changes sign, i.e. where another branch crosses),
    `branch_amplitude`, `branch_index`, `special_points` (every located
    [`jaxrod.SpecialPoint`][], in the order met), `result` (why the continuation stopped, a
    [`jaxrod.RESULTS`][] item: `max_points`, `left_bounds`, `measure_exceeded` and
    `self_intersection` are normal ends, `step_collapsed` a failure; `successful` says which),
    `reason` (the same as a message with the figures: where and why it stopped),
    `solutions` (the [`jaxrod.Solution`][]s) and `tangents` (the unit tangent `(dz, dlam)` at
    each point).
    """

    parameter: np.ndarray
    amplitude: np.ndarray
    values: np.ndarray
    mesh: np.ndarray
    folds: np.ndarray
    fold_amplitude: np.ndarray
    fold_index: np.ndarray
    branch_points: np.ndarray
    branch_amplitude: np.ndarray
    branch_index: np.ndarray
    special_points: list
    solutions: list
    tangents: list
    result: RESULTS
    detail: str = eqx.field(static=True)

    @property
    def reason(self) -> str:
        """Why the continuation stopped, with the figures (where, which bound)."""
        return self.detail

    @property
    def successful(self) -> bool:
        """Whether the branch ended normally (not by a collapsed step)."""
        return not bool(self.result == RESULTS.step_collapsed)

    @property
    def branch_point_list(self) -> list:
        """The located branch points as [`jaxrod.SpecialPoint`][]s."""
        return [p for p in self.special_points if p.kind == "branch point"]

    @property
    def fold_list(self) -> list:
        """The located folds as [`jaxrod.SpecialPoint`][]s."""
        return [p for p in self.special_points if p.kind == "fold"]


def _norm2(mesh, dz, dlam):
    return float(np.trapezoid(np.sum(dz**2, axis=1), mesh) + dlam**2)


def _inner(mesh, az, al, bz, bl):
    return float(np.trapezoid(np.sum(az * bz, axis=1), mesh) + al * bl)


def _point(sol, n):
    return Solution(
        mesh=sol.mesh, values=sol.values[:, :n], derivatives=sol.derivatives[:, :n],
        parameters=sol.parameters[1:], result=sol.result, num_steps=sol.num_steps,
        residual_norm=sol.residual_norm, defect=sol.defect,
        second_derivatives=map_second(lambda d: d[:, :n], sol.second_derivatives),
    )


def _f64(x):
    # Strongly typed float64 (a Python float would be weakly typed, and each typing compiles
    # the corrector again). NumPy, not `jnp.asarray`: the compiled call takes it as it is,
    # without a dispatch per field.
    return np.asarray(x, dtype=np.float64)


def _problem(model, where, mesh, z, lam, dz, dlam, ds, fz):
    return ArclengthProblem(
        model, where, _f64(mesh), _f64(z), _f64(lam), _f64(dz), _f64(dlam), _f64(ds), _f64(fz),
    )


def _guess(mesh, z, lam, q, n):
    w = np.zeros((mesh.shape[0], 1))
    return Guess(mesh, np.concatenate([z[:, :n], w], axis=1),
                 np.concatenate([_f64([lam]), np.asarray(q, dtype=np.float64)]))


class _Trial:
    """A corrected point at arclength `s` from the base point of a step (host-side record)."""

    def __init__(self, s, out, n):
        self.s = s
        self.out = out
        host = jax.device_get((out.point.values, out.sol.parameters, out.dz, out.dlam,
                               out.sign_det, out.log_abs_det, out.ok, out.point.derivatives))
        self.z, params, self.dz = host[0], host[1], host[2]
        self.lam = float(params[0])
        self.dlam, self.sign, self.logdet = float(host[3]), float(host[4]), float(host[5])
        self.ok = bool(host[6])
        self.f = host[7]


class _At:
    def __init__(self, s):
        self.s = s


class _Known:
    """The base point of a step as a trial, from what is already known there (no solve): its
    bordered determinant is the one of the previous step's row, which differs from this
    step's by the factor `cos(turn)` of the two tangents, enough for a first secant estimate."""

    out = None
    ok = True

    def __init__(self, z, lam, dz, dlam, sign, logdet):
        self.s, self.z, self.lam, self.dz, self.dlam = 0.0, z, lam, dz, dlam
        self.sign, self.logdet = sign, logdet


def _secant(lo, hi, flo, fhi):
    s = hi.s - fhi * (hi.s - lo.s) / (fhi - flo) if fhi != flo else 0.5 * (lo.s + hi.s)
    width = hi.s - lo.s
    if not np.isfinite(s) or not (lo.s + 1e-3 * width < s < hi.s - 1e-3 * width):
        s = 0.5 * (lo.s + hi.s)
    return s


def _illinois(evaluate, lo, hi, value, done, max_iter=40):
    """Bracketing secant iterations (Illinois variant of regula falsi, with a bisection
    safeguard) on `value(trial)` over trials `evaluate(s)`, `s` in `[lo.s, hi.s]`, until
    `done(lo, hi, flo, fhi)`. Returns the final bracket and values."""
    flo, fhi = value(lo), value(hi)
    side = 0
    for _ in range(max_iter):
        # `done` sees the trials' own values: the Illinois-halved ones only steer the secant
        # (tested on them, a bracket end that kept its side a few times looked converged).
        if flo == 0 or fhi == 0 or done(lo, hi, value(lo), value(hi)):
            break
        s = _secant(lo, hi, flo, fhi)
        trial = evaluate(s)
        if not trial.ok:
            if _DEBUG:
                print(f"    locate s={s:.12g} failed: steps {int(trial.out.sol.num_steps)} "
                      f"residual {float(trial.out.sol.residual_norm):.3e} "
                      f"result {trial.out.sol.result}", file=sys.stderr)
            s = 0.5 * (lo.s + hi.s)
            trial = evaluate(s)
            if not trial.ok:
                break
        f = value(trial)
        if _DEBUG:
            print(f"    locate s={s:.12g} lam={trial.lam:.12g} f={f:.3e}", file=sys.stderr)
        if np.sign(f) == np.sign(flo):
            lo, flo = trial, f
            if side == -1:
                fhi *= 0.5
            side = -1
        else:
            hi, fhi = trial, f
            if side == 1:
                flo *= 0.5
            side = 1
    return lo, hi, value(lo), value(hi)


def _locate_fold(evaluate, lo, hi, lam_tol):
    """The fold in the step `[lo, hi]`: the zero of the tangent's parameter component, which is
    a regular function of `s` there (the bordered system is regular at a fold). Near the fold
    `lam(s) = lam* - (s - s*)^2 lam''/2` and `dlam = -lam'' (s - s*)`, so the parameter is
    within `dlam^2 / (2 |lam''|)` of the fold's: iterate until that is below `lam_tol`."""

    def done(lo, hi, flo, fhi):
        curv = abs(fhi - flo) / max(hi.s - lo.s, 1e-300)
        small = min(abs(flo), abs(fhi))
        return small**2 / (2 * max(curv, 1e-300)) < lam_tol and small < 1e-8

    lo, hi, flo, fhi = _illinois(evaluate, lo, hi, lambda t: t.dlam, done)
    return lo if abs(flo) < abs(fhi) else hi


def _lagrange_weights(nodes, x):
    w = np.ones(len(nodes))
    for i, a in enumerate(nodes):
        for j, b in enumerate(nodes):
            if i != j:
                w[i] *= (x - b) / (a - b)
    return w


def _locate_branch_point(evaluate, lo, hi, ref):
    """The branch point in the step `[lo, hi]`: the zero of the bordered determinant
    `tau(s) = sign det J exp(log|det J| - ref)`, a regular function along the traced branch.

    Corrected points close to a branch point are ill-determined: the corrector's Jacobian is
    singular there, its solution error along the null direction (towards the crossing branch)
    grows like `1 / |s - s*|`, and within ~1e-3 of the step Newton settles on the crossing
    branch. A secant iteration on `tau` cannot converge there; samples taken a fraction `f`
    of the step away bias the zero of the interpolant by `O(1 / f^2)` (1.5e-8 in the growth
    at `f = 0.02`, 6e-10 at `f = 0.1` on the Chapter 2 rod). So `tau`, the parameter, the node
    values and the tangent are sampled at `s_hat + h {-3, -2, -1, 1, 2, 3}`, `h = 0.1 step`,
    from an estimate `s_hat` (the zero of a quadratic through two scout samples 1.5 h either
    side of the secant estimate and the end of the step); `s*` is the zero of the quintic
    through the `tau` samples, and the samples are re-centred on it until it lies within
    `h / 20` of their centre (off-centre samples bias it again). The rest are interpolated to
    `s*` by the same quintic's
    Lagrange weights (their error `O(h^6)`, far below the corrector's tolerance). The located
    value is then independent of the step that bracketed it to ~1e-9."""

    def tau(t):
        return t.sign * np.exp(np.clip(t.logdet - ref, -700, 700))

    width = hi.s - lo.s
    s_hat = _secant(lo, hi, tau(lo), tau(hi))
    h = 0.1 * width
    # Two scouts 1.5 h either side of the secant estimate and the end of the step: the zero of
    # the quadratic through them centres the samples to a few per cent of h, so that one set
    # of samples usually suffices.
    scouts = [evaluate(float(s_hat + d * h)) for d in (-1.5, 1.5)] + [hi]
    if all(t.ok for t in scouts):
        xs = np.asarray([t.s for t in scouts]) - s_hat
        roots = np.roots(np.polyfit(xs / h, [tau(t) for t in scouts], 2)) * h
        roots = roots[np.abs(roots.imag) < 1e-12 * h].real
        if roots.size and np.min(np.abs(roots)) < 3 * h:
            s_hat = s_hat + roots[np.argmin(np.abs(roots))]
    for _ in range(5):
        nodes = s_hat + h * np.asarray([-3.0, -2.0, -1.0, 1.0, 2.0, 3.0])
        trials = [evaluate(float(s)) for s in nodes]
        if not all(t.ok for t in trials):
            return None
        x = nodes - s_hat
        roots = np.roots(np.polyfit(x / h, [tau(t) for t in trials], 5)) * h
        roots = roots[np.abs(roots.imag) < 1e-12 * h].real
        if roots.size == 0:
            return None
        root = roots[np.argmin(np.abs(roots))]
        if _DEBUG:
            print(f"    bp: width {width:.4g} s_hat {s_hat:.10g} root {root:.3g} taus "
                  f"{[f'{tau(t):.6e}' for t in trials]} lams "
                  f"{[repr(t.lam) for t in trials]} {[repr(tau(t)) for t in trials]}"
                  f"steps {[int(t.out.sol.num_steps) for t in trials]}", file=sys.stderr)
        if abs(root) <= 0.05 * h:
            break
        # The estimate moved: sample again around it, so that no sample is near the point.
        s_hat = s_hat + root
    else:
        return None
    return root + s_hat, _lagrange_weights(x, root), trials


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
    tangent: tuple | None = None,
    max_angle: float = 0.2,
    max_newton_steps: int = 8,
    locate_tol: float = 1e-10,
    fold_tol: float | None = None,
    solver: AbstractBVPSolver = LobattoIIIA(),
    curve: Callable | None = None,
    progress: bool = False,
) -> Branch:
    """Trace a solution branch of `model` in the scalar parameter selected by `where`.

    Pseudo-arclength continuation (Keller): tangent predictor, corrector
    [`jaxrod.ArclengthProblem`][] solved by the usual block-banded Newton. After each correction
    one more factorisation of the bordered Jacobian at the new point gives its tangent and the
    sign of the bordered determinant.

    **Step control.** A corrected point is rejected, and the step halved, if Newton needs more
    than `max_newton_steps` iterations, if the angle between the new and the previous tangent
    exceeds `max_angle` (radians, in the arclength metric), or if the corrected point lies
    further than `0.5 * step` from the predictor: each of these means the step was too long for
    the branch's curvature, and accepting it risks landing on another sheet of solutions near a
    sharp turn. After an accepted step the next step is scaled towards a turning angle of
    `max_angle / 2` (at most doubled), so the step follows the branch's curvature, bounded by
    `max_step`. Next to a branch point the bordered system is nearly singular and its solution
    leans towards the null vector: a new tangent more than `max_angle` from the secant of the
    step is not trusted, and the secant (twice its angle to the previous tangent standing for
    the turning angle) takes its place.

    **Special points.** A *fold* (limit point) is where the parameter component of the tangent
    changes sign; a *branch point* is where the bordered determinant does (it does not at a
    fold). Both test functions are evaluated at every point, so a fold and a branch point in the
    same step are both found, and each is located on the family of corrected points of that
    step (arclength `s` from its start) to `locate_tol` in the parameter: a fold by a
    bracketing secant (Illinois) iteration on the tangent's parameter component (regular at a
    fold); a branch point, where corrected points are ill-determined, from the zero of a
    quintic through six samples of the bordered determinant 10-30 % of the step away from it.
    They are returned as [`jaxrod.SpecialPoint`][]s with the
    branch's `measure` there; branch points are reported, not followed (the tangent predictor
    keeps to the traced branch; see [`jaxrod.switch_at_branch_point`][] to leave it).

    It stops on leaving `bounds` for the parameter, when `measure(solution)` (e.g.
    [`jaxrod.max_deflection`][]) exceeds `max_measure`, after `max_points`, or when the step
    collapses below `min_step` (reported in `result` and `reason`, never silently). With
    `curve(solution) -> (x, y)` (e.g. [`jaxrod.shape`][] for a rod) it also stops, before
    recording it, at the first point whose planar curve crosses itself
    ([`jaxrod.self_intersection`][]): past that point the rod would pass through itself, which
    the model without contact does not forbid. Every point already computed is returned,
    whatever stops the run.

    **Arguments:** `start` is a converged solution of `model` at its current parameter value;
    `direction` (+1 or -1) the initial sense in the parameter, or `tangent = (dz, dlam)` an
    initial tangent (as from [`jaxrod.switch_at_branch_point`][]); `measure(solution) ->
    float`; `fold_tol` is accepted as an alias of `locate_tol`; `progress` prints one line per
    point to stderr.
    """
    if not step > 0 or not min_step > 0 or not max_step >= step:
        raise ValueError("need 0 < min_step, 0 < step <= max_step.")
    if not 0 < max_angle < np.pi / 2:
        raise ValueError(f"max_angle must be in (0, pi/2) radians, got {max_angle!r}.")
    if fold_tol is not None:
        locate_tol = fold_tol
    if not locate_tol > 0:
        raise ValueError(f"locate_tol must be > 0, got {locate_tol!r}.")
    if not bool(start.successful):
        raise ValueError("continue_branch needs a converged start solution.")
    measure = measure if measure is not None else (lambda s: float(jnp.max(jnp.abs(s.values))))
    mesh = np.asarray(start.mesh)
    jmesh = jnp.asarray(mesh)
    n = start.values.shape[1]
    q = start.parameters
    lam = float(where(model))
    if tangent is None:
        dz = np.asarray(_tangent_at(model, where, solver, start, args))
        dlam = 1.0
        scale = np.sqrt(_norm2(mesh, dz, dlam))
        dz, dlam = direction * dz / scale, direction * dlam / scale
    else:
        dz, dlam = np.asarray(tangent[0]), float(tangent[1])
        scale = np.sqrt(_norm2(mesh, dz, dlam))
        dz, dlam = dz / scale, dlam / scale
    params, amps, sols, tangents = [lam], [measure(start)], [start], [(dz, dlam)]
    special = []
    z = np.asarray(start.values)
    fz = np.asarray(start.derivatives)
    reason = f"reached max_points = {max_points}"
    result = RESULTS.max_points
    ds = step
    last_sign = last_logdet = None
    jumps, jumped, last_ds = 0, False, None
    cos_max = np.cos(max_angle)

    def evaluate_from(z_base, f_base, lam_base, dz_base, dlam_base, guess_fn):
        def evaluate(s):
            gz, glam = guess_fn(s)
            problem = _problem(model, where, jmesh, z_base, lam_base, dz_base, dlam_base, s,
                               f_base)
            return _Trial(s, _correct(problem, _guess(mesh, gz, glam, q, n), solver, args), n)
        return evaluate

    def record(kind, trial, index, weights=None, trials=None):
        if weights is None:
            sol, lam_p, tz, tl = trial.out.point, trial.lam, trial.dz, trial.dlam
        else:
            def mix(get):
                return sum(w * get(t) for w, t in zip(weights, trials))

            near = trials[int(np.argmax(np.abs(weights)))].out.point
            lam_p, tz, tl = mix(lambda t: t.lam), mix(lambda t: t.dz), mix(lambda t: t.dlam)
            # The interpolated state, with the derivatives of the vector field there (so that
            # the returned Solution, and its Hermite interpolant, are self-consistent).
            values = jnp.asarray(mix(lambda t: t.z))
            at = eqx.tree_at(where, model, _f64(lam_p))
            derivatives = jax.vmap(lambda u, zz: at.vector_field(u, zz, near.parameters, args))(
                near.mesh, values)
            sol = with_nodes(near, values, derivatives)
            scale = np.sqrt(_norm2(mesh, tz, tl))
            tz, tl = tz / scale, tl / scale
        special.append(SpecialPoint(
            parameter=float(lam_p), amplitude=float(measure(sol)), index=index, solution=sol,
            tangent_values=tz, tangent_parameter=float(tl), kind=kind,
        ))

    while len(params) < max_points:
        pred_z, pred_lam = z + ds * dz, lam + ds * dlam
        problem = _problem(model, where, jmesh, z, lam, dz, dlam, ds, fz)
        new = _Trial(ds, _correct(problem, _guess(mesh, pred_z, pred_lam, q, n), solver, args), n)
        reject = not new.ok
        if not reject:
            dist = np.sqrt(_norm2(mesh, new.z - pred_z, new.lam - pred_lam))
            sec_z, sec_l = new.z - z, new.lam - lam
            scale = np.sqrt(_norm2(mesh, sec_z, sec_l))
            sec_z, sec_l = sec_z / scale, sec_l / scale
            # Next to a branch point the bordered system is nearly singular and its solution is
            # dominated by the null vector, not the branch's tangent: trust the new tangent only
            # where it agrees with the secant, else continue along the secant.
            reliable = _inner(mesh, new.dz, new.dlam, sec_z, sec_l) >= cos_max
            if reliable:
                cos = _inner(mesh, dz, dlam, new.dz, new.dlam)
                next_z, next_l = new.dz, new.dlam
            else:
                cos = np.cos(2 * np.arccos(min(_inner(mesh, dz, dlam, sec_z, sec_l), 1.0)))
                next_z, next_l = sec_z, sec_l
            reject = (int(new.out.sol.num_steps) > max_newton_steps or cos < cos_max
                      or dist > 0.5 * ds)
        if reject:
            if _DEBUG:
                print(f"    reject ds={ds:.3g} ok={new.ok} steps={int(new.out.sol.num_steps)} "
                      + (f"angle={np.arccos(min(cos, 1.0)):.3g} dist/ds={dist / ds:.3g} "
                         f"lam={new.lam:.8g}" if new.ok else ""), file=sys.stderr)
            if jumps:
                # Stepping over a singular point: try longer steps.
                jumps -= 1
                ds *= 2.0
                if jumps:
                    continue
            else:
                ds *= 0.5
                if ds < min_step and last_ds is not None and not jumped:
                    # Shrinking does not help next to a singular point where the corrector is
                    # ill-determined: try to step over it, with the same acceptance tests.
                    jumps, jumped, ds = 3, True, 2.0 * last_ds
                    continue
                if ds >= min_step:
                    continue
            why = ("the corrector failed to converge" if not new.ok else
                   "the tangent turned too fast or the corrector strayed from the predictor")
            result = RESULTS.step_collapsed
            reason = (f"step size collapsed below min_step = {min_step} at parameter "
                      f"{lam:.8g}: {why} (singular point or a too coarse mesh)")
            break
        point = new.out.point
        if curve is not None:
            crossed, pair = self_intersection(*(np.asarray(c) for c in curve(point)))
            if crossed:
                result = RESULTS.self_intersection
                reason = (f"self-intersection: the curve crosses itself (segments {pair}) at "
                          f"parameter {new.lam:.8g}; stopped at the last point without contact")
                break
        index = len(params)
        fold = np.sign(next_l) != np.sign(dlam) and next_l != 0 and dlam != 0
        bp = last_sign is not None and new.sign != last_sign
        if fold or bp:
            z_base, lam_base, dz_base, dlam_base = z, lam, dz, dlam
            z_new, lam_new, s_new = new.z, new.lam, ds

            # The points of the step as a function of `s` (the arclength along the base
            # tangent), guessed by the cubic Hermite interpolant of its two ends with their
            # tangents (error O(step^4)): close enough that the corrector keeps to this
            # branch next to a branch point, where the crossing branch meets the same
            # hyperplane O(|s - s*|) away.
            along = _inner(mesh, dz_base, dlam_base, next_z, next_l)
            m1z, m1l = (next_z / along, next_l / along) if along > 0.5 else (
                (z_new - z_base) / s_new, (lam_new - lam_base) / s_new)

            def guess_fn(s, z_base=z_base, lam_base=lam_base, z_new=z_new, lam_new=lam_new,
                         s_new=s_new, m0=(dz_base, dlam_base), m1=(m1z, m1l)):
                w = s / s_new
                h00, h10 = 2 * w**3 - 3 * w**2 + 1, (w**3 - 2 * w**2 + w) * s_new
                h01, h11 = -2 * w**3 + 3 * w**2, (w**3 - w**2) * s_new
                return (h00 * z_base + h10 * m0[0] + h01 * z_new + h11 * m1[0],
                        h00 * lam_base + h10 * m0[1] + h01 * lam_new + h11 * m1[1])

            evaluate = evaluate_from(z_base, fz, lam_base, dz_base, dlam_base, guess_fn)
            base = _Known(z, lam, dz, dlam, last_sign, last_logdet)
            found = []
            if fold:
                at = _locate_fold(evaluate, base, new, locate_tol)
                found.append((evaluate(at.s) if at.out is None else at, "fold", None))
            if bp:
                located = _locate_branch_point(evaluate, base, new, new.logdet)
                if located is None:  # not located: report the end of the step
                    found.append((new, "branch point", None))
                else:
                    found.append((_At(located[0]), "branch point", located))
            for trial, kind, located in sorted(found, key=lambda f: f[0].s):
                if located is None:
                    record(kind, trial, index)
                else:
                    record(kind, None, index, located[1], located[2])
        last_sign, last_logdet = new.sign, new.logdet
        jumps, jumped, last_ds = 0, False, ds
        z, fz, lam, dz, dlam = new.z, new.f, new.lam, next_z, next_l
        params.append(lam)
        amps.append(measure(point))
        sols.append(point)
        tangents.append((dz, dlam))
        if progress:
            print(f"  point {len(params):4d}: parameter {lam:.8g}, measure {amps[-1]:.6g}, "
                  f"step {ds:.3g}", file=sys.stderr)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        factor = 2.0 if angle < 1e-12 else min(2.0, 0.5 * max_angle / angle)
        if int(new.out.sol.num_steps) > max_newton_steps // 2:
            factor = min(factor, 1.0)
        ds = min(max(factor, 0.5) * ds, max_step)
        if not bounds[0] <= lam <= bounds[1]:
            result = RESULTS.left_bounds
            reason = f"left the parameter bounds {bounds}"
            break
        if amps[-1] > max_measure:
            result = RESULTS.measure_exceeded
            reason = f"measure exceeded max_measure = {max_measure}"
            break
    folds = [p for p in special if p.kind == "fold"]
    bps = [p for p in special if p.kind == "branch point"]
    return Branch(
        parameter=np.asarray(params),
        amplitude=np.asarray(amps),
        values=np.stack([np.asarray(s.values) for s in sols]),
        mesh=mesh,
        folds=np.asarray([p.parameter for p in folds]),
        fold_amplitude=np.asarray([p.amplitude for p in folds]),
        fold_index=np.asarray([p.index for p in folds], dtype=int),
        branch_points=np.asarray([p.parameter for p in bps]),
        branch_amplitude=np.asarray([p.amplitude for p in bps]),
        branch_index=np.asarray([p.index for p in bps], dtype=int),
        special_points=special,
        solutions=sols,
        tangents=tangents,
        result=result,
        detail=reason,
    )


def switch_at_branch_point(
    model: AbstractBVP,
    where: Callable,
    point: SpecialPoint,
    args=None,
    *,
    direction: int = 1,
    amplitude: float = 0.1,
    solver: AbstractBVPSolver = LobattoIIIA(),
) -> tuple[Solution, float, tuple]:
    """Leave the traced branch at a located branch point onto the other branch through it.

    At a simple branch point the bordered Jacobian `[[F_z, F_lam], [t^T]]` (`t` the traced
    branch's tangent) is singular; its null vector `phi` (by inverse iteration on the
    factorisation at the located point) is orthogonal to `t` and, with `t`, spans the tangents
    of both branches. The predictor `x_bp + a phi`, `a = direction * amplitude`, is corrected on
    the hyperplane `<phi, x - x_bp> = a` (an [`jaxrod.ArclengthProblem`][] with tangent `phi`),
    which the traced branch meets only at distance `O(sqrt(a))` while the other branch crosses it
    at `O(a)`; `direction = -1` gives the other half of the new branch.

    **Returns:** `(solution, parameter, tangent)`: a converged [`jaxrod.Solution`][] on the new
    branch, the parameter value there, and the unit tangent `(dz, dlam)` there, pointing away
    from the branch point, ready for
    `continue_branch(eqx.tree_at(where, model, parameter), where, solution, tangent=tangent)`.
    Raises `RuntimeError` if the corrector does not converge or falls back onto the traced
    branch (try another `amplitude`).
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}.")
    if not amplitude > 0:
        raise ValueError(f"amplitude must be > 0, got {amplitude!r}.")
    if point.kind != "branch point":
        raise ValueError(f"switch_at_branch_point needs a branch point, got a {point.kind}.")
    sol = point.solution
    mesh = np.asarray(sol.mesh)
    jmesh = jnp.asarray(mesh)
    n = sol.values.shape[1]
    q = sol.parameters
    lam = float(point.parameter)
    z = np.asarray(sol.values)
    tz, tl = np.asarray(point.tangent_values), float(point.tangent_parameter)
    at = eqx.tree_at(where, model, _f64(lam))
    fz = np.asarray(sol.derivatives)
    problem = _problem(at, where, jmesh, z, lam, tz, tl, 0.0, fz)
    base = _correct(problem, _guess(mesh, z, lam, q, n), solver, args)
    rng = np.random.default_rng(0)
    m = n + 2 + q.shape[0]
    phi_z, phi_l = _null_vector(problem, base.sol, solver, args,
                                jnp.asarray(rng.standard_normal((mesh.shape[0] - 1, m))),
                                jnp.asarray(rng.standard_normal(m)))
    phi_z, phi_l = np.asarray(phi_z), float(phi_l)
    # Remove any component along the traced branch's tangent.
    c = _inner(mesh, phi_z, phi_l, tz, tl)
    phi_z, phi_l = phi_z - c * tz, phi_l - c * tl
    scale = np.sqrt(_norm2(mesh, phi_z, phi_l))
    phi_z, phi_l = phi_z / scale, phi_l / scale
    a = direction * float(amplitude)
    problem = _problem(at, where, jmesh, z, lam, phi_z, phi_l, a, fz)
    out = _correct(problem, _guess(mesh, z + a * phi_z, lam + a * phi_l, q, n), solver, args)
    if not bool(out.sol.successful):
        raise RuntimeError(
            f"switch_at_branch_point: the corrector did not converge at amplitude {amplitude}; "
            "try a smaller amplitude or a finer mesh.")
    new_z = np.asarray(out.sol.values[:, :n])
    new_lam = float(out.sol.parameters[0])
    off = _inner(mesh, new_z - z, new_lam - lam, tz, tl)
    if abs(off) > 2 * abs(a):
        raise RuntimeError(
            "switch_at_branch_point: the corrector fell back onto the traced branch; try a "
            "smaller amplitude.")
    point_sol = out.point
    # The corrector's tangent is oriented along `phi`; away from the point is along `a phi`.
    return point_sol, new_lam, (direction * np.asarray(out.dz), direction * float(out.dlam))
