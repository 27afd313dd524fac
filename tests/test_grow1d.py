"""Tests for the time-dependent 1D growing rod (`_quasistatic`, `_grow1d`, `_sweep1d`,
`_slough1d`, `_cli_grow1d`).

Compilation dominates the run time, so the tests share two compiled simulations: the adaptive
`Tsit5` one (`_adaptive`: 16 intervals, 11 saves, `throw=False`, as the CLI runs it, and as
notebook 04 runs its reduced-size simulations, so that its kernel finds this program in the
persistent compilation cache) and the forward Euler one (`_euler`, 2 saves, `throw=True`).
Every built-in growth law, parameter value, frame, mesh grading and ODE tolerance reuses them
(laws are converted to one pytree shape, numbers are passed as arrays); new compilations are
only for a new interval count, a new integrator, reverse-mode differentiation, the batched
sweep and the sloughing model.
"""

import json

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import count_compilations

from jaxrod import (
    EverPresentFeedback,
    GrowingRod1D,
    ThresholdFeedback,
    WntGrowth,
    evolve,
    grow1d,
    make_growth_law,
    rigid_growth,
    wnt,
)
from jaxrod.internal import main

N, SAVES = 16, 2
ADAPTIVE_SAVES = 11  # the save count of notebook 04 (`SAVE`): one compiled program for both


def _a(x):
    return jnp.asarray(x, float)


def _adaptive(law, k=1000.0, rho=10.0, sigma_w=0.16, t1=1.0, grading=1.0, frame="eulerian",
              num_intervals=N, **kw):
    return grow1d(law, k=_a(k), rho=_a(rho), sigma_w=_a(sigma_w), t1=_a(t1),
                  grading=_a(grading), frame=frame, num_saves=ADAPTIVE_SAVES,
                  num_intervals=num_intervals, throw=False, **kw)


def _euler(law, dt, k=1000.0, rho=10.0, sigma_w=0.16, t1=1.0, **kw):
    return grow1d(law, k=_a(k), rho=_a(rho), sigma_w=_a(sigma_w), t1=_a(t1),
                  num_saves=SAVES, num_intervals=N, method="euler", dt=_a(dt), **kw)


def _common_form(law):
    """The common internal form `grow1d` runs a built-in law in (its result's `law`), from one
    step of the shared Euler simulation."""
    return _euler(law, 0.05, t1=0.05).law


def test_canonical_law_same_rates():
    w = jnp.linspace(0.0, 1.0, 7)
    n = jnp.linspace(-0.9, 0.2, 7)
    for law in (WntGrowth(), EverPresentFeedback(3.0, -0.4), ThresholdFeedback(3.0, -0.4),
                ThresholdFeedback(3.0, -0.4, smoothing=0.05)):
        np.testing.assert_allclose(_common_form(law).rate(w, n), law.rate(w, n), rtol=1e-14,
                                   atol=1e-15)


# (a) ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["everpresent", "threshold", "wnt"])
def test_large_k_matches_closed_form(kind):
    """k -> inf closed forms (4.13)-(4.28) at every state-grid node, i.e. for W(S0) from 1
    down to ~0.

    The finite-k correction is O(1/k): s - p = n' / (k s') and p drifts by O(rho t / k), so
    gamma differs from the rigid limit by O(mu t / k) relative (the constant grows with t). At
    t = 2 we measured max relative errors 4.0e-2 (k = 1e4) and 6.3e-3 (k = 1e5) for the
    threshold law: we check < 1e-2 at k = 1e5 and a drop by 4-15x per decade of k (first order
    in 1/k; the h = 1/16 mesh error of the steep Wnt profile is part of the remainder).
    """
    law = make_growth_law(kind, 10.0, -0.4)
    errs = []
    for k in (1e4, 1e5):
        r = _adaptive(law, k=k, t1=2.0)  # t = 2 passes the switching time t* = 0.51 at W = 1
        assert bool(r.successful)
        ref = rigid_growth(law, r.ts[:, None], wnt(r.S0))
        errs.append(float(jnp.max(jnp.abs(r.gamma / ref - 1.0))))
    if kind == "wnt":  # gamma = e^{W(s) t} with s -> S0 (measured 2.5e-3 at k = 1e5)
        assert errs[1] < 1e-2, errs
        return
    assert errs[1] < 1e-2, errs
    assert 4.0 < errs[0] / errs[1] < 15.0, errs


@pytest.mark.slow
def test_large_k_lagrangian_frame():
    """In the rigid limit s = S0, so the Lagrangian variant has the same closed form."""
    law = make_growth_law("threshold", 10.0, -0.4)
    r = _adaptive(law, k=1e5, t1=2.0, frame="lagrangian")
    ref = rigid_growth(law, r.ts[:, None], wnt(r.S0))
    assert float(jnp.max(jnp.abs(r.gamma / ref - 1.0))) < 1e-2
    # at finite k the frames differ, the Eulerian W(s) seeing material pushed outwards
    e = _adaptive(law, k=100.0, t1=2.0)
    lag = _adaptive(law, k=100.0, t1=2.0, frame="lagrangian")
    assert float(jnp.max(jnp.abs(e.gamma - lag.gamma))) > 1e-3


# (b) ---------------------------------------------------------------------------------------


def test_time_refinement_euler_first_order_and_adaptive_agreement():
    """Forward Euler (the thesis's scheme) converges with order 1 to the adaptive solution."""
    law = make_growth_law("threshold", 10.0, -0.4)
    ref = _adaptive(law, k=1000.0, t1=1.0, rtol=1e-6)
    dts = np.array([0.1, 0.05, 0.025])
    errs = []
    for dt in dts:
        r = _euler(law, dt, k=1000.0, t1=1.0)
        assert bool(r.successful)
        errs.append(float(jnp.max(jnp.abs(r.gamma[-1] - ref.gamma[-1]))))
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 0.85 < order < 1.15, (errs, order)
    assert errs[-1] < 2e-2


@pytest.mark.slow
def test_bosh3_agrees_with_tsit5():
    """Both adaptive methods keep the local error of every step below `rtol |y| + atol`, so
    their global errors, and hence their difference, are at most ~ (number of steps) x rtol
    (relative; the growth problem is not unstable, errors are not amplified beyond that)."""
    law = make_growth_law("threshold", 10.0, -0.4)
    rtol = 1e-6
    ref = _adaptive(law, k=1000.0, t1=1.0, rtol=rtol)
    b = _adaptive(law, k=1000.0, t1=1.0, rtol=rtol, method="bosh3")
    assert bool(ref.successful) and bool(b.successful)
    steps = int(ref.evolution.num_steps) + int(b.evolution.num_steps)
    # At the start and the end of the run (the two saves of a 2-save run): the saves in between
    # are values of each method's dense interpolant, whose error the step control does not bound.
    ends = jnp.array([0, -1])
    diff = float(jnp.max(jnp.abs(b.gamma[ends] - ref.gamma[ends]) / ref.gamma[ends]))
    assert diff < steps * rtol, (diff, steps)


@pytest.mark.slow
def test_mesh_refinement():
    """Collocation + midpoint states: the growth converges at high order in h (LobattoIIIA is
    fourth order at the nodes; we require a fitted order > 3 from h = 1/8, 1/16, 1/32), with
    the time error (rtol = 1e-10) well below the differences."""
    law = make_growth_law("everpresent", 10.0, -0.4)
    vals = {}
    for n in (8, 16, 32):
        r = _adaptive(law, k=100.0, t1=1.0, num_intervals=n, rtol=1e-10, atol=1e-12)
        assert bool(r.successful)
        vals[n] = np.asarray(r.gamma[-1][:: n // 4])  # S0 = 0, 1/8, ..., 1 (common points)
    d1 = np.max(np.abs(vals[8] - vals[16]))
    d2 = np.max(np.abs(vals[16] - vals[32]))
    order = np.log2(d1 / d2)
    assert order > 3.0, (d1, d2, order)


@pytest.mark.slow
def test_graded_mesh_converges_to_uniform():
    """A mesh graded towards the base (`S0 = (j/N)^2`) solves the same problem: at the
    common points (S0 = 0 and 1) it agrees with a uniform mesh to the discretisation error
    (their difference is at most the sum of the two errors, ~ (d1 - d2 of the refinement
    test) ~ 1e-5 at N = 16)."""
    law = make_growth_law("everpresent", 10.0, -0.4)
    u = _adaptive(law, k=100.0, t1=1.0)
    g = _adaptive(law, k=100.0, t1=1.0, grading=2.0)
    assert bool(u.successful) and bool(g.successful)
    nodes = (np.arange(N + 1) / N) ** 2
    np.testing.assert_allclose(g.S0[::2], nodes, atol=1e-15)
    np.testing.assert_allclose(g.S0[1::2], 0.5 * (nodes[1:] + nodes[:-1]), atol=1e-15)
    for idx in (0, -1):
        assert abs(float(g.gamma[-1, idx] / u.gamma[-1, idx]) - 1.0) < 1e-4


# (c) ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_gradients_match_finite_differences():
    """Reverse mode (diffrax RecursiveCheckpointAdjoint + implicit BVP derivatives) vs central
    differences, for gamma(S0 = 0, t = 1) + mean gamma. Fixed-step Euler so the discrete map
    is smooth in the parameters (adaptive step selection would add noise to the differences).

    With h = 1e-5 x the truncation error of the differences is ~ h^2 f''' ~ 1e-10 relative;
    the BVP solves converge quadratically to round-off, so the output noise is ~ 1e-14 and
    its effect 1e-14 / h <~ 1e-8 relative; rtol = 1e-5 leaves room for Newton's iteration
    count changing between x - h and x + h, but would catch any wrong derivative term."""
    def out(params):
        k, rho, mu, sig = params
        law = EverPresentFeedback(mu, -0.4)
        r = grow1d(law, k=k, rho=rho, sigma_w=sig, t1=_a(1.0), num_saves=SAVES,
                   num_intervals=N, method="euler", dt=_a(0.05))
        return r.gamma[-1, 0] + jnp.mean(r.gamma[-1])

    x = jnp.array([100.0, 10.0, 2.0, 0.16])
    g = jax.grad(out)(x)
    for i in range(4):
        h = 1e-5 * float(x[i])
        e = jnp.zeros(4).at[i].set(h)
        fd = (out(x + e) - out(x - e)) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-5, atol=1e-9)
    assert all(abs(float(v)) > 1e-6 for v in g)


# (d) ---------------------------------------------------------------------------------------


def test_no_recompile_for_new_parameters():
    # The counter sees a compilation (so that the check below can fail) ...
    with count_compilations() as lowered:
        jax.jit(lambda x: 2.0 * x + 1.0)(_a(1.0))
    assert len(lowered) >= 1
    law = make_growth_law("threshold", 10.0, -0.4)
    _adaptive(law, k=500.0, t1=1.0)
    # ... and new laws, parameters, frame, mesh grading and ODE tolerances (arrays too) compile
    # nothing new.
    with count_compilations() as lowered:
        r1 = _adaptive(make_growth_law("threshold", 3.0, -0.3), k=700.0, rho=5.0, t1=1.5)
        r2 = _adaptive(make_growth_law("everpresent", 1.0, -0.4), k=50.0, sigma_w=0.2, t1=0.5)
        r3 = _adaptive(law, k=50.0, t1=0.5, frame="lagrangian", grading=1.5, rtol=1e-5,
                       atol=1e-7)
    assert lowered == [], lowered
    assert bool(r3.successful)
    assert float(r1.ts[-1]) == 1.5 and float(r2.ts[-1]) == 0.5


# (e) ---------------------------------------------------------------------------------------


def test_bad_input_errors():
    law = make_growth_law("threshold", 10.0, -0.4)
    with pytest.raises(ValueError, match="k must be finite and >= 0"):
        grow1d(law, k=-1.0)
    with pytest.raises(ValueError, match="rho must be finite and > 0"):
        grow1d(law, rho=0.0)
    with pytest.raises(ValueError, match="t1 must be finite and > 0"):
        grow1d(law, t1=0.0)
    with pytest.raises(ValueError, match="sigma_w"):
        grow1d(law, sigma_w=-0.1)
    with pytest.raises(ValueError, match="frame must be 'eulerian'"):
        grow1d(law, frame="eulerain")
    with pytest.raises(ValueError, match="method must be"):
        grow1d(law, method="rk4")
    with pytest.raises(ValueError, match="mu must be >= 0"):
        grow1d(EverPresentFeedback(-1.0, -0.4))
    with pytest.raises(ValueError, match="law must be an AbstractGrowthLaw"):
        grow1d("threshold")
    with pytest.raises(ValueError, match="unknown growth law"):
        make_growth_law("logistic")
    with pytest.raises(ValueError, match="num_intervals"):
        grow1d(law, num_intervals=1)
    with pytest.raises(ValueError, match="warm_start"):
        grow1d(law, warm_start="previous")
    with pytest.raises(ValueError, match="grading must be finite and >= 1"):
        grow1d(law, grading=0.5)


def test_failure_is_reported():
    """Forward Euler with dt = 0.05 is unstable at k = 1e4 under strong compression: the rod
    reaches 1 + n < 0 (no admissible equilibrium). This must be reported (the `bvp_failed`
    message), not returned as a plausible answer."""
    law = make_growth_law("threshold", 0.1, -0.4)
    with pytest.raises(Exception, match="mechanical boundary value problem failed"):
        _euler(law, 0.05, k=1e4, t1=5.0)


def test_runtime_checks_of_bad_values():
    """Traced values cannot be checked in Python: the model's `check` and `evolve` raise at
    run time instead, with a message saying what is allowed."""
    law = _common_form(make_growth_law("threshold", 10.0, -0.4))

    @eqx.filter_jit
    def checked(k, rho, sigma_w):
        model = GrowingRod1D(law, k, rho, sigma_w, num_intervals=4)
        return model.check(model.initial_state()).gamma

    assert bool(jnp.all(checked(_a(1.0), _a(1.0), _a(0.1)) == 1.0))
    for args, msg in (((-1.0, 1.0, 0.1), "stiffness k must be finite and >= 0"),
                      ((jnp.inf, 1.0, 0.1), "stiffness k must be finite and >= 0"),
                      ((1.0, 0.0, 0.1), "remodelling rate rho must be finite and > 0"),
                      ((1.0, jnp.nan, 0.1), "remodelling rate rho must be finite and > 0"),
                      ((1.0, 1.0, 0.0), "sigma_W must be > 0")):
        with pytest.raises(Exception, match=msg):
            jax.block_until_ready(checked(*(_a(x) for x in args)))
    # The same checks inside the shared compiled simulation (`evolve` as `grow1d` calls it).
    model = GrowingRod1D(law, _a(1000.0), _a(0.0), _a(0.16), num_intervals=N)
    kw = dict(solver=diffrax.Tsit5(), rtol=1e-6, atol=1e-8, throw=False)
    saves = jnp.linspace(0.0, 1.0, ADAPTIVE_SAVES)  # the shape `_adaptive` saves
    with pytest.raises(Exception, match="rho must be finite and > 0"):
        jax.block_until_ready(evolve(model, model.initial_state(), 0.0, _a(0.1),
                                        saveat=0.1 * saves, **kw).states)
    model = GrowingRod1D(law, _a(1000.0), _a(10.0), _a(0.16), num_intervals=N)
    with pytest.raises(Exception, match="saveat must be non-decreasing times"):
        jax.block_until_ready(evolve(model, model.initial_state(), 0.0, _a(0.1),
                                        saveat=0.2 * saves, **kw).states)


# (f) ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_sweep_classification_and_vmap():
    """Threshold feedback gives `maximal_away_from_base` for large k and mu (Fig. 4.12); the
    ever-present law never does (Fig. 4.11, and the k -> inf proof of section 4.3.2).

    The sweep's numerics are what makes the ever-present classification right: at large mu
    the final profile is small (|g| ~ 1e-3 at t = 3-5, growth nearly arrested), and an ODE
    error d gamma / gamma shows up in g = W + mu (n - n*) amplified by ~ mu (measured: an error
    ~ mu rtol in g at the top), so `rtol = 1e-4` put a spurious maximum at the top; and the
    stress has a boundary layer of width ~ 1/sqrt(k) at the base, which an under-resolved
    uniform mesh turned into a spurious maximum just above it (graded mesh). One batched
    compilation serves both laws; the batched (`vmap`) results agree with the unbatched ones
    (same compiled simulation as the other tests) to the ODE error: batched and unbatched
    arithmetic round differently, so the adaptive step sequences differ, and the final g of
    each has an error ~ mu rtol (measured above), so they differ by at most ~ 2 mu rtol.
    """
    from jaxrod import growth_sweep

    ks = jnp.array([10.0, 3000.0])
    mus = jnp.array([0.3, 50.0])
    rtol = 1e-7
    kw = dict(t=3.0, num_intervals=N, grading=2.0, rtol=rtol, atol=1e-2 * rtol)
    thr = growth_sweep("threshold", ks, mus, **kw)
    ever = growth_sweep("everpresent", ks, mus, **kw)
    assert bool(jnp.all(thr.successful)) and bool(jnp.all(ever.successful))
    assert int(thr.regime[1, 1]) == 2  # k = 3000, mu = 50
    assert float(thr.s_argmax[1, 1]) > 0.05  # a genuine interior maximum, not a layer
    assert int(thr.regime[0, 0]) in (0, 1)  # weak feedback: maximal at the base
    assert not bool(jnp.any(ever.regime == 2)), ever.regime
    for sweep, kind in ((thr, "threshold"), (ever, "everpresent")):
        r = _adaptive(make_growth_law(kind, 50.0, -0.4), k=3000.0, t1=3.0, grading=2.0,
                      rtol=rtol, atol=1e-2 * rtol)
        np.testing.assert_allclose(sweep.s[1, 1], r.s[-1], rtol=0, atol=10 * rtol)
        np.testing.assert_allclose(sweep.incremental_growth[1, 1], r.incremental_growth[-1],
                                   rtol=0, atol=2 * 50.0 * rtol)
        assert int(sweep.regime[1, 1]) == int(r.regime)


# (g) CLI -----------------------------------------------------------------------------------


def _cli(argv):
    return main(argv)


def test_cli_json_and_out(tmp_path, capsys):
    rc = _cli(["grow1d", "--law", "threshold", "--k", "1000", "--mu", "10", "--t", "1",
               "--intervals", str(N), "--saves", str(ADAPTIVE_SAVES), "--json", "--out",
               str(tmp_path)])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    # The command reports the classification of the same simulation through the library.
    same = _adaptive(make_growth_law("threshold", report["mu"], report["n_star"]),
                     k=report["k"], rho=report["rho"], sigma_w=report["sigma_w"], t1=report["t"])
    # (threshold law, k = 1000, mu = 10, t = 1: the growth rate peaks away from the base)
    assert report["regime"] == same.regime_name == "maximal_away_from_base", report["regime"]
    for key in ("s_argmax", "s", "incremental_growth", "k", "mu", "n_star", "rho"):
        assert key in report
    assert len(report["s"]) == len(report["incremental_growth"]) == 2 * N + 1
    assert (tmp_path / "grow1d.png").stat().st_size > 1000
    assert json.loads((tmp_path / "grow1d.json").read_text())["regime"] == report["regime"]


@pytest.mark.parametrize(
    "argv",
    [["--k", "-1"], ["--rho", "0"], ["--t", "nan"], ["--nstar", "0.2"], ["--law", "foo"],
     ["--intervals", "2"], ["--mu", "abc"], ["--grading", "0.5"]],
)
def test_cli_bad_values(argv, capsys):
    with pytest.raises(SystemExit) as info:
        _cli(["grow1d", *argv])
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err


# Beyond the thesis: sloughing --------------------------------------------------------------


@pytest.mark.slow
def test_slough_approaches_homeostasis():
    """With material shed at s = 1 (free top end, n = 0 there) the rod sheds material, the
    base stress settles (t = 4-6) and the Eulerian stress profile moves towards the homeostasis
    (4.53)-(4.57) at the emerging n(0): its distance drops from 0.94 (t = 2) to 0.24 (t = 6,
    measured). It does not go to zero: in longer runs (t = 20) the distance stays ~0.15-0.3
    while n(0) drifts slowly towards n* - 1/mu, where base growth stops (open question; see
    `_slough1d`), so only the drop is asserted.

    The C1 Hermite interpolation of the material states keeps the ODE step rejections a
    minority (measured 47-64 of 167-194 steps; with linear interpolation most were rejected).
    """
    from jaxrod import compare_slough_homeostasis, simulate_slough

    model, evo = simulate_slough(t1=6.0, num_saves=4, num_intervals=32, num_points=161,
                                 rtol=1e-5, atol=1e-7)
    c = compare_slough_homeostasis(model, evo)
    assert bool(evo.successful)
    assert int(evo.num_rejected_steps) < int(evo.num_accepted_steps)
    assert bool(jnp.all(c.homeostasis_ok > 0))
    n_err = np.asarray(c.n_error)
    assert n_err[-1] < 0.4 * n_err[1], n_err
    assert float(c.length[-1]) < 0.6  # material has been shed
    assert abs(float(c.n0[-1]) - float(c.n0[-2])) < 0.02  # the base stress has settled
    assert float(jnp.min(c.points_in_rod)) > 100  # the material grid resolves the rod
