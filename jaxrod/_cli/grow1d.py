"""The `jaxrod grow1d` subcommand: simulate the chapter 4 growing 1D rod.

Self-contained: `add_parser(subparsers)` adds the subcommand to an `argparse` sub-parser
collection and `run(ns)` executes it, returning the exit status.
"""

import argparse
import contextlib
import json
import os
import sys

from .args import integer, number as _number, print_report, save_figure, write_json

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `grow1d` subcommand to `subparsers` (from `parser.add_subparsers()`)."""
    p = subparsers.add_parser(
        "grow1d",
        help="growth of the chapter 4 straight rod with mechanical feedback (Figs. 4.3-4.12)",
        description=(
            "Simulate the growing 1D rod on a remodelling foundation (thesis chapter 4, "
            "(4.7)-(4.12)) to time --t and classify the final incremental growth profile "
            "gamma_dot/gamma(s) as wnt_driven_monotone, non_monotone_max_at_base or "
            "maximal_away_from_base (Figs. 4.11-4.12)."
        ),
    )
    p.add_argument("--law", choices=("wnt", "everpresent", "threshold"), default="threshold",
                   help="growth law: Wnt only (4.11), ever-present (4.14) or threshold (4.23) "
                        "feedback (default threshold)")
    p.add_argument("--k", type=_number("--k", low=0.0), default=1000.0,
                   help="foundation stiffness k >= 0 (default 1000)")
    p.add_argument("--mu", type=_number("--mu", low=0.0), default=10.0,
                   help="feedback strength mu >= 0 (default 10)")
    p.add_argument("--nstar", type=_number("--nstar", low=-1.0, strict=True, high=0.0),
                   default=-0.4, help="homeostatic stress n*, in (-1, 0) (default -0.4)")
    p.add_argument("--rho", type=_number("--rho", low=0.0, strict=True), default=10.0,
                   help="foundation remodelling rate rho > 0 (default 10)")
    p.add_argument("--sigma-w", dest="sigma_w", type=_number("--sigma-w", low=0.0, strict=True),
                   default=0.16, help="Wnt width sigma_W > 0 (default 0.16)")
    p.add_argument("--t", type=_number("--t", low=0.0, strict=True), default=5.0,
                   help="final time t > 0 (default 5)")
    p.add_argument("--intervals", type=integer("--intervals", 4, 4096), default=32,
                   help="collocation intervals in S0 (default 32)")
    p.add_argument("--grading", type=_number("--grading", low=1.0), default=1.0,
                   help="mesh grading >= 1: nodes S0 = (j/N)^grading, clustered at the base "
                        "where a boundary layer of width ~1/sqrt(k) forms (default 1, uniform; "
                        "use 2 for k >~ 1000 when classifying)")
    p.add_argument("--saves", type=int, default=6, help="number of saved times (default 6)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--out", default=None, help="directory for grow1d.png and grow1d.json")
    p.set_defaults(func=run)
    return p


def run(ns: argparse.Namespace) -> int:
    """Run `jaxrod grow1d` with parsed arguments `ns`; returns the exit status."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from .._results import RESULTS
    from .._straight.rod import grow1d, make_growth_law

    if ns.saves < 2:
        raise SystemExit("jaxrod grow1d: error: --saves must be at least 2.")
    law = make_growth_law(ns.law, ns.mu, ns.nstar)
    if not ns.json:
        print(f"jaxrod grow1d: {ns.law} law, k = {ns.k:g}, mu = {ns.mu:g}, t = {ns.t:g} "
              "(the first run compiles, ~30 s)...", file=sys.stderr)
    f = lambda x: jax.numpy.asarray(x, float)  # noqa: E731 - arrays, so no recompilation
    with contextlib.redirect_stdout(sys.stderr):
        try:
            res = grow1d(law, k=f(ns.k), rho=f(ns.rho), sigma_w=f(ns.sigma_w), t1=f(ns.t),
                         num_saves=ns.saves, num_intervals=ns.intervals,
                         grading=f(ns.grading),
                         progress=None if ns.json else "stderr", throw=False)
        except ValueError as err:
            raise SystemExit(f"jaxrod grow1d: error: {err}") from None
    ok = bool(res.successful)
    report = {
        "law": ns.law,
        "k": ns.k,
        "mu": ns.mu,
        "n_star": ns.nstar,
        "rho": ns.rho,
        "sigma_w": ns.sigma_w,
        "t": ns.t,
        "intervals": ns.intervals,
        "grading": ns.grading,
        "successful": ok,
        "message": "" if ok else RESULTS[res.evolution.result],
        "regime": res.regime_name,
        "regime_code": int(res.regime),
        "s_argmax": float(res.s_argmax),
        "s": np.asarray(res.s[-1]).tolist(),
        "incremental_growth": np.asarray(res.incremental_growth[-1]).tolist(),
        "S0": np.asarray(res.S0).tolist(),
        "times": np.asarray(res.ts).tolist(),
        "gamma": np.asarray(res.gamma).tolist(),
        "ode_steps": int(res.evolution.num_steps),
    }
    if ns.out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        os.makedirs(ns.out, exist_ok=True)
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
        cmap = plt.get_cmap("coolwarm_r")
        nt = len(report["times"])
        for i, t in enumerate(report["times"]):
            a1.plot(np.asarray(res.s[i]), np.asarray(res.gamma[i]), color=cmap(i / (nt - 1)),
                    label=f"t = {t:g}")
        a1.set_xlabel("s")
        a1.set_ylabel(r"$\gamma$")
        a1.set_yscale("log")
        a1.legend(fontsize=7)
        a2.plot(report["s"], report["incremental_growth"], color="k")
        a2.axvline(report["s_argmax"], ls=":", color="0.5")
        a2.set_xlabel("s")
        a2.set_ylabel(r"$\dot\gamma/\gamma$ at t = " + f"{ns.t:g}")
        a2.set_title(report["regime"].replace("_", " "), fontsize=9)
        fig.suptitle(f"{ns.law}: k = {ns.k:g}, mu = {ns.mu:g}, n* = {ns.nstar:g}, "
                     f"rho = {ns.rho:g}", fontsize=9)
        fig.tight_layout()
        save_figure(fig, ns.out, "grow1d.png")
        write_json(report, ns.out, "grow1d.json")
    if ns.json:
        print(json.dumps(report))
    else:
        print_report(report, ("law", "k", "mu", "n_star", "rho", "sigma_w", "t", "successful",
                              "regime", "s_argmax", "ode_steps"), width=12)
        if ns.out is not None:
            print(f"wrote {os.path.join(ns.out, 'grow1d.png')} and grow1d.json")
    return 0 if ok else 1
