"""Benchmark: Chapter 4 sweeps — the (k, mu) growth sweep to t = 5 (Figs. 4.11-4.12) and the
(k, rho) homeostasis map (Fig. 4.13), jaxrod against scipy in the same run.

- Sweep: `jaxrod.growth_sweep("threshold", 24 k x 24 mu, t = 5)`, warm (a first identical call
  compiles). Peer: the same quasi-static model with scipy — `solve_ivp` (RK45) for gamma, p on
  the nodes, each right-hand side one `solve_bvp` for (s, n) warm-started from the previous
  one — on a few grid points spread over the sweep, extrapolated per point (printed).
- Map: `benchmarks/_homeostasis_map_part.run()` (50 x 50 map vs scipy `solve_ivp`).

Usage: `python benchmarks/homeostasis.py [--quick]`. The last line is one JSON object with
`sweep_seconds`, `homeostasis_map_seconds`, `speedup_vs_scipy_sweep`, `speedup_vs_scipy_map`.
"""

import os
import sys
import time

import numpy as np
from scipy.integrate import solve_bvp, solve_ivp

import jaxrod

sys.path.insert(0, os.path.dirname(__file__))
import _homeostasis_map_part  # noqa: E402
from _harness import begin, emit, first_and_warm  # noqa: E402

N_STAR, RHO, SIGMA_W, T = -0.4, 10.0, 0.16, 5.0


def scipy_point(k, mu, *, nodes=33, rtol=1e-6, atol=1e-8):
    """The threshold-law rod to t = T with scipy (Eulerian Wnt, MODEL.md section 3)."""
    s0 = np.linspace(0.0, 1.0, nodes)
    last = {"sol": None}

    def mechanics(gamma, p):
        g = lambda u: np.interp(u, s0, gamma)
        q = lambda u: np.interp(u, s0, p)

        def fun(u, y):
            s, n = y
            return np.vstack([(1 + n) * g(u), k * (1 + n) * g(u) * (s - q(u))])

        def bc(ya, yb):
            return np.array([ya[0], yb[0] - 1.0])

        if last["sol"] is None:
            guess = np.vstack([s0, 1 / gamma - 1])
            mesh = s0
        else:
            mesh = last["sol"].x
            guess = last["sol"].y
        sol = solve_bvp(fun, bc, mesh, guess, tol=1e-6, max_nodes=20000)
        if not sol.success:
            raise RuntimeError(f"scipy solve_bvp failed at k={k}, mu={mu}: {sol.message}")
        last["sol"] = sol
        return sol.sol(s0)

    def rhs(t, y):
        gamma, p = y[:nodes], y[nodes:]
        s, n = mechanics(gamma, p)
        w = np.exp(-((s / SIGMA_W) ** 2))
        feedback = mu * (n - N_STAR) * (n < N_STAR)
        return np.concatenate([gamma * (w + feedback), RHO * (s - p)])

    y0 = np.concatenate([np.ones(nodes), s0])
    out = solve_ivp(rhs, (0.0, T), y0, method="RK45", rtol=rtol, atol=atol)
    if not out.success:
        raise RuntimeError(out.message)
    return out


def main(quick=False):
    env = begin()  # compilation cache, banner
    nk = nmu = 6 if quick else 24
    k_values = np.geomspace(1.0, 1e4, nk)
    mu_values = np.geomspace(0.1, 100.0, nmu)
    print(f"growth sweep: threshold law, {nk} x {nmu} (k, mu) grid to t = {T}")
    first, sweep_seconds, _, sweep = first_and_warm(
        lambda: jaxrod.growth_sweep("threshold", k_values, mu_values, t=T), 1)
    regime = np.asarray(sweep.regime)
    print(f"  first call (compiles) {first:.1f} s; warm {sweep_seconds:.2f} s; "
          f"{np.asarray(sweep.successful).mean():.0%} succeeded")
    counts = {jaxrod.profile_class_name(c): int((regime == c).sum()) for c in (0, 1, 2)}
    print(f"  regimes: {counts}")

    subset = [(k_values[i], mu_values[j]) for i, j in
              ((0, 0), (nk // 2, nmu // 2), (nk - 1, nmu // 3), (nk // 3, nmu - 1))]
    per_point = []
    for k, mu in subset:
        t0 = time.perf_counter()
        out = scipy_point(k, mu)
        per_point.append(time.perf_counter() - t0)
        print(f"  scipy k = {k:9.3f}, mu = {mu:8.3f}: {per_point[-1]:.2f} s, "
              f"{out.nfev} right-hand sides (one solve_bvp each)")
    scipy_sweep = float(np.mean(per_point)) * nk * nmu
    print(f"  scipy: {len(subset)} points, extrapolated to the {nk * nmu}-point grid: "
          f"{scipy_sweep:.1f} s")
    speedup_sweep = scipy_sweep / sweep_seconds
    print(f"  speedup vs scipy: {speedup_sweep:.1f}x")

    print("homeostasis map: 50 x 50 (k, rho)")
    part = _homeostasis_map_part.run()
    report = {
        "sweep_seconds": sweep_seconds,
        "sweep_grid": f"{nk}x{nmu}",
        "sweep_compile_seconds": first,
        "scipy_sweep_seconds_extrapolated": scipy_sweep,
        "speedup_vs_scipy_sweep": speedup_sweep,
        "homeostasis_map_seconds": part["homeostasis_map_seconds"],
        "scipy_map_seconds": part["scipy_map_seconds"],
        "speedup_vs_scipy_map": part["speedup_vs_scipy_map"],
    }
    emit(report, env)


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
