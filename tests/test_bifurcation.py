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
