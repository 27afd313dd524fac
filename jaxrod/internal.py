"""Building blocks for people extending jaxrod: documented, but not part of the stable API.

The names here are what jaxrod's own studies, notebooks and benchmarks use beyond the top-level
API: the command-line entry point, the persistent compilation cache, the block-banded linear
algebra of the collocation Jacobians and the progress meter of long runs. For inverse problems:
`curve` and `mirror` (a rod solution's centreline, its mirror image as a guess), `damped_step`
(the one Levenberg-Marquardt step), `homotopy_steps` and `warm_solve`. For batching and
profiling the engine: `map_batches` (tiled `vmap` over the devices), and the collocation
discretisation's pieces `collocation_residual`, `collocation_jacobian_blocks` and
`collocation_factorise` (residual, Jacobian blocks and factorisation at a mesh and node values).
For fields on a state grid (the Chapter 3 and 4 rods' slow fields): `smooth_interp`,
`grid_slopes` and `cumulative_integral`. The interpolants of BVP solutions, from node values and
derivatives: `hermite_evaluate` (cubic) and `quintic_evaluate` (with second derivatives, the one of
[`jaxrod.MIRK6`][] solutions).
"""

from ._bvp.block_banded import (
    BlockFactorisation as BlockFactorisation,
    factorise as factorise,
    solve as solve,
)
from ._bvp.discretise import (  # noqa: F401  (renamed re-exports)
    factorise_at as collocation_factorise,
    jacobian_blocks as collocation_jacobian_blocks,
    residual as collocation_residual,
)
from ._cache import (
    default_cache_dir as default_cache_dir,
    enable_compilation_cache as enable_compilation_cache,
)
from ._cli.main import build_parser as build_parser, main as main
from ._continuation.homotopy import homotopy_steps as homotopy_steps, warm_solve as warm_solve
from ._evolution.quasistatic import StderrProgressMeter as StderrProgressMeter
from ._interpolation import (
    cumulative_integral as cumulative_integral,
    grid_slopes as grid_slopes,
    hermite_evaluate as hermite_evaluate,
    quintic_evaluate as quintic_evaluate,
    smooth_interp as smooth_interp,
)
from ._inverse.least_squares import damped_step as damped_step
from ._inverse.losses import curve as curve, mirror as mirror
from ._misc import map_batches as map_batches
