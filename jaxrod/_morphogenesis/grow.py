"""The Chapter 3 morphogenesis driver [`jaxrod.grow`][] and its result (thesis Section 3.3)."""

import copy

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.solution import Guess
from .._bvp.solve import solve_bvp
from .._custom_types import Array, ArrayLike, Float
from .._evolution.quasistatic import QuasiStaticSolution, evolve, first_valid
from .._misc import as_float as _f, concrete_float as _concrete_float
from .._results import RESULTS, SolverError, is_traced, message
from .contact import AREA, CONTACT_PHASES, POINT, REGION, reblock
from .measures import MorphoMeasures, morpho_series
from .rod import CONTACT_STOPS, GrowingRod2D, MorphoState

__all__ = ["GrowResult", "MorphogenesisError", "grow"]


class MorphogenesisError(SolverError):
    """Raised by [`jaxrod.grow`][] (with `throw=True`) when a run fails: a
    [`jaxrod.SolverError`][] whose `partial` is the [`jaxrod.GrowResult`][] computed so far
    (valid up to `partial.t_final`).

    For backwards compatibility `.result` is that [`jaxrod.GrowResult`][] too (not the
    [`jaxrod.RESULTS`][] code, as for other `SolverError`s): the code is `.partial.result`
    (also `.code`).
    """

    def __init__(self, message: str, result: "GrowResult"):
        super().__init__(message, result=result.result, partial=result)
        self.code = result.result
        self.result = result


class ContactSeries(eqx.Module):
    """Contact outputs of a [`jaxrod.grow`][] run with contact, per save time (NaN where not
    reached; the contact quantities are NaN before first contact).

    - `phase`: 0 free, 1 point contact, 2 region contact (`CONTACT_PHASES`);
    - `contact_point`: `S_c` (point) or `S1` (region); `contact_end`: `S_c` or `S2`;
    - `contact_force`: `lambda_c`, the jump of `n_x` at `S_c` (B.9), or at `S1` on a region
      (B.16); `contact_force_end`: the jump at `S2` (B.17; 0 for point contact); compressive
      forces are `>= 0`;
    - `region_force`: the distributed contact force `lambda(S0)` (B.15) at 9 points evenly
      spread over the region `[S1, S2]` (0 outside region contact);
    - `area_multiplier`: `lambda_A` of (B.24)-(B.25) (0 unless `contact="area"`);
    - `enclosed_area`: `A = -2 int_{S_c}^{1/2} y x' dS0` (3.33), `S_c -> S2` on a region.
    """

    phase: Float[Array, " saves"]
    contact_point: Float[Array, " saves"]
    contact_end: Float[Array, " saves"]
    contact_force: Float[Array, " saves"]
    contact_force_end: Float[Array, " saves"]
    region_force: Float[Array, "saves 9"]
    area_multiplier: Float[Array, " saves"]
    enclosed_area: Float[Array, " saves"]


class GrowResult(eqx.Module):
    """Output of [`jaxrod.grow`][].

    - `ts`: the save times; `states`: [`jaxrod.MorphoState`][] with a time axis;
    - `measures`: time series of [`jaxrod.MorphoMeasures`][] (NaN after `t_final`);
    - `evolution`: the [`jaxrod.QuasiStaticSolution`][] (`evolution.mechanics` are the
      equilibria; with `symmetric`, on the half domain: map them with `model.shape`). With
      contact it joins the phases' evolutions: each save time comes from the phase that
      covers it;
    - `result`, `t_final`, `valid` (save times reached), `successful` (ran to `t1`),
      `stopped` (stopped cleanly: before self-contact without a contact model, or for the
      reason in `stop_reason`);
    - with contact: `contact` ([`jaxrod.ContactSeries`][]), `t_contact` (first point
      contact, located), `t_region_contact` (the switch to region contact, where `m(S_c) = 0`;
      NaN if not reached), `phase_models` (the model of each phase run, with its
      `phase`, `area_target`), `switches` (per switch: the time and the whole-domain
      equilibria there in the old and in the new formulation, a continuity check) and
      `stop_reason` (a string, `""` if the run reached `t1`).
    """

    ts: Float[Array, " saves"]
    states: MorphoState
    measures: MorphoMeasures
    evolution: QuasiStaticSolution
    contact: ContactSeries | None = None
    t_contact: Float[Array, ""] | None = None
    t_region_contact: Float[Array, ""] | None = None
    phase_models: tuple = ()
    switches: tuple = ()
    stop_reason: str = eqx.field(static=True, default="")

    @property
    def successful(self):
        return self.evolution.successful

    @property
    def result(self):
        return self.evolution.result

    @property
    def stopped(self):
        return self.evolution.result == RESULTS.stopped

    @property
    def t_final(self):
        return self.evolution.t_final

    @property
    def valid(self):
        return self.evolution.valid


def grow(
    model: GrowingRod2D,
    t1: ArrayLike,
    saveat_times: Float[ArrayLike, " saves"],
    *,
    t0: ArrayLike = 0.01,
    state0: MorphoState | None = None,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    dt0: float | None = None,
    max_steps: int = 4096,
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
    progress=None,
    throw: bool = True,
    max_phase: int = 2,
) -> GrowResult:
    """Grow the Chapter 3 rod from `t0` to `t1` with [`jaxrod.evolve`][].

    **Arguments:**

    - `model`: a [`jaxrod.GrowingRod2D`][].
    - `t1`: final time (`> t0`); `saveat_times`: 1-D times in `[t0, t1]`.
    - `t0`: start time (default 0.01: at `t = 0`, `gamma = 1`, the rod exactly spans the gap
      and the buckled branch starts there, so the evolution starts just after it).
    - `state0`: the slow state at `t0` (default `model.initial_state(t0)`). To continue a run,
      pass its last state and set `model.start` to its last equilibrium.
    - `solver`: a diffrax solver (default `Tsit5`, adaptive; `diffrax.Euler()` with `dt0` is
      the thesis's fixed-step forward Euler).
    - `rtol`, `atol`, `dt0`, `max_steps`, `adjoint`, `progress`: passed to `evolve`.
      If `model.growth.jump_times()` is not `None` (e.g. `UniformGrowth(stop=T)`), the
      adaptive controller is given those `jump_ts`.
    - `throw`: on failure raise a [`jaxrod.MorphogenesisError`][] that says when and why and
      carries the trajectory computed so far (`.partial`, also `.result`); with `throw=False`
      (needed under `vmap`/`grad`) inspect `result`. A clean stop before self-contact never raises.

    - `max_phase`: with contact, the last contact phase to enter (0 free, 1 point, 2 region;
      default 2). A concrete run decides the switches from the located events; under `grad`
      / `jit` (traced values) every switch up to `max_phase` is assumed to happen, so check
      with a concrete run first.

    **Contact.** With `model.contact != "none"` the run is a sequence of phases (free, point
    contact, region contact), each an [`jaxrod.evolve`][] run of the same compiled
    simulation that stops at a located event (the neck reaches the gap; `m(S_c) = 0`); the
    mechanics are re-solved in the next formulation at the event time from the previous
    equilibrium, and the slow state carries over unchanged. The contact outputs are in
    `result.contact`, the switch times in `t_contact` / `t_region_contact`. A run that cannot
    continue (self-contact away from the axis, a tensile contact force, region contact with
    curvature relaxation `chi > 0`, a failed solve) stops cleanly with `stop_reason` and keeps
    everything computed before.

    **Returns:** a [`jaxrod.GrowResult`][]. Differentiable with respect to the model's array
    fields (e.g. `rho`, `nu`, `k`, `chi`, `sigma_w`); pass them as JAX arrays.
    """
    if not isinstance(model, GrowingRod2D):
        raise ValueError(f"model must be a GrowingRod2D, got {type(model).__name__}")
    saves = _f(saveat_times)
    if saves.ndim != 1 or saves.shape[0] < 1:
        raise ValueError(f"saveat_times must be a 1-D array of times, got shape {saves.shape}")
    ft0, ft1 = _concrete_float(t0), _concrete_float(t1)
    if ft0 is not None and ft1 is not None and not ft1 > ft0:
        raise ValueError(f"need t1 > t0, got t0 = {ft0}, t1 = {ft1}")
    if state0 is None:
        state0 = model.initial_state(t0)
    if model.symmetric and model.contact != "none":
        return _grow_contact(model, t1, saves, t0=t0, state0=state0, solver=solver, rtol=rtol,
                             atol=atol, dt0=dt0, max_steps=max_steps, adjoint=adjoint,
                             progress=progress, throw=throw, max_phase=max_phase)
    evo = _evolve_phase(model, state0, t0, t1, saves, solver=solver, rtol=rtol, atol=atol,
                        dt0=dt0, max_steps=max_steps, adjoint=adjoint, progress=progress)
    out = GrowResult(ts=evo.ts, states=evo.states, measures=morpho_series(model, evo),
                     evolution=evo)
    return _finish(out, evo, ft1, throw)


def _evolve_phase(model, state0, t0, t1, saves, *, solver, rtol, atol, dt0, max_steps, adjoint,
                  progress):
    controller = None
    if not isinstance(solver, diffrax.Euler):
        # Step exactly to the growth law's jumps (an adaptive step across one fails at tight
        # tolerances); otherwise the same controller as `evolve`'s default. Without jumps a
        # dummy one after t1 keeps the controller's structure, so runs with and without a
        # growth arrest share one compiled simulation.
        span = _f(t1) - _f(t0)
        jumps = model.growth.jump_times()
        jumps = jnp.reshape(_f(t1) + span + 1.0, (1,)) if jumps is None else _f(jumps)
        controller = diffrax.PIDController(rtol=_f(rtol), atol=_f(atol), dtmin=1e-8 * span,
                                           force_dtmin=False, jump_ts=jumps)
    model, state0, t0, t1, saves, controller = _committed(
        (model, state0, _f(t0), _f(t1), saves, controller))
    return evolve(model, state0, t0, t1, saveat=saves, solver=solver, rtol=rtol, atol=atol,
                  dt0=dt0, max_steps=max_steps, adjoint=adjoint, progress=progress,
                  throw=False, stepsize_controller=controller)


def _finish(out, evo, ft1, throw, reason=""):
    if throw:
        failed = (evo.result != RESULTS.successful) & (evo.result != RESULTS.stopped)
        if is_traced((evo.result, failed)):  # inside the user's jit/grad/vmap: a runtime error
            return evo.result.error_if(out, failed)
        if bool(failed):
            reason = reason or message(evo.result)
            raise MorphogenesisError(
                f"grow: the run failed at t = {float(evo.t_final):.6g} (of t1 = {ft1}): "
                f"{reason} The trajectory computed so far is in this error's `.result` (save "
                f"times up to t_final are valid).",
                out,
            )
    return out


def _concrete(x, default):
    """`bool(x)`, or `default` under the user's `jit`/`grad`/`vmap` (traced)."""
    return default if is_traced(x) else bool(x)


@eqx.filter_jit
def _contact_series(model, evo):
    """[`jaxrod.ContactSeries`][] of one phase's run."""

    def one(state, sol):
        mech = model.mechanics(0.0, state)
        lam1, lam2 = mech.contact_forces(sol)
        dist = mech.distributed_force(sol, jnp.linspace(0.0, 1.0, 9))
        contact = model.phase > 0.5
        nan = jnp.nan
        return ContactSeries(
            phase=model.phase + 0.0 * lam1,
            contact_point=jnp.where(contact, sol.parameters[0], nan),
            contact_end=jnp.where(contact, sol.parameters[1], nan),
            contact_force=jnp.where(contact, lam1, nan),
            contact_force_end=jnp.where(contact, lam2, nan),
            region_force=dist,
            area_multiplier=sol.parameters[2],
            enclosed_area=jnp.where(contact, sol.values[-1, AREA], nan),
        )

    out = jax.vmap(one)(*first_valid((evo.states, evo.mechanics), evo.valid))
    return jax.tree_util.tree_map(
        lambda x: jnp.where(jnp.reshape(evo.valid, (-1,) + (1,) * (x.ndim - 1)), x, jnp.nan), out
    )


@eqx.filter_jit
def _switch(current, t_sw, state, values, parameters, to_region, area):
    """The hand-over at a located switch (one compiled program, not dozens of eager
    operations): the equilibrium at `t_sw` in the old formulation, re-cut at the contact point
    ([`reblock`][jaxrod._morphogenesis.contact.reblock]) and solved in the new one. Returns the
    next phase's model (started from that solution) and both solutions on the whole domain.

    The kind of switch is data: `to_region` (point -> region, else free -> point) and `area`
    (hold the enclosed area from first contact) are `0.0`/`1.0` arrays, so every switch of
    every run is one compiled program (both hand-overs are computed, one is selected)."""
    mesh = current.mesh
    region = to_region > 0.5
    mech = current.mechanics(t_sw, state)
    sol = solve_bvp(mech, LobattoIIIA(), Guess(mesh, values, parameters), throw=False)
    neck, _ = mech.neck(sol)
    sc = jnp.where(region, sol.parameters[0], neck)
    lam_a = jnp.where(region, sol.parameters[2], _f(0.0))
    # (strongly typed constants: a weakly typed field would make the next phase's simulation
    # a second compiled program)
    nxt = eqx.tree_at(lambda m: (m.phase, m.area_on), current,
                      (jnp.where(region, _f(2.0), _f(1.0)),
                       jnp.where(region, current.area_on, _f(0.0))))
    guess = reblock(mech, sol, sc, sc, lam_a, jnp.where(region, REGION, POINT))
    after = solve_bvp(nxt.mechanics(t_sw, state), LobattoIIIA(), guess, throw=False)
    nxt = eqx.tree_at(lambda m: (m.area_on, m.area_target), nxt,
                      (jnp.where(region, nxt.area_on, area),
                       jnp.where(region, nxt.area_target, after.values[-1, AREA])))
    full_after = nxt.mechanics(t_sw, state).full_solution(after)
    nxt = eqx.tree_at(lambda m: m.start, nxt, Guess(mesh, after.values, after.parameters))
    return nxt, mech.full_solution(sol), full_after


@eqx.filter_jit
def _select(mask, new, old):
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(jnp.reshape(mask, mask.shape + (1,) * (a.ndim - 1)), a, b)
        if eqx.is_array(a) and a.ndim >= 1 and a.shape[:1] == mask.shape else a,
        new, old,
    )


def _traced_zero(tree):
    """`0` depending on every traced inexact leaf of `tree` (`None` if none is traced)."""
    leaves = [x for x in jax.tree_util.tree_leaves(tree)
              if isinstance(x, jax.core.Tracer) and eqx.is_inexact_array(x)]
    if not leaves:
        return None
    return 0.0 * sum(jnp.sum(jnp.where(jnp.isfinite(x), x, 0.0)) for x in leaves)


def _committed(tree):
    """The array leaves committed to one device (tracers too: their values). `jit` keys its
    cache on whether an argument is committed, and a phase's inputs are a mix: the first
    phase's come from the automatic guess and the caller (uncommitted), the later ones' from
    the switch solves and the previous phase (committed), so without this a contact run
    compiled its simulation once per phase (and under `grad` its forward pass)."""
    leaves = jax.tree_util.tree_leaves(tree)
    concrete = [x for x in leaves
                if isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)]
    device = next(iter(concrete[0].devices())) if concrete else jax.devices()[0]

    def one(x):
        if isinstance(x, jax.Array):  # concrete arrays and tracers
            return jax.device_put(x, device)
        return x

    return jax.tree_util.tree_map(one, tree)


def _tie(tree, zero):
    """`tree` with `zero` (from `_traced_zero`) added to every inexact array leaf: under the
    user's `grad` / `vmap` every phase's `evolve` then sees the same traced inputs (the start
    time, the slow state, the carried equilibrium, the area target), so the phases share one
    traced and compiled simulation (the first phase's would otherwise be untraced where the
    later ones, which start from located events, are traced: a second compilation)."""
    if zero is None:
        return tree
    return jax.tree_util.tree_map(
        lambda x: x + zero.astype(x.dtype) if eqx.is_inexact_array(x) else x, tree)


def _grow_contact(model, t1, saves, *, t0, state0, solver, rtol, atol, dt0, max_steps,
                  adjoint, progress, throw, max_phase):
    ft1 = _concrete_float(t1)
    t0, t1 = _f(t0), _f(t1)
    start = model.guess(t0, state0) if model.start is None else model.start
    mesh = model.mesh
    contact = model.contact
    # Inside the simulation only `area_on` tells "area" from "point": one compiled run serves
    # both.
    model = copy.copy(model)
    object.__setattr__(model, "contact", "point")
    model = eqx.tree_at(lambda m: (m.phase, m.area_on, m.area_target, m.start), model,
                        (_f(0.0), _f(0.0), _f(0.0), Guess(mesh, start.values, start.parameters)),
                        is_leaf=lambda x: x is None)
    kw = dict(solver=solver, rtol=rtol, atol=atol, dt0=dt0, max_steps=max_steps,
              adjoint=adjoint, progress=progress)
    zero = _traced_zero((model, state0, t0))
    runs = []  # (model, evolution, t_start)
    switches = []
    t_start, state, current = t0, state0, model
    t_contact = t_region = _f(jnp.nan)
    reason = ""
    for phase in range(3):
        if progress:
            import sys

            print(f"grow: {CONTACT_PHASES[phase]} phase from t = {float(t_start):.4g}",
                  file=sys.stderr, flush=True)
        t_start, state = _tie((t_start, state), zero)
        current = eqx.tree_at(lambda m: (m.start, m.area_target), current,
                              _tie((current.start, current.area_target), zero))
        evo = _evolve_phase(current, state, t_start, t1, jnp.clip(saves, t_start, t1), **kw)
        runs.append((current, evo, t_start))
        switched = _concrete(evo.switched, phase < max_phase)
        if switched and phase == 0:
            t_contact = evo.t_final
        if switched and phase == 1:
            t_region = evo.t_final
        if not switched or phase >= max_phase:
            if switched:
                reason = (f"stopped at the located switch to {CONTACT_PHASES[phase + 1]} "
                          f"contact (max_phase = {max_phase})")
            elif _concrete(evo.located_stop, False):
                reason = CONTACT_STOPS[3 if phase == 1 else 4]
            elif _concrete(evo.result == RESULTS.stopped, False):
                code = int(current.contact_status(evo.final_state, evo.final_values))
                reason = CONTACT_STOPS[code] or message(evo.result)
            elif not _concrete(evo.successful, True):
                reason = message(evo.result)
            break
        if phase == 1 and (_concrete_float(model.chi) is None
                           or _concrete_float(model.chi) != 0.0):
            reason = ("region contact with curvature relaxation (chi > 0) is not modelled: "
                      "the run stops at the switch to region contact")
            break
        t_sw = evo.t_final
        nxt, before, after = _switch(current, t_sw, evo.final_state, evo.final_values,
                                     evo.final_parameters, _f(1.0 if phase == 1 else 0.0),
                                     _f(1.0 if contact == "area" else 0.0))
        switches.append((t_sw, before, after))
        t_start, state, current = t_sw, evo.final_state, nxt
    # Join the phases: each save time from the phase run that covers it.
    ts = _f(saves)
    model0, evo, _ = runs[0]
    states, mech, series = evo.states, evo.mechanics, _contact_series(model0, evo)
    measures = morpho_series(model0, evo)
    for mdl, ev, ta in runs[1:]:
        mask = ts > ta
        states = _select(mask, ev.states, states)
        mech = _select(mask, ev.mechanics, mech)
        series = _select(mask, _contact_series(mdl, ev), series)
        measures = _select(mask, morpho_series(mdl, ev), measures)
    last = runs[-1][1]
    steps = sum(r[1].num_steps for r in runs)
    joined = eqx.tree_at(
        lambda e: (e.ts, e.states, e.mechanics, e.num_steps), last, (ts, states, mech, steps)
    )
    valid = joined.valid
    if zero is not None:
        # Under `grad`: every output of every phase's `evolve` then gets a cotangent (zero for
        # those the measures do not need), so the phases' backward passes are one program.
        # (The last phase's final state would otherwise get none where the earlier phases'
        # get one from the phase after: a second backward compilation.)
        dep = _traced_zero(tuple(r[1] for r in runs))
        measures, series = _tie((measures, series), dep)
    measures = jax.tree_util.tree_map(lambda x: jnp.where(valid, x, jnp.nan), measures)
    out = GrowResult(ts=ts, states=states, measures=measures, evolution=joined, contact=series,
                     t_contact=t_contact, t_region_contact=t_region,
                     phase_models=tuple(r[0] for r in runs), switches=tuple(switches),
                     stop_reason=reason)
    return _finish(out, last, ft1, throw, reason)
