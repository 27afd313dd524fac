"""`jaxrod homeostasis --shape buckled`: homeostasis of the bent half crypt (thesis Appendix C).

Continues the homeostatic state from the straight crypt to the preferred curvature `--kappa`
(or to the depth `--depth`, solving for the curvature) in `--steps` steps and reports, as one
JSON object with `--json`: `g0`, `s_gmax`, `bimodal`, `slough_rate`, `depth`, `converged` (and
`successful`, the same value), the base curvature, the curvature-corrected bimodality threshold
and the straight crypt's values for comparison. `--out DIR` writes `homeostasis2d.json` and
the figures `homeostasis2d_profiles.png` (shape, g, n3, v beside the straight state) and
`homeostasis2d_branch.png` (the continuation branch).
"""

import json
import math

import numpy as np

from .args import save_figure, write_json

__all__ = ["add_arguments", "run_buckled"]


def add_arguments(p, number) -> None:  # number(name, lower=None): an argparse type
    """The `--shape buckled` options of `jaxrod homeostasis`."""
    p.add_argument("--shape", choices=("straight", "buckled"), default="straight",
                   help="straight 1D rod (Section 4.4, default) or the bent half crypt "
                        "(Appendix C)")
    p.add_argument("--kappa", type=number("--kappa"), default=2.0,
                   help="buckled: preferred-curvature amplitude kappa, kappa0(s) = kappa "
                        "exp(-(s/sigma_kappa)^2) (default 2)")
    p.add_argument("--depth", type=number("--depth"), default=None,
                   help="buckled: prescribe the depth y(1) - y(0) instead of kappa (solved for)")
    p.add_argument("--bending-stiffness", dest="bending_stiffness",
                   type=number("--bending-stiffness", lower=0.0), default=0.1,
                   help="buckled: bending stiffness E_b > 0 (default 0.1)")
    p.add_argument("--sigma-kappa", dest="sigma_kappa", type=number("--sigma-kappa", lower=0.0),
                   default=0.16, help="buckled: width of the preferred curvature (default 0.16)")
    p.add_argument("--steps", type=int, default=8,
                   help="buckled: continuation steps from the straight crypt (default 8)")


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def run_buckled(ns) -> int:
    """Solve and report the bent crypt for parsed arguments `ns`; exit code 0 when the
    continuation reached the requested value, 1 otherwise (the report says why)."""
    if ns.steps < 1:
        raise SystemExit("jaxrod homeostasis: error: --steps must be >= 1")
    import jax

    jax.config.update("jax_enable_x64", True)
    from .._straight.homeostasis2d import (
        continue_homeostasis_2d,
        homeostasis2d_summary,
        solve_homeostasis_2d,
    )

    common = dict(k=ns.k, rho=ns.rho, mu=ns.mu, n_star=ns.nstar, n0=ns.n0, sigma_w=ns.sigma_w,
                  bending_stiffness=ns.bending_stiffness, sigma_kappa=ns.sigma_kappa,
                  num=ns.num)
    straight = solve_homeostasis_2d(**common, throw=False)
    if ns.depth is not None:
        target, parameter = ns.depth, "depth"
    else:
        target, parameter = ns.kappa, "kappa"
    values = target * np.arange(1, ns.steps + 1) / ns.steps
    try:
        branch = continue_homeostasis_2d(values, parameter=parameter, **common)
        stopped = branch.stopped
    except ValueError as err:
        branch, stopped = None, str(err)
    reached = branch is not None and not stopped
    if branch is not None:
        sol = jax.tree.map(lambda x: x[-1], branch.solutions)
        report = homeostasis2d_summary(sol)
    else:
        sol = None
        report = homeostasis2d_summary(straight)
        report.update(successful=False, depth=None, slough_rate=None, s_gmax=None)
    report.update(
        shape="buckled", k=ns.k, rho=ns.rho, mu=ns.mu, n_star=ns.nstar, n0=ns.n0,
        sigma_w=ns.sigma_w, bending_stiffness=ns.bending_stiffness, sigma_kappa=ns.sigma_kappa,
        parameter=parameter, target=target,
        reached=_num(branch.values[-1]) if branch is not None else None,
        stopped=stopped,
    )
    report["successful"] = bool(report["successful"] and reached)
    report["converged"] = report["successful"]
    ref = homeostasis2d_summary(straight)
    report["straight"] = {key: ref[key] for key in ("g0", "s_gmax", "bimodal", "slough_rate",
                                                    "k_threshold")}
    if ns.out is not None:
        from .._plots.homeostasis2d import plot_homeostasis2d, plot_homeostasis2d_branch

        files = []
        if sol is not None:
            save_figure(plot_homeostasis2d(sol, straight), ns.out, "homeostasis2d_profiles.png")
            save_figure(plot_homeostasis2d_branch(branch), ns.out, "homeostasis2d_branch.png")
            files += ["homeostasis2d_profiles.png", "homeostasis2d_branch.png"]
        report["files"] = files + ["homeostasis2d.json"]
        write_json(report, ns.out, "homeostasis2d.json")
    if ns.json:
        print(json.dumps(report))
    else:
        print(f"homeostasis (bent half crypt, Appendix C): k = {ns.k:g}, rho = {ns.rho:g}, "
              f"mu = {ns.mu:g}, n* = {ns.nstar:g}, n(0) = {ns.n0:g}, E_b = "
              f"{ns.bending_stiffness:g}, {parameter} -> {target:g}")
        print(f"  result: {report['result']}" + (f" ({stopped})" if stopped else ""))
        if report["successful"]:
            print(f"  depth = {report['depth']:.6g}, base curvature = "
                  f"{report['base_curvature']:.6g}, kappa = {report['kappa']:.6g}")
            print(f"  g(0) = {report['g0']:.6g}, g maximal at s = {report['s_gmax']:.4g} "
                  f"(bimodal: {report['bimodal']}; straight: {ref['s_gmax']})")
            print(f"  sloughing rate = {report['slough_rate']:.10g} (straight: "
                  f"{ref['slough_rate']})")
            print(f"  bimodal iff k > {report['k_threshold']:.6g} (straight: "
                  f"{ref['k_threshold']:.6g})")
        if ns.out is not None:
            print(f"  wrote {', '.join(report['files'])} to {ns.out}")
    return 0 if report["successful"] else 1
