"""The `jaxrod fit` subcommand: the inverse-problem studies of `inverse/` (thesis Fig. 2.10, A.6).

`jaxrod fit {recover_foundation,which_heterogeneity,homeostasis_fit,morphogenesis_fit} [--json]
[--out DIR] [--quick]` runs the study's `main` (figures and a JSON report in DIR). The studies
live in the repository's `inverse/` package; it is imported as `inverse.<study>` if
importable, else loaded from the `inverse/` folder next to the `jaxrod` package. Wire it into
a parser with `add_parser(subparsers)` and dispatch to `run(ns)`.
"""

import argparse
import importlib
import importlib.util
import os
import sys

__all__ = ["STUDIES", "add_parser", "run"]

STUDIES = ("recover_foundation", "which_heterogeneity", "homeostasis_fit", "morphogenesis_fit")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `fit` subcommand to an `argparse` subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "fit",
        help="gradient-based fitting of heterogeneity / feedback parameters to target shapes",
        description=(
            "Inverse problems (thesis Fig. 2.10, A.6): recover_foundation fits k(S0) to a "
            "k-heterogeneous buckled shape (with and without noise); which_heterogeneity fits "
            "E(S0) or gamma(S0) (net growth free) to the same shape and compares stress/energy "
            "signatures; homeostasis_fit fits (mu, n*, sigma_W) jointly to a bimodal "
            "homeostatic growth profile; morphogenesis_fit fits the remodelling foundation "
            "(rho, k) of the Chapter 3 growing rod to a crypt-like shape at t = 1."
        ),
    )
    p.add_argument("study", choices=STUDIES, help="which study to run")
    p.add_argument("--out", default="inverse_out", help="output directory (default inverse_out)")
    p.add_argument("--quick", action="store_true", help="coarse mesh / fewer iterations")
    p.add_argument("--json", action="store_true", help="print the JSON report to stdout")
    p.set_defaults(func=run)
    return p


def _load(study):
    try:
        return importlib.import_module(f"inverse.{study}")
    except ImportError:
        pass
    # A source checkout (editable install) has `inverse/` next to the package; an installed
    # package does not, so look in the working directory too (the repository root).
    roots = [os.path.dirname(os.path.dirname(os.path.abspath(__file__))), os.getcwd()]
    found = [r for r in roots if os.path.exists(os.path.join(r, "inverse", f"{study}.py"))]
    if not found:
        raise SystemExit(f"jaxrod fit: cannot find the study module inverse/{study}.py (run from "
                         "the repository root).")
    parent = found[0]
    if parent not in sys.path:
        sys.path.insert(0, parent)
    return importlib.import_module(f"inverse.{study}")


def run(ns) -> int:
    """Run the study selected in `ns`; returns the exit status."""
    if ns.study not in STUDIES:
        raise SystemExit(f"jaxrod fit: unknown study {ns.study!r}; choose from {STUDIES}.")
    module = _load(ns.study)
    argv = ["--out", ns.out]
    if ns.quick:
        argv.append("--quick")
    if ns.json:
        argv.append("--json")
    module.main(argv)
    return 0
