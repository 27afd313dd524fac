"""The `jaxrod fit` subcommand: the inverse-problem studies of `inverse/` (thesis Fig. 2.10, A.6).

`jaxrod fit {recover_foundation,which_heterogeneity,homeostasis_fit,morphogenesis_fit} [--json]
[--out DIR] [--quick]` runs the study's `main` (figures and a JSON report in DIR). The studies
live in the repository's `inverse/` folder, which the wheel ships as `jaxrod._studies`; a
source checkout loads `inverse/` under that name, so the command works from any directory.
Wire it into a parser with `add_parser(subparsers)` and dispatch to `run(ns)`.
"""

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path

__all__ = ["STUDIES", "add_parser", "run"]

STUDIES = ("recover_foundation", "which_heterogeneity", "homeostasis_fit", "morphogenesis_fit")
_PACKAGE = "jaxrod._studies"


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
    """The study module `jaxrod._studies.<study>`: shipped in the wheel (`inverse/` is
    force-included as `jaxrod/_studies`), or, in a source checkout, the repository's
    `inverse/` folder loaded as that package (no `sys.path` change, any working directory)."""
    name = f"{_PACKAGE}.{study}"
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name not in (_PACKAGE, name):
            raise
    folder = Path(__file__).resolve().parents[2] / "inverse"  # next to the jaxrod package
    if not (folder / f"{study}.py").is_file():
        raise SystemExit(f"jaxrod fit: the study {study!r} is neither installed with jaxrod "
                         f"(jaxrod/_studies) nor in a source checkout ({folder}); reinstall "
                         "jaxrod.")
    if _PACKAGE not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            _PACKAGE, folder / "__init__.py", submodule_search_locations=[str(folder)])
        package = importlib.util.module_from_spec(spec)
        sys.modules[_PACKAGE] = package
        spec.loader.exec_module(package)
    return importlib.import_module(name)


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
