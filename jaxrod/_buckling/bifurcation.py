"""Bifurcation diagrams of the growing rod: branch switching at gamma*, both buckled branches,
stability along them (thesis Figs. 2.1, 2.2)."""

import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._continuation.arclength import (
    Branch,
    SpecialPoint,
    continue_branch,
    switch_at_branch_point,
)
from .buckle import solve_for_growth
from .critical import CriticalGrowth, numerical_critical_growth
from .dynamic_stability import dynamic_stability
from .measures import max_deflection, shape
from .normal_form import NormalForm, normal_form
from .rod import AbstractPlanarRod, Y


def _growth_field(rod):
    return rod.growth


def _amplitude(sol):
    return float(max_deflection(sol))


_shape = eqx.filter_jit(shape)


def switch_branch(
    rod: AbstractPlanarRod,
    normal: NormalForm | SpecialPoint,
    *,
    direction: int = 1,
    amplitude: float | None = None,
    solver: AbstractBVPSolver = LobattoIIIA(),
) -> tuple[Solution, float]:
    """Switch onto a buckled branch: from the flat state at `gamma*` (given its
    [`jaxrod.NormalForm`][]), or from a branch at one of its located branch points (given the
    [`jaxrod.SpecialPoint`][], e.g. `branch.branch_point_list[0]`).

    At `gamma*` the normal-form point at signed amplitude `a = direction * amplitude` (default
    0.05; [`jaxrod.NormalForm.predict`][]: `z0 + a phi + a^2 w2 + a^3 w3` at
    `gamma* + gamma2 a^2`) is corrected with the deflection at the mode's peak held fixed and
    the growth free ([`jaxrod.solve_for_growth`][]), so the corrector can neither fall back onto
    the flat state nor jump to the mirror branch; the point is then re-solved at that growth on
    the mode's mesh (uniform: symmetric about the middle of the rod, so that the discrete rod
    keeps the reflection symmetry of (2.9)-(2.13) and a symmetric branch stays symmetric).
    `direction = +1` is the branch with a positive deflection at the mode's peak, `-1` its mirror
    image (`y -> -y`).

    At a secondary branch point the step is taken along the null vector of the bordered
    Jacobian orthogonal to the traced branch ([`jaxrod.switch_at_branch_point`][], amplitude
    default 0.1 in the arclength metric); `direction = +1` and `-1` give the two halves of the
    new branch through the point. [`jaxrod.secondary_branch`][] continues it.

    **Returns:** `(solution, growth)`: a converged [`jaxrod.Solution`][] of
    `rod.with_growth(growth)` on the chosen branch, ready for [`jaxrod.continue_branch`][].
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}.")
    if isinstance(normal, SpecialPoint):
        amplitude = 0.1 if amplitude is None else amplitude
        sol, growth, _ = switch_at_branch_point(
            rod.with_growth(jnp.asarray(normal.parameter)), _growth_field, normal,
            direction=direction, amplitude=amplitude, solver=solver)
        return sol, growth
    amplitude = 0.05 if amplitude is None else amplitude
    if not amplitude > 0:
        raise ValueError(f"amplitude must be > 0, got {amplitude!r}.")
    a = jnp.asarray(direction * float(amplitude))
    i = int(np.argmax(np.abs(np.asarray(normal.mode.values[:, Y]))))
    i = min(max(i, 1), normal.mode.mesh.shape[0] - 2)
    guess = normal.predict(a)
    # The deflection is prescribed at the predictor's own value at the peak node (the
    # higher-order terms move it slightly off `a`).
    sol = solve_for_growth(rod, guess.values[i, Y], guess, at=normal.mode.mesh[i], solver=solver)
    growth = float(sol.parameters[0])
    # Re-solved at that growth on the mode's own mesh, not on `solve_for_growth`'s mesh split at
    # the peak: that mesh is not symmetric about the middle of the rod, so on it the discrete
    # problem lacks the rod's reflection symmetry, its symmetry-breaking branch points are
    # unfolded into near-crossings and sharp turns (which the continuation can only step over
    # while the unfolding is small), and the "symmetric" branch drifts off symmetry.
    mesh = normal.mode.mesh
    fixed = solve_bvp(rod.with_growth(jnp.asarray(growth)), solver,
                      Guess(mesh, sol.evaluate(mesh)))
    return fixed, growth


def secondary_branch(
    rod: AbstractPlanarRod,
    point: SpecialPoint,
    *,
    direction: int = 1,
    amplitude: float = 0.1,
    max_amplitude: float = 3.0,
    step: float = 0.05,
    max_step: float = 0.25,
    max_points: int = 400,
    stop_on_self_contact: bool = True,
    solver: AbstractBVPSolver = LobattoIIIA(),
    progress: bool = False,
) -> Branch:
    """Trace the branch that crosses a traced branch at its located branch point `point`
    (symmetry-breaking branches of the Chapter 2 rod that the thesis does not show): switch with
    [`jaxrod.switch_at_branch_point`][] (`direction = +1`/`-1` for its two halves) and continue
    in the growth away from the point with [`jaxrod.continue_branch`][] (same stops as
    [`jaxrod.bifurcation_diagram`][]). Returns the [`jaxrod.Branch`][]; its first point is the
    switched one."""
    model = rod.with_growth(jnp.asarray(point.parameter))
    sol, growth, tangent = switch_at_branch_point(
        model, _growth_field, point, direction=direction, amplitude=amplitude, solver=solver)
    return continue_branch(
        rod.with_growth(jnp.asarray(growth)), _growth_field, sol, step=step, max_step=max_step,
        max_points=max_points, bounds=(1.0, 10 * max(growth, 1.0)), measure=_amplitude,
        max_measure=max_amplitude, tangent=tangent, solver=solver,
        curve=_shape if stop_on_self_contact else None, progress=progress,
    )


class BifurcationDiagram(eqx.Module):
    """Both buckled branches from the first critical growth, from
    [`jaxrod.bifurcation_diagram`][].

    **Attributes:** `critical_growth`, `normal` (the [`jaxrod.NormalForm`][]), `kind`
    (`"supercritical"`/`"subcritical"`), `branches` (a dict `{+1: Branch, -1: Branch}` of the
    traced [`jaxrod.Branch`][]es), `stable` (a dict of boolean arrays, one mark per branch point,
    from the dynamic test [`jaxrod.dynamic_stability`][]; `None` if not computed),
    `unstable_modes` (a dict of the counts of unstable modes per point), `uncertain` (a dict of
    boolean arrays: points whose count could not be made consistent with the located special
    points, see [`jaxrod.bifurcation_diagram`][]), `stability_intervals` (the dynamic-test mesh
    used at each point), `folds` (growths of the folds on the `+1` branch, or on the only
    branch traced), `branch_points` (located secondary branch points on it: reported, not
    followed; [`jaxrod.secondary_branch`][] follows them).
    """

    critical_growth: float
    normal: NormalForm
    branches: dict
    stable: dict | None
    unstable_modes: dict | None
    uncertain: dict | None
    stability_intervals: dict | None
    kind: str = eqx.field(static=True)

    def _first(self):
        return self.branches[1] if 1 in self.branches else next(iter(self.branches.values()))

    @property
    def folds(self):
        return self._first().folds

    @property
    def branch_points(self):
        return self._first().branch_points

    def weakly_nonlinear(self, gamma):
        """The weakly nonlinear amplitude `C1(gamma)` ([`jaxrod.NormalForm.amplitude`][])."""
        return np.asarray(self.normal.amplitude(jnp.asarray(gamma)))


def _consistent(counts, expected):
    """Per step: the count may change by one per special point in the step, and its parity
    must change with their number."""
    delta = np.abs(np.diff(counts))
    return (delta <= expected) & ((delta - expected) % 2 == 0)


def _branch_stability(rod, branch, intervals, levels):
    """Unstable-mode counts along `branch`, refined where they disagree with its special
    points: every point of a step whose count change is not one per located fold or branch
    point in it is recomputed on a mesh twice as fine, up to `levels` times; points still in
    such a step are marked uncertain."""
    num = len(branch.parameter)
    expected = np.zeros(max(num - 1, 0), int)
    for p in branch.special_points:
        if 1 <= p.index < num:
            expected[p.index - 1] += 1
    mesh = np.full(num, intervals)

    def count(j):
        r = rod.with_growth(jnp.asarray(branch.parameter[j]))
        return dynamic_stability(r, branch.solutions[j], num_intervals=int(mesh[j])).unstable_modes

    counts = np.asarray([count(j) for j in range(num)])
    for _ in range(levels):
        bad = ~_consistent(counts, expected)
        if not bad.any():
            break
        points = np.unique(np.concatenate([np.nonzero(bad)[0], np.nonzero(bad)[0] + 1]))
        for j in points:
            mesh[j] *= 2
            counts[j] = count(j)
    bad = ~_consistent(counts, expected)
    uncertain = np.zeros(num, bool)
    uncertain[np.nonzero(bad)[0]] = True
    uncertain[np.nonzero(bad)[0] + 1] = True
    return counts, uncertain, mesh


def bifurcation_diagram(
    rod: AbstractPlanarRod,
    *,
    max_amplitude: float = 3.0,
    directions: tuple = (1, -1),
    critical: CriticalGrowth | None = None,
    normal: NormalForm | None = None,
    num_intervals: int = 200,
    switch_amplitude: float = 0.05,
    step: float = 0.05,
    max_step: float = 0.25,
    max_points: int = 2500,
    stability: bool = True,
    stability_intervals: int = 80,
    stability_refinements: int = 2,
    stop_on_self_contact: bool = True,
    solver: AbstractBVPSolver = LobattoIIIA(),
    progress: bool = False,
) -> BifurcationDiagram:
    """Trace the primary buckled branches of `rod` in the growth, as AUTO-07p would, but
    without its tuning: the thesis's Figs. 2.1-2.2.

    1. `gamma*` and the mode by [`jaxrod.numerical_critical_growth`][] (a determinant-sign
       scan fine enough to separate the close first two critical growths, then an eigen-BVP),
       not by stepping along the flat branch (which skips close critical growths);
    2. the normal form at `gamma*` ([`jaxrod.normal_form`][]) for the pitchfork type, `gamma2`
       and the predictor;
    3. branch switching onto each requested branch ([`jaxrod.switch_branch`][]);
    4. pseudo-arclength continuation ([`jaxrod.continue_branch`][]) in the growth, first in
       the direction of growing amplitude (towards `gamma > gamma*` when supercritical, below it
       when subcritical), until `max|y| >= max_amplitude`, the rod touches itself
       (`stop_on_self_contact`), the step collapses, or `max_points` (the default 2500 leaves
       room for snaking branches: at k = 0.625, L0 = 20 without the contact stop, the primary
       branch turns at 23 folds and takes ~1800 points to reach max|y| = 3); folds and
       secondary branch points are located (reported on the branch, not followed);
    5. the dynamic stability test ([`jaxrod.dynamic_stability`][], thesis Appendix A.4) at
       every point (for a rod without imperfection the mirror branch, which has the same
       spectrum, reuses the marks). The number of unstable modes can change only where the
       Jacobian is singular, i.e. by one at each fold and simple branch point: wherever the
       counts at two neighbouring points disagree with the special points located between
       them, both are recomputed on a stability mesh twice as fine (at most
       `stability_refinements` times), and points still inconsistent are marked `uncertain`.

    Long runs show progress on stderr with `progress=True`. Points already computed are kept
    whatever stops a branch (its `reason` says what).
    """
    log = (lambda msg: print(msg, file=sys.stderr)) if progress else (lambda msg: None)
    if critical is None:
        log("critical growth...")
        critical = numerical_critical_growth(rod, num_intervals=num_intervals, solver=solver)
    if normal is None:
        log("normal form...")
        normal = normal_form(rod, critical=critical, solver=solver)
    gstar = float(normal.critical_growth)
    sense = 1.0 if float(normal.gamma2) > 0 else -1.0
    branches = {}
    counts, uncertain, meshes = ({}, {}, {}) if stability else (None, None, None)
    for direction in directions:
        log(f"branch {direction:+d}: switching at gamma* = {gstar:.8g}")
        start, growth = switch_branch(rod, normal, direction=direction,
                                      amplitude=switch_amplitude, solver=solver)
        branch = continue_branch(
            rod.with_growth(jnp.asarray(growth)), _growth_field, start, step=step,
            max_step=max_step, max_points=max_points, bounds=(1.0, 10 * gstar),
            measure=_amplitude, max_measure=max_amplitude, direction=sense, solver=solver,
            curve=_shape if stop_on_self_contact else None, progress=progress,
        )
        log(f"branch {direction:+d}: {len(branch.parameter)} points; {branch.reason}")
        branches[direction] = branch
        if not stability:
            continue
        if -direction in counts and float(rod.imperfection) == 0:
            # y -> -y maps the rod onto itself (no imperfection), so the mirror branch has the
            # same spectrum: reuse the counts.
            n = len(branch.parameter)
            if n <= len(counts[-direction]):
                counts[direction] = counts[-direction][:n]
                uncertain[direction] = uncertain[-direction][:n]
                meshes[direction] = meshes[-direction][:n]
                continue
        log(f"branch {direction:+d}: dynamic stability at {len(branch.parameter)} points")
        counts[direction], uncertain[direction], meshes[direction] = _branch_stability(
            rod, branch, stability_intervals, stability_refinements)
    marks = None if counts is None else {d: c == 0 for d, c in counts.items()}
    return BifurcationDiagram(
        critical_growth=gstar, normal=normal, kind=normal.kind(), branches=branches,
        stable=marks, unstable_modes=counts, uncertain=uncertain, stability_intervals=meshes,
    )


def plot_bifurcation_diagram(diagram: BifurcationDiagram, ax=None, *, weakly_nonlinear=True,
                             label=None):
    """Plot `±max|y|` against the growth (Figs. 2.1, 2.2): solid where stable, dashed where
    unstable, the flat state (stable below `gamma*`, unstable above), the weakly nonlinear
    curves `±C1(gamma)` dotted, the located folds (grey lines) and branch points (dots).
    Returns the axes."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    gstar = diagram.critical_growth
    gmax = max(float(np.max(b.parameter)) for b in diagram.branches.values())
    gmin = min(float(np.min(b.parameter)) for b in diagram.branches.values())
    ax.plot([min(gmin, gstar) - 0.05, gstar], [0, 0], "-", color="C3", lw=1.2)
    ax.plot([gstar, gmax], [0, 0], "--", color="C3", lw=1.2)
    for direction, branch in diagram.branches.items():
        amp = direction * branch.amplitude
        g = branch.parameter
        stable = (diagram.stable[direction] if diagram.stable is not None
                  else np.ones(g.shape, bool))
        for mask, style in ((stable, "-"), (~stable, "--")):
            seg_g = np.where(mask, g, np.nan)
            ax.plot(seg_g, np.where(mask, amp, np.nan), style, color="C3", lw=1.5,
                    label=label if (direction == 1 and style == "-") else None)
    if weakly_nonlinear:
        if diagram.kind == "supercritical":
            gg = np.linspace(gstar, gmax, 200)
        else:
            gg = np.linspace(gmin, gstar, 200)
        c1 = diagram.weakly_nonlinear(gg)
        ax.plot(gg, c1, ":", color="C0", lw=1.5, label="weakly nonlinear")
        ax.plot(gg, -c1, ":", color="C0", lw=1.5)
    for f in diagram.folds:
        ax.axvline(f, color="0.6", lw=0.6)
    for direction, branch in diagram.branches.items():
        if len(branch.branch_points):
            ax.plot(branch.branch_points, direction * branch.branch_amplitude, "o", ms=3,
                    color="k", label="branch points" if direction == 1 else None)
    ax.set_xlabel(r"$\gamma$")
    ax.set_ylabel(r"$\pm\|y\|$")
    return ax
