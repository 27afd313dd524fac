"""Quasi-static evolution: slow ODEs driven by a mechanical BVP solved at every instant.

Morphoelastic growth separates time scales: the rod is in mechanical equilibrium at every
instant (a boundary value problem in the material coordinate), while slow state variables
(growth stretch, foundation attachments, rest curvature...) evolve by ODEs whose rates depend on
the current equilibrium. [`jaxrod.AbstractQuasiStaticModel`][] describes such a system and
[`jaxrod.evolve`][] integrates it with diffrax, solving the mechanical BVP (with
[`jaxrod.solve_bvp`][]) inside every evaluation of the ODE vector field. The same driver serves
the Chapter 4 straight rod ([`jaxrod.grow1d`][]) and is written to be reused for the Chapter 3
inextensible-rod morphogenesis.
"""

import abc
import importlib.util
from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.block_banded import solve
from .._bvp.discretise import factorise_at, jacobian_operator, residual
from .._bvp.linear import BlockBanded, BlockBandedState, solve_state
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution, map_second, replace_nodes
from .._bvp.solve import solve_bvp, solve_bvp_factorised
from .._cache import cached_jit
from .._custom_types import Array, ArrayLike, Bool, Float, Int, PyTree, Scalar
from .._results import RESULTS, check_inputs, checks_as_nan, is_traced, raise_if_failed

__all__ = [
    "QS_RESULTS",
    "AbstractQuasiStaticModel",
    "QuasiStaticSolution",
    "StderrProgressMeter",
    "evolve",
]

State = PyTree[Float[Array, "..."]]


class AbstractQuasiStaticModel(eqx.Module):
    """A quasi-static system: a mechanical BVP at each instant plus slow rate equations.

    The slow `state` is any pytree of float64 arrays (e.g. node values of the growth stretch).
    At time `t` the mechanics is the BVP `mechanics(t, state)`; given its solution, the slow
    state evolves by `d state / dt = rates(t, state, solution)`.

    Subclasses implement:

    - `mechanics(t, state) -> AbstractBVP`: the equilibrium problem at the current state (its
      `args` are always `None`: put everything in the model's fields, so that it is
      differentiable);
    - `guess(t, state) -> Guess`: an initial guess for that BVP. It is used at `t0` and, with
      `warm_start="fixed"`, at every evaluation; its mesh is the mesh of every solve;
    - `rates(t, state, solution) -> state`: the time derivative of the slow state (same pytree
      structure as `state`);
    - optionally `check(state)`, returning `state` with runtime checks attached (for example
      with `eqx.error_if`), run by [`jaxrod.evolve`][] on concrete values before it compiles
      anything (skipped when traced); the default does nothing;
    - optionally `admissible(t, state, solution) -> bool`: whether a converged equilibrium is
      physical (default `True`); an inadmissible one counts as a failed solve.

    All fields should be JAX arrays (floats passed as arrays do not trigger recompilation);
    gradients of any output of [`jaxrod.evolve`][] with respect to them are available.
    """

    @abc.abstractmethod
    def mechanics(self, t: Scalar, state: State) -> AbstractBVP:
        """The mechanical boundary value problem at time `t` and slow state `state`."""

    @abc.abstractmethod
    def guess(self, t: Scalar, state: State) -> Guess:
        """An initial guess (and the mesh) for `mechanics(t, state)`."""

    @abc.abstractmethod
    def rates(self, t: Scalar, state: State, solution: Solution) -> State:
        """`d state / dt` given the equilibrium `solution` of `mechanics(t, state)`."""

    def check(self, state: State) -> State:
        """Return `state`, with runtime checks attached (no-op by default)."""
        return state

    def terminate(self, t: Scalar, state: State,
                  values: Float[Array, "nodes n"]) -> Bool[Array, ""]:
        """Whether to stop the evolution cleanly at the end of the current step (default:
        never), given the slow state and the (predicted) node values of the equilibrium.

        Used, e.g., to stop a growing rod before it touches itself; the run then reports
        `RESULTS.stopped` and `t_final`, and everything saved up to `t_final` is valid.
        Only consulted with `warm_start="predict"` (the values are the carried warm start).
        """
        return jnp.asarray(False)

    def admissible(self, t: Scalar, state: State, solution: Solution) -> Bool[Array, ""]:
        """Whether a converged equilibrium is physically admissible (default: always).

        An inadmissible one (e.g. a negative elastic stretch) is treated like a failed solve.
        """
        return jnp.asarray(True)

    def switch(self, t: Scalar, state: State, values: Float[Array, "nodes n"],
               parameters: Float[Array, " p"]) -> Scalar | None:
        """A located event (default `None`: none): a scalar of the slow state and the
        (carried) equilibrium node values and parameters at `t`; the run stops where it
        crosses zero upwards, located by a root finder on the integrator's dense output (not
        at the end of a step), with
        `switched = True` and the state there in `final_state` / `final_values` /
        `final_parameters`, so a driver can continue in another formulation (e.g. the contact
        phases of [`jaxrod.GrowingRod2D`][]). Only consulted with `warm_start="predict"`."""
        return None

    def located_stop(self, t: Scalar, state: State, values: Float[Array, "nodes n"],
                     parameters: Float[Array, " p"]) -> Scalar | None:
        """Like `switch` (default `None`: none), but the run stops cleanly there for good
        (`result` is `RESULTS.stopped`, `switched = False`, `located_stop = True`): a stop
        condition located as a value (e.g. a contact force turning tensile), where the
        boolean `terminate` only stops at the end of a step. Needs `switch`.

        In a step that crosses more than one of them, the switch wins over a located stop,
        and either wins over `terminate` (the run ends at the located time, not past it at
        the step's end). The precedence is by kind, not by time (diffrax locates one event
        per step): a switch crossed in the same step as a located stop wins even if it comes
        later in that step. A switch or located stop whose value is already positive at
        `t0` is no crossing and never fires."""
        return None


QS_RESULTS = RESULTS
"""Deprecated alias of [`jaxrod.RESULTS`][] (the quasi-static members `bvp_failed`, `stopped`
and `ode_failed` are members of it)."""


class QuasiStaticSolution(eqx.Module):
    """The output of [`jaxrod.evolve`][].

    **Attributes:**

    - `ts`: the save times, shape `(saves,)`.
    - `states`: the slow state at the save times (the pytree of `state0` with a leading axis
      of size `saves`).
    - `mechanics`: the equilibrium [`jaxrod.Solution`][] at each save time (batched along the
      leading axis), solved afresh at the saved state; `mechanics.successful` says whether each
      solve converged.
    - `result`: a [`jaxrod.RESULTS`][]: `successful`, `stopped`, `bvp_failed` or `ode_failed`.
    - `ode_result`: diffrax's own `diffrax.RESULTS`.
    - `num_steps`, `num_accepted_steps`, `num_rejected_steps`: integrator statistics.
    - `t_final`: the time the integration reached (`t1` unless it stopped or failed early).
    - `valid`: which save times lie within `[t0, t_final]` (the rest are NaN).
    - `successful`: boolean, `result == RESULTS.successful`.
    - `switched`: whether the run stopped at the model's located `switch` event; then
      `result` is `RESULTS.stopped` and `t_final` is the located time.
    - `located_stop`: whether it stopped at the model's located `located_stop` event.
    - `final_state`, `final_values`, `final_parameters`: the slow state and the carried
      equilibrium (node values, parameters) at `t_final` (to continue a run from there).
    """

    ts: Float[Array, " saves"]
    states: State
    mechanics: Solution
    result: RESULTS
    ode_result: diffrax.RESULTS
    num_steps: Int[Array, ""]
    num_accepted_steps: Int[Array, ""]
    num_rejected_steps: Int[Array, ""]
    t_final: Float[Array, ""]
    switched: Bool[Array, ""]
    located_stop: Bool[Array, ""]
    final_state: State
    final_values: Float[Array, "nodes n"]
    final_parameters: Float[Array, " p"]

    @property
    def valid(self) -> Bool[Array, " saves"]:
        """Save times reached before the integration ended."""
        return jnp.isfinite(self.ts) & (self.ts <= self.t_final)

    @property
    def successful(self) -> Bool[Array, ""]:
        """Whether the evolution ran to the end with every mechanical solve converged."""
        return self.result == RESULTS.successful


class StderrProgressMeter(diffrax.AbstractProgressMeter):
    """A text progress meter like `diffrax.TextProgressMeter`, but printing to `stderr`.

    Prints the percentage done each time it grew by at least `minimum_increase` (so `stdout`
    stays clean, e.g. for JSON output).
    """

    minimum_increase: float = 0.05

    def init(self):
        return jnp.asarray(0.0)

    def step(self, state, progress):
        def report(p):
            import sys

            print(f"  {100 * float(p):5.1f}%", file=sys.stderr, flush=True)

        due = progress - state >= self.minimum_increase
        jax.lax.cond(due, lambda p: jax.debug.callback(report, p), lambda p: None, progress)
        return jnp.where(due, progress, state)

    def close(self, state):
        import sys

        jax.debug.callback(lambda: print("  100.0%", file=sys.stderr, flush=True))


def _progress(meter) -> diffrax.AbstractProgressMeter:
    if isinstance(meter, diffrax.AbstractProgressMeter):
        return meter
    if meter is None or meter is False or meter == "none":
        return diffrax.NoProgressMeter()
    if meter is True or meter == "auto":
        if importlib.util.find_spec("tqdm") is not None:
            return diffrax.TqdmProgressMeter()
        return diffrax.TextProgressMeter()
    if meter == "tqdm":
        return diffrax.TqdmProgressMeter()
    if meter == "text":
        return diffrax.TextProgressMeter()
    if meter == "stderr":
        return StderrProgressMeter()
    raise ValueError(
        f"progress must be None/False, True/'auto', 'tqdm', 'text', 'stderr' or a "
        f"diffrax.AbstractProgressMeter; got {meter!r}"
    )


def _stop(tree):
    return jax.tree_util.tree_map(
        lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree
    )


def _nan_like(tree, bad):
    return jax.tree_util.tree_map(lambda x: jnp.where(bad, jnp.nan, x), tree)


@eqx.filter_custom_jvp
def _converged(x, model, t, state, ok, fact, *, bvp_solver, mesh, n):
    """`x` (the converged node values and parameters of `model.mechanics(t, state)`), with the
    implicit-function-theorem tangent `dx = -J^{-1} dF` where the solve converged (`ok`) and a
    zero tangent where it did not (inside a `lax.cond`, so that reverse mode never transposes
    a linear solve at a failed, non-finite solution: a zero cotangent times a NaN Jacobian is
    NaN, and rejected trial steps and unreached save times are such solves).

    `fact`: the Jacobian at `x` as Newton's loop factorised it (a `BlockBanded` state), reused
    for the tangent (and, in reverse mode, for its transposed solve), so that a differentiated
    simulation neither evaluates nor factorises the Jacobian a second time at every equilibrium;
    `None` to form and factorise it here."""
    return x


@_converged.def_jvp
def _converged_jvp(primals, tangents, *, bvp_solver, mesh, n):
    x, model, t, state, ok, fact = primals
    _, t_model, t_t, t_state, _, _ = tangents

    def zero_like(primal, tangent):
        return jax.tree_util.tree_map(
            lambda p, tt: (jnp.zeros_like(p) if tt is None and eqx.is_inexact_array(p) else tt),
            primal, tangent, is_leaf=lambda v: v is None,
        )

    t_model, t_t, t_state = (zero_like(p, tt) for p, tt in
                             ((model, t_model), (t, t_t), (state, t_state)))

    def implicit():
        def fn(model, t, state):
            return residual(bvp_solver, model.mechanics(t, state), None, mesh, x, n)

        (r0, rb0), (dr, drb) = eqx.filter_jvp(fn, (model, t, state), (t_model, t_t, t_state))
        dr = jnp.zeros_like(r0) if dr is None else dr  # None: a symbolic zero tangent
        drb = jnp.zeros_like(rb0) if drb is None else drb
        if isinstance(fact, BlockBandedState):
            return solve_state(fact, -dr, -drb)
        operator = jax.lax.stop_gradient(
            jacobian_operator(bvp_solver, model.mechanics(t, state), None, mesh, x, n))
        return lx.linear_solve(operator, (-dr, -drb), BlockBanded(), throw=False).value

    dx = jax.lax.cond(ok, implicit, lambda: jnp.zeros_like(x))
    return x, dx


def _safe_equilibrium(model, bvp_solver, t, state, guess, fallback):
    """The equilibrium of `model.mechanics(t, state)` from `guess`, differentiable in
    `(model, t, state)` by the implicit function theorem, and safe for reverse mode: where
    the solve fails (a rejected trial step, a non-finite state) the returned state and
    solution are the finite `fallback = (state, values, parameters)` (treated as constants),
    so no derivative is ever taken at a non-finite point; the caller masks the outputs.
    Returns `(solution, state, ok, factorisation)`: the Jacobian factorised at the solution
    by Newton's loop (`None` for a solver whose residual is not transposable)."""
    if not bvp_solver.residual_is_transposable:
        # (e.g. shooting: its residual runs through a while loop) solve_bvp's own derivative.
        sol = solve_bvp(model.mechanics(t, state), bvp_solver, guess, throw=False)
        return sol, state, sol.successful, None
    nd = _stop((model, t, state))
    sol, fact = solve_bvp_factorised(nd[0].mechanics(nd[1], nd[2]), bvp_solver, guess)
    ok = sol.successful & jnp.all(jnp.isfinite(sol.values)) & jnp.all(
        jnp.isfinite(sol.parameters))
    n, nodes = sol.values.shape[1], sol.values.shape[0]
    q = jnp.broadcast_to(sol.parameters, (nodes,) + sol.parameters.shape)
    x = jax.lax.stop_gradient(jnp.concatenate([sol.values, q], axis=1))
    fb_state, fb_values, fb_params = _stop(fallback)
    fb_q = jnp.broadcast_to(fb_params, (nodes,) + fb_params.shape)
    x = jnp.where(ok, x, jnp.concatenate([fb_values, fb_q], axis=1))
    state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), state, fb_state)
    x = _converged(x, model, t, state, ok, _stop(fact), bvp_solver=bvp_solver, mesh=sol.mesh,
                   n=n)
    z, p = x[:, :n], x[0, n:]
    mech = model.mechanics(t, state)
    derivs, second = bvp_solver.node_derivatives(mech, None, sol.mesh, z, p)
    out = replace_nodes(sol, lambda s_: (s_.values, s_.derivatives, s_.parameters,
                                         s_.second_derivatives), (z, derivs, p, second))
    return out, state, ok, fact


def _predictor(model, bvp_solver, t, state, rates, sol, fact):
    """`d(node values, parameters)/dt` of the equilibrium along `rates` (implicit function
    theorem), treated as a constant for differentiation: it only feeds the next warm start.
    `fact`: the Jacobian factorised at the solution, or `None` to factorise it here."""
    model, t, state, rates, sol, fact = _stop((model, t, state, rates, sol, fact))
    n = sol.values.shape[1]
    nodes = sol.values.shape[0]
    q = jnp.broadcast_to(sol.parameters, (nodes,) + sol.parameters.shape)
    x = jnp.concatenate([sol.values, q], axis=1)
    bvp = model.mechanics(t, state)

    def res(tt, st):
        return residual(bvp_solver, model.mechanics(tt, st), None, sol.mesh, x, n)

    (r0, rb0), (dr, drb) = eqx.filter_jvp(res, (t, state), (jnp.ones_like(t), rates))
    dr = jnp.zeros_like(r0) if dr is None else dr  # None: a symbolic zero tangent
    drb = jnp.zeros_like(rb0) if drb is None else drb
    if fact is None:
        fact = factorise_at(bvp_solver, bvp, None, sol.mesh, x, n)
    dx = solve(fact, -dr, -drb)
    return dx[:, :n], dx[0, n:]


def evolve(
    model: AbstractQuasiStaticModel,
    state0: State,
    t0: ArrayLike,
    t1: ArrayLike,
    *,
    saveat: Float[ArrayLike, " saves"],
    solver: diffrax.AbstractSolver | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    dt0: float | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_steps: int = 4096,
    bvp_solver: AbstractBVPSolver = LobattoIIIA(),
    warm_start: Literal["predict", "fixed"] = "predict",
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
    progress: bool | str | diffrax.AbstractProgressMeter | None = None,
    throw: bool = True,
) -> QuasiStaticSolution:
    """Integrate a quasi-static model from `t0` to `t1` with diffrax.

    Every evaluation of the ODE vector field solves the mechanical BVP
    `model.mechanics(t, state)` with [`jaxrod.solve_bvp`][] and returns
    `model.rates(t, state, solution)`.

    **Arguments:**

    - `model`: an [`jaxrod.AbstractQuasiStaticModel`][].
    - `state0`: the slow state at `t0` (a pytree of float64 arrays).
    - `t0`, `t1`: the time interval (`t1 > t0`).
    - `saveat`: times in `[t0, t1]` at which to save the state and the equilibrium.
    - `solver`: a diffrax solver; default `diffrax.Tsit5()` (adaptive). `diffrax.Euler()` with a
      constant step `dt0` reproduces the thesis's forward Euler scheme (dt = 0.05).
    - `stepsize_controller`: default `diffrax.PIDController(rtol, atol, dtmin, force_dtmin=False)`
      with `dtmin = 1e-8 (t1 - t0)` for adaptive solvers, `diffrax.ConstantStepSize()` for
      `Euler` (which then needs `dt0`).
    - `dt0`: initial (or constant) step; `None` lets diffrax choose (adaptive only).
    - `rtol`, `atol`: tolerances of the default controller (traced as arrays, so new values
      reuse the compiled integration).
    - `max_steps`: the most ODE steps.
    - `bvp_solver`: the BVP discretisation (default [`jaxrod.LobattoIIIA`][]).
    - `warm_start`: how each BVP solve is started (see below).
    - `adjoint`: diffrax adjoint for reverse-mode gradients (default
      `diffrax.RecursiveCheckpointAdjoint()`; the BVP solves inside are differentiated
      implicitly, and a solve that failed (a rejected trial step, an unreached save time) is
      differentiated at a finite fallback with a zero tangent, so reverse mode stays finite).
    - `progress`: `None`/`False` (none), `True`/`"auto"` (tqdm if installed, else text),
      `"tqdm"`, `"text"`, `"stderr"` or a diffrax progress meter.
    - `throw`: on failure raise a [`jaxrod.SolverError`][] (default) whose `partial` is the
      [`jaxrod.QuasiStaticSolution`][] computed so far; a clean stop (`RESULTS.stopped`) does
      not raise. With `throw=False` (needed under `vmap`) inspect `result` / `successful`
      instead.

    **Warm start.** With `warm_start="predict"` (default) the node values and parameters of the
    equilibrium are carried along in the ODE state as extra components, whose time derivative
    is the exact tangent predicted by the implicit function theorem,
    `dX/dt = -J^{-1} (dF/dstate . rates + dF/dt)` (one extra block-banded factorisation per
    evaluation). The carried values track the equilibrium to the integrator's accuracy, so each
    BVP solve starts within the ODE error of its solution and Newton converges in one or two
    steps even when the state changes a lot (growth by orders of magnitude). This is robust
    where a fixed guess is not: with `warm_start="fixed"` every solve starts from
    `model.guess(t, state)`, which is cheaper per step but only works when that guess is good
    for all states reached. The carried components are a guess only (they enter
    `solve_bvp` through its stop-gradient guess and the prediction is not differentiated), so
    gradients are those of the exact quasi-static trajectory.

    **Failures.** If a BVP solve fails, the vector field returns NaN: an adaptive controller
    rejects the step and shrinks it (so a trial step that was too long recovers); if that
    does not help the default controller stops at `dtmin` (`result = ode_failed`); with a
    constant step the NaN propagates and `result = bvp_failed`. The equilibrium is re-solved at
    every save time and its convergence is part of the result, so a failure is never silent.

    **Returns:** a [`jaxrod.QuasiStaticSolution`][].

    Wrapped in `eqx.filter_jit`: pass numbers as JAX arrays so that new values do not recompile.
    It `vmap`s over model parameters (use `throw=False`).
    """
    if warm_start not in ("predict", "fixed"):
        raise ValueError(f"warm_start must be 'predict' or 'fixed', got {warm_start!r}")
    if solver is None:
        solver = diffrax.Tsit5()
    if not isinstance(solver, diffrax.AbstractSolver):
        raise ValueError(f"solver must be a diffrax solver, got {solver!r}")
    t0f, t1f = jnp.asarray(t0, float), jnp.asarray(t1, float)
    if stepsize_controller is None:
        if isinstance(solver, diffrax.Euler):
            stepsize_controller = diffrax.ConstantStepSize()
        else:
            # Tolerances as arrays: new values do not recompile (floats would be static).
            stepsize_controller = diffrax.PIDController(
                rtol=jnp.asarray(rtol, float), atol=jnp.asarray(atol, float),
                dtmin=1e-8 * (t1f - t0f), force_dtmin=False,
            )
    if isinstance(stepsize_controller, diffrax.ConstantStepSize) and dt0 is None:
        raise ValueError("a constant step size (e.g. with solver=diffrax.Euler()) needs dt0 > 0")
    if dt0 is not None and not isinstance(dt0, jax.core.Tracer) and not float(dt0) > 0:
        raise ValueError(f"dt0 must be positive, got {dt0}")
    meter = _progress(progress)
    saves = jnp.asarray(saveat, float)
    if not is_traced((saves, t0f, t1f)):
        a, b, s_np = float(np.asarray(t0f)), float(np.asarray(t1f)), np.asarray(saves)
        if not b > a:
            raise ValueError(f"evolve: need t1 > t0, got t0 = {a}, t1 = {b}.")
        if np.any(s_np < a) or np.any(s_np > b) or np.any(np.diff(s_np) < 0):
            raise ValueError("evolve: saveat must be non-decreasing times in [t0, t1].")
    if not is_traced((model, state0, t0f)):
        check_inputs(model.check, state0)
        check_inputs(model.mechanics(t0f, state0).check, None)
    res = _evolve(
        model,
        state0,
        t0f,
        t1f,
        saves,
        solver=solver,
        controller=stepsize_controller,
        dt0=None if dt0 is None else jnp.asarray(dt0, float),
        max_steps=int(max_steps),
        bvp_solver=bvp_solver,
        warm_start=warm_start,
        adjoint=adjoint,
        meter=meter,
    )
    if throw:
        failed = (res.result != RESULTS.successful) & (res.result != RESULTS.stopped)
        res = raise_if_failed(res, res.result, where="evolve", failed=failed)
    return res


@cached_jit(store_if=lambda *args, meter, **kwargs: isinstance(meter, diffrax.NoProgressMeter))
def _evolve(
    model, state0, t0, t1, saveat, *, solver, controller, dt0, max_steps, bvp_solver,
    warm_start, adjoint, meter,
):
    guess0 = _stop(model.guess(t0, state0))
    mesh = guess0.mesh
    # No separate initial solve: the carried warm start starts from the guess, and the
    # equilibrium at t0 is solved with those at the save times below (one copy of the BVP
    # solve in the compiled program instead of two).
    predict = warm_start == "predict"

    def current_guess(t, state, zq):
        if predict:
            return Guess(mesh, jax.lax.stop_gradient(zq[0]), jax.lax.stop_gradient(zq[1]))
        g = _stop(model.guess(t, state))
        return Guess(mesh, g.values, g.parameters)

    fallback = (state0, guess0.values, guess0.parameters)

    def equilibrium(t, y, mdl):
        """`(solution, state, ok, factorisation)`: see `_safe_equilibrium` (a failed solve
        gives the finite fallback, flagged by `ok`)."""
        state, zq = y
        return _safe_equilibrium(mdl, bvp_solver, t, state, current_guess(t, state, zq),
                                 fallback)

    @eqx.filter_jit
    def vector_field(t, y, mdl):
        sol, state, ok, fact = equilibrium(t, y, mdl)
        rates = mdl.rates(t, state, sol)
        bad = ~(ok & mdl.admissible(t, state, sol))
        if predict:
            dz, dq = _predictor(mdl, bvp_solver, t, state, rates, sol, fact)
        else:
            dz, dq = jnp.zeros_like(y[1][0]), jnp.zeros_like(y[1][1])
        return _nan_like((rates, (dz, dq)), bad)

    y0 = (state0, (guess0.values, guess0.parameters))
    event = None
    located = model.switch(t0, state0, guess0.values, guess0.parameters) is not None
    if located and model.located_stop(t0, state0, guess0.values, guess0.parameters) is None:
        raise ValueError("a model with `switch` must define `located_stop` too (it may "
                         "return a negative constant)")
    if predict:
        def stop_fn(t, y, args, **kw):
            return _method(args, "terminate", t, y[0], y[1][0])

        event = diffrax.Event(stop_fn)
        if located:
            y_fallback = _stop(y0)

            def finite_y(y):
                # A rejected trial step may carry NaN: evaluate the event functions at the
                # (finite, constant) start instead and report "not crossed" (-1), so that
                # reverse mode never differentiates them at NaN.
                ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v))
                                        for v in jax.tree_util.tree_leaves(y)]))
                return ok, jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), y,
                                                  y_fallback)

            def switch_fn(t, y, args, **kw):
                # On the carried equilibrium (the integrator's dense output between steps).
                ok, y = finite_y(y)
                return jnp.where(ok, _method(args, "switch", t, y[0], y[1][0], y[1][1]), -1.0)

            def release_fn(t, y, args, **kw):
                ok, y = finite_y(y)
                return jnp.where(ok, _method(args, "located_stop", t, y[0], y[1][0], y[1][1]), -1.0)

            # A step that crosses a located event may also end past a stop condition (the
            # formulation is no longer valid there): the located event wins, as diffrax gives
            # a step's events precedence in list order. Listing them first, instead of
            # masking the stop with a second evaluation of the switch, keeps one copy of the
            # switch per place diffrax evaluates the events.
            event = diffrax.Event([switch_fn, release_fn, stop_fn],
                                  optx.Newton(rtol=1e-10, atol=1e-10),
                                  direction=[True, True, None])
    with checks_as_nan():  # the host checked `saveat`: no callback for diffrax's own check
        out = diffrax.diffeqsolve(
            diffrax.ODETerm(vector_field),
            solver,
            t0,
            t1,
            dt0,
            y0,
            args=model,
            saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=saveat), diffrax.SubSaveAt(t1=True)]),
            stepsize_controller=controller,
            adjoint=adjoint,
            max_steps=max_steps,
            throw=False,
            progress_meter=meter,
            event=event,
        )
    t_final = out.ts[1][0]
    final_state, (final_values, final_parameters) = jax.tree_util.tree_map(
        lambda x: x[0], out.ys[1]
    )
    switched = released = jnp.asarray(False)
    if event is not None and located:
        occurred = out.result == diffrax.RESULTS.event_occurred
        switched = out.event_mask[0] & occurred
        released = out.event_mask[1] & occurred
    ts, ys = out.ts[0], out.ys[0]
    valid = jnp.isfinite(ts) & (ts <= t_final)
    # Re-solve the equilibrium at the save times, outside the integrator's loop and one at a
    # time (solving inside a `SaveAt(fn=...)` traces the BVP solve several more times, and a
    # vmapped solve compiles slower, which together more than doubled the compile time).
    states = ys[0]
    # Unreached save times hold non-finite states: solved at the fallback instead (finite, so
    # that reverse mode sees no NaN), then masked with NaN as before.
    ts_safe = jnp.where(valid, ts, t0)

    def save_solve(ty):
        sol, _, ok, _ = equilibrium(ty[0], ty[1], model)
        sol = eqx.tree_at(lambda m: m.result, sol,
                          RESULTS.where(ok | ~sol.successful, sol.result, RESULTS.nonfinite))
        return sol, ok

    ts_all = jnp.concatenate([t0[None], ts_safe])
    ys_all = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), y0, ys)
    mech, solved = jax.lax.map(save_solve, (ts_all, ys_all))
    sol0_ok = solved[0] & mech.successful[0]
    mech, solved = jax.tree_util.tree_map(lambda x: x[1:], (mech, solved))
    admissible = jax.vmap(model.admissible)(ts_safe, _select_finite(states, valid, state0), mech)
    mech = replace_nodes(
        mech, lambda m: (m.values, m.derivatives, m.parameters, m.second_derivatives),
        tuple(map_second(lambda x: _nan_where(x, ~solved), x)
              for x in (mech.values, mech.derivatives, mech.parameters, mech.second_derivatives)),
    )

    def finite_where_valid(x):
        ok = jnp.isfinite(x).reshape(x.shape[0], -1).all(axis=1)
        return jnp.all(ok | ~valid)

    finite = jnp.all(
        jnp.stack([finite_where_valid(x) for x in jax.tree_util.tree_leaves(states)])
    )
    stopped = out.result == diffrax.RESULTS.event_occurred
    ode_ok = (out.result == diffrax.RESULTS.successful) | stopped
    bvp_ok = jnp.all((mech.successful & admissible) | ~valid) & sol0_ok & finite
    result = RESULTS.where(ode_ok, RESULTS.successful, RESULTS.ode_failed)
    result = RESULTS.where(stopped, RESULTS.stopped, result)
    result = RESULTS.where(ode_ok & ~bvp_ok, RESULTS.bvp_failed, result)
    states = jax.tree_util.tree_map(
        lambda x, m: jnp.where(m, x, jnp.nan), states, _broadcast_leading(valid, states)
    )
    return QuasiStaticSolution(
        ts=ts,
        states=states,
        mechanics=mech,
        result=result,
        ode_result=out.result,
        num_steps=out.stats["num_steps"],
        num_accepted_steps=out.stats["num_accepted_steps"],
        num_rejected_steps=out.stats["num_rejected_steps"],
        t_final=t_final,
        switched=switched,
        located_stop=released,
        final_state=final_state,
        final_values=final_values,
        final_parameters=final_parameters,
    )


@eqx.filter_jit
def _method(model, name, *args):
    """`getattr(model, name)(*args)` as a nested `jit`: diffrax traces an event function
    several times (at every step's end, in the root find, under its tangent); the nested
    call traces the model's function once per structure and reuses the jaxpr (XLA inlines
    it, so the program is the same)."""
    return getattr(model, name)(*args)


def _nan_where(x, mask):
    """NaN in the entries (leading axis) where `mask`."""
    return jnp.where(_broadcast_leading(mask, x), jnp.nan, x)


def first_valid(tree, valid):
    """`tree` (leading axis: save times) with the entries where `~valid` replaced by the first
    valid one (constant): finite inputs for functions of a run's saved states and equilibria
    that are differentiated (a zero cotangent times a derivative taken at NaN is NaN)."""
    i = jnp.argmax(valid)
    return _select_finite(tree, valid, jax.tree_util.tree_map(lambda x: x[i], tree))


def _select_finite(tree, valid, fallback):
    """`tree` (leading axis: saves) with the entries where `~valid` replaced by `fallback`
    (constant)."""
    return jax.tree_util.tree_map(
        jnp.where, _broadcast_leading(valid, tree), tree, _stop(fallback)
    )


def _broadcast_leading(mask, tree):
    """`mask (saves,)` broadcast against each leaf of `tree` (leading axis: saves)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.reshape(mask, mask.shape + (1,) * (x.ndim - 1)), tree
    )
