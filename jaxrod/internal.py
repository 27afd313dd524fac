"""Building blocks for people extending jaxrod: documented, but not part of the stable API.

The names here are what jaxrod's own studies, notebooks and benchmarks use beyond the top-level
API: the command-line entry point, the persistent compilation cache, the block-banded linear
algebra of the collocation Jacobians and the progress meter of long runs.
"""

from ._bvp.block_banded import (
    BlockFactorisation as BlockFactorisation,
    factorise as factorise,
    solve as solve,
)
from ._cache import (
    default_cache_dir as default_cache_dir,
    enable_compilation_cache as enable_compilation_cache,
)
from ._cli.main import build_parser as build_parser, main as main
from ._evolution.quasistatic import StderrProgressMeter as StderrProgressMeter
