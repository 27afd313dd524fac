"""Pseudo-arclength continuation: around the fold of the Bratu problem."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.special

import jaxrod


class TwoPoint(jaxrod.AbstractBVP):
    """`y'' + lam (a exp(y) + b sin(y)) = 0`, `y(0) = y(1) = 0`: Bratu's problem for `(a, b) =
    (1, 0)`, the pendulum's for `(0, 1)`. One class with array fields, so that both share one
    pytree structure and so one compiled corrector (the zero terms vanish exactly)."""

    lam: jax.Array
    a: jax.Array
    b: jax.Array

    def vector_field(self, u, z, q, args):
        return jnp.stack([z[1], -self.lam * (self.a * jnp.exp(z[0]) + self.b * jnp.sin(z[0]))])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0]])


def Bratu(lam):
    """Bratu's problem `y'' + lam exp(y) = 0`, `y(0) = y(1) = 0`."""
    return TwoPoint(jnp.asarray(lam, float), jnp.asarray(1.0), jnp.asarray(0.0))


def _lam(model):
    return model.lam


def _bratu_fold():
    # lam(theta) = theta^2 / (2 cosh^2(theta / 4)) along the branch; the fold is its maximum.
    res = scipy.optimize.minimize_scalar(
        lambda th: -(th**2) / (2 * np.cosh(th / 4) ** 2), bounds=(0.1, 10), method="bounded",
        options={"xatol": 1e-12},
    )
    return -res.fun, res.x


@pytest.fixture(scope="module")
def branch():
    model = Bratu(jnp.asarray(1.0))
    mesh = jnp.linspace(0.0, 1.0, 65)
    start = jaxrod.solve_bvp(model, jaxrod.LobattoIIIA(), jaxrod.Guess(mesh, jnp.zeros((65, 2))))
    return model, jaxrod.continue_branch(
        model, _lam, start, step=0.2, max_step=0.5, bounds=(0.5, 4.0),
        max_points=60, measure=lambda s: float(jnp.max(s.values[:, 0])),
    )


def test_branch_turns_at_the_fold(branch):
    _, br = branch
    assert br.reason.startswith("left the parameter bounds")
    assert len(br.folds) == 1
    assert abs(br.folds[0] - _bratu_fold()[0]) < 1e-5
    i = int(br.fold_index[0])
    assert np.all(np.diff(br.parameter[:i]) > 0) and np.all(np.diff(br.parameter[i:]) < 0)
    assert np.all(np.diff(br.amplitude) > 0)  # the amplitude grows through the fold


def test_branch_points_solve_the_problem(branch):
    model, br = branch
    # Each point, re-solved at fixed parameter from itself, stays put; and the upper-branch
    # amplitude matches the closed form at that parameter.
    for j in (3, len(br.parameter) - 3):
        lam = float(br.parameter[j])
        sol = br.solutions[j]
        again = jaxrod.solve_bvp(Bratu(jnp.asarray(lam)), jaxrod.LobattoIIIA(), sol)
        np.testing.assert_allclose(again.values, sol.values, atol=1e-8)
        upper = j > br.fold_index[0]
        th_fold = _bratu_fold()[1]
        bracket = (th_fold, 30.0) if upper else (1e-3, th_fold)
        th = scipy.optimize.brentq(lambda t: t - np.sqrt(2 * lam) * np.cosh(t / 4), *bracket)
        exact = -2 * np.log(1 / np.cosh(th / 4))
        assert abs(br.amplitude[j] - exact) < 1e-5


def test_bad_steps_rejected(branch):
    model, br = branch
    with pytest.raises(ValueError, match="step"):
        jaxrod.continue_branch(model, _lam, br.solutions[0], step=-1.0)


# --------------------------------------------------------------------------------------------
# Located special points (issue 13): folds from the tangent, branch points from the bordered
# determinant, branch switching, step control.


def test_fold_is_located_whatever_the_step(branch):
    # Bratu's discrete fold on this mesh, located from a long-step and a short-step trace:
    # both must give the same value (it is located, not sampled), and the closed form to the
    # discretisation error (O(h^4) at 64 intervals).
    model, coarse = branch
    fine = jaxrod.continue_branch(
        model, _lam, coarse.solutions[0], step=0.02, max_step=0.02,
        bounds=(0.5, 4.0), max_points=400, measure=lambda s: float(jnp.max(s.values[:, 0])),
        max_measure=1.3,  # just past the fold (max y = 1.187 there): 202 points, not 400
    )
    assert len(fine.folds) == 1 and len(coarse.folds) == 1
    assert abs(fine.folds[0] - coarse.folds[0]) < 1e-9
    # The located point's tangent has no parameter component and its amplitude lies between
    # the neighbouring points'.
    fold = coarse.fold_list[0]
    assert abs(fold.tangent_parameter) < 1e-4
    i = int(coarse.fold_index[0])
    assert coarse.amplitude[i - 1] < fold.amplitude < coarse.amplitude[i]


def Pendulum(lam):
    """`y'' + lam sin(y) = 0`, `y(0) = y(1) = 0`: the flat state `y = 0` has branch points at
    `lam = (j pi)^2`; the buckled branch through the first has `sqrt(lam) = 2 K(m)`, `m =
    sin^2(max|y| / 2)` (the elastica)."""
    return TwoPoint(jnp.asarray(lam, float), jnp.asarray(0.0), jnp.asarray(1.0))


def _amp(sol):
    return float(jnp.max(jnp.abs(sol.values[:, 0])))


@pytest.fixture(scope="module")
def pendulum():
    model = Pendulum(jnp.asarray(5.0))
    mesh = jnp.linspace(0.0, 1.0, 65)
    start = jaxrod.solve_bvp(model, jaxrod.LobattoIIIA(), jaxrod.Guess(mesh, jnp.zeros((65, 2))))
    traces = [jaxrod.continue_branch(model, _lam, start, step=step, max_step=step,
                                     bounds=(5.0, 15.0), max_points=400, measure=_amp)
              for step in (1.3, 0.1)]
    return model, traces


def test_branch_point_is_located_not_bracketed(pendulum):
    _, (coarse, fine) = pendulum
    assert len(coarse.branch_points) == len(fine.branch_points) == 1
    assert len(coarse.folds) == 0
    # Located to 1e-8 whatever the step that bracketed it: the steps are ~1.3 and 0.1 wide
    # in the parameter, the midpoint of either would be off by up to 0.65 / 0.05.
    assert abs(coarse.branch_points[0] - fine.branch_points[0]) < 1e-8
    # ... at the discrete pi^2 (4th-order collocation, 64 intervals: error ~ 1e-7).
    assert abs(coarse.branch_points[0] - np.pi**2) < 1e-6
    assert coarse.branch_amplitude[0] < 1e-8  # on the flat state


@pytest.mark.parametrize("direction", [1, -1])
def test_switch_at_branch_point_reaches_the_elastica(pendulum, direction):
    model, (coarse, _) = pendulum
    point = coarse.branch_point_list[0]
    sol, lam, tangent = jaxrod.switch_at_branch_point(model, _lam, point, direction=direction,
                                                      amplitude=0.2)
    ymax = float(jnp.max(jnp.abs(sol.values[:, 0])))
    assert ymax > 0.05
    # The two directions give the two mirror halves of the buckled branch.
    # On the first buckled mode, symmetric about the middle node.
    assert abs(float(sol.values[32, 0])) == pytest.approx(ymax, rel=1e-12)
    exact = lambda a: (2 * scipy.special.ellipk(np.sin(a / 2) ** 2)) ** 2  # noqa: E731
    assert abs(lam - exact(ymax)) < 1e-5
    # ... and it can be continued from there, away from the branch point.
    branch = jaxrod.continue_branch(Pendulum(jnp.asarray(lam)), _lam, sol, tangent=tangent,
                                    step=0.2, max_step=0.5, bounds=(5.0, 14.0),
                                    max_points=30, measure=_amp)
    assert np.all(np.diff(branch.amplitude) > 0) and branch.parameter[-1] > lam
    for j in (1, len(branch.parameter) - 1):
        assert abs(branch.parameter[j] - exact(branch.amplitude[j])) < 1e-5


def test_switch_directions_are_mirror_images(pendulum):
    model, (coarse, _) = pendulum
    point = coarse.branch_point_list[0]
    plus = jaxrod.switch_at_branch_point(model, _lam, point, direction=1, amplitude=0.2)
    minus = jaxrod.switch_at_branch_point(model, _lam, point, direction=-1, amplitude=0.2)
    np.testing.assert_allclose(plus[0].values[:, 0], -minus[0].values[:, 0], atol=1e-8)
    assert abs(plus[1] - minus[1]) < 1e-8


def test_arclength_problem_runs_the_wrapped_models_checks():
    # Issue 11: a wrapper returning `self` from `check` skipped the rod's parameter checks.
    good = jaxrod.ExtensibleRod(length=20.0, foundation_stiffness=0.1)
    bad = jaxrod.ExtensibleRod(length=20.0, foundation_stiffness=-0.1)
    mesh = jnp.linspace(0.0, 1.0, 9)
    z = jnp.zeros((9, 6))

    def wrap(rod):
        return jaxrod.ArclengthProblem(rod, lambda r: r.growth, mesh, z, jnp.asarray(1.0), z,
                                       jnp.asarray(1.0), jnp.asarray(0.1))

    assert isinstance(wrap(good).check(None), jaxrod.ArclengthProblem)
    with pytest.raises(Exception, match="foundation stiffness"):
        jax.block_until_ready(wrap(bad).check(None).model.length)


def test_points_have_derivatives_of_their_own_vector_field(branch):
    # Each returned point's derivatives (used by its Hermite interpolant) are the vector field
    # of the model at that point's parameter, not at the start's.
    _, br = branch
    for lam, sol in zip(br.parameter, br.solutions):
        f = jax.vmap(lambda u, z, lam=lam: Bratu(jnp.asarray(lam)).vector_field(
            u, z, None, None))(sol.mesh, sol.values)
        np.testing.assert_allclose(sol.derivatives, f, rtol=1e-12, atol=1e-12)


def test_step_shorter_than_the_discretisation_error_is_taken(branch):
    # The arclength hyperplane passes through the base point itself (its collocation cubic is
    # interpolated, not the chord between nodes, which misses it by h^2 z''/8 at the midpoints:
    # more than this 1e-7 step here, 2e-3 on the k = 0.625 rod at gamma 7.75, where it
    # collapsed the step). So a step far below the discretisation error lands where it is
    # aimed, on either side of the fold.
    model, br = branch
    for j in (3, int(br.fold_index[0]) + 2):
        lam, sol = float(br.parameter[j]), br.solutions[j]
        short = jaxrod.continue_branch(
            Bratu(lam), _lam, sol, tangent=br.tangents[j], step=1e-7, max_step=1e-7,
            min_step=1e-8, max_points=3, measure=lambda s: float(jnp.max(s.values[:, 0])))
        assert short.reason.startswith("reached max_points"), short.reason
        dz, dlam = np.diff(short.values, axis=0), np.diff(short.parameter)
        steps = np.sqrt(np.trapezoid(np.sum(dz**2, axis=2), np.asarray(sol.mesh), axis=1)
                        + dlam**2)
        np.testing.assert_allclose(steps, 1e-7, rtol=1e-3)
