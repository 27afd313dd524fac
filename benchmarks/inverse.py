
"""Benchmark: gradient-based heterogeneity fitting (`jaxrod.fit_profile`).

Problem: the Fig. 2.4(b) / A.6 rod (k0 = 0.04, L0 = 20, growth 1.9, 64 intervals), target shape
from k = k0 (1 + 0.75 cos(2 pi S0/L0)) reached by a step homotopy from the homogeneous buckled
rod; the fitted field is k(S0) as a 32-coefficient exp-positive cubic B-spline.

- `grad_over_forward`: (loss + gradient by reverse mode, implicit adjoint) / (one forward solve
  + loss), both jitted and warm, warm-started from the solution at a nearby parameter; median
  of repeats. `jacobian_over_forward` is the same for the full forward-mode Jacobian of the
  residual vector (what Levenberg-Marquardt uses: 32 columns).
- `fit32_seconds`: Levenberg-Marquardt fit of the 32 coefficients from the homogeneous profile
  to the noiseless target (30 iterations max, smoothness weight 1e-10: 32 local coefficients
  are not all identifiable from the shape), warm (a first identical fit compiles; its time
  is `fit32_seconds_cold`); the fit's `profile_rel_error` and `shape_rmse` are printed too.
- `multistart_fits_per_s`: `fit_multistart` with 8 random starts, 10 LM iterations each, all
  vmapped, warm: fits per second.

The last line printed is one JSON object.
"""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _harness import begin, emit, first_and_warm, interleaved

import jaxrod
from jaxrod.internal import warm_solve

_loss = eqx.filter_jit(lambda problem, theta, guess: problem.loss(theta, guess))

K0, L0, GROWTH, N = 0.04, 20.0, 1.9, 64


def main():
    env = begin()  # compilation cache, banner
    rod = jaxrod.ExtensibleRod(length=L0, growth=GROWTH, foundation_stiffness=K0)
    start = jaxrod.buckled_start(rod, N)
    param = jaxrod.BSplineProfile(32, scale=K0)
    u = np.linspace(0.0, 1.0, param.num_nodes)
    k_true = K0 * (1 + 0.75 * np.cos(2 * np.pi * u))
    dummy = jaxrod.FitProblem(rod, param, jaxrod.ShapeTarget.from_solution(start, L0),
                           "foundation_stiffness")
    truth = jaxrod.homotopy_solve(dummy.model(dummy.initial()),
                               dummy.model(param.fit_values(k_true)), start, method="steps",
                               steps=12)
    prob = jaxrod.FitProblem(rod, param, jaxrod.ShapeTarget.from_solution(truth, L0),
                          "foundation_stiffness", smoothness=1e-10)

    theta = param.fit_values(k_true) + 0.01
    sol = warm_solve(prob.model(theta), truth)
    theta2 = theta + 1e-3
    forward = lambda: _loss(prob, theta2, sol)[0]
    grad = lambda: prob.value_and_grad(theta2, sol)[1]
    jac_fn = jax.jit(lambda th, s: prob.residuals_and_jacobian(th, s)[1])
    jac = lambda: jac_fn(theta2, sol)
    # Taking turns, so that a change of load affects the three (and their ratios) alike.
    times = interleaved({"forward": forward, "grad": grad, "jac": jac}, 7)
    t_fwd, t_grad, t_jac = (times[name][0] for name in ("forward", "grad", "jac"))
    print(f"forward solve + loss (warm): {t_fwd * 1e3:.2f} ms")
    print(f"loss + gradient (reverse):   {t_grad * 1e3:.2f} ms  ratio {t_grad / t_fwd:.2f}")
    print(f"residual Jacobian (fwd, 32): {t_jac * 1e3:.2f} ms  ratio {t_jac / t_fwd:.2f}")

    def fit():
        return jaxrod.fit_profile(prob, prob.initial(), start, max_iter=30)

    cold, warm, _, res = first_and_warm(fit, 1)
    k_fit = np.asarray(res.profile)
    rel = float(np.linalg.norm(k_fit - k_true) / np.linalg.norm(k_true))
    rmse = float(jaxrod.shape_rmse(res.solution, truth))
    print(f"fit of 32 coefficients: {warm:.2f} s warm ({cold:.2f} s cold), {res.iterations} "
          f"iterations, profile_rel_error {rel:.3e}, shape_rmse {rmse:.3e}")

    rng = np.random.default_rng(0)
    b = 8
    thetas = jnp.asarray(prob.initial()[None, :] + 0.1 * rng.standard_normal((b, 32)))
    run = lambda: jaxrod.fit_multistart(prob, thetas, start, max_iter=10)
    _, t_ms, _, ms = first_and_warm(run, 1)
    print(f"multistart: {b} fits x 10 iterations in {t_ms:.2f} s; best loss "
          f"{float(ms.loss[ms.best]):.3e}; losses {np.asarray(ms.loss)}")
    out = dict(
        grad_over_forward=t_grad / t_fwd,
        jacobian_over_forward=t_jac / t_fwd,
        forward_ms=t_fwd * 1e3,
        fit32_seconds=warm,
        fit32_seconds_cold=cold,
        fit32_profile_rel_error=rel,
        fit32_shape_rmse=rmse,
        fit32_iterations=int(res.iterations),
        multistart_fits_per_s=b / t_ms,
        num_intervals=N,
        device=str(jax.devices()[0]),
    )
    emit(out, env)


if __name__ == "__main__":
    main()
