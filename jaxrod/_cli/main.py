"""The `jaxrod` command line: one module per subcommand, each with `add_parser(subparsers)`
(which sets `func`) and `run(ns)`."""

import argparse

from . import buckle, crypt, fit, grow, grow1d, homeostasis

_SUBCOMMANDS = (buckle, grow, crypt, grow1d, homeostasis, fit)


def build_parser() -> argparse.ArgumentParser:
    """The `jaxrod` argument parser, with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="jaxrod", description="Differentiable simulation of growing elastic rods."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for module in _SUBCOMMANDS:
        module.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Entry point of the `jaxrod` command."""
    ns = build_parser().parse_args(argv)
    # Compilation is most of what a short command costs: keep it across runs in the user cache
    # directory (`$JAXROD_CACHE_DIR`, default `~/.cache/jaxrod/jax`; `JAXROD_NO_CACHE=1` or
    # `JAXROD_CACHE_DIR=0` turns it off).
    from ..internal import enable_compilation_cache

    try:
        enable_compilation_cache()
    except OSError as err:  # an unwritable cache directory must not stop the command
        import sys

        print(f"jaxrod: compilation cache disabled ({err})", file=sys.stderr)
    return ns.func(ns)
