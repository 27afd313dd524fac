"""Fit the Chapter 4 feedback parameters (mu, n*, sigma_W) so that the homeostatic growth
profile g(s) matches a target bimodal profile.

Target: `solve_homeostasis` at k = 1000, rho = 35, n(0) = -0.55 with the known mu = 10,
n* = -0.5, sigma_W = 0.16 (bimodal: g(0) = 0.5 with a maximum near s = 0.1), on 101 points of
s in [0, 1] (optionally with Gaussian noise). Fit: L-BFGS (optax, reverse-mode gradients through
the differentiable homeostasis solve) on the mean squared profile mismatch, in the variables
(log mu, n*, log sigma_W), from mu = 5, n* = -0.45, sigma_W = 0.22. Reported: the profile
mismatch (RMS), the recovered parameters and their relative error.

Run: `python -m inverse.homeostasis_fit --out DIR [--quick] [--json]`.
"""

import argparse
import json
import os
import time

import numpy as np

K, RHO, N0 = 1000.0, 35.0, -0.55
TRUTH = dict(mu=10.0, n_star=-0.5, sigma_w=0.16)
START = dict(mu=5.0, n_star=-0.45, sigma_w=0.22)


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="inverse_out", help="output directory")
    p.add_argument("--quick", action="store_true", help="fewer iterations")
    p.add_argument("--json", action="store_true", help="print the JSON report to stdout")
    p.add_argument("--noise", type=float, default=0.0, help="noise on the target g (default 0)")
    return p.parse_args(argv)


def main(argv=None):
    ns = parse(argv)
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import optax

    import jaxrod

    os.makedirs(ns.out, exist_ok=True)
    t0 = time.perf_counter()
    num = 101
    s = jnp.linspace(0.0, 1.0, num)
    truth = jaxrod.solve_homeostasis(K, RHO, TRUTH["mu"], TRUTH["n_star"], N0,
                                     TRUTH["sigma_w"], num=num)
    if not bool(truth.success):
        raise RuntimeError("the target homeostasis solve failed")
    g_target = np.asarray(truth.g)
    if ns.noise > 0:
        g_target = g_target + ns.noise * np.random.default_rng(0).standard_normal(num)
    g_target = jnp.asarray(g_target)

    def unpack(x):
        return jnp.exp(x[0]), x[1], jnp.exp(x[2])

    def loss(x):
        mu, n_star, sigma = unpack(x)
        sol = jaxrod.solve_homeostasis(K, RHO, mu, n_star, N0, sigma, num=num)
        r = jnp.where(jnp.isfinite(sol.g), sol.g - g_target, 1.0)
        return jnp.mean(r**2)

    opt = optax.lbfgs()

    @eqx.filter_jit
    def step(x, state):
        value, grad = jax.value_and_grad(loss)(x)
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(x, updates), state, value

    x = jnp.asarray([np.log(START["mu"]), START["n_star"], np.log(START["sigma_w"])])
    state = opt.init(x)
    history = []
    iters = 8 if ns.quick else 30
    for _ in range(iters):
        x, state, value = step(x, state)
        history.append(float(value))
        if history[-1] < 1e-26:
            break
    history.append(float(eqx.filter_jit(loss)(x)))
    mu, n_star, sigma = (float(v) for v in unpack(x))
    fitted = dict(mu=mu, n_star=n_star, sigma_w=sigma)
    rel = {k: abs(fitted[k] - TRUTH[k]) / abs(TRUTH[k]) for k in TRUTH}
    sol = jaxrod.solve_homeostasis(K, RHO, mu, n_star, N0, sigma, num=num)
    mismatch = float(jnp.sqrt(jnp.mean((sol.g - truth.g) ** 2)))
    report = dict(
        study="homeostasis_fit",
        parameters=dict(k=K, rho=RHO, n0=N0, num=num, noise=ns.noise),
        truth=TRUTH, start=START, fitted=fitted,
        parameter_rel_error=rel,
        profile_rel_error=float(max(rel.values())),
        profile_mismatch=mismatch,
        shape_rmse=mismatch,
        target_bimodal=bool(jaxrod.is_bimodal(truth)),
        fitted_bimodal=bool(jaxrod.is_bimodal(sol)),
        iterations=len(history) - 1,
        history=history,
        seconds=time.perf_counter() - t0,
    )
    jax.block_until_ready(sol.g)
    _plot(ns.out, np.asarray(s), np.asarray(truth.g), np.asarray(g_target), np.asarray(sol.g),
          history)
    with open(os.path.join(ns.out, "homeostasis_fit.json"), "w") as f:
        json.dump(report, f, indent=2)
    if ns.json:
        print(json.dumps(report))
    else:
        print(f"fitted {fitted} (truth {TRUTH}); max parameter rel. error "
              f"{report['profile_rel_error']:.3e}; profile mismatch {mismatch:.3e}")
    return report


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
    ax[1].set(xlabel="iteration", ylabel="loss", title="L-BFGS history")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "homeostasis_fit.png"), dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
