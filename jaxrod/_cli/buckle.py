"""`jaxrod buckle`: linear stability, the buckled state and the bifurcation diagram of the
Chapter 2 rod (Section 2.2-2.4)."""

import argparse
import json
import os
import sys

from .args import integer, number

__all__ = ["add_parser", "run"]


def _positive(name):
    return number(name, low=0, strict=True)


def _nonnegative(name):
    return number(name, low=0)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `buckle` subcommand to `subparsers`."""
    buckle = subparsers.add_parser(
        "buckle",
        help="critical growth and buckled shape of the Chapter 2 rod on a Winkler foundation",
        description=(
            "Linear stability (gamma_inf (2.28), gamma* from (2.26)) of the extensible rod on a "
            "Winkler foundation, and with --gamma the buckled solution at that growth. Defaults "
            "are the thesis's Fig. 2.1(b): k = 0.15, L0 = 20."
        ),
    )
    buckle.add_argument("--k", type=_nonnegative("--k"), default=0.15,
                        help="foundation stiffness k (default 0.15)")
    buckle.add_argument("--L0", type=_positive("--L0"), default=20.0,
                        help="rod slenderness L0 (default 20)")
    buckle.add_argument("--gamma", type=_positive("--gamma"), default=None,
                        help="growth at which to compute the buckled shape")
    buckle.add_argument("--direction", type=int, choices=(1, -1), default=1,
                        help="sign of the deflection at the mode's peak (default +1)")
    buckle.add_argument("--intervals", type=int, default=200,
                        help="mesh intervals (default 200)")
    buckle.add_argument("--branch", action="store_true",
                        help="continue the primary branch from gamma* until max|y| = --amax")
    buckle.add_argument("--amax", type=_positive("--amax"), default=3.0,
                        help="amplitude bound for --branch (default 3)")
    buckle.add_argument("--no-contact-stop", action="store_true",
                        help="with --branch, do not stop where the rod first touches itself")
    buckle.add_argument("--max-points", type=integer("--max-points", 2, 100000), default=2500,
                        help="with --branch, at most this many continuation points (default "
                             "2500; k = 0.625 without the contact stop needs ~1800 to reach "
                             "max|y| = 3)")
    buckle.add_argument("--out", default=None, help="directory for the PNG and JSON")
    buckle.add_argument("--json", action="store_true", help="print one JSON object")
    buckle.set_defaults(func=run)
    return buckle


def run(ns: argparse.Namespace) -> int:
    """Execute `jaxrod buckle`; returns the exit status."""
    import jax.numpy as jnp
    import numpy as np

    import jaxrod

    if ns.k == 0:
        raise SystemExit("jaxrod buckle: error: --k must be > 0 (k = 0 has no foundation).")
    if ns.intervals < 8:
        raise SystemExit("jaxrod buckle: error: --intervals must be at least 8.")
    k, length = ns.k, ns.L0
    report = {
        "k": k,
        "L0": length,
        "gamma_inf": float(jaxrod.infinite_critical_growth(k)),
        "gamma_crit": float(jaxrod.critical_growth(k, length)),
    }
    mode = jaxrod.buckling_mode(k, length)
    sol = None
    critical = None
    if ns.gamma is not None or ns.branch:
        if not ns.json:
            print("numerical critical growth (the first call compiles; ~30 s)...",
                  file=sys.stderr)
        critical = jaxrod.numerical_critical_growth(
            jaxrod.ExtensibleRod(length=length, foundation_stiffness=k),
            num_intervals=ns.intervals,
        )
    if ns.gamma is not None:
        rod = jaxrod.ExtensibleRod(length=length, foundation_stiffness=k, growth=ns.gamma)
        if not ns.json:
            print("solving the buckled state (the first solve compiles; ~1 min)...",
                  file=sys.stderr)
        if ns.gamma <= report["gamma_crit"]:
            raise SystemExit(
                f"jaxrod buckle: error: --gamma {ns.gamma} is not above the critical growth "
                f"gamma* = {report['gamma_crit']:.6f}; the flat rod is the solution there."
            )
        try:
            sol = jaxrod.solve_buckled(rod, direction=ns.direction, critical=critical,
                                       num_intervals=ns.intervals)
        except (RuntimeError, ValueError) as err:
            raise SystemExit(f"jaxrod buckle: error: {err.args[0]}") from None
        e = jaxrod.energies(rod, sol)
        report.update(
            gamma=ns.gamma,
            max_abs_y=float(jaxrod.max_deflection(sol)),
            converged=bool(sol.converged),
            energy_bend=float(e.bending),
            energy_stretch=float(e.stretching),
            energy_foundation=float(e.foundation),
            n3_bar=float(jaxrod.net_axial_stress(rod, sol)),
            newton_steps=int(sol.num_steps),
            max_defect=float(sol.max_defect),
        )
    diagram = _branch(ns, report, critical) if ns.branch else None
    if ns.out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        os.makedirs(ns.out, exist_ok=True)
        fig, ax = plt.subplots(figsize=(7, 3))
        s0 = np.linspace(0.0, length, 400)
        ax.plot(s0, np.asarray(mode(jnp.asarray(s0))), "--", label=r"mode $y_1(S_0)$ (2.24)")
        if sol is not None:
            x, y = (np.asarray(v) for v in jaxrod.shape(sol))
            ax.plot(x, y, label=rf"buckled shape at $\gamma$ = {ns.gamma:g}")
        ax.set_xlabel(r"$x$ (mode: $S_0$)")
        ax.set_ylabel(r"$y$")
        ax.set_title(rf"$k$ = {k:g}, $L_0$ = {length:g}, $\gamma^*$ = {report['gamma_crit']:.5f}")
        ax.legend(loc="best", fontsize=8)
        ax.set_aspect("equal" if sol is not None else "auto")
        fig.tight_layout()
        fig.savefig(os.path.join(ns.out, "buckle.png"), dpi=120)
        plt.close(fig)
        if diagram is not None:
            branch = diagram.branches[ns.direction]
            fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
            jaxrod.plot_bifurcation_diagram(diagram, ax)
            ax.set_title(rf"$k$ = {k:g}, $L_0$ = {length:g}: {report['pitchfork']} pitchfork")
            picks = np.unique(np.linspace(0, len(branch.solutions) - 1, 5).astype(int))
            for j in picks:
                x, y = (np.asarray(v) for v in jaxrod.shape(branch.solutions[j]))
                ax2.plot(x, y, lw=1, label=rf"$\gamma$ = {branch.parameter[j]:.4f}")
            ax2.set_aspect("equal")
            ax2.set_xlabel("$x$")
            ax2.set_ylabel("$y$")
            ax2.legend(fontsize=7, loc="best")
            fig.tight_layout()
            fig.savefig(os.path.join(ns.out, "branch.png"), dpi=120)
            plt.close(fig)
        with open(os.path.join(ns.out, "buckle.json"), "w") as fh:
            json.dump(report, fh, indent=2)
    if ns.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f"{key:>18}: {value}")
        if ns.out is not None:
            print(f"wrote {os.path.join(ns.out, 'buckle.png')} and buckle.json")
    return 0


def _branch(ns, report, critical):
    import jaxrod

    rod = jaxrod.ExtensibleRod(length=ns.L0, foundation_stiffness=ns.k)
    log = (lambda *a: None) if ns.json else (lambda *a: print(*a, file=sys.stderr))
    log("normal form, branch switching and continuation of the primary branch...")
    diagram = jaxrod.bifurcation_diagram(
        rod, critical=critical, directions=(ns.direction,), max_amplitude=ns.amax,
        stop_on_self_contact=not ns.no_contact_stop, max_points=ns.max_points,
        progress=not ns.json,
    )
    d = ns.direction
    branch, stable = diagram.branches[d], diagram.stable[d]
    modes, uncertain = diagram.unstable_modes[d], diagram.uncertain[d]
    points = [
        {"gamma": float(g), "max_abs_y": float(a), "stable": bool(st), "unstable_modes": int(u),
         "uncertain": bool(unc)}
        for g, a, st, u, unc in zip(branch.parameter, branch.amplitude, stable, modes, uncertain)
    ]
    report.update(
        pitchfork=diagram.kind,
        gamma2=float(diagram.normal.gamma2),
        fold_gamma=float(branch.folds[0]) if len(branch.folds) else None,
        folds=[{"gamma": float(g), "max_abs_y": float(a)}
               for g, a in zip(branch.folds, branch.fold_amplitude)],
        branch_points=[{"gamma": float(g), "max_abs_y": float(a)}
                       for g, a in zip(branch.branch_points, branch.branch_amplitude)],
        stop=branch.reason,
        branch_stop=branch.reason,
        branch=points,
    )
    return diagram


