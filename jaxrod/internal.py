"""Building blocks for people extending jaxrod: documented, but not part of the stable API.

The names here are what jaxrod's own studies, notebooks and benchmarks use beyond the top-level
API: the command-line entry point, the curve helpers of the inverse problems and the
linearisation used by continuation, the normal form and the quasi-static evolution.
"""

from ._cli.main import build_parser as build_parser, main as main

__all__ = ["build_parser", "main"]
