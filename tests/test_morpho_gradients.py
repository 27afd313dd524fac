"""Gradients of an end-of-run morphology measure (the depth D_a at t = 1) of the Chapter 3
growing rod with respect to the foundation's rho, nu, k and the Wnt width sigma_W, by
autodiff through diffrax and the implicitly differentiated BVP solves, against
central finite differences.

The differences reuse the programs the derivative compiled: their values are the primal outputs
of the same `jax.value_and_grad` (resp. `jax.jvp`) call at the shifted parameters, so each test
compiles its differentiated simulation once and nothing else (a separate forward-only program
would be another full compilation of the simulation, for values that are bit-for-bit the same
function of the parameters)."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod as jr

N = 24
f64 = lambda x: jnp.asarray(x, jnp.float64)
TOL = dict(rtol=f64(1e-9), atol=f64(1e-11))
SAVES = f64([0.5, 1.0])


def _depth(model):
    return jr.grow(model, f64(1.0), SAVES, throw=False, **TOL).measures.depth[-1]


def _fd(depth_of, x, h):
    return (depth_of(x + h) - depth_of(x - h)) / (2 * h)


@pytest.mark.slow
def test_depth_gradient_remodelling_wnt():
    """d D_a / d (rho, k, sigma_W) for Eulerian Wnt growth on a remodelling foundation."""
    params = {"rho": f64(5.0), "k": f64(868.0), "sigma_w": f64(0.16)}

    def model(p):
        return jr.GrowingRod2D(jr.RemodellingFoundation(p["rho"], p["k"]),
                               jr.WntSignalGrowth(p["sigma_w"], "eulerian"), num_intervals=N)

    value_and_grad = jax.value_and_grad(lambda p: _depth(model(p)))
    _, grad = value_and_grad(params)
    print({k: float(v) for k, v in grad.items()})
    for name, h in (("rho", 1e-3), ("k", 1e-1), ("sigma_w", 1e-5)):
        fd = _fd(lambda v, name=name: value_and_grad({**params, name: v})[0], params[name], h)
        np.testing.assert_allclose(grad[name], fd, rtol=2e-5, err_msg=name)
    assert float(grad["rho"]) > 0  # faster remodelling: deeper
    assert float(grad["sigma_w"]) > 0  # wider signal: more growth, deeper


@pytest.mark.slow
def test_depth_gradient_viscoelastic_nu():
    """d D_a / d nu for the standard-linear-solid foundation (beta = 0.5, nu = 0.1), by
    forward mode (`diffrax.ForwardMode`, the natural choice for one parameter; reverse mode of
    this structure once crashed XLA's CPU compiler on the CI machine)."""

    def model(nu):
        return jr.GrowingRod2D(jr.ViscoelasticFoundation(f64(0.5), nu, f64(868.0)),
                               num_intervals=N)

    def depth_forward(nu):
        res = jr.grow(model(nu), f64(1.0), SAVES, throw=False, adjoint=diffrax.ForwardMode(),
                      **TOL)
        return res.measures.depth[-1]

    _, grad = jax.jvp(depth_forward, (f64(0.1),), (f64(1.0),))
    fd = _fd(lambda nu: jax.jvp(depth_forward, (nu,), (f64(1.0),))[0], f64(0.1), 1e-4)
    print(float(grad), float(fd))
    np.testing.assert_allclose(grad, fd, rtol=2e-5)
    assert float(grad) > 0  # faster relaxation: deeper (Fig. 3.8(a))
