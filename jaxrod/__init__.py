"""jaxrod: differentiable simulation of growing (morphoelastic) rods in JAX.

Importing jaxrod turns on 64-bit floats in JAX (`jax_enable_x64`): every jaxrod computation is in
float64, and arrays you create after the import default to float64 too.
"""

import importlib.metadata

import jax

jax.config.update("jax_enable_x64", True)

from ._block_banded import (  # noqa: E402
    BlockFactorisation as BlockFactorisation,
    factorise as factorise,
    solve as solve,
)
from ._bvp import ImplicitAdjoint as ImplicitAdjoint, solve_bvp as solve_bvp  # noqa: E402
from ._collocation import LobattoIIIA as LobattoIIIA  # noqa: E402
from ._problem import (  # noqa: E402
    BVP as BVP,
    AbstractBVP as AbstractBVP,
    FreeParameter as FreeParameter,
    InteriorSplit as InteriorSplit,
)
from ._shooting import MultipleShooting as MultipleShooting  # noqa: E402
from ._solution import RESULTS as RESULTS, Guess as Guess, Solution as Solution  # noqa: E402
from ._solver_base import AbstractBVPSolver as AbstractBVPSolver  # noqa: E402

__version__ = importlib.metadata.version("jaxrod")
