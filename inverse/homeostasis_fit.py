"""Fit the Chapter 4 feedback parameters (mu, n*, sigma_W) jointly so that the homeostatic
growth profile g(s) matches a target bimodal profile.

Target: `solve_homeostasis` at k = 1000, rho = 35, n(0) = -0.55 with the known mu = 10,
n* = -0.5, sigma_W = 0.16 (bimodal: g(0) = 0.5 with a maximum near s = 0.1), on 101 points of
s in [0, 1] (optionally with Gaussian noise). Fit: Levenberg-Marquardt
(`jaxrod.least_squares`, Jacobian by reverse mode through the differentiable
homeostasis solve) on the residuals `(g(s_i) - g_target(s_i)) / sqrt(101)`, from mu = 5,
n* = -0.45, sigma_W = 0.22, in the well-conditioned variables

    x = (log mu,  log(mu (n* - n0)) = log(1 - g(0)),  log sigma_W).

In the naive variables (log mu, n*, log sigma_W) the Jacobian's condition number is about 100
(g(0) = 1 - mu (n* - n0) ties mu to n* - n0 = 0.05); in x it is about 7, so all three parameters
are identifiable from g(s) and a plain first-order method is not needed. Reported: the profile
mismatch (RMS, also under `shape_rmse`), the recovered parameters and their relative errors,
the Jacobian's singular values at the fit in both parameterisations.

Run: `python -m inverse.homeostasis_fit --out DIR [--quick] [--json] [--noise SIGMA]`.
"""

import time

import numpy as np

from . import _study

K, RHO, N0 = 1000.0, 35.0, -0.55
TRUTH = dict(mu=10.0, n_star=-0.5, sigma_w=0.16)
START = dict(mu=5.0, n_star=-0.45, sigma_w=0.22)


def parse(argv=None):
    return _study.parse(__doc__, argv, quick_help="coarser profile grid, fewer iterations",
                        extra=[("--noise", dict(type=float, default=0.0,
                                                help="noise on the target g (default 0)"))])


def to_x(mu, n_star, sigma_w):
    """Physical parameters -> fit variables `(log mu, log(mu (n* - n0)), log sigma_W)`."""
    return np.array([np.log(mu), np.log(mu * (n_star - N0)), np.log(sigma_w)])


def from_x(x):
    """Fit variables -> `(mu, n*, sigma_W)` (works on JAX arrays)."""
    import jax.numpy as jnp

    mu = jnp.exp(x[0])
    return mu, N0 + jnp.exp(x[1]) / mu, jnp.exp(x[2])


def main(argv=None):
    ns = parse(argv)
    import jax
    import jax.numpy as jnp

    import jaxrod

    t0 = time.perf_counter()
    num = 41 if ns.quick else 101
    s = jnp.linspace(0.0, 1.0, num)
    truth = jaxrod.solve_homeostasis(K, RHO, TRUTH["mu"], TRUTH["n_star"], N0,
                                     TRUTH["sigma_w"], num=num)
    if not bool(truth.successful):
        raise RuntimeError("the target homeostasis solve failed")
    g_target = np.asarray(truth.g)
    if ns.noise > 0:
        g_target = g_target + ns.noise * np.random.default_rng(0).standard_normal(num)
    g_target = jnp.asarray(g_target)

    def profile(params):
        mu, n_star, sigma = params
        return jaxrod.solve_homeostasis(K, RHO, mu, n_star, N0, sigma, num=num,
                                        throw=False).g

    def residuals(x):
        g = profile(from_x(x))
        # A failed solve (non-finite g) is a rejected step, not a silent zero residual.
        return (g - g_target) / np.sqrt(num)

    res = jaxrod.least_squares(residuals, jnp.asarray(to_x(**START)), max_iter=12 if ns.quick
                            else 30, jacobian="rev")
    mu, n_star, sigma = (float(v) for v in from_x(res.x))
    fitted = dict(mu=mu, n_star=n_star, sigma_w=sigma)
    rel = {k: abs(fitted[k] - TRUTH[k]) / abs(TRUTH[k]) for k in TRUTH}
    sol = jaxrod.solve_homeostasis(K, RHO, mu, n_star, N0, sigma, num=num)
    mismatch = float(jnp.sqrt(jnp.mean((sol.g - truth.g) ** 2)))
    mismatch_target = float(jnp.sqrt(jnp.mean((sol.g - g_target) ** 2)))
    # Identifiability: Jacobian singular values of the residuals at the fit, in the fit
    # variables and in the naive (log mu, n*, log sigma_W).
    naive = jax.jacrev(lambda y: profile((jnp.exp(y[0]), y[1], jnp.exp(y[2]))) / np.sqrt(num))(
        jnp.asarray([np.log(mu), n_star, np.log(sigma)]))
    sv_naive = np.linalg.svd(np.asarray(naive), compute_uv=False)
    report = dict(
        study="homeostasis_fit",
        parameters=dict(k=K, rho=RHO, n0=N0, num=num, noise=ns.noise,
                        variables="log mu, log(mu (n* - n0)), log sigma_W"),
        truth=TRUTH, start=START, fitted=fitted,
        parameter_rel_error=rel,
        max_parameter_rel_error=float(max(rel.values())),
        profile_rel_error=float(jnp.linalg.norm(sol.g - truth.g) / jnp.linalg.norm(truth.g)),
        profile_mismatch=mismatch,
        profile_mismatch_vs_target=mismatch_target,
        shape_rmse=mismatch,
        jacobian_singular_values=[float(v) for v in res.singular_values],
        jacobian_condition=float(res.singular_values[0] / res.singular_values[-1]),
        jacobian_singular_values_naive=[float(v) for v in sv_naive],
        jacobian_condition_naive=float(sv_naive[0] / sv_naive[-1]),
        target_bimodal=bool(jaxrod.is_bimodal(truth)),
        fitted_bimodal=bool(jaxrod.is_bimodal(sol)),
        iterations=int(res.iterations),
        converged=bool(res.successful),
        history=[float(v) for v in res.history],
        seconds=time.perf_counter() - t0,
    )
    _plot(ns.out, np.asarray(s), np.asarray(truth.g), np.asarray(g_target), np.asarray(sol.g),
          res.history)

    def summary():
        print(f"fitted {fitted} (truth {TRUTH}); parameter rel. errors {rel}; profile "
              f"mismatch {mismatch:.3e}; Jacobian condition {report['jacobian_condition']:.3g}"
              f" (naive variables {report['jacobian_condition_naive']:.3g})")

    return _study.finish(ns, "homeostasis_fit", report, summary)


def _plot(out, s, g_true, g_target, g_fit, history):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(s, g_true, "k-", lw=3, alpha=0.4, label="truth")
    if not np.allclose(g_true, g_target):
        ax[0].plot(s, g_target, "k.", ms=3, label="target (noisy)")
    ax[0].plot(s, g_fit, "r--", label="fit")
    ax[0].set(xlabel="s", ylabel="g(s)", title="homeostatic growth profile", xlim=(0, 0.5))
    ax[0].legend()
    ax[1].semilogy(np.maximum(history, 1e-30))
    ax[1].set(xlabel="iteration", ylabel="loss", title="Levenberg-Marquardt history")
    _study.save_figure(fig, out, "homeostasis_fit")


if __name__ == "__main__":
    main()
