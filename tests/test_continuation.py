"""Pseudo-arclength continuation: around the fold of the Bratu problem."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import jaxrod


class Bratu(jaxrod.AbstractBVP):
    lam: jax.Array

    def vector_field(self, u, z, q, args):
        return jnp.stack([z[1], -self.lam * jnp.exp(z[0])])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0]])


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
        model, lambda b: b.lam, start, step=0.2, max_step=0.5, bounds=(0.5, 4.0),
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
        jaxrod.continue_branch(model, lambda b: b.lam, br.solutions[0], step=-1.0)
