"""Bifurcation diagrams: branch switching onto both branches, the subcritical fold (k = 0.625)
with its stability, stability changes only at special points, self-intersection stops."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import f64, rod as rod_of

import jaxrod


@pytest.fixture(scope="module")
def subcritical(subcritical_diagram):
    # The session's k = 0.625 diagram (conftest.py), shared with the other Chapter 2 files.
    return rod_of(0.625), subcritical_diagram


def test_subcritical_branch_folds_back_with_the_thesis_stability(subcritical):
    rod, diagram = subcritical
    assert diagram.kind == "subcritical" and float(diagram.normal.gamma2) < 0
    branch, stable = diagram.branches[1], diagram.stable[1]
    assert branch.reason.startswith("measure exceeded")
    # AUTO-07p on the thesis's model: the first fold at gamma = 4.3133.
    assert len(branch.folds) >= 1 and abs(branch.folds[0] - 4.3133) < 1e-3
    i = int(branch.fold_index[0])
    # The branch leaves gamma* downwards (subcritical), turns at the fold, then grows.
    assert np.all(branch.parameter[:i] < diagram.critical_growth)
    assert np.all(np.diff(branch.parameter[:i]) < 0)
    assert branch.parameter[i] > branch.parameter[i - 1]
    # Before the fold unstable, after it stable (thesis section 2.4.1). (The turning point lies
    # between points i - 2 and i, so point i - 1 may be on either side.)
    assert not stable[: i - 1].any()
    # ... stable after it, up to the next secondary branch point (AUTO: the branch has many).
    later = [j for j in branch.branch_index if j > i]
    stop = later[0] if later else len(stable)
    assert stop > i and stable[i:stop].all()
    # The flat state: stable below gamma*, unstable above.
    for dg, expect in ((-0.02, True), (0.02, False)):
        r = rod.with_growth(f64(diagram.critical_growth + dg))
        assert jaxrod.dynamic_stability(r, jaxrod.flat_state(r)).stable == expect


def test_both_branches_are_mirror_images(subcritical):
    _, diagram = subcritical
    plus, minus = diagram.branches[1], diagram.branches[-1]
    n = min(len(plus.parameter), len(minus.parameter))
    np.testing.assert_allclose(plus.parameter[:n], minus.parameter[:n], atol=1e-8)
    np.testing.assert_allclose(plus.values[:n, :, 1], -minus.values[:n, :, 1], atol=1e-7)


def test_stability_changes_only_at_folds_and_branch_points(subcritical):
    _, diagram = subcritical
    branch, stable = diagram.branches[1], diagram.stable[1]
    changes = np.nonzero(stable[1:] != stable[:-1])[0] + 1
    # The branch is unstable before its fold and stable after it, so there is a change to check.
    assert len(changes) >= 1, stable
    # A fold is detected at the first point past the turn, which may lie one point later.
    special = (set(branch.fold_index.tolist()) | set((branch.fold_index - 1).tolist())
               | set(branch.branch_index.tolist()))
    for c in changes:
        assert c in special, (c, special)


def test_weakly_nonlinear_curve_is_the_branch_near_gamma_star(subcritical):
    _, diagram = subcritical
    branch = diagram.branches[1]
    g, a = branch.parameter[:2], branch.amplitude[:2]
    c1 = diagram.weakly_nonlinear(g)
    np.testing.assert_allclose(c1, a, rtol=0.05)


class Arc(jaxrod.AbstractBVP):
    """x' = cos(2 pi lam u), y' = sin(2 pi lam u) from the origin: a circular arc of turning
    angle 2 pi lam, which closes on itself at lam = 1."""

    lam: jax.Array

    def vector_field(self, u, z, q, args):
        t = 2 * jnp.pi * self.lam * u
        return jnp.stack([jnp.cos(t), jnp.sin(t)])

    def boundary_residual(self, za, zb, q, args):
        return za


def _lam(model):
    return model.lam


def _curve(sol):
    return np.asarray(sol.values[:, 0]), np.asarray(sol.values[:, 1])


def test_continuation_stops_before_self_intersection():
    model = Arc(f64(0.5))
    mesh = jnp.linspace(0.0, 1.0, 81)
    start = jaxrod.solve_bvp(model, jaxrod.LobattoIIIA(), jaxrod.Guess(mesh, jnp.zeros((81, 2))))
    branch = jaxrod.continue_branch(model, _lam, start, step=0.05, max_step=0.05,
                                    bounds=(0.0, 3.0), max_points=100, curve=_curve)
    assert branch.reason.startswith("self-intersection")
    # Every returned point is free of contact, and the next would have crossed (lam > 1).
    assert branch.parameter[-1] < 1.0 < branch.parameter[-1] + 0.08
    for s in branch.solutions:
        assert not jaxrod.self_intersection(*_curve(s))[0]


def test_self_intersection_geometry():
    t = np.linspace(0, 2 * np.pi * 0.95, 200)
    assert not jaxrod.self_intersection(np.sin(t), 1 - np.cos(t))[0]
    t = np.linspace(0, 2 * np.pi * 1.05, 200)
    assert jaxrod.self_intersection(np.sin(t), 1 - np.cos(t))[0]
    x = np.linspace(0, 1, 40)
    assert not jaxrod.self_intersection(x, 0 * x)[0]  # collinear neighbours are not contact
    assert jaxrod.self_intersection([0, 1, 1, 0.5, 0.5], [0, 0, 1, 1, -1]) == (True, (0, 3))


def test_switch_branch_rejects_bad_direction(subcritical):
    rod, diagram = subcritical
    with pytest.raises(ValueError, match="direction"):
        jaxrod.switch_branch(rod, diagram.normal, direction=0)


def test_supercritical_branch_is_stable_near_gamma_star(critical_growth, normal_forms):
    rod = rod_of(0.15)
    critical, normal = critical_growth(0.15), normal_forms(0.15)
    assert normal.kind() == "supercritical"
    for direction in (1, -1):
        sol, growth = jaxrod.switch_branch(rod, normal, direction=direction, amplitude=0.1)
        assert growth > float(critical.growth)
        assert jaxrod.dynamic_stability(rod.with_growth(f64(growth)), sol).stable
    # ... while the flat state at that growth is unstable (one mode).
    r = rod.with_growth(f64(growth))
    assert jaxrod.dynamic_stability(r, jaxrod.flat_state(r)).unstable_modes == 1


def test_continuation_that_cannot_proceed_keeps_its_points():
    model = Arc(f64(0.5))
    mesh = jnp.linspace(0.0, 1.0, 81)
    start = jaxrod.solve_bvp(model, jaxrod.LobattoIIIA(), jaxrod.Guess(mesh, jnp.zeros((81, 2))))
    # A corrector allowed no Newton iterations cannot converge: the step halves until it
    # collapses, which is reported, and the start point is returned.
    branch = jaxrod.continue_branch(model, _lam, start, step=0.1, min_step=0.02,
                                    solver=jaxrod.LobattoIIIA(max_steps=0))
    assert branch.reason.startswith("step size collapsed below min_step")
    assert "failed to converge" in branch.reason
    assert len(branch.parameter) == 1 and branch.parameter[0] == 0.5
    assert branch.solutions[0] is start


# --------------------------------------------------------------------------------------------
# Issue 13: every fold in order, branch points located, stability consistent with them.


@pytest.fixture(scope="module")
def diagrams(critical_growth, normal_forms):
    """The CLI's diagrams (branch +1, to max|y| = 3 or first self-contact): k = 0.1 and 0.15
    with stability; k = 0.625 without (its stability is tested on the session's diagram, to
    max|y| = 1.3: a fold and a branch point)."""
    out = {}
    for k in (0.1, 0.15, 0.625):
        rod, critical = rod_of(k), critical_growth(k)
        out[k] = (rod, critical, jaxrod.bifurcation_diagram(
            rod, critical=critical, normal=normal_forms(k), directions=(1,),
            stability=k != 0.625))
    return out


def _stability_diagram(diagrams, subcritical_diagram, k):
    return subcritical_diagram if k == 0.625 else diagrams[k][2]


def test_k01_fold_crossed_inside_a_step_is_located(diagrams):
    rod, critical, diagram = diagrams[0.1]
    branch = diagram.branches[1]
    # Issue 13: the fold is at 2.6410524 (converged), 2.6410528 on 200 intervals (the mode's
    # uniform mesh; 2.6410530 on the mesh split at the mode's peak that the branch used to
    # start from); the old secant test reported 2.638839.
    assert abs(branch.folds[0] - 2.6410528) < 1e-7
    assert abs(branch.folds[0] - 2.6410524) < 1e-6
    # Located, not sampled: a trace with five times smaller steps locates the same folds and
    # branch points to 1e-8, in the same order.
    fine = jaxrod.bifurcation_diagram(rod, critical=critical, normal=diagram.normal,
                                      directions=(1,), stability=False, max_step=0.05)
    ref = fine.branches[1]
    assert len(ref.folds) == len(branch.folds) >= 2
    assert len(ref.branch_points) == len(branch.branch_points) >= 2
    np.testing.assert_allclose(branch.folds, ref.folds, atol=1e-8, rtol=0)
    # Branch points are located from samples of the bordered determinant a tenth of the step
    # away from them (closer, the corrector's error towards the crossing branch biases the
    # zero by 1e-8 and more), centred on the zero: to ~2e-9 between step sizes.
    np.testing.assert_allclose(branch.branch_points, ref.branch_points, atol=1e-8, rtol=0)
    np.testing.assert_allclose(branch.fold_amplitude, ref.fold_amplitude, atol=1e-6)
    # max|y| at a branch point is first-order sensitive to the null direction there, which the
    # corrector determines least well: to ~1e-5.
    np.testing.assert_allclose(branch.branch_amplitude, ref.branch_amplitude, atol=5e-5)
    # Every fold is an extremum of the growth along the branch between its neighbours.
    for g, i in zip(branch.folds, branch.fold_index):
        assert (branch.parameter[i - 1] - g) * (branch.parameter[i] - g) > 0


def test_k0625_snake_keeps_every_fold_to_first_contact(diagrams):
    _, _, diagram = diagrams[0.625]
    branch = diagram.branches[1]
    assert branch.reason.startswith("self-intersection")
    # Three folds before first contact (issue 13), in order: a minimum, a maximum, a minimum of
    # the growth; the first is AUTO-07p's 4.3133.
    assert len(branch.folds) == 3
    assert abs(branch.folds[0] - 4.3133) < 1e-3
    assert branch.folds[0] < branch.folds[2] < branch.folds[1]
    assert list(branch.fold_index) == sorted(branch.fold_index)
    # Between folds the growth is monotone, and it turns at each: the branch never jumps.
    edges = [0, *branch.fold_index.tolist(), len(branch.parameter)]
    signs = []
    for a, b in zip(edges[:-1], edges[1:]):
        d = np.diff(branch.parameter[a:b])
        assert np.all(d > 0) or np.all(d < 0)
        signs.append(np.sign(d[0]))
    assert signs == [-1, 1, -1, 1]
    # Small gamma steps everywhere: no step off the sheet (the old run jumped by +2.06).
    assert np.max(np.abs(np.diff(branch.parameter))) < 0.5


# The k = 0.625 primary branch without the contact stop, to max|y| = 3: its 23 folds as traced
# on 400 intervals (the 200-interval trace gives the same folds and branch points, 53 special
# points in the same order, its folds within 4.7e-4 of these: mesh-converged, so real).
K0625_FOLDS_400 = [
    4.313301, 5.742689, 5.190222, 7.752238, 5.034272, 7.927769, 6.566501, 6.575614, 6.462479,
    7.395344, 6.461966, 8.019455, 7.989394, 10.310970, 7.731947, 9.102346, 7.114069, 8.054365,
    6.418587, 10.009676, 9.165308, 12.728313, 6.599114,
]


@pytest.fixture(scope="module")
def snake(critical_growth, normal_forms):
    """The k = 0.625 primary branch (+1) with the self-contact stop off, without stability."""
    rod = rod_of(0.625)
    return jaxrod.bifurcation_diagram(
        rod, critical=critical_growth(0.625), normal=normal_forms(0.625), directions=(1,),
        stability=False, stop_on_self_contact=False).branches[1]


@pytest.mark.slow
def test_k0625_snake_keeps_every_fold_to_max_amplitude_3(snake, diagrams):
    branch = snake
    # Issue 13: it used to collapse at gamma 7.7475 (200 intervals) / 7.6377 (400).
    assert branch.reason.startswith("measure exceeded"), branch.reason
    assert branch.amplitude[-1] > 3.0 and np.all(branch.amplitude[:-1] <= 3.0)
    # Every fold, in order.
    np.testing.assert_allclose(branch.folds, K0625_FOLDS_400, atol=1e-3, rtol=0)
    assert list(branch.fold_index) == sorted(branch.fold_index)
    # Between folds the growth is monotone and it turns at each one: nothing skipped.
    edges = [0, *branch.fold_index.tolist(), len(branch.parameter)]
    for j, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        d = np.diff(branch.parameter[a:b])
        assert np.all(np.sign(d) == (-1) ** (j + 1)), j
    # It stays on the primary branch: the mode is odd about the middle of the rod
    # (y(1 - u) = -y(u)), the mesh symmetric, and every point keeps that symmetry, which the
    # secondary branches through its 30 branch points break.
    mesh = branch.mesh
    np.testing.assert_allclose(mesh, 1 - mesh[::-1], atol=1e-15)
    y = branch.values[:, :, 1]
    assert np.max(np.abs(y + y[:, ::-1])) < 1e-8
    assert len(branch.branch_points) == 30
    # With the contact stop, the same trace up to the first contact (the same points).
    stopped = diagrams[0.625][2].branches[1]
    n = len(stopped.parameter)
    np.testing.assert_allclose(branch.parameter[:n], stopped.parameter, atol=1e-12, rtol=0)
    np.testing.assert_allclose(branch.folds[:3], stopped.folds, atol=1e-12, rtol=0)


def _consistent_counts(diagram):
    branch = diagram.branches[1]
    counts = diagram.unstable_modes[1]
    expected = np.zeros(len(counts) - 1, int)
    for p in branch.special_points:
        expected[p.index - 1] += 1
    return np.abs(np.diff(counts)), expected


@pytest.mark.parametrize("k", [0.1, 0.15, 0.625])
def test_unstable_modes_change_by_one_at_each_special_point_only(diagrams, subcritical_diagram,
                                                                 k):
    diagram = _stability_diagram(diagrams, subcritical_diagram, k)
    change, expected = _consistent_counts(diagram)
    assert not diagram.uncertain[1].any()
    # One special point per step at most on these branches (step control), so: the count
    # changes by exactly one across each located fold and branch point, and nowhere else.
    assert expected.max() <= 1
    np.testing.assert_array_equal(change, expected)
    assert (diagram.stable[1] == (diagram.unstable_modes[1] == 0)).all()


def test_k0625_stability_exchanges_at_the_branch_points(subcritical_diagram):
    diagram = subcritical_diagram
    branch, counts = diagram.branches[1], diagram.unstable_modes[1]
    assert len(branch.branch_index) >= 1
    # Unstable (one mode) from gamma* down to the first fold, stable after it (thesis 2.4.1),
    # and on the two sides of each branch point the counts differ by one (the points
    # at gamma 5.539 and 5.705 were both marked stable).
    i = int(branch.fold_index[0])
    assert np.all(counts[:i] == 1) and counts[i] == 0
    for j in branch.branch_index:
        assert abs(int(counts[j]) - int(counts[j - 1])) == 1


@pytest.mark.parametrize("direction", [1, -1])
def test_secondary_branch_leaves_a_located_branch_point(diagrams, direction):
    rod, _, diagram = diagrams[0.625]
    point = diagram.branches[1].branch_point_list[0]
    assert point.kind == "branch point"
    sec = jaxrod.secondary_branch(rod, point, direction=direction, max_points=4)
    start = sec.solutions[0]
    growth = float(sec.parameter[0])
    # A rod equilibrium at its growth (re-solving at fixed growth stays put) ...
    again = jaxrod.solve_bvp(rod.with_growth(f64(growth)), jaxrod.LobattoIIIA(),
                             jaxrod.Guess(start.mesh, start.values))
    np.testing.assert_allclose(again.values, start.values, atol=1e-8)
    # ... that left the branch point by about the switching amplitude (0.1, arclength metric).
    mesh = np.asarray(start.mesh)
    dz = np.asarray(start.values) - np.asarray(point.solution.values)
    dl = growth - point.parameter

    def inner(az, al, bz, bl):
        return np.trapezoid(np.sum(az * bz, axis=1), mesh) + al * bl

    offset = np.sqrt(inner(dz, dl, dz, dl))
    along = abs(inner(dz, dl, point.tangent_values, point.tangent_parameter))
    assert 0.05 < offset < 0.3 and along < offset
    # The rest of the secondary branch continues away from the point.
    later = np.asarray(sec.values[-1]) - np.asarray(point.solution.values)
    assert np.sqrt(inner(later, sec.parameter[-1] - point.parameter, later,
                         sec.parameter[-1] - point.parameter)) > offset
    assert len(sec.parameter) == 4


def test_secondary_branch_directions_are_distinct_equilibria(diagrams):
    rod, _, diagram = diagrams[0.625]
    point = diagram.branches[1].branch_point_list[0]
    plus, gp = jaxrod.switch_branch(rod, point, direction=1)
    minus, gm = jaxrod.switch_branch(rod, point, direction=-1)
    # The two halves of the new branch: on either side of the branch point, both near it in
    # the growth (a branch point, not a jump), and far apart in shape.
    assert abs(gp - point.parameter) < 0.1 and abs(gm - point.parameter) < 0.1
    mesh = np.asarray(plus.mesh)
    d = np.asarray(plus.values) - np.asarray(minus.values)
    assert np.sqrt(np.trapezoid(np.sum(d**2, axis=1), mesh)) > 0.1
    for sol, g in ((plus, gp), (minus, gm)):
        again = jaxrod.solve_bvp(rod.with_growth(f64(g)), jaxrod.LobattoIIIA(),
                                 jaxrod.Guess(sol.mesh, sol.values))
        np.testing.assert_allclose(again.values, sol.values, atol=1e-8)


def test_returned_solutions_have_the_derivatives_of_their_vector_field(diagrams):
    rod, critical, diagram = diagrams[0.1]

    def check(sol, growth):
        model = rod.with_growth(f64(growth))
        f = jax.vmap(lambda u, z: model.vector_field(u, z, jnp.zeros((0,)), None))(
            sol.mesh, sol.values)
        np.testing.assert_allclose(sol.derivatives, f, rtol=1e-10, atol=1e-10)

    # solve_for_growth (issue 13: the split solution's derivatives used the rod's own growth).
    normal = diagram.normal
    guess = normal.predict(f64(0.3))
    i = int(np.argmax(np.abs(np.asarray(normal.mode.values[:, 1]))))
    sol = jaxrod.solve_for_growth(rod, guess.values[i, 1], guess, at=normal.mode.mesh[i])
    check(sol, float(sol.parameters[0]))
    # ... so its interpolant, hence max|y|, is that of the same solution at fixed growth.
    fixed = jaxrod.solve_bvp(rod.with_growth(sol.parameters[0]), jaxrod.LobattoIIIA(),
                             jaxrod.Guess(sol.mesh, sol.values))
    assert abs(float(jaxrod.max_deflection(sol)) - float(jaxrod.max_deflection(fixed))) < 1e-9
    # Every continuation point and every located special point.
    branch = diagram.branches[1]
    for g, s in zip(branch.parameter, branch.solutions):
        check(s, g)
    for p in branch.special_points:
        f = jax.vmap(lambda u, z, g=p.parameter: rod.with_growth(f64(g)).vector_field(
            u, z, jnp.zeros((0,)), None))(p.solution.mesh, p.solution.values)
        np.testing.assert_allclose(p.solution.derivatives, f, rtol=1e-10, atol=1e-10)
