"""jaxrod: differentiable simulation of growing (morphoelastic) rods in JAX.

Importing jaxrod turns on 64-bit floats in JAX (`jax_enable_x64`): every jaxrod computation is in
float64, and arrays you create after the import default to float64 too.
"""

import importlib.metadata

import jax

jax.config.update("jax_enable_x64", True)

from ._adaptive import solve_bvp_adaptive as solve_bvp_adaptive  # noqa: E402
from ._block_banded import (  # noqa: E402
    BlockFactorisation as BlockFactorisation,
    factorise as factorise,
    solve as solve,
)
from ._buckle import (  # noqa: E402
    BuckledBranch as BuckledBranch,
    amplitude_problem as amplitude_problem,
    solve_buckled as solve_buckled,
    solve_for_growth as solve_for_growth,
)
from ._bvp import ImplicitAdjoint as ImplicitAdjoint, solve_bvp as solve_bvp  # noqa: E402
from ._collocation import LobattoIIIA as LobattoIIIA  # noqa: E402
from ._continuation import (  # noqa: E402
    ArclengthProblem as ArclengthProblem,
    Branch as Branch,
    continue_branch as continue_branch,
)
from ._dispersion import (  # noqa: E402
    BucklingMode as BucklingMode,
    buckling_mode as buckling_mode,
    critical_growth as critical_growth,
    critical_growths as critical_growths,
    dispersion_relation as dispersion_relation,
    infinite_critical_growth as infinite_critical_growth,
)
from ._growth1d import (  # noqa: E402
    PROFILE_CLASSES as PROFILE_CLASSES,
    AbstractGrowthLaw as AbstractGrowthLaw,
    EverPresentFeedback as EverPresentFeedback,
    ThresholdFeedback as ThresholdFeedback,
    WntGrowth as WntGrowth,
    classify_profile as classify_profile,
    incremental_growth as incremental_growth,
    profile_class_name as profile_class_name,
    rigid_growth as rigid_growth,
    rigid_growth_everpresent as rigid_growth_everpresent,
    rigid_growth_threshold as rigid_growth_threshold,
    wnt as wnt,
)
from ._homeostasis import (  # noqa: E402
    HomeostasisSolution as HomeostasisSolution,
    bimodality_condition as bimodality_condition,
    bimodality_threshold as bimodality_threshold,
    homeostasis_growth as homeostasis_growth,
    homeostasis_rhs as homeostasis_rhs,
    homeostasis_series as homeostasis_series,
    is_bimodal as is_bimodal,
    slough_rate as slough_rate,
    solve_homeostasis as solve_homeostasis,
)
from ._linear_stability import (  # noqa: E402
    CriticalGrowth as CriticalGrowth,
    CriticalGrowthProblem as CriticalGrowthProblem,
    flat_state as flat_state,
    numerical_critical_growth as numerical_critical_growth,
)
from ._measures import (  # noqa: E402
    RodEnergies as RodEnergies,
    axial_stress as axial_stress,
    energies as energies,
    max_abs_component as max_abs_component,
    max_deflection as max_deflection,
    net_axial_stress as net_axial_stress,
    shape as shape,
)
from ._pitchfork import Pitchfork as Pitchfork, pitchfork as pitchfork  # noqa: E402
from ._problem import (  # noqa: E402
    BVP as BVP,
    AbstractBVP as AbstractBVP,
    FreeParameter as FreeParameter,
    InteriorSplit as InteriorSplit,
)
from ._profiles import (  # noqa: E402
    AbstractProfile as AbstractProfile,
    Constant as Constant,
    Cosine as Cosine,
    Function as Function,
    Interpolated as Interpolated,
    Multiplicative as Multiplicative,
    as_profile as as_profile,
)
from ._rod import (  # noqa: E402
    STATE_NAMES as STATE_NAMES,
    AbstractPlanarRod as AbstractPlanarRod,
    ExtensibleRod as ExtensibleRod,
    InextensibleRod as InextensibleRod,
)
from ._shooting import MultipleShooting as MultipleShooting  # noqa: E402
from ._solution import RESULTS as RESULTS, Guess as Guess, Solution as Solution  # noqa: E402
from ._solver_base import AbstractBVPSolver as AbstractBVPSolver  # noqa: E402
from ._stability import Stability as Stability, dynamic_stability as dynamic_stability  # noqa: E402

__version__ = importlib.metadata.version("jaxrod")
