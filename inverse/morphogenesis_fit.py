"""Fit the remodelling foundation (rho, k) of the Chapter 3 growing rod so that its morphology at
t = 1 matches a target crypt-like shape.

Target: `jaxrod.grow(GrowingRod2D(foundation=RemodellingFoundation(rho=10, k=50),
num_intervals=N), t1=1)` (uniform growth gamma_dot = 1 from t0 = 0.01, so the rod is twice the
gap at t = 1; the thesis's crypt parameters k = 50, rho = 10 of Fig. 3.21), its centreline at
t = 1 sampled at 401 points. Fit: Levenberg-Marquardt (`jaxrod.least_squares`) on the
arc-length-resampled shape residuals ([`jaxrod.ShapeTarget`][] on the domain [0, 1]) in the
variables `(log rho, log k)`, from rho = 3, k = 120; the Jacobian is forward mode through the
whole quasi-static evolution (`diffrax.ForwardMode()`, two tangents). A failed evolution
(e.g. the rod touching itself for extreme parameters) is a rejected step.

Reported: `shape_rmse` (fitted vs target centreline, RMS after arc-length resampling),
`parameter_rel_error` per parameter and `profile_rel_error` (the largest of them: there is no
profile here, the two scalars are the unknowns), depth and width of target and fit, the
Jacobian's singular values at the fit (identifiability of rho and k from one snapshot).

Run: `python -m inverse.morphogenesis_fit --out DIR [--quick] [--json]`.
"""

import time

import numpy as np

from . import _study

TRUTH = dict(rho=10.0, k=50.0)
START = dict(rho=3.0, k=120.0)
T0, T1 = 0.01, 1.0


def parse(argv=None):
    return _study.parse(__doc__, argv, quick_help="coarser mesh, fewer iterations", extra=[
        ("--noise", dict(type=float, default=0.0,
                         help="Gaussian noise on the target points (default 0)"))])


def base_model(num_intervals):
    """The growing rod on a remodelling foundation (at the true parameters; `simulate` swaps
    them). Built outside any `jit`: the constructors validate concrete values."""
    import jax.numpy as jnp

    import jaxrod

    f = lambda v: jnp.asarray(v, jnp.float64)
    # Uniform growth gamma_dot = 1 (the default law), written with a finite switch-off time
    # far after t1 so that nothing in the growth law needs a concrete value under `jit`.
    return jaxrod.GrowingRod2D(
        foundation=jaxrod.RemodellingFoundation(rho=f(TRUTH["rho"]), k=f(TRUTH["k"])),
        growth=jaxrod.UniformGrowth(f(1.0), stop=f(100.0)), num_intervals=num_intervals)


def simulate(model, rho, k, adjoint=None):
    """The equilibrium at `t = T1` (a [`jaxrod.Solution`][]), its depth and width (Fig. 3.6)
    and whether the run succeeded, for `model` with foundation parameters `rho`, `k` (JAX
    float64 scalars)."""
    import diffrax
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import jaxrod

    f = lambda v: jnp.asarray(v, jnp.float64)
    model = eqx.tree_at(lambda m: (m.foundation.rho, m.foundation.k), model, (f(rho), f(k)))
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    run = jaxrod.grow(model, f(T1), f([T1]), t0=f(T0), rtol=1e-8, atol=1e-10, adjoint=adjoint,
                      throw=False)
    last = lambda tree: jax.tree_util.tree_map(lambda a: a[-1], tree)
    return (last(run.evolution.mechanics), run.measures.depth[-1], run.measures.width[-1],
            run.successful)


def main(argv=None):
    ns = parse(argv)
    import diffrax
    import equinox as eqx
    import jax.numpy as jnp

    import jaxrod

    t0 = time.perf_counter()
    n = 16 if ns.quick else 24
    model = base_model(n)
    sim_jit = eqx.filter_jit(simulate)
    sim = lambda rho, k: sim_jit(model, jnp.asarray(rho, jnp.float64),
                                 jnp.asarray(k, jnp.float64))
    truth, depth_t, width_t, ok = sim(TRUTH["rho"], TRUTH["k"])
    if not bool(ok):
        raise RuntimeError("the target growth simulation failed")
    target = jaxrod.ShapeTarget.from_solution(truth, 1.0, noise=ns.noise, seed=2,
                                           num_samples=100 if ns.quick else 200)
    t_target = time.perf_counter() - t0

    def residuals(x, model):
        sol, _, _, success = simulate(model, jnp.exp(x[0]), jnp.exp(x[1]),
                                      adjoint=diffrax.ForwardMode())
        r = target.residuals(sol)
        return jnp.where(success & sol.successful, r, jnp.nan)

    x0 = jnp.log(jnp.asarray([START["rho"], START["k"]]))
    res = jaxrod.least_squares(residuals, x0, model, max_iter=8 if ns.quick else 20, max_step=1.0)
    rho, k = (float(v) for v in jnp.exp(res.x))
    fitted = dict(rho=rho, k=k)
    rel = {p: abs(fitted[p] - TRUTH[p]) / TRUTH[p] for p in TRUTH}
    fit_sol, depth_f, width_f, _ = sim(rho, k)
    start_sol, _, _, _ = sim(START["rho"], START["k"])
    report = dict(
        study="morphogenesis_fit",
        parameters=dict(t0=T0, t1=T1, num_intervals=n, noise=ns.noise,
                        variables="log rho, log k", growth="uniform, gamma_dot = 1"),
        truth=TRUTH, start=START, fitted=fitted,
        parameter_rel_error=rel,
        profile_rel_error=float(max(rel.values())),
        shape_rmse=float(jaxrod.shape_rmse(fit_sol, truth)),
        shape_rmse_start=float(jaxrod.shape_rmse(start_sol, truth)),
        shape_rmse_vs_target=float(jnp.sqrt(jnp.sum(target.residuals(fit_sol) ** 2))),
        target_depth=float(depth_t), fitted_depth=float(depth_f),
        target_width=float(width_t), fitted_width=float(width_f),
        jacobian_singular_values=[float(v) for v in res.singular_values],
        # the least-determined combination of (log rho, log k): right singular vector of the
        # smallest singular value
        weakest_direction=[float(v) for v in np.linalg.svd(np.asarray(res.jacobian))[2][-1]],
        iterations=int(res.iterations),
        converged=bool(res.successful),
        history=[float(v) for v in res.history],
        seconds_target=t_target,
        seconds=time.perf_counter() - t0,
    )
    _plot(ns.out, truth, start_sol, fit_sol, target, res.history)

    def summary():
        print(f"fitted rho = {rho:.6g}, k = {k:.6g} (truth {TRUTH}); parameter rel. errors "
              f"{rel}; shape_rmse {report['shape_rmse']:.3e} (start "
              f"{report['shape_rmse_start']:.3e}), {report['iterations']} iterations")

    return _study.finish(ns, "morphogenesis_fit", report, summary)


def _plot(out, truth, start, fit, target, history):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxrod.internal import curve

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    x, y = curve(truth, 401)
    ax[0].plot(x, y, "k-", lw=3, alpha=0.4, label="target (rho = 10, k = 50)")
    p = np.asarray(target.points)
    if not np.allclose(p[:, 1], np.asarray(y)):
        ax[0].plot(p[:, 0], p[:, 1], "k.", ms=2, label="target points")
    for sol, st, lab in ((start, ":", "start"), (fit, "r--", "fit")):
        fx, fy = curve(sol, 401)
        ax[0].plot(fx, fy, st, label=lab)
    ax[0].set(xlabel="x", ylabel="y", title="morphology at t = 1", aspect="equal")
    ax[0].legend(fontsize=7)
    ax[1].semilogy(np.maximum(history, 1e-30))
    ax[1].set(xlabel="iteration", ylabel="loss", title="Levenberg-Marquardt history")
    _study.save_figure(fig, out, "morphogenesis_fit")


if __name__ == "__main__":
    main()
