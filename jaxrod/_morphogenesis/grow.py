"""The Chapter 3 morphogenesis driver [`jaxrod.grow`][] and its result (thesis Section 3.3)."""

import diffrax
import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float
from .._evolution.quasistatic import QuasiStaticSolution, evolve
from .._misc import as_float as _f, concrete_float as _concrete_float
from .._results import RESULTS, SolverError, is_traced, message
from .measures import MorphoMeasures, morpho_series
from .rod import GrowingRod2D, MorphoState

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


class GrowResult(eqx.Module):
    """Output of [`jaxrod.grow`][].

    - `ts`: the save times; `states`: [`jaxrod.MorphoState`][] with a time axis;
    - `measures`: time series of [`jaxrod.MorphoMeasures`][] (NaN after `t_final`);
    - `evolution`: the [`jaxrod.QuasiStaticSolution`][] (`evolution.mechanics` are the
      equilibria);
    - `result`, `t_final`, `valid` (save times reached), `successful` (ran to `t1`),
      `stopped` (stopped cleanly before self-contact).
    """

    ts: Float[Array, " saves"]
    states: MorphoState
    measures: MorphoMeasures
    evolution: QuasiStaticSolution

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
    evo = evolve(model, state0, t0, t1, saveat=saves, solver=solver, rtol=rtol, atol=atol,
                 dt0=dt0, max_steps=max_steps, adjoint=adjoint, progress=progress,
                 throw=False, stepsize_controller=controller)
    out = GrowResult(ts=evo.ts, states=evo.states, measures=morpho_series(model, evo),
                     evolution=evo)
    if throw:
        failed = (evo.result != RESULTS.successful) & (evo.result != RESULTS.stopped)
        if is_traced((evo.result, failed)):  # inside the user's jit/grad/vmap: a runtime error
            return evo.result.error_if(out, failed)
        if bool(failed):
            reason = message(evo.result)
            raise MorphogenesisError(
                f"grow: the run failed at t = {float(evo.t_final):.6g} (of t1 = {ft1}): "
                f"{reason} The trajectory computed so far is in this error's `.result` (save "
                f"times up to t_final are valid).",
                out,
            )
    return out
