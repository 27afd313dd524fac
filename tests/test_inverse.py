"""Inverse problem: fitting heterogeneity profiles to target shapes (`jaxrod.fit_profile`)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod
from jaxrod.internal import mirror, warm_solve

_loss = eqx.filter_jit(lambda problem, theta, guess: problem.loss(theta, guess))

L0, K0, GROWTH, N = 20.0, 0.04, 1.9, 32


@pytest.fixture(scope="module")
def setup():
    rod = jaxrod.ExtensibleRod(length=L0, growth=GROWTH, foundation_stiffness=K0)
    start = jaxrod.buckled_start(rod, N)
    param = jaxrod.FourierProfile(2, scale=K0, symmetric=True, num_nodes=65)
    u = np.linspace(0.0, 1.0, 65)
    k_true = K0 * (1 + 0.5 * np.cos(2 * np.pi * u))
    theta_true = param.fit_values(k_true)
    dummy = jaxrod.ShapeTarget.from_solution(start, L0)
    prob0 = jaxrod.FitProblem(rod, param, dummy, "foundation_stiffness")
    truth = jaxrod.homotopy_solve(prob0.model(prob0.initial()), prob0.model(theta_true), start,
                               method="steps", steps=8)
    target = jaxrod.ShapeTarget.from_solution(truth, L0)
    prob = jaxrod.FitProblem(rod, param, target, where=lambda r: r.foundation_stiffness)
    return dict(rod=rod, start=start, param=param, theta_true=theta_true, truth=truth,
                prob=prob)


def test_parameterisations_positive_and_constant():
    b = jaxrod.BSplineProfile(8, scale=2.0, num_nodes=33)
    assert np.allclose(np.asarray(b.basis).sum(axis=1), 1.0)
    assert np.allclose(b.values(jnp.zeros(8)), 2.0)
    c = jnp.asarray(np.random.default_rng(0).normal(size=8) * 3)
    assert np.all(np.asarray(b.values(c)) > 0)
    f = jaxrod.FourierProfile(3, scale=0.5, positivity="softplus")
    assert np.allclose(f.values(f.constant(0.3)), 0.3, atol=1e-12)
    assert f.num_coefficients == 7


def test_recovery_noiseless(setup):
    """Noiseless target, truth inside the parameterisation: the profile is recovered to 2% and
    the shape to 1e-4 (of a deflection ~5)."""
    prob = setup["prob"]
    res = jaxrod.fit_profile(prob, prob.initial(), setup["start"], max_iter=15)
    k_true = np.asarray(setup["param"].values(setup["theta_true"]))
    err = np.linalg.norm(np.asarray(res.profile) - k_true) / np.linalg.norm(k_true)
    assert err < 2e-2
    assert float(jaxrod.shape_rmse(res.solution, setup["truth"])) < 1e-4
    assert res.history[-1] < 1e-3 * res.history[0]
    assert res.branch_jumps == 0 and not res.jumped and res.successful


def test_gradient_matches_central_differences(setup):
    prob, start = setup["prob"], setup["start"]
    theta = prob.initial() + jnp.asarray([0.05, -0.1, 0.08])
    sol = warm_solve(prob.model(theta), start)
    (val, _), grad = prob.value_and_grad(theta, sol)
    h = 1e-5
    fd = []
    for i in range(theta.shape[0]):
        e = jnp.zeros_like(theta).at[i].set(h)
        lp, _ = _loss(prob, theta + e, sol)
        lm, _ = _loss(prob, theta - e, sol)
        fd.append((float(lp) - float(lm)) / (2 * h))
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5, atol=1e-9 * float(val))
    # forward-mode Jacobian (used by Levenberg-Marquardt) agrees with reverse mode
    r, jac, _ = prob.residuals_and_jacobian(theta, sol)
    np.testing.assert_allclose(np.asarray(2 * jac.T @ r), np.asarray(grad), rtol=1e-8,
                               atol=1e-12)


def test_branch_jump_fires_on_mirror_branch(setup):
    start, rod = setup["start"], setup["rod"]
    mirrored = warm_solve(rod, mirror(start))
    assert bool(mirrored.successful)
    mid = N // 2
    assert float(mirrored.values[mid, 1]) * float(start.values[mid, 1]) < 0
    check = jaxrod.branch_jump(start, mirrored)
    assert bool(check.jumped) and float(check.correlation) < -0.9
    same = warm_solve(rod.with_growth(jnp.asarray(GROWTH + 0.002)), start)
    assert not bool(jaxrod.branch_jump(start, same).jumped)


def test_fit_rejects_branch_jumps(setup):
    """With a threshold of zero every trial step counts as a jump: the fit must not move."""
    prob = setup["prob"]
    res = jaxrod.fit_profile(prob, prob.initial(), setup["start"], max_iter=3,
                          jump_threshold=0.0)
    assert res.branch_jumps >= 1
    np.testing.assert_allclose(np.asarray(res.theta), np.asarray(prob.initial()))


def test_bad_targets_raise(setup):
    good = np.stack([np.linspace(0, L0, 50), np.sin(np.linspace(0, np.pi, 50))], axis=1)
    jaxrod.ShapeTarget.from_points(good, L0)
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        jaxrod.ShapeTarget.from_points(bad, L0)
    with pytest.raises(ValueError, match="at least"):
        jaxrod.ShapeTarget.from_points(good[::10], L0)
    with pytest.raises(ValueError, match="inconsistent"):
        jaxrod.ShapeTarget.from_points(good, 2 * L0)
    with pytest.raises(ValueError, match="shape"):
        jaxrod.ShapeTarget.from_points(good[:, :1], L0)
    target = jaxrod.ShapeTarget.from_points(good * 2, 2 * L0)
    with pytest.raises(ValueError, match="L0"):
        jaxrod.FitProblem(setup["rod"], setup["param"], target, "foundation_stiffness")
    with pytest.raises(ValueError, match="field"):
        jaxrod.FitProblem(setup["rod"], setup["param"], setup["prob"].target, "nonsense")
    with pytest.raises(ValueError, match="profiles"):
        jaxrod.FitProblem(setup["rod"], setup["param"], setup["prob"].target,
                          where=lambda r: r.growth)
    with pytest.raises(ValueError, match="failed"):
        jaxrod.FitProblem(setup["rod"], setup["param"], setup["prob"].target,
                          where=lambda r: r.no_such_field)


def test_where_callable_and_field_name_agree(setup):
    """`where=lambda rod: rod.foundation_stiffness` and the shorthand `"foundation_stiffness"`
    build the same rod and the same loss; each field name selects its own profile."""
    prob = setup["prob"]
    named = jaxrod.FitProblem(setup["rod"], setup["param"], prob.target, "foundation_stiffness")
    assert prob.field == named.field == "foundation_stiffness"
    theta = prob.initial().at[1].add(0.2)
    a, b = prob.model(theta), named.model(theta)
    s0 = jnp.linspace(0.0, L0, 17)
    ka = np.asarray(jnp.stack([a.foundation_stiffness(s, L0) for s in s0]))
    kb = np.asarray(jnp.stack([b.foundation_stiffness(s, L0) for s in s0]))
    np.testing.assert_array_equal(ka, kb)
    assert not np.allclose(ka, K0)  # the profile was really set
    np.testing.assert_allclose(float(_loss(prob, theta, setup["start"])[0]),
                               float(_loss(named, theta, setup["start"])[0]), rtol=1e-13)
    stiff = jaxrod.FitProblem(setup["rod"], setup["param"], prob.target,
                              where=lambda r: r.stiffness)
    assert stiff.field == "stiffness"
    m = stiff.model(theta)
    assert not np.allclose(np.asarray(jnp.stack([m.stiffness(s, L0) for s in s0])), 1.0)
    np.testing.assert_array_equal(
        np.asarray(jnp.stack([m.foundation_stiffness(s, L0) for s in s0])), K0)


def test_adam_reduces_loss(setup):
    """The optax Adam path (reverse-mode gradients): a few steps lower the loss, every
    accepted step is a genuine loss value and no branch jump is taken."""
    prob = setup["prob"]
    res = jaxrod.fit_profile(prob, prob.initial(), setup["start"], method="adam", max_iter=6,
                          learning_rate=0.05)
    assert res.history.shape == (7,)
    assert res.history[-1] < 0.5 * res.history[0]
    assert np.all(np.isfinite(res.history)) and res.branch_jumps == 0 and res.successful
    # the returned state is the best one seen, and its loss is what the history says
    val, _ = _loss(prob, res.theta, res.solution)
    np.testing.assert_allclose(float(val), res.history.min(), rtol=1e-8)
    with pytest.raises(ValueError, match="method"):
        jaxrod.fit_profile(prob, prob.initial(), setup["start"], method="sgd")


def test_growth_profile_level_is_not_a_free_coefficient(setup):
    """gamma = gamma0 * profile: a constant term in the profile duplicates log(gamma0)."""
    rod, target = setup["rod"], setup["prob"].target
    with pytest.raises(ValueError, match="constant"):
        jaxrod.FitProblem(rod, jaxrod.FourierProfile(2, symmetric=True), target, "growth_profile",
                       fit_growth=True)
    shape = jaxrod.FourierProfile(2, symmetric=True, constant=False, num_nodes=65)
    assert shape.num_coefficients == 2
    prob = jaxrod.FitProblem(rod, shape, target, "growth_profile", fit_growth=True)
    theta = prob.initial()
    np.testing.assert_allclose(np.asarray(theta), [0.0, 0.0, np.log(GROWTH)], atol=1e-12)
    m = prob.model(theta)
    np.testing.assert_allclose(float(m.local_growth(3.0)), GROWTH, rtol=1e-12)
    # level and shape are separate: theta[-1] scales gamma, the coefficients reshape it
    m2 = prob.model(theta.at[0].set(0.3))
    s0 = jnp.linspace(0.0, L0, 65)
    g = np.asarray(jnp.asarray([m2.local_growth(s) for s in s0]))
    np.testing.assert_allclose(np.log(g / GROWTH), 0.3 * np.cos(2 * np.pi * s0 / L0),
                               atol=1e-12)


def test_multistart_start_model_structure(setup):
    prob = setup["prob"]
    thetas = prob.initial()[None, :] + jnp.zeros((2, 1))
    with pytest.raises(ValueError, match="structure"):
        jaxrod.fit_multistart(prob, thetas, setup["start"], setup["rod"], max_iter=1)
    with pytest.raises(ValueError, match="shape"):
        jaxrod.fit_multistart(prob, thetas[0], setup["start"], max_iter=1)


def test_least_squares_recovers_exponential_decay():
    """The small dense LM driver, forward and reverse Jacobians, on a known-truth problem. It
    stops once `x` is converged to rounding (a step below `xtol`), not at `max_iter` after
    steps that only move within the rounding noise of the residuals."""
    t = jnp.linspace(0.0, 3.0, 40)
    y = 2.5 * jnp.exp(-1.3 * t) + 0.2

    def residuals(x):
        return x[0] * jnp.exp(-x[1] * t) + x[2] - y

    for jac in ("fwd", "rev"):
        res = jaxrod.least_squares(residuals, jnp.asarray([1.0, 0.5, 0.0]), jacobian=jac)
        np.testing.assert_allclose(np.asarray(res.x), [2.5, 1.3, 0.2], rtol=1e-9)
        assert res.successful and res.loss < 1e-24 and res.singular_values.shape == (3,)
    # With a residual at the optimum (the loss never reaches `tol`) the step test stops it
    # before the stall test would (four losses that do not decrease).
    noisy = y + 1e-3 * jnp.sin(7.0 * t)
    runs = [jaxrod.least_squares(lambda x: x[0] * jnp.exp(-x[1] * t) + x[2] - noisy,
                                 jnp.asarray([1.0, 0.5, 0.0]), xtol=xtol) for xtol in (1e-12, 0.0)]
    assert runs[0].iterations <= 7 < runs[1].iterations and all(r.successful for r in runs)
    np.testing.assert_allclose(runs[0].x, runs[1].x, rtol=1e-12)
    with pytest.raises(ValueError, match="jacobian"):
        jaxrod.least_squares(residuals, jnp.zeros(3), jacobian="central")
    with pytest.raises(ValueError, match="xtol"):
        jaxrod.least_squares(residuals, jnp.zeros(3), xtol=-1.0)


def test_least_squares_checks_inside_the_residuals():
    """A check that fails inside the residuals (`equinox.error_if`, as a solver's `throw=True`)
    rejects that trial step (its residuals are NaN) instead of raising, and the fit goes on; the
    compiled programs hold no host callback (JAX's persistent cache can store them); at `x0`
    the check's own message is raised."""
    from jax._src import compiler

    def residuals(x):
        x = eqx.error_if(x, x[0] > 3.0, "probe: x leaves the trusted range")
        return jnp.exp(x) - jnp.exp(2.0)

    callbacks = {}
    original = compiler.compile_or_get_cached

    def record(backend, module, devices, options, host_callbacks, *rest, **kw):
        callbacks[str(module.operation.attributes["sym_name"])] = len(host_callbacks)
        return original(backend, module, devices, options, host_callbacks, *rest, **kw)

    compiler.compile_or_get_cached = record
    try:
        # From 0 the first Newton step (to 6.4, max_step = 10) leaves the range: rejected.
        res = jaxrod.least_squares(residuals, jnp.asarray([0.0]), max_step=10.0)
    finally:
        compiler.compile_or_get_cached = original
    np.testing.assert_allclose(res.x, [2.0], rtol=1e-12)
    assert res.successful
    assert any("lin" in name for name in callbacks) and not any(callbacks.values()), callbacks
    with pytest.raises(eqx.EquinoxRuntimeError, match="leaves the trusted range"):
        jaxrod.least_squares(residuals, jnp.asarray([4.0]))


def test_cli_fit_rejects_an_unknown_study():
    """`jaxrod fit` names the studies it has (the run of one, `homeostasis_fit --quick --json`,
    is `tests/test_cli_fit_installed.py`'s, from an installed wheel)."""
    from jaxrod.internal import main

    with pytest.raises(SystemExit):
        main(["fit", "no_such_study"])
