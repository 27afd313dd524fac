"""Chapter 3 turnover, signalling and age: sloughing on a shrinking reference domain
(3.27)-(3.28), (3.39)-(3.40), Wnt-driven growth in the material and current frames (3.37), and
the age field (3.29), against closed forms where they exist.

Three compiled simulations (timed sloughing, Wnt growth, Wnt growth with age-dependent
sloughing), each reused across parameter values.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod as jr

N = 32
K = 868.0
f64 = lambda x: jnp.asarray(x, jnp.float64)
T0 = 0.01
TOL = dict(rtol=f64(1e-8), atol=f64(1e-10))


def _switch_integral(t, onset, steepness=10.0):
    """`int_{T0}^t (1/2)(1 + tanh(c (s - T))) ds`."""
    def antiderivative(s):
        return 0.5 * (s + np.log(np.cosh(steepness * (s - onset))) / steepness)

    return antiderivative(t) - antiderivative(T0)


@pytest.fixture(scope="module")
def timed():
    """gamma_dot = 1 and sloughing switched on at T = 1 (3.39), to t = 3."""
    model = jr.GrowingRod2D(jr.RemodellingFoundation(f64(10.0), f64(K)),
                            jr.UniformGrowth(f64(1.0)), num_intervals=N,
                            sloughing=jr.TimedSloughing(f64(1.0), f64(1.0)))
    saves = f64([0.5, 1.0, 2.0, 2.5, 3.0])
    return model, jr.grow(model, f64(3.0), saves, t0=T0, **TOL)


def _wnt_model(frame, sloughing=None, rho=10.0):
    return jr.GrowingRod2D(jr.RemodellingFoundation(f64(rho), f64(K)),
                           jr.WntSignalGrowth(f64(0.16), frame), num_intervals=N,
                           sloughing=sloughing)


@pytest.fixture(scope="module")
def wnt():
    """Wnt-driven growth, sigma_W = 0.16, in both frames (one compiled simulation), to t = 2,
    on a slowly remodelling foundation (rho = 1; see `test_wnt_frames`)."""
    out = {}
    for frame in ("lagrangian", "eulerian"):
        model = _wnt_model(frame, rho=1.0)
        out[frame] = model, jr.grow(model, f64(2.0), f64([1.0, 2.0]), t0=T0, **TOL)
    return out


def test_sloughing_balances_growth(timed):
    """With sloughing at the growth rate the total length stops growing, following the
    closed form l = 1 + t - mu(t), L_mu = 1 - mu / (2 (1 + t)) (uniform gamma = 1 + t),
    while the morphology settles and material points keep moving out."""
    model, res = timed
    assert res.successful
    t = np.asarray(res.ts)
    mu = _switch_integral(t, 1.0)
    np.testing.assert_allclose(res.states.gamma[:, 0], 1.0 + t, rtol=1e-12)
    np.testing.assert_allclose(res.measures.length, 1.0 + t - mu, rtol=1e-6)
    np.testing.assert_allclose(res.measures.boundary, 1.0 - mu / (2 * (1.0 + t)), rtol=1e-6)
    length = np.asarray(res.measures.length)
    assert length[1] > length[0] + 0.4  # growing before the onset
    np.testing.assert_allclose(length[2:], length[2], rtol=1e-6)  # plateau after it
    depth = np.asarray(res.measures.depth)
    assert abs(depth[4] - depth[3]) < 0.01 * depth[4]
    pts = np.asarray(jr.tracked_points(model, res, [0.6, 0.7, 0.9]))
    assert np.all(np.isfinite(pts[:, :2]))
    assert abs(depth[4] - depth[2]) < 0.01 * depth[4]  # static from t = 2 to 3 ...
    moved = np.linalg.norm(pts[4, :2] - pts[2, :2], axis=-1)
    assert np.all(moved > 0.02)  # ... while material points migrate
    assert np.all(np.isnan(pts[2:, 2]))  # S0 = 0.9 has been sloughed (L_mu < 0.9 by t = 2)
    assert np.all(np.isfinite(pts[:2, 2]))


def test_wnt_frames(wnt):
    """Fig. 3.14: a Lagrangian signal W(S0) spreads with the material and raises peaks
    P_a > 0 beside a deeper invagination; an Eulerian W(s) keeps growth central and P_a ~ 0.
    The Lagrangian growth is exactly gamma = exp(W(S0) t).

    With k = 868 this holds for a slowly remodelling foundation (rho = 1, here); at the
    thesis's rho = 10 neither frame raises a peak by t = 3 (the attachments follow the rod
    too fast), and on an elastic foundation (rho = 0) both do."""
    (lm, lag), (_, eul) = wnt["lagrangian"], wnt["eulerian"]
    assert lag.successful and eul.successful
    assert float(lag.measures.peak[-1]) > 0.05
    assert float(lag.measures.peak[-1]) > 5 * float(lag.measures.peak[0])  # a rising peak
    assert float(jnp.max(eul.measures.peak)) < 2e-3
    assert float(lag.measures.depth[-1]) > float(eul.measures.depth[-1])
    w = np.exp(-(((np.asarray(lm.grid) - 0.5) / 0.16) ** 2))
    np.testing.assert_allclose(lag.states.gamma, np.exp(np.outer(lag.ts, w)), rtol=1e-6)


def test_age_lowest_where_growth_highest(wnt):
    """Fig. 3.17: the age (3.29) is lowest where incremental growth gamma_dot/gamma is
    highest. For the Lagrangian signal it is `A = (1 - exp(-W t)) / W` exactly (up to the
    O(t0^2) start)."""
    (lm, lag), (em, eul) = wnt["lagrangian"], wnt["eulerian"]
    w = np.exp(-(((np.asarray(lm.grid) - 0.5) / 0.16) ** 2))
    t = np.asarray(lag.ts)[:, None]
    exact = np.where(w > 1e-12, -np.expm1(-w * t) / np.maximum(w, 1e-300), t)
    np.testing.assert_allclose(lag.states.age, exact, atol=1e-4)
    i = -1
    state = jax.tree_util.tree_map(lambda x: x[i], eul.states)
    sol = jax.tree_util.tree_map(lambda x: x[i], eul.evolution.mechanics)
    fields = em.fields(state, sol)
    incremental = np.asarray(em.growth.rate(eul.ts[i], fields) / fields.gamma)
    age = np.asarray(state.age)
    assert np.argmin(age) == np.argmax(incremental) == N  # the centre S0 = 1/2
    rank = lambda v: np.argsort(np.argsort(v))  # noqa: E731
    spearman = np.corrcoef(rank(age), rank(incremental))[0, 1]
    assert spearman < -0.95
    assert float(age.max()) > 1.9 and float(age.min()) < 1.0  # ends age at ~ rate 1


def test_age_dependent_sloughing():
    """Fig. 3.22: sloughing switched on by the age at the domain's end (3.40). Before the end
    material reaches A* = 1.5 the domain does not move; after, the sloughing rate (1) exceeds
    the total Wnt growth (~ sigma_W sqrt(pi) ~ 0.28), so the rod shortens and flattens, and
    the run stops cleanly when it has shortened to the gap (t ~ 2.1)."""
    model = _wnt_model("eulerian", jr.AgeSloughing(f64(1.5), f64(1.0)))
    res = jr.grow(model, f64(2.5), f64([1.0, 1.4, 1.8, 2.5]), t0=T0, **TOL)
    assert bool(res.stopped)
    assert 1.8 < float(res.t_final) < 2.5
    np.testing.assert_array_equal(res.valid, [True, True, True, False])
    boundary = np.asarray(res.measures.boundary)[:3]
    length = np.asarray(res.measures.length)[:3]
    depth = np.asarray(res.measures.depth)[:3]
    age_end = [float(jnp.interp(b, model.grid, a))
               for b, a in zip(res.states.boundary[:3], res.states.age[:3], strict=True)]
    assert age_end[0] < 1.1 and age_end[2] > 1.5  # the end ages at about rate 1
    assert boundary[0] > 1 - 1e-4 and boundary[1] > 0.99  # the tanh switch is not sharp
    assert boundary[2] < 0.95
    assert length[1] > length[0] and length[2] < length[1]
    assert depth[2] < depth[1]  # sloughing faster than growth: the invagination shallows
