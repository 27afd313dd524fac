"""Gradient-based fitting of heterogeneity profiles to target rod shapes (thesis Appendix A.6,
Fig. 2.10).

The thesis matched a foundation-heterogeneous candidate shape with rod-stiffness and growth
heterogeneities of the form (2.39) by hand, "as the result of numerical path continuation from
a known solution" (Appendix A.6). [`jaxrod.fit_profile`][] does it by gradient: a
[`jaxrod.FitProblem`][] sets one heterogeneous field of a Chapter 2 rod (Section 2.4.3) from
the coefficients of a parameterisation ([`jaxrod.FourierProfile`][],
[`jaxrod.BSplineProfile`][]) and compares its buckled shape with a [`jaxrod.ShapeTarget`][].
Levenberg-Marquardt ([`jaxrod.internal.damped_step`][], Jacobian by forward-mode implicit
differentiation of the BVP solve) or Adam (optax, reverse mode) drive the fit. Every forward
solve is warm-started from the previous iterate's solution so the fit stays on one branch; the
first solve is reached by homotopy ([`jaxrod.homotopy_solve`][]) from the homogeneous buckled
rod; each trial step is checked for a branch jump ([`jaxrod.branch_jump`][]). Multi-start fits
are batched with `vmap` ([`jaxrod.fit_multistart`][]).
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._buckling.rod import AbstractPlanarRod
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._continuation.homotopy import (
    homotopy_solve,
    homotopy_steps as _homotopy_steps,
    warm_solve,
)
from .._misc import map_batches
from .._profiles import AbstractProfile
from .least_squares import damped_step, update_damping
from .losses import ShapeTarget, branch_jump
from .parameterisations import _BasisProfile

__all__ = ["FitProblem", "FitResult", "MultiStartResult", "fit_multistart", "fit_profile"]

FIELDS = ("foundation_stiffness", "stiffness", "growth_profile")


class _FieldWhere(eqx.Module):
    """`lambda rod: getattr(rod, name)`, compared by `name`, so that fits naming the same field
    by string share one compilation."""

    name: str = eqx.field(static=True)

    def __call__(self, rod):
        return getattr(rod, self.name)


def _as_where(where):
    if isinstance(where, str):
        if where not in FIELDS:
            raise ValueError(f"FitProblem: field must be a callable `where(rod)` returning the "
                             f"profile to fit (as for `eqx.tree_at`) or one of {FIELDS}, got "
                             f"{where!r}.")
        return _FieldWhere(where)
    if not callable(where):
        raise ValueError("FitProblem: `where` must be a callable `where(rod)` returning the "
                         f"profile to fit (as for `eqx.tree_at`), got {type(where).__name__}.")
    return where


class _Marker:
    pass
_SOLVER = LobattoIIIA()
_solve = warm_solve

#: Largest change of a coefficient in one Levenberg-Marquardt step of a profile fit.
MAX_STEP = 2.0


class FitProblem(eqx.Module):
    """What to fit: the profile of `rod` picked by `where` (a callable, as for `eqx.tree_at`:
    `where=lambda rod: rod.foundation_stiffness`; the field names `"foundation_stiffness"`,
    `"stiffness"` and `"growth_profile"` are accepted as shorthands) given by
    `parameterisation(c)`, optionally the net growth too
    (`fit_growth`: the last coefficient is `log(gamma0)`), to `target`, with residual weight
    `smoothness` (`>= 0`, an array leaf: changing it does not recompile) on the
    parameterisation's roughness and optional extra residuals
    `extra(rod, sol)` (e.g. stress or energy terms).

    With `where` picking `growth_profile` and `fit_growth = True` the parameterisation must not
    contain the constant profile (`gamma = gamma0 * profile`: its level and `log gamma0` would
    be one parameter); use e.g. `FourierProfile(..., constant=False)`. Raises `ValueError`
    for that, for a `where` that picks no profile of the rod (or an unknown field name), and for
    a target built for another rod length."""

    rod: AbstractPlanarRod
    parameterisation: _BasisProfile
    target: ShapeTarget
    where: Callable = eqx.field(static=True, converter=_as_where)
    fit_growth: bool = eqx.field(static=True, default=False)
    smoothness: jax.Array = eqx.field(default=0.0, converter=lambda w: jnp.asarray(w, float))
    extra: Callable | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        try:
            picked = self.where(self.rod)
        except Exception as e:
            raise ValueError(f"FitProblem: `where(rod)` failed ({type(e).__name__}: {e}); pass "
                             "e.g. `where=lambda rod: rod.foundation_stiffness`.") from e
        if not isinstance(picked, AbstractProfile):
            raise ValueError("FitProblem: `where(rod)` must return one of the rod's profiles "
                             "(e.g. `rod.foundation_stiffness`, an AbstractProfile), got "
                             f"{type(picked).__name__}.")
        try:
            w = float(self.smoothness)
        except Exception:  # traced
            w = 0.0
        if not w >= 0:
            raise ValueError(f"smoothness must be >= 0, got {w}.")
        if (self.fit_growth and self.fits_growth_profile
                and self.parameterisation.positivity in ("exp", "none")):
            basis = np.asarray(self.parameterisation.basis)
            ones = np.ones(basis.shape[0])
            fit = basis @ np.linalg.lstsq(basis, ones, rcond=None)[0]
            if np.max(np.abs(fit - ones)) < 1e-8:
                raise ValueError(
                    "FitProblem: with where=lambda rod: rod.growth_profile and fit_growth=True the "
                    "parameterisation must not contain the constant profile (gamma = gamma0 * "
                    "profile: the constant term and log(gamma0) are one and the same parameter, "
                    "the Jacobian is singular); use e.g. FourierProfile(..., constant=False).")
        if abs(float(self.rod.length) - self.target.length) > 1e-9 * self.target.length:
            raise ValueError(f"target was built for L0 = {self.target.length:g} but the rod has "
                             f"L0 = {float(self.rod.length):g}.")

    @property
    def field(self) -> str | None:
        """The name of the fitted field when `where` picks one of the rod's own profile fields
        (`None` for a `where` reaching deeper)."""
        marked = eqx.tree_at(self.where, self.rod, _Marker())
        for name in FIELDS:
            if isinstance(getattr(marked, name, None), _Marker):
                return name
        return None

    @property
    def fits_growth_profile(self) -> bool:
        return self.field == "growth_profile"

    def split(self, theta):
        if self.fit_growth:
            return theta[:-1], jnp.exp(theta[-1])
        return theta, self.rod.growth

    def model(self, theta) -> AbstractPlanarRod:
        """The rod with the fitted field (and growth) set from `theta`."""
        c, g = self.split(theta)
        rod = eqx.tree_at(self.where, self.rod, self.parameterisation.profile(c))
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

    def value_and_grad(self, theta, guess):
        """`((loss, solution), d loss / d theta)` at `theta` (jitted; reverse mode through the
        implicit-function-theorem adjoint of the BVP solve)."""
        return _value_and_grad(self, theta, guess)

    def residuals_and_jacobian(self, theta, guess):
        """`(residuals, d residuals / d theta, solution)` at `theta` (jitted; forward mode)."""
        return _residual_and_jacobian_jit(self, theta, guess)


class FitResult(eqx.Module):
    """Outcome of [`jaxrod.fit_profile`][]: `theta` (fitted coefficients), `profile` (node
    values of the fitted field on `[0, L0]`), `growth` (net growth), `solution`, `rod`,
    `history` (loss after each iteration), `mismatch` (final RMS shape residual),
    `branch_jumps` (number of trial steps rejected by the branch check), `jumped` (whether the
    *final* solution failed the branch check against the start), `iterations`, `successful`."""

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
    successful: bool

    @property
    def converged(self) -> bool:
        """Deprecated alias of `successful`."""
        import warnings

        warnings.warn("FitResult.converged is deprecated; use FitResult.successful.",
                      DeprecationWarning, stacklevel=2)
        return self.successful


def _residual_and_jacobian(problem, theta, guess):
    def f(th):
        sol = problem.solve(th, guess)
        return problem.residuals(th, sol), sol

    r, sol = f(theta)
    jac = jax.jacfwd(lambda th: f(th)[0])(theta)
    return r, jac, sol


_residual_and_jacobian_jit = eqx.filter_jit(_residual_and_jacobian)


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
    """One Levenberg-Marquardt trial ([`jaxrod.internal.damped_step`][]) with accept/reject
    (pure; vmap-able): the trial is rejected if its profile is non-finite or beyond
    `exp(+-10)` of the scale, if its solve fails, jumps branch (against `reference`, default
    the current solution) or does not lower the loss. Why not optimistix's
    Levenberg-Marquardt: see `jaxrod._inverse.least_squares`."""
    r, jac, _ = _residual_and_jacobian(problem, state.theta, state.sol)
    # The step is capped (a crude trust region: a profile changing by more than e^2 in one
    # step is never trusted), and the solver is never handed a non-finite or absurd profile.
    dtheta = damped_step(r, jac, state.lam, MAX_STEP)
    trial = state.theta + dtheta
    c_trial, g_trial = problem.split(trial)
    raw = problem.parameterisation.basis @ c_trial
    bad = ~jnp.all(jnp.isfinite(raw)) | (jnp.max(jnp.abs(raw)) > 10) | ~jnp.isfinite(g_trial)
    trial = jnp.where(bad, state.theta, trial)
    new_loss, new_sol = problem.loss(trial, state.sol)
    check = branch_jump(state.sol if reference is None else reference, new_sol, threshold)
    ok = (new_sol.successful & ~check.jumped & jnp.isfinite(new_loss) & (new_loss < state.loss)
          & ~bad)
    sel = lambda a, b: jax.tree_util.tree_map(lambda p, q: jnp.where(ok, p, q), a, b)
    return _LMState(
        theta=jnp.where(ok, trial, state.theta),
        sol=sel(new_sol, state.sol),
        loss=jnp.where(ok, new_loss, state.loss),
        lam=update_damping(ok, state.lam),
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
    if not bool(first.successful):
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
        import optax  # only the Adam fit needs it: not imported with jaxrod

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
        successful=bool(sol.successful),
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
    return map_batches(lambda s: _lm_step(problem, s, threshold, None)[0], states)


@eqx.filter_jit
def _batched_steps(a_models, b_models, start, steps):
    return map_batches(lambda a, b: _homotopy_steps(a, b, start, steps), a_models, b_models)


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
    losses = jnp.where(sols.successful, losses, jnp.inf)
    states = _LMState(thetas, sols, losses, jnp.full(b, 1e-3), jnp.zeros(b, int))
    hist = [np.asarray(losses)]
    for _ in range(max_iter):
        states = _batched_lm(problem, states, jump_threshold)
        hist.append(np.asarray(states.loss))
    best = int(jnp.argmin(states.loss))
    return MultiStartResult(theta=states.theta, loss=states.loss, history=np.stack(hist),
                            branch_jumps=states.jumps, solutions=states.sol, best=best)
