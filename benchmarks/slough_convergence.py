"""Study: does a growing, sloughing rod reach the homeostatic state? (thesis Section 4.4)

Development -> homeostasis for the sloughing rod of `jaxrod.simulate_slough` (free top end
`n(1) = 0`, from the unstressed rod `p = s`), simulated in the Eulerian frame
(`jaxrod.simulate_slough_eulerian`, where the model closes in the attachments `p(s, t)` and
nothing shrinks), against the homeostatic state of `solve_homeostasis` selected by `n(1) = 0`.

1. mesh: the discrete steady state for N = 51 .. 401 against the continuous homeostasis
   (`n0`, sloughing rate, max errors of n, v, g, p), fitted order;
2. time: the distance `max |p(t) - p*|` from `p = s`, its fitted exponential rate against the
   leading eigenvalue of the linearisation, the relaxation time `1 / |Re lambda_1|`;
3. tolerance: the final state for rtol = 1e-6, 1e-8, 1e-10;
4. stability: growth rate of a small perturbation `p* + eps mode` by time integration against
   `Re lambda_1`;
5. map: over `(k, rho, mu)`, whether the development converges (distance < 1e-6 by t = T),
   the leading eigenvalue and the selected base stress, and bimodality (4.60) of the state.

Usage: `python benchmarks/slough_convergence.py [--quick]`. Last line: one JSON object.
"""

import json
import sys
import time

import numpy as np

import jaxrod  # noqa: F401  (x64)
from jaxrod import (
    bimodality_condition,
    homeostasis_spectrum,
    selected_base_stress,
    simulate_slough_eulerian,
    slough_rate,
    solve_homeostasis,
)

K, RHO, MU, NS = 200.0, 35.0, 10.0, -0.5


def fit_order(hs, errs):
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


def main():
    quick = "--quick" in sys.argv
    out = {}
    t_start = time.perf_counter()
    n0s, h = selected_base_stress(K, RHO, MU, NS)
    rate_h = float(slough_rate(h))
    print(f"homeostasis with n(1) = 0: n0* = {n0s:.10f}, sloughing rate {rate_h:.8f}")
    out.update(n0_star=n0s, slough_rate_homeostasis=rate_h)

    # 1. mesh
    nums = [51, 101, 201] if quick else [51, 101, 201, 401]
    rows = []
    for num in nums:
        sp = homeostasis_spectrum(K, RHO, MU, NS, num=num)
        s = np.asarray(sp.s)
        hh = solve_homeostasis(K, RHO, MU, NS, n0s, s=s)
        n, v, g, p = (np.asarray(x) for x in (sp.n, sp.v, sp.g, sp.p))
        rate = -v[-1] / (1 + n[-1])
        rows.append(dict(num=num, n0_err=abs(n[0] - n0s), rate_err=abs(rate - rate_h),
                         n_err=np.max(np.abs(n - np.asarray(hh.n))),
                         v_err=np.max(np.abs(v - np.asarray(hh.v))),
                         g_err=np.max(np.abs(g - np.asarray(hh.g))),
                         p_err=np.max(np.abs(p - np.asarray(hh.p))),
                         lead=complex(sp.leading), residual=float(sp.newton_residual)))
        r = rows[-1]
        print(f"N = {num:4d}: |n0 - n0*| {r['n0_err']:.2e}, |rate err| {r['rate_err']:.2e}, "
              f"max err n {r['n_err']:.2e} v {r['v_err']:.2e} g {r['g_err']:.2e} "
              f"p {r['p_err']:.2e}; lambda_1 = {r['lead'].real:.6f}")
    hs = 1.0 / (np.array(nums) - 1.0)
    orders = {key: fit_order(hs, [r[key] for r in rows])
              for key in ("n0_err", "rate_err", "n_err", "v_err", "g_err", "p_err")}
    print("fitted orders in h:", {k: round(v, 2) for k, v in orders.items()})
    out["mesh"] = {"nums": nums, "orders": orders,
                   "errors_finest": {k: rows[-1][k] for k in orders},
                   "lambda1": [r["lead"].real for r in rows]}

    # 2. time: development from p = s at N = 101
    num = 101
    sp = homeostasis_spectrum(K, RHO, MU, NS, num=num)
    lam = float(np.real(sp.leading))
    t1 = 12.0 if quick else 20.0
    run = simulate_slough_eulerian(K, RHO, MU, NS, num=num, t1=t1, num_saves=int(4 * t1) + 1)
    dist = np.max(np.abs(np.asarray(run.p) - np.asarray(sp.p)[None, :]), axis=1)
    ts = np.asarray(run.ts)
    window = (dist > 1e-7) & (dist < 1e-3) & (ts > 2.0)
    rate_fit = float(np.polyfit(ts[window], np.log(dist[window]), 1)[0])
    print(f"development from p = s: distance {dist[4]:.2e} (t = 1), {dist[len(ts)//2]:.2e} "
          f"(t = {ts[len(ts)//2]:.0f}), {dist[-1]:.2e} (t = {t1:.0f}); fitted rate {rate_fit:.4f}"
          f" vs lambda_1 = {lam:.4f}; relaxation time {1/abs(lam):.4f}")
    out["time"] = {"lambda1": lam, "relaxation_time": 1.0 / abs(lam), "fitted_rate": rate_fit,
                   "final_distance": float(dist[-1]), "final_n0": float(run.n0[-1]),
                   "final_slough_rate": float(run.slough_rate[-1])}

    # 3. tolerance
    finals = {}
    for rtol in (1e-6, 1e-8, 1e-10):
        r = simulate_slough_eulerian(K, RHO, MU, NS, num=num, t1=t1, num_saves=2, rtol=rtol,
                                     atol=rtol * 1e-2)
        finals[rtol] = (float(r.n0[-1]), float(r.slough_rate[-1]),
                        float(np.max(np.abs(np.asarray(r.p[-1]) - np.asarray(sp.p)))))
        print(f"rtol {rtol:.0e}: n0(T) {finals[rtol][0]:.10f}, rate {finals[rtol][1]:.10f}, "
              f"|p - p*| {finals[rtol][2]:.2e}")
    out["tolerance"] = {f"{k:.0e}": v for k, v in finals.items()}

    # 4. small perturbation along the leading mode (and a generic one)
    mode = np.real(np.asarray(sp.mode))
    mode = mode / np.max(np.abs(mode))
    checks = {}
    for name, pert in (("mode", mode), ("generic", np.sin(np.pi * np.asarray(sp.s)) ** 2)):
        eps = 1e-6
        r = simulate_slough_eulerian(K, RHO, MU, NS, num=num, t1=4.0, num_saves=17,
                                     p0=np.asarray(sp.p) + eps * pert, rtol=1e-11, atol=1e-14)
        d = np.max(np.abs(np.asarray(r.p) - np.asarray(sp.p)[None, :]), axis=1)
        tt = np.asarray(r.ts)
        sel = tt >= (0.0 if name == "mode" else 1.5)
        fit = float(np.polyfit(tt[sel], np.log(d[sel]), 1)[0])
        checks[name] = fit
        print(f"perturbation ({name}): fitted growth rate {fit:.5f} vs Re lambda_1 {lam:.5f} "
              f"(rel. diff {abs(fit - lam) / abs(lam):.2e})")
    out["perturbation"] = checks

    # 5. map
    ks = [50.0, 200.0, 1000.0] if quick else [20.0, 50.0, 100.0, 200.0, 500.0, 1000.0]
    rhos = [10.0, 35.0] if quick else [5.0, 10.0, 35.0, 50.0]
    mus = [10.0] if quick else [5.0, 10.0, 20.0]
    grid = []
    for mu in mus:
        for k in ks:
            for rho in rhos:
                row = dict(k=k, rho=rho, mu=mu)
                try:
                    n0k, _ = selected_base_stress(k, rho, mu, NS)
                except ValueError:
                    n0k = None
                r = simulate_slough_eulerian(k, rho, mu, NS, num=num, t1=t1, num_saves=3)
                ok = bool(r.successful) and bool(np.all(np.isfinite(np.asarray(r.p[-1]))))
                row.update(n0_star=n0k, sim_ok=ok, sim_n0=float(r.n0[-1]) if ok else None)
                if ok:
                    spk = homeostasis_spectrum(k, rho, mu, NS, num=num, guess=r.p[-1])
                    lam_k = float(np.real(spk.leading))
                    d_end = float(np.max(np.abs(np.asarray(r.p[-1]) - np.asarray(spk.p))))
                    # (4.60) at the base stress the development selected
                    n0_sel = float(spk.n[0])
                    row.update(lambda1=lam_k, distance=d_end, n0_discrete=n0_sel,
                               converged=bool(d_end < 1e-6 and spk.newton_residual < 1e-9),
                               bimodal_4_60=bool(bimodality_condition(k, rho, mu, NS, n0_sel)))
                else:
                    row.update(lambda1=None, distance=None, converged=False, bimodal_4_60=None)
                grid.append(row)
                print(f"mu {mu:5g} k {k:6g} rho {rho:4g}: n0* "
                      f"{'none' if n0k is None else f'{n0k:.5f}'}, sim n0(T) "
                      f"{row['sim_n0'] if row['sim_n0'] is None else round(row['sim_n0'], 5)}, "
                      f"lambda_1 {row['lambda1']}, converged {row['converged']}, "
                      f"bimodal(4.60) {row['bimodal_4_60']}", flush=True)
    out["map"] = grid
    lams = [r["lambda1"] for r in grid if r["lambda1"] is not None]
    out["map_summary"] = {
        "points": len(grid), "stable": int(sum(x < 0 for x in lams)),
        "max_lambda1": max(lams), "converged_by_t1": int(sum(r["converged"] for r in grid)),
        "bimodal_4_60": int(sum(bool(r["bimodal_4_60"]) for r in grid)),
    }
    print("map summary:", out["map_summary"])
    out["study_seconds"] = time.perf_counter() - t_start
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main()
