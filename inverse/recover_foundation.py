"""Recover a heterogeneous foundation stiffness k(S0) from the buckled shape alone.

Target (thesis Fig. 2.4(b) / A.6): k0 = 0.04, L0 = 20, k(S0) = k0 (1 + eps cos(2 pi S0/L0))
with eps = 0.75 and growth gamma = 1.9 (A.6's values for the foundation-heterogeneous candidate
shape of Fig. 2.10). The target shape is computed by homotopy from the homogeneous buckled rod
(continuation in a homotopy parameter), sampled at 401 points, optionally with Gaussian noise;
k(S0) is then fitted from the shape only (a Fourier profile, exp-positive, Levenberg-Marquardt
on the arc-length-resampled shape mismatch; for noisy targets the symmetric point-to-curve
distance plus a smoothness penalty).

Run: `python -m inverse.recover_foundation --out DIR [--quick] [--json]`. Writes
`recover_foundation.json` and `recover_foundation.png` into DIR.
"""

import time

import numpy as np

from . import _study

K0, L0, EPS, GROWTH = 0.04, 20.0, 0.75, 1.9


def parse(argv=None):
    return _study.parse(__doc__, argv, quick_help="coarse mesh, fewer noise levels")


def build_target(num_intervals, homotopy, num_nodes=129):
    """The homogeneous start, the true rod and its solution."""
    import jax.numpy as jnp

    import jaxrod

    rod = jaxrod.ExtensibleRod(length=L0, growth=GROWTH, foundation_stiffness=K0)
    start = jaxrod.buckled_start(rod, num_intervals)
    u = np.linspace(0.0, 1.0, num_nodes)
    k_true = K0 * (1 + EPS * np.cos(2 * np.pi * u))
    rod_h = jaxrod.ExtensibleRod(length=L0, growth=GROWTH,
                                 foundation_stiffness=jaxrod.Interpolated(jnp.full(num_nodes, K0)))
    rod_t = jaxrod.ExtensibleRod(length=L0, growth=GROWTH,
                                 foundation_stiffness=jaxrod.Interpolated(jnp.asarray(k_true)))
    truth = jaxrod.homotopy_solve(rod_h, rod_t, start, method=homotopy, steps=12)
    return rod, start, k_true, rod_t, truth


def main(argv=None):
    ns = parse(argv)
    import jaxrod

    n = 32 if ns.quick else 64
    noises = [0.0, 0.02] if ns.quick else [0.0, 0.01, 0.03, 0.1]
    modes = 4 if ns.quick else 6
    t0 = time.perf_counter()
    rod, start, k_true, rod_t, truth = build_target(n, "steps" if ns.quick else "arclength")
    param = jaxrod.FourierProfile(modes, scale=K0)
    runs = []
    for sigma in noises:
        kind = "arclength" if sigma == 0 else "distance"
        target = jaxrod.ShapeTarget.from_solution(truth, L0, noise=sigma, seed=1, kind=kind)
        prob = jaxrod.FitProblem(rod, param, target, where=lambda r: r.foundation_stiffness,
                              smoothness=0.0 if sigma == 0 else 0.2 * sigma**2 / 450)
        t = time.perf_counter()
        res = jaxrod.fit_profile(prob, prob.initial(), start, max_iter=12 if ns.quick else 30)
        k_fit = np.asarray(res.profile)
        runs.append(dict(
            noise=sigma,
            loss=kind,
            profile_rel_error=float(np.linalg.norm(k_fit - k_true) / np.linalg.norm(k_true)),
            shape_rmse=float(jaxrod.shape_rmse(res.solution, truth)),
            shape_rmse_vs_target=float(res.mismatch),
            iterations=int(res.iterations),
            branch_jumps=int(res.branch_jumps),
            seconds=time.perf_counter() - t,
            k_fit=k_fit, history=res.history, sol=res.solution,
        ))
    report = dict(
        study="recover_foundation",
        parameters=dict(k0=K0, L0=L0, eps=EPS, growth=GROWTH, num_intervals=n,
                        fourier_modes=modes, num_coefficients=param.num_coefficients),
        shape_rmse=runs[0]["shape_rmse"],
        profile_rel_error=runs[0]["profile_rel_error"],
        profile_rel_error_by_noise={str(r["noise"]): r["profile_rel_error"] for r in runs},
        target_max_deflection=float(jaxrod.max_deflection(truth)),
        noise_study=[{k: v for k, v in r.items() if k not in ("k_fit", "history", "sol")}
                     for r in runs],
        seconds=time.perf_counter() - t0,
    )
    _plot(ns.out, truth, k_true, runs)

    def summary():
        for r in report["noise_study"]:
            print(f"noise {r['noise']:.3g}: profile_rel_error {r['profile_rel_error']:.3e}, "
                  f"shape_rmse {r['shape_rmse']:.3e} ({r['iterations']} iterations)")

    return _study.finish(ns, "recover_foundation", report, summary)


def _plot(out, truth, k_true, runs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxrod.internal import curve

    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    x, y = curve(truth, 401)
    ax[0].plot(x, y, "k-", lw=3, alpha=0.4, label="target (truth)")
    u = np.linspace(0, L0, len(k_true))
    ax[1].plot(u, k_true, "k-", lw=3, alpha=0.4, label="true k")
    for r in runs:
        fx, fy = curve(r["sol"], 401)
        ax[0].plot(fx, fy, "--", label=f"fit, noise {r['noise']:g}")
        ax[1].plot(u, r["k_fit"], "--", label=f"noise {r['noise']:g}")
        ax[2].semilogy(r["history"], label=f"noise {r['noise']:g}")
    ax[0].set(xlabel="x", ylabel="y", title="shapes", aspect="equal")
    ax[1].set(xlabel="S0", ylabel="k(S0)", title="foundation stiffness")
    ax[2].set(xlabel="iteration", ylabel="loss", title="Levenberg-Marquardt history")
    for a in ax:
        a.legend(fontsize=7)
    _study.save_figure(fig, out, "recover_foundation")


if __name__ == "__main__":
    main()
