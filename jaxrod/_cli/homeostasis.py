"""The `jaxrod homeostasis` subcommand: homeostatic profiles of the Chapter 4 rod (Section 4.4).

Solves (4.53)-(4.57) for one `(k, rho)` and reports `g(0)`, `n(1)`, `v(1)`, the sloughing rate
(4.76), the numerical bimodality classification and the prediction of (4.60)-(4.61). Defaults:
`mu = 10, n* = -0.5, n(0) = -0.55` (thesis Section 4.4) and `k = 200, rho = 35`, the
common point of the thesis's Figs. 4.14 (`rho = 35`, varying `k`) and 4.15 (`k = 200`, varying
`rho`). Wire it into a parser with `add_parser(subparsers)` and dispatch to `run(ns)`.
"""

import argparse
import json
import math
import os

from .args import number, save_figure, write_json

__all__ = ["add_parser", "run"]


def _number(name, *, lower=None, strict=True):
    return number(name, low=lower, strict=strict)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `homeostasis` subcommand to an `argparse` subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "homeostasis",
        help="homeostatic stress, flow and growth profiles of the Chapter 4 rod (Section 4.4)",
        description=(
            "Solve the homeostasis system (4.53)-(4.57) from its singular start at s = 0 and "
            "report g(0), n(1), v(1), the sloughing rate -v(1)/(1 + n(1)), whether g(s) is "
            "bimodal, and the prediction of (4.60)-(4.61). Defaults: k = 200, rho = 35 (Figs. "
            "4.14-4.15), mu = 10, n* = -0.5, n(0) = -0.55, sigma_W = 0.16."
        ),
    )
    p.add_argument(
        "--k",
        type=_number("--k", lower=0.0, strict=False),
        default=200.0,
        help="foundation stiffness k >= 0 (default 200)",
    )
    p.add_argument(
        "--rho",
        type=_number("--rho", lower=0.0),
        default=35.0,
        help="foundation remodelling rate rho > 0 (default 35)",
    )
    p.add_argument(
        "--mu",
        type=_number("--mu", lower=0.0, strict=False),
        default=10.0,
        help="mechanical feedback strength mu >= 0 (default 10)",
    )
    p.add_argument(
        "--nstar", type=_number("--nstar"), default=-0.5, help="threshold stress n* (default -0.5)"
    )
    p.add_argument(
        "--n0",
        type=_number("--n0", lower=-1.0),
        default=-0.55,
        help="stress at the base n(0), with n* - 1/mu < n(0) (default -0.55)",
    )
    p.add_argument(
        "--sigma-w",
        dest="sigma_w",
        type=_number("--sigma-w", lower=0.0),
        default=0.16,
        help="Wnt width sigma_W > 0 (default 0.16)",
    )
    p.add_argument("--num", type=int, default=401, help="grid points on [0, 1] (default 401)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--out",
        default=None,
        help="directory for homeostasis.json and PNGs (profiles, material points)",
    )
    from .homeostasis2d import add_arguments

    add_arguments(p, _number)
    p.set_defaults(_homeostasis_parser=p, func=run)
    return p


def _report(ns):
    import numpy as np

    from .._results import RESULTS
    from .._straight.homeostasis import (
        bimodality_condition,
        bimodality_threshold,
        is_bimodal,
        slough_rate,
        solve_homeostasis,
    )
    from .._straight.laws import classify_profile, profile_class_name

    sol = solve_homeostasis(ns.k, ns.rho, ns.mu, ns.nstar, ns.n0, ns.sigma_w, num=ns.num,
                            throw=False)
    ok = bool(sol.successful)
    g = np.asarray(sol.g)
    s = np.asarray(sol.s)

    def num(x):
        x = float(x)
        return x if math.isfinite(x) else None

    report = {
        "k": ns.k,
        "rho": ns.rho,
        "mu": ns.mu,
        "n_star": ns.nstar,
        "n0": ns.n0,
        "sigma_w": ns.sigma_w,
        "success": ok,
        "status": "success" if ok else RESULTS[sol.result],
        "s_end": num(sol.s_end),
        "g0": num(sol.g0),
        "n1": num(sol.y1[0]) if ok else None,
        "v1": num(sol.y1[2]) if ok else None,
        "slough_rate": num(slough_rate(sol)) if ok else None,
        "s_cross": num(sol.s_cross),
        "bimodal": ok
        and profile_class_name(classify_profile(sol.s, sol.g)) == "maximal_away_from_base",
        "local_min_at_base": ok and bool(is_bimodal(sol)),
        "s_gmax": float(s[int(np.nanargmax(g))]) if ok else None,
        "g_max": float(np.nanmax(g)) if ok else None,
        "predicted_bimodal_4_60": bool(
            bimodality_condition(ns.k, ns.rho, ns.mu, ns.nstar, ns.n0, ns.sigma_w)
        ),
        "k_threshold_4_61": num(bimodality_threshold(ns.mu, ns.nstar, ns.n0, ns.rho, ns.sigma_w)),
    }
    return sol, report


def run(ns) -> int:
    """Run `jaxrod homeostasis` for parsed arguments `ns`; returns the exit code (0 on
    success, 1 when the parameters admit no homeostatic solution up to `s = 1`)."""
    parser = getattr(ns, "_homeostasis_parser", None)

    def fail(message):
        if parser is not None:
            parser.error(message)  # exits with status 2
        raise SystemExit(f"jaxrod homeostasis: error: {message}")

    if ns.num < 11:
        fail("--num must be at least 11")
    if getattr(ns, "shape", "straight") == "buckled":
        from .homeostasis2d import run_buckled

        return run_buckled(ns)
    if not ns.n0 > ns.nstar - (1.0 / ns.mu if ns.mu > 0 else math.inf):
        fail(
            f"need g(0) = 1 + mu (n0 - n*) > 0, i.e. --n0 > n* - 1/mu = "
            f"{ns.nstar - 1.0 / ns.mu:g} (left inequality of (4.58)); got --n0 {ns.n0:g}"
        )
    import jax

    jax.config.update("jax_enable_x64", True)
    sol, report = _report(ns)
    if ns.out is not None:
        os.makedirs(ns.out, exist_ok=True)
        from .._plots.homeostasis import plot_homeostasis_profiles, plot_material_points

        fig = plot_homeostasis_profiles(
            ns.k, ns.rho, mu=ns.mu, n_star=ns.nstar, n0=ns.n0, sigma_w=ns.sigma_w, num=ns.num
        )
        save_figure(fig, ns.out, "homeostasis_profiles.png")
        files = ["homeostasis_profiles.png"]
        if report["success"]:
            save_figure(plot_material_points(sol), ns.out, "homeostasis_material_points.png")
            files.append("homeostasis_material_points.png")
        report["files"] = files + ["homeostasis.json"]
        write_json(report, ns.out, "homeostasis.json")
    if ns.json:
        print(json.dumps(report))
    else:
        print(
            f"homeostasis: k = {ns.k:g}, rho = {ns.rho:g}, mu = {ns.mu:g}, n* = {ns.nstar:g}, "
            f"n(0) = {ns.n0:g}, sigma_W = {ns.sigma_w:g}"
        )
        print(f"  status: {report['status']}")
        print(f"  g(0) = {report['g0']:.6g}")
        if report["success"]:
            print(f"  n(1) = {report['n1']:.10g}, v(1) = {report['v1']:.10g}")
            print(f"  sloughing rate -v(1)/(1 + n(1)) = {report['slough_rate']:.10g}")
            print(
                f"  g maximal at s = {report['s_gmax']:.4g} (bimodal: {report['bimodal']}, "
                f"local min at s = 0: {report['local_min_at_base']})"
            )
        else:
            print(f"  stopped at s = {report['s_end']:.4g}")
        print(
            f"  (4.60) predicts bimodal: {report['predicted_bimodal_4_60']} "
            f"(k > {report['k_threshold_4_61']:.6g})"
        )
        if ns.out is not None:
            print(f"  wrote {', '.join(report['files'])} to {ns.out}")
    return 0 if report["success"] else 1
