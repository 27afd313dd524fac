"""Tests for the Chapter 3 growing rod (`_morpho`, `_foundations`).

Compilation dominates: the tests share one compiled simulation per foundation type
(elastic, remodelling, viscoelastic) on a 32-interval mesh, plus one gradient.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrod._bvp import solve_bvp
from jaxrod._collocation import LobattoIIIA
from jaxrod._foundations import ElasticFoundation, RemodellingFoundation, ViscoelasticFoundation
from jaxrod._morpho import GrowingRod2D, UniformGrowth, grow, morpho_measures
from jaxrod._rod import InextensibleRod
from jaxrod._solution import Guess

N = 32
f64 = lambda x: jnp.asarray(x, jnp.float64)
T0 = f64(0.01)
K = 868.0
# One tolerance for all runs, tight enough for finite differences (arrays: no recompiles).
TOL = dict(rtol=1e-8, atol=1e-10)
SAVES = f64([0.5, 1.0])


def _run(foundation, t1=1.0, saves=SAVES, growth=None, **kw):
    model = GrowingRod2D(foundation=foundation, growth=growth, num_intervals=N)
    return model, grow(model, f64(t1), saves, t0=T0, **TOL, **kw)


@pytest.fixture(scope="module")
def remodelling():
    """Runs to t = 1 for rho = 0 (elastic), 1 and 10: one compiled simulation."""
    return {rho: _run(RemodellingFoundation(f64(rho), f64(K))) for rho in (0.0, 1.0, 10.0)}


@pytest.fixture(scope="module")
def viscoelastic():
    """SLS, beta = 0.5: growth to t = 1 then (gamma_dot = 0) relaxation to t = 2."""
    out = {}
    for nu in (0.05, 0.5):
        out[nu] = _run(
            ViscoelasticFoundation(f64(0.5), f64(nu), f64(K)),
            t1=2.0,
            saves=f64([1.0, 2.0]),
            growth=UniformGrowth(f64(1.0), stop=f64(1.0)),
        )
    return out


def test_elastic_matches_static_solve(remodelling):
    """Elastic (rho = 0): no memory, so the evolved equilibrium at t (gamma = 1 + t) is the
    static one: the Chapter 2 inextensible rod with L0 = 1 and k -> gamma k (the forces per
    current length of (3.3)) solved from the automatic guess of an `ElasticFoundation`
    model. The upward guess gives the mirror image."""
    model, res = remodelling[0.0]
    assert res.successful
    elastic = GrowingRod2D(ElasticFoundation(f64(K)), num_intervals=N)
    for i, t in enumerate((0.5, 1.0)):
        gamma = 1.0 + t
        np.testing.assert_allclose(res.states.gamma[i], gamma, rtol=1e-12)
        sol_t = jax.tree_util.tree_map(lambda x: x[i], res.evolution.mechanics)
        state = elastic.initial_state(f64(t))
        guess = elastic.guess(f64(t), state)
        rod = InextensibleRod(length=1.0, growth=gamma, foundation_stiffness=gamma * K)
        static = solve_bvp(rod, LobattoIIIA(), guess)
        assert static.converged
        np.testing.assert_allclose(sol_t.values, static.values, atol=1e-6)
        np.testing.assert_allclose(guess.values, static.values, atol=1e-8)
        assert float(sol_t.evaluate(0.5)[1]) < 0  # invaginates downwards
    up = GrowingRod2D(ElasticFoundation(f64(K)), direction=1, num_intervals=N)
    g_up = up.guess(f64(1.0), state)
    np.testing.assert_allclose(g_up.values[:, 1], -static.values[:, 1], atol=1e-8)
    m = morpho_measures(elastic, state, static)
    np.testing.assert_allclose(m.depth, res.measures.depth[-1], rtol=1e-6)
    # At t = 0 the rod exactly spans the gap: no buckled state to start from (same compile).
    with pytest.raises(Exception, match="longer than the gap"):
        grow(model, f64(0.5), SAVES, t0=f64(0.0), **TOL)


def test_faster_remodelling_deepens(remodelling):
    d = {rho: np.asarray(r.measures.depth) for rho, (_, r) in remodelling.items()}
    assert all(bool(r.successful) for _, r in remodelling.values())
    # thesis: faster remodelling, deeper invagination (rho = 0 is elastic)
    assert d[10.0][-1] > d[1.0][-1] > d[0.0][-1] > 0.2
    assert d[10.0][-1] > d[10.0][0]  # deepens during growth
    m = remodelling[10.0][1].measures
    assert np.all(np.isfinite(np.asarray(m.net_axial_stress)))
    assert np.all(np.asarray(m.net_foundation_stress) > 0)
    np.testing.assert_allclose(m.aspect, m.width / m.depth)


def test_faster_viscoelastic_relaxation_deepens(viscoelastic):
    d = {nu: np.asarray(r.measures.depth) for nu, (_, r) in viscoelastic.items()}
    assert all(bool(r.successful) for _, r in viscoelastic.values())
    assert d[0.5][0] > d[0.05][0]  # at t = 1: larger nu, deeper


def test_viscoelastic_after_growth_stops(viscoelastic):
    """gamma_dot = 0 after t = 1: gamma stays fixed while the foundation stress keeps relaxing
    and the shape keeps moving.

    Note: the thesis reports that the depth *decreases* after growth stops for small nu; in
    this model (vector form of (3.16), k = 868) it increases slightly for nu = 0.05 and 0.5
    (the relaxing foundation gets softer), so the depth's sign is not asserted here.
    """
    for nu, (_, r) in viscoelastic.items():
        np.testing.assert_allclose(r.states.gamma[:, 0], 2.0, rtol=1e-10)
        m = r.measures
        assert float(m.net_foundation_stress[1]) < float(m.net_foundation_stress[0])
        assert abs(float(m.depth[1] - m.depth[0])) > 1e-4


@pytest.mark.slow
def test_depth_gradient_wrt_rho(remodelling):
    """d D_a(t = 1) / d rho by forward mode (the jvp compiles once, ~80 s) vs central finite
    differences (which reuse the fixture's compiled simulation)."""
    model = remodelling[1.0][0]

    def depth(rho, adjoint=diffrax.RecursiveCheckpointAdjoint()):
        m = eqx.tree_at(lambda m_: m_.foundation.rho, model, rho)
        return grow(m, f64(1.0), SAVES, t0=T0, adjoint=adjoint, **TOL).measures.depth[-1]

    rho0, h = 5.0, 1e-3
    _, tangent = jax.jvp(lambda r: depth(r, diffrax.ForwardMode()), (f64(rho0),), (f64(1.0),))
    fd = (depth(f64(rho0 + h)) - depth(f64(rho0 - h))) / (2 * h)
    assert float(tangent) > 0
    np.testing.assert_allclose(tangent, fd, rtol=1e-5)


def test_bad_input():
    with pytest.raises(ValueError, match="direction"):
        GrowingRod2D(direction=0)
    with pytest.raises(ValueError, match="rho"):
        RemodellingFoundation(-1.0)
    with pytest.raises(ValueError, match="beta"):
        ViscoelasticFoundation(beta=2.0)
    with pytest.raises(ValueError, match="nu"):
        ViscoelasticFoundation(nu=-0.1)
    with pytest.raises(ValueError, match="k"):
        ElasticFoundation(k=float("nan"))
    with pytest.raises(ValueError, match="foundation"):
        GrowingRod2D(foundation=1.0)
    with pytest.raises(ValueError, match="growth"):
        GrowingRod2D(growth="fast")
    with pytest.raises(ValueError, match="num_intervals"):
        GrowingRod2D(num_intervals=2)
    with pytest.raises(ValueError, match="chi"):
        GrowingRod2D(chi=-1.0)
    with pytest.raises(ValueError, match="rate"):
        UniformGrowth(-1.0)
    with pytest.raises(ValueError, match="start"):
        GrowingRod2D(start=np.zeros(3))
    model = GrowingRod2D(num_intervals=N)
    with pytest.raises(ValueError, match="t1 > t0"):
        grow(model, 0.5, [0.5], t0=1.0)
    with pytest.raises(ValueError, match="1-D"):
        grow(model, 1.0, [[0.5]])
    _ = Guess  # re-exported for users building `start`
