"""Mesh convergence of a Chapter 3 morphology measure: the depth D_a at t = 1 of the
remodelling rod (rho = 10) on 8, 16 and 32 collocation intervals, with the time stepping
converged (rtol 1e-10), has a fitted order of at least two (the slow fields are linearly
interpolated between the state grid's points; the collocation itself is fourth order)."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod as jr

f64 = lambda x: jnp.asarray(x, jnp.float64)


@pytest.mark.slow
def test_depth_mesh_convergence():
    depth = {}
    for n in (8, 16, 32):
        model = jr.GrowingRod2D(jr.RemodellingFoundation(f64(10.0), f64(868.0)),
                                num_intervals=n)
        res = jr.grow(model, f64(1.0), f64([1.0]), rtol=f64(1e-10), atol=f64(1e-12))
        assert res.successful
        depth[n] = float(res.measures.depth[-1])
    d1, d2 = abs(depth[8] - depth[16]), abs(depth[16] - depth[32])
    order = np.log2(d1 / d2)
    print(depth, order)
    assert order > 1.8
    assert d2 < 1e-4  # N = 32 is within ~1e-4 of converged
