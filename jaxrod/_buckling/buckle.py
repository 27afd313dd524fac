"""Buckled (post-critical) solutions of the Chapter 2 rod."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.problem import FreeParameter, InteriorSplit
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._cache import cached_jit
from .._results import RESULTS, SolverError, check_inputs, is_traced, raise_if_failed
from .critical import CriticalGrowth, numerical_critical_growth
from .rod import AbstractPlanarRod, Y


def _deflection_condition(model, za, zb, q, args):
    # In the split problem zb[:n] is the state at the split point; args is the amplitude.
    return zb[Y] - args


def _split_growth(split):
    return split.model.growth


def amplitude_problem(rod: AbstractPlanarRod, at) -> FreeParameter:
    """The rod with its net growth free and the deflection prescribed at `u = at`.

    Solve it with `args = A` (the prescribed `y(at * L0)`) to get the growth at which the rod
    has that deflection: the "prescribe an amplitude, solve for gamma" formulation, which passes
    folds in `gamma` that a fixed-growth solve cannot. Guesses live on the split domain (see
    [`jaxrod.InteriorSplit`][]); the unknown parameter is `gamma0`.
    """
    return FreeParameter(InteriorSplit(rod, jnp.asarray(at, float)), _split_growth,
                         _deflection_condition)


def solve_for_growth(
    rod: AbstractPlanarRod,
    amplitude,
    guess: Solution,
    *,
    at,
    solver: AbstractBVPSolver = LobattoIIIA(),
    throw: bool = True,
) -> Solution:
    """Solve for the net growth at which the rod's deflection at `S0 = at * L0` equals `amplitude`.

    `guess` is a solution (or [`jaxrod.Guess`][]) on the whole rod whose `parameters` hold the
    growth guess `[gamma0]`; the mesh is split at `at` internally. Returns a [`jaxrod.Solution`][]
    on the whole rod with `parameters = [gamma0]`. Differentiable with respect to the rod
    parameters and the amplitude. `throw` as for [`jaxrod.solve_bvp`][].
    """
    if not is_traced(rod):
        check_inputs(rod.check, None)
    sol = _solve_for_growth(rod, amplitude, guess, at, solver)
    if throw:
        sol = raise_if_failed(sol, sol.result, where="solve_for_growth")
    return sol


@cached_jit
def _solve_for_growth(rod, amplitude, guess, at, solver):
    problem = amplitude_problem(rod, at)
    split = problem.model
    half = jnp.linspace(0.0, 1.0, guess.mesh.shape[0] // 2 + 1)
    values = split.split_values(
        lambda u: _interp(guess.mesh, guess.values, u), half
    )
    sol = solve_bvp(problem, solver, Guess(half, values, guess.parameters[:1]), amplitude,
                    throw=False)
    return split.unsplit(sol)


def _interp(mesh, values, u):
    return jax.vmap(lambda col: jnp.interp(u, mesh, col), in_axes=1)(values)


class BuckledBranch(eqx.Module):
    """Solutions along the primary buckled branch, from the amplitude stepping of
    [`jaxrod.solve_buckled`][]: `growth[i]` and `amplitude[i]` (deflection at the split point)
    for each solution `solutions[i]`."""

    growth: np.ndarray
    amplitude: np.ndarray
    solutions: list


def solve_buckled(
    rod: AbstractPlanarRod,
    *,
    direction: int = 1,
    critical: CriticalGrowth | None = None,
    num_intervals: int = 200,
    solver: AbstractBVPSolver = LobattoIIIA(),
    max_amplitude: float | None = None,
    max_solves: int = 200,
    return_branch: bool = False,
):
    """The buckled state of the rod at its growth `rod.growth`, on the primary branch.

    Starting from the critical growth and mode (computed by
    [`jaxrod.numerical_critical_growth`][] unless `critical` is given), the deflection at the
    mode's peak is stepped up (each step solved with the growth free, see
    [`jaxrod.solve_for_growth`][], with a secant predictor and adaptive steps) until the branch
    passes `rod.growth`; the solution at exactly `rod.growth` is then found by a fixed-growth
    solve from the interpolated neighbours. `direction = +1` or `-1` picks the sign of the
    deflection at the mode's peak.

    **Returns:** a [`jaxrod.Solution`][] at `rod.growth` (and the [`jaxrod.BuckledBranch`][]
    stepped along if `return_branch`).

    Raises `ValueError` if `rod.growth` is below the critical growth (the flat state is the
    solution there; subcritical branches below `gamma*` need continuation, not this driver),
    and a [`jaxrod.SolverError`][] if the stepping cannot reach `rod.growth`, keeping what it had
    (its `partial` is the [`jaxrod.BuckledBranch`][] stepped along; `result` says why it ended:
    `max_points` for `max_solves`, `step_collapsed`, or `measure_exceeded` for
    `max_amplitude`).
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}.")
    target = float(rod.growth)
    if critical is None:
        critical = numerical_critical_growth(rod, num_intervals=num_intervals, solver=solver)
    gstar = float(critical.growth)
    if not target > gstar:
        raise ValueError(
            f"growth = {target} is not above the critical growth gamma* = {gstar:.8g}: the flat "
            "rod is the primary solution there (use jaxrod continuation for subcritical "
            "branches)."
        )
    at = float(critical.mode.mesh[critical.peak()])
    length = float(rod.length)
    if max_amplitude is None:
        max_amplitude = length
    base = np.asarray(critical.flat.values)

    def first_guess(a):
        return critical.guess(direction * a)

    growths, amps, sols = [], [], []
    step = 0.02 * max(1.0, length / 20)
    amp = step
    guess = first_guess(amp)
    solves = 0
    while solves < max_solves:
        solves += 1
        sol = solve_for_growth(
            rod, jnp.asarray(direction * amp), guess, at=jnp.asarray(at), solver=solver, throw=False
        )
        if bool(sol.successful):
            growths.append(float(sol.parameters[0]))
            amps.append(amp)
            sols.append(sol)
            if growths[-1] >= target:
                break
            if amp >= max_amplitude:
                break
            step = step * (1.5 if int(sol.num_steps) <= 4 else 1.0)
            prev = sols[-2] if len(sols) > 1 else None
            amp_next = min(amp + step, max_amplitude)
            if prev is None:
                guess = _scaled(sol, amp_next / amp, base)
            else:
                w = (amp_next - amps[-2]) / (amps[-1] - amps[-2])
                guess = _blend(prev, sol, w)
            amp = amp_next
        else:
            step *= 0.5
            if step < 1e-6 * length:
                break
            amp = (amps[-1] if amps else 0.0) + step
            guess = first_guess(amp) if not sols else _blend_to(sols, amps, amp, base)
    branch = BuckledBranch(np.asarray(growths), np.asarray(amps), sols)
    if not growths or growths[-1] < target:
        reached = f"{growths[-1]:.6g}" if growths else "none"
        if solves >= max_solves:
            why = RESULTS.max_points
        elif amps and amps[-1] >= max_amplitude:
            why = RESULTS.measure_exceeded
        else:
            why = RESULTS.step_collapsed
        raise SolverError(
            f"solve_buckled could not reach growth = {target} along the primary branch (reached "
            f"{reached} after {solves} solves, amplitude {amps[-1] if amps else 0.0:.4g}). The "
            "branch may fold back or the amplitude bound max_amplitude was hit; use a "
            "continuation, a finer mesh or a larger max_solves.",
            result=why,
            partial=branch,
        )
    # Interpolate between the bracketing solutions in growth, then fix the growth.
    if len(sols) > 1:
        g0, g1 = growths[-2], growths[-1]
        w = (target - g0) / (g1 - g0) if g1 != g0 else 1.0
        guess = _blend(sols[-2], sols[-1], w)
    else:
        guess = sols[-1]
    guess = Guess(guess.mesh, guess.values)
    final = solve_bvp(rod, solver, guess)
    return (final, branch) if return_branch else final


def _blend(s0, s1, w):
    # One compiled program (its weight an array, so every weight shares it) instead of one
    # compilation per eager operation.
    return _blend_jit(s0, s1, np.asarray(w, dtype=np.float64))


@cached_jit
def _blend_jit(s0, s1, w):
    values = (1 - w) * s0.values + w * s1.values
    params = (1 - w) * s0.parameters + w * s1.parameters
    return Guess(s1.mesh, values, params)


def _scaled(sol, factor, base):
    mesh = np.asarray(sol.mesh)
    base = np.stack(
        [np.interp(mesh, np.linspace(0.0, 1.0, base.shape[0]), col) for col in base.T], axis=1
    )
    values = base + factor * (np.asarray(sol.values) - base)
    return Guess(sol.mesh, values, sol.parameters)


def _blend_to(sols, amps, amp, base):
    if len(sols) == 1:
        return _scaled(sols[-1], amp / amps[-1], base)
    w = (amp - amps[-2]) / (amps[-1] - amps[-2])
    return _blend(sols[-2], sols[-1], w)
