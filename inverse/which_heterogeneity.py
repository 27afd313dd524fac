"""Which heterogeneity made this shape? Fit rod stiffness E(S0) or growth gamma(S0) (each with
the net growth free) to the foundation-heterogeneous target of thesis Fig. 2.10 / A.6, then
compare the stress and energy signatures.

Target: k = k0 (1 + 0.75 cos(2 pi S0/L0)), k0 = 0.04, L0 = 20, growth 1.9 (as in
`recover_foundation`). Fits (Levenberg-Marquardt, arc-length shape loss, symmetric Fourier
profiles, exp-positive, light smoothness penalty): (E) k = k0 homogeneous, E(S0) (with its
level, 5 cosine coefficients) and gamma0 free; (gamma) k = k0, E = 1,
gamma(S0) = gamma0 exp(sum_j a_j cos(2 pi j S0/L0)) with the net growth gamma0 and a zero-mean
shape (`FourierProfile(..., constant=False)`: a constant term would duplicate log gamma0 and make
the problem singular). Reported honestly: each fit's best `shape_rmse` (the smallest over both
is the top-level `shape_rmse`), and the signatures of Fig. 2.10(b)-(c): the sign of the axial stress
n3 in the outer regions (S0 < 0.2 L0 or > 0.8 L0) and the foundation energy density
U_F = k/(2 gamma) ((x - S0)^2 + y^2) in the middle (0.4 L0 < S0 < 0.6 L0).

Run: `python -m inverse.which_heterogeneity --out DIR [--quick] [--json]`.
"""

import time

import numpy as np

from . import _study
from .recover_foundation import GROWTH, K0, L0, build_target


def parse(argv=None):
    return _study.parse(__doc__, argv, quick_help="coarse mesh, fewer iterations")


def signatures(rod, sol, num=401):
    """n3 and U_F along the rod, and the summary numbers of Fig. 2.10(b)-(c)."""
    import jax
    import jax.numpy as jnp

    u = jnp.linspace(0.0, 1.0, num)
    z = sol.evaluate(u)
    s0 = u * rod.length
    n3 = z[:, 3] * jnp.cos(z[:, 2]) + z[:, 4] * jnp.sin(z[:, 2])
    k = jax.vmap(lambda s: rod.foundation_stiffness(s, rod.length))(s0)
    g = jax.vmap(rod.local_growth)(s0)
    uf = k / (2 * g) * ((z[:, 0] - s0) ** 2 + z[:, 1] ** 2)
    u, n3, uf = np.asarray(u), np.asarray(n3), np.asarray(uf)
    outer = (u < 0.2) | (u > 0.8)
    middle = (u > 0.4) & (u < 0.6)
    return dict(
        n3_outer_max=float(n3[outer].max()),
        n3_outer_min=float(n3[outer].min()),
        n3_outer_tension=bool(n3[outer].max() > 0),
        foundation_energy_density_middle=float(uf[middle].mean()),
    ), (u, n3, uf)


def main(argv=None):
    ns = parse(argv)
    import jaxrod

    n = 32 if ns.quick else 64
    iters = 10 if ns.quick else 40
    t0 = time.perf_counter()
    rod_k, start, k_true, rod_t, truth = build_target(n, "steps" if ns.quick else "arclength")
    target = jaxrod.ShapeTarget.from_solution(truth, L0)
    sig_truth, curves_truth = signatures(rod_t, truth)
    out = dict(study="which_heterogeneity",
               parameters=dict(k0=K0, L0=L0, growth=GROWTH, num_intervals=n),
               truth=dict(signatures=sig_truth))
    fits = {}
    for name, where in (("stiffness", lambda r: r.stiffness),
                        ("growth", lambda r: r.growth_profile)):
        # E(S0): level and shape (the level of E is not the net growth); gamma(S0): shape only,
        # the level is gamma0 (fit_growth).
        param = jaxrod.FourierProfile(4, scale=1.0, symmetric=True, constant=(name == "stiffness"))
        prob = jaxrod.FitProblem(rod_k, param, target, where=where, fit_growth=True,
                                 smoothness=1e-7)
        t = time.perf_counter()
        res = jaxrod.fit_profile(prob, prob.initial(), start, max_iter=iters, jump_threshold=2.0)
        sig, curves = signatures(res.rod, res.solution)
        fits[name] = (res, curves)
        out[name] = dict(
            shape_rmse=float(jaxrod.shape_rmse(res.solution, truth)),
            net_growth=float(res.growth),
            profile_min=float(np.min(res.profile)),
            profile_max=float(np.max(res.profile)),
            iterations=int(res.iterations),
            branch_jumps=int(res.branch_jumps),
            seconds=time.perf_counter() - t,
            signatures=sig,
        )
    for name in ("stiffness", "growth"):
        sig = out[name]["signatures"]
        # What tells the candidates apart (Fig. 2.10(b)-(c)): the sign of n3 in the outer
        # regions and the foundation energy density in the middle, relative to the truth's.
        sig["n3_outer_sign_matches_truth"] = bool(
            np.sign(sig["n3_outer_max"]) == np.sign(sig_truth["n3_outer_max"]))
        sig["foundation_energy_density_middle_ratio"] = (
            sig["foundation_energy_density_middle"]
            / sig_truth["foundation_energy_density_middle"])
    best = min(("stiffness", "growth"), key=lambda k: out[k]["shape_rmse"])
    out["shape_rmse"] = out[best]["shape_rmse"]
    out["best_alternative"] = best
    out["target_max_deflection"] = float(jaxrod.max_deflection(truth))
    out["seconds"] = time.perf_counter() - t0
    _plot(ns.out, truth, curves_truth, fits)

    def summary():
        for name in ("stiffness", "growth"):
            r = out[name]
            print(f"{name}: shape_rmse {r['shape_rmse']:.3e}, net growth {r['net_growth']:.4f}, "
                  f"n3 outer max {r['signatures']['n3_outer_max']:.3e}, U_F middle "
                  f"{r['signatures']['foundation_energy_density_middle']:.3e}")
        print(f"truth: {sig_truth}")

    return _study.finish(ns, "which_heterogeneity", out, summary)


def _plot(out, truth, curves_truth, fits):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxrod.internal import curve

    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    x, y = curve(truth, 401)
    u, n3, uf = curves_truth
    ax[0].plot(x, y, "r-", lw=2, label="k heterogeneity (target)")
    ax[1].plot(u, n3, "r-", lw=2, label="k")
    ax[2].plot(u, uf, "r-", lw=2, label="k")
    for (name, (res, (u, n3, uf))), st in zip(fits.items(), ("--", "-.")):
        fx, fy = curve(res.solution, 401)
        ax[0].plot(fx, fy, st, label=f"{name} fit")
        ax[1].plot(u, n3, st, label=name)
        ax[2].plot(u, uf, st, label=name)
    ax[1].axhline(0, color="k", lw=0.5)
    ax[0].set(xlabel="x", ylabel="y", title="matched shapes (Fig. 2.10a)", aspect="equal")
    ax[1].set(xlabel="S0 / L0", ylabel="n3", title="axial stress (Fig. 2.10b)")
    ax[2].set(xlabel="S0 / L0", ylabel="U_F", title="foundation energy density (Fig. 2.10c)")
    for a in ax:
        a.legend(fontsize=7)
    _study.save_figure(fig, out, "which_heterogeneity")


if __name__ == "__main__":
    main()
