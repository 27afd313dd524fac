"""Inverse problem: fitting heterogeneity profiles to target shapes (jaxrod._inverse)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod
from jaxrod import _inverse as inv

L0, K0, GROWTH, N = 20.0, 0.04, 1.9, 32


@pytest.fixture(scope="module")
def setup():
    rod = jaxrod.ExtensibleRod(length=L0, growth=GROWTH, foundation_stiffness=K0)
    start = inv.buckled_start(rod, N)
    param = inv.FourierProfile(2, scale=K0, symmetric=True, num_nodes=65)
    u = np.linspace(0.0, 1.0, 65)
    k_true = K0 * (1 + 0.5 * np.cos(2 * np.pi * u))
    theta_true = param.fit_values(k_true)
    dummy = inv.ShapeTarget.from_solution(start, L0)
    prob0 = inv.FitProblem(rod, param, dummy, "foundation_stiffness")
    truth = inv.homotopy_solve(prob0.model(prob0.initial()), prob0.model(theta_true), start,
                               method="steps", steps=8)
    target = inv.ShapeTarget.from_solution(truth, L0)
    prob = inv.FitProblem(rod, param, target, "foundation_stiffness")
    return dict(rod=rod, start=start, param=param, theta_true=theta_true, truth=truth,
                prob=prob)


def test_parameterisations_positive_and_constant():
    b = inv.BSplineProfile(8, scale=2.0, num_nodes=33)
    assert np.allclose(np.asarray(b.basis).sum(axis=1), 1.0)
    assert np.allclose(b.values(jnp.zeros(8)), 2.0)
    c = jnp.asarray(np.random.default_rng(0).normal(size=8) * 3)
    assert np.all(np.asarray(b.values(c)) > 0)
    f = inv.FourierProfile(3, scale=0.5, positivity="softplus")
    assert np.allclose(f.values(f.constant(0.3)), 0.3, atol=1e-12)
    assert f.num_coefficients == 7


def test_recovery_noiseless(setup):
    """Noiseless target, truth inside the parameterisation: the profile is recovered to 2% and
    the shape to 1e-4 (of a deflection ~5)."""
    prob = setup["prob"]
    res = inv.fit_profile(prob, prob.initial(), setup["start"], max_iter=15)
    k_true = np.asarray(setup["param"].values(setup["theta_true"]))
    err = np.linalg.norm(np.asarray(res.profile) - k_true) / np.linalg.norm(k_true)
    assert err < 2e-2
    assert float(inv.shape_rmse(res.solution, setup["truth"])) < 1e-4
    assert res.history[-1] < 1e-3 * res.history[0]
    assert res.branch_jumps == 0 and not res.jumped and res.converged


def test_gradient_matches_central_differences(setup):
    prob, start = setup["prob"], setup["start"]
    theta = prob.initial() + jnp.asarray([0.05, -0.1, 0.08])
    sol = inv._solve(prob.model(theta), start)
    (val, _), grad = inv._value_and_grad(prob, theta, sol)
    h = 1e-5
    fd = []
    for i in range(theta.shape[0]):
        e = jnp.zeros_like(theta).at[i].set(h)
        lp, _ = inv._loss_only(prob, theta + e, sol)
        lm, _ = inv._loss_only(prob, theta - e, sol)
        fd.append((float(lp) - float(lm)) / (2 * h))
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5, atol=1e-9 * float(val))
    # forward-mode Jacobian (used by Levenberg-Marquardt) agrees with reverse mode
    r, jac, _ = eqx.filter_jit(inv._residual_and_jacobian)(prob, theta, sol)
    np.testing.assert_allclose(np.asarray(2 * jac.T @ r), np.asarray(grad), rtol=1e-8,
                               atol=1e-12)


def test_branch_jump_fires_on_mirror_branch(setup):
    start, rod = setup["start"], setup["rod"]
    mirrored = inv._solve(rod, inv.mirror(start))
    assert bool(mirrored.converged)
    mid = N // 2
    assert float(mirrored.values[mid, 1]) * float(start.values[mid, 1]) < 0
    check = inv.branch_jump(start, mirrored)
    assert bool(check.jumped) and float(check.correlation) < -0.9
    same = inv._solve(rod.with_growth(jnp.asarray(GROWTH + 0.002)), start)
    assert not bool(inv.branch_jump(start, same).jumped)


def test_fit_rejects_branch_jumps(setup):
    """With a threshold of zero every trial step counts as a jump: the fit must not move."""
    prob = setup["prob"]
    res = inv.fit_profile(prob, prob.initial(), setup["start"], max_iter=3,
                          jump_threshold=0.0)
    assert res.branch_jumps >= 1
    np.testing.assert_allclose(np.asarray(res.theta), np.asarray(prob.initial()))


def test_bad_targets_raise(setup):
    good = np.stack([np.linspace(0, L0, 50), np.sin(np.linspace(0, np.pi, 50))], axis=1)
    inv.ShapeTarget.from_points(good, L0)
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        inv.ShapeTarget.from_points(bad, L0)
    with pytest.raises(ValueError, match="at least"):
        inv.ShapeTarget.from_points(good[::10], L0)
    with pytest.raises(ValueError, match="inconsistent"):
        inv.ShapeTarget.from_points(good, 2 * L0)
    with pytest.raises(ValueError, match="shape"):
        inv.ShapeTarget.from_points(good[:, :1], L0)
    target = inv.ShapeTarget.from_points(good * 2, 2 * L0)
    with pytest.raises(ValueError, match="L0"):
        inv.FitProblem(setup["rod"], setup["param"], target, "foundation_stiffness")
    with pytest.raises(ValueError, match="field"):
        inv.FitProblem(setup["rod"], setup["param"], setup["prob"].target, "nonsense")
