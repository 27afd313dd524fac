"""jaxrod: differentiable simulation of growing (morphoelastic) rods in JAX.

Importing jaxrod turns on 64-bit floats in JAX (`jax_enable_x64`): every jaxrod computation is in
float64, and arrays you create after the import default to float64 too.
"""

import importlib.metadata

import jax

jax.config.update("jax_enable_x64", True)

from ._buckling.bifurcation import (  # noqa: E402
    BifurcationDiagram as BifurcationDiagram,
    bifurcation_diagram as bifurcation_diagram,
    plot_bifurcation_diagram as plot_bifurcation_diagram,
    secondary_branch as secondary_branch,
    switch_branch as switch_branch,
)
from ._buckling.buckle import (  # noqa: E402
    BuckledBranch as BuckledBranch,
    amplitude_problem as amplitude_problem,
    solve_buckled as solve_buckled,
    solve_for_growth as solve_for_growth,
)
from ._buckling.critical import (  # noqa: E402
    CriticalGrowth as CriticalGrowth,
    CriticalGrowthProblem as CriticalGrowthProblem,
    flat_state as flat_state,
    numerical_critical_growth as numerical_critical_growth,
)
from ._buckling.dispersion import (  # noqa: E402
    BucklingMode as BucklingMode,
    buckling_mode as buckling_mode,
    critical_growth as critical_growth,
    critical_growths as critical_growths,
    dispersion_relation as dispersion_relation,
    infinite_critical_growth as infinite_critical_growth,
)
from ._buckling.dynamic_stability import (  # noqa: E402
    Stability as Stability,
    dynamic_stability as dynamic_stability,
)
from ._buckling.measures import (  # noqa: E402
    RodEnergies as RodEnergies,
    axial_stress as axial_stress,
    energies as energies,
    max_abs_component as max_abs_component,
    max_deflection as max_deflection,
    net_axial_stress as net_axial_stress,
    shape as shape,
)
from ._buckling.normal_form import (  # noqa: E402
    NormalForm as NormalForm,
    PhaseDiagram as PhaseDiagram,
    critical_growth_shift as critical_growth_shift,
    homogeneous_normal_form as homogeneous_normal_form,
    imperfection_coefficient as imperfection_coefficient,
    infinite_rod_gamma2 as infinite_rod_gamma2,
    infinite_rod_transition as infinite_rod_transition,
    normal_form as normal_form,
    pitchfork_phase_diagram as pitchfork_phase_diagram,
)
from ._buckling.pitchfork import Pitchfork as Pitchfork, pitchfork as pitchfork  # noqa: E402
from ._buckling.rod import (  # noqa: E402
    AbstractPlanarRod as AbstractPlanarRod,
    ExtensibleRod as ExtensibleRod,
    InextensibleRod as InextensibleRod,
)
from ._bvp._solver.base import AbstractBVPSolver as AbstractBVPSolver  # noqa: E402
from ._bvp._solver.collocation import LobattoIIIA as LobattoIIIA  # noqa: E402
from ._bvp._solver.mirk import MIRK6 as MIRK6  # noqa: E402
from ._bvp._solver.shooting import MultipleShooting as MultipleShooting  # noqa: E402
from ._bvp.adaptive import solve_bvp_adaptive as solve_bvp_adaptive  # noqa: E402
from ._bvp.linear import (  # noqa: E402
    BlockBanded as BlockBanded,
    BlockBandedOperator as BlockBandedOperator,
)
from ._bvp.problem import (  # noqa: E402
    BVP as BVP,
    AbstractBVP as AbstractBVP,
    FreeParameter as FreeParameter,
    InteriorSplit as InteriorSplit,
)
from ._bvp.solution import Guess as Guess, Solution as Solution  # noqa: E402
from ._bvp.solve import ImplicitAdjoint as ImplicitAdjoint, solve_bvp as solve_bvp  # noqa: E402
from ._continuation.arclength import (  # noqa: E402
    ArclengthProblem as ArclengthProblem,
    Branch as Branch,
    SpecialPoint as SpecialPoint,
    continue_branch as continue_branch,
    switch_at_branch_point as switch_at_branch_point,
)
from ._continuation.homotopy import (  # noqa: E402
    Homotopy as Homotopy,
    buckled_start as buckled_start,
    homotopy_solve as homotopy_solve,
)
from ._evolution.quasistatic import (  # noqa: E402
    QS_RESULTS as QS_RESULTS,
    AbstractQuasiStaticModel as AbstractQuasiStaticModel,
    QuasiStaticSolution as QuasiStaticSolution,
    evolve as evolve,
)
from ._geometry import near_contact as near_contact, self_intersection as self_intersection  # noqa: E402
from ._inverse.fit import (  # noqa: E402
    FitProblem as FitProblem,
    FitResult as FitResult,
    MultiStartResult as MultiStartResult,
    fit_multistart as fit_multistart,
    fit_profile as fit_profile,
)
from ._inverse.least_squares import (  # noqa: E402
    LeastSquaresResult as LeastSquaresResult,
    least_squares as least_squares,
)
from ._inverse.losses import (  # noqa: E402
    BranchCheck as BranchCheck,
    ShapeTarget as ShapeTarget,
    branch_jump as branch_jump,
    resample_by_arclength as resample_by_arclength,
    shape_rmse as shape_rmse,
)
from ._inverse.parameterisations import (  # noqa: E402
    BSplineProfile as BSplineProfile,
    FourierProfile as FourierProfile,
)
from ._morphogenesis.contact import (  # noqa: E402
    CONTACT_PHASES as CONTACT_PHASES,
    HalfRodMechanics as HalfRodMechanics,
)
from ._morphogenesis.foundations import (  # noqa: E402
    AbstractFoundation as AbstractFoundation,
    ElasticFoundation as ElasticFoundation,
    RemodellingFoundation as RemodellingFoundation,
    ViscoelasticFoundation as ViscoelasticFoundation,
)
from ._morphogenesis.grow import (  # noqa: E402
    ContactSeries as ContactSeries,
    GrowResult as GrowResult,
    MorphogenesisError as MorphogenesisError,
    grow as grow,
)
from ._morphogenesis.laws import (  # noqa: E402
    AbstractGrowthLaw2D as AbstractGrowthLaw2D,
    AbstractSloughing as AbstractSloughing,
    AbstractStiffness as AbstractStiffness,
    AgeSloughing as AgeSloughing,
    ConstantStiffness as ConstantStiffness,
    GaussianStiffness as GaussianStiffness,
    NoSloughing as NoSloughing,
    RodFields as RodFields,
    TimedSloughing as TimedSloughing,
    UniformGrowth as UniformGrowth,
    WntSignalGrowth as WntSignalGrowth,
)
from ._morphogenesis.measures import (  # noqa: E402
    MorphoMeasures as MorphoMeasures,
    morpho_measures as morpho_measures,
    morpho_series as morpho_series,
    shape_difference as shape_difference,
    tracked_points as tracked_points,
)
from ._morphogenesis.rod import (  # noqa: E402
    GrowingRod2D as GrowingRod2D,
    MorphoMechanics as MorphoMechanics,
    MorphoState as MorphoState,
)
from ._plots.homeostasis import (  # noqa: E402
    plot_homeostasis_contours as plot_homeostasis_contours,
    plot_homeostasis_map as plot_homeostasis_map,
    plot_homeostasis_profiles as plot_homeostasis_profiles,
    plot_material_points as plot_material_points,
)
from ._plots.homeostasis2d import (  # noqa: E402
    plot_homeostasis2d as plot_homeostasis2d,
    plot_homeostasis2d_branch as plot_homeostasis2d_branch,
    plot_homeostasis2d_map as plot_homeostasis2d_map,
)
from ._plots.normal_form import (  # noqa: E402
    plot_pitchfork_phase_diagram as plot_pitchfork_phase_diagram,
)
from ._plots.sweep import plot_growth_phase_diagram as plot_growth_phase_diagram  # noqa: E402
from ._profiles import (  # noqa: E402
    AbstractProfile as AbstractProfile,
    Constant as Constant,
    Cosine as Cosine,
    Function as Function,
    Interpolated as Interpolated,
    Multiplicative as Multiplicative,
    as_profile as as_profile,
)
from ._results import RESULTS as RESULTS, SolverError as SolverError  # noqa: E402
from ._straight.eulerian_slough import (  # noqa: E402
    EulerianSloughRun as EulerianSloughRun,
    HomeostasisSpectrum as HomeostasisSpectrum,
    eulerian_fields as eulerian_fields,
    homeostasis_spectrum as homeostasis_spectrum,
    selected_base_stress as selected_base_stress,
    simulate_slough_eulerian as simulate_slough_eulerian,
)
from ._straight.homeostasis import (  # noqa: E402
    HomeostasisMap as HomeostasisMap,
    HomeostasisSolution as HomeostasisSolution,
    bimodality_condition as bimodality_condition,
    bimodality_threshold as bimodality_threshold,
    growth_stretch as growth_stretch,
    homeostasis_gamma0 as homeostasis_gamma0,
    homeostasis_growth as homeostasis_growth,
    homeostasis_map as homeostasis_map,
    homeostasis_series as homeostasis_series,
    is_bimodal as is_bimodal,
    material_label as material_label,
    material_positions as material_positions,
    slough_rate as slough_rate,
    sloughing_boundary as sloughing_boundary,
    solve_homeostasis as solve_homeostasis,
)
from ._straight.homeostasis2d import (  # noqa: E402
    Homeostasis2DBranch as Homeostasis2DBranch,
    Homeostasis2DMap as Homeostasis2DMap,
    Homeostasis2DSolution as Homeostasis2DSolution,
    bimodality_threshold_2d as bimodality_threshold_2d,
    continue_homeostasis_2d as continue_homeostasis_2d,
    homeostasis2d_map as homeostasis2d_map,
    homeostasis2d_rhs as homeostasis2d_rhs,
    homeostasis2d_series as homeostasis2d_series,
    homeostasis2d_summary as homeostasis2d_summary,
    solve_homeostasis_2d as solve_homeostasis_2d,
    straight_buckling_determinant as straight_buckling_determinant,
)
from ._straight.laws import (  # noqa: E402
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
from ._straight.rod import (  # noqa: E402
    Grow1DResult as Grow1DResult,
    Grow1DState as Grow1DState,
    GrowingRod1D as GrowingRod1D,
    Rod1DMechanics as Rod1DMechanics,
    grow1d as grow1d,
    make_growth_law as make_growth_law,
)
from ._straight.sloughing import (  # noqa: E402
    SloughComparison as SloughComparison,
    SloughingRod1D as SloughingRod1D,
    compare_slough_homeostasis as compare_slough_homeostasis,
    simulate_slough as simulate_slough,
)
from ._straight.sweep import (  # noqa: E402
    GrowthSweep as GrowthSweep,
    default_k_values as default_k_values,
    default_mu_values as default_mu_values,
    growth_sweep as growth_sweep,
)

__version__ = importlib.metadata.version("jaxrod")

# Names that left the public face; still importable, with a warning, for one release.
_DEPRECATED = {
    "AbstractGrowth": ("._morphogenesis.laws", "AbstractGrowthLaw2D", "jaxrod.AbstractGrowthLaw2D"),
    "FRAMES": ("._misc", "FRAMES", "the strings 'eulerian' / 'lagrangian'"),
    "LAW_KINDS": ("._straight.rod", "LAW_KINDS", "jaxrod.make_growth_law's documented kinds"),
    "STATE_NAMES": ("._buckling.rod", "STATE_NAMES", "Solution.components"),
    "homeostasis_rhs": ("._straight.homeostasis", "homeostasis_rhs", "jaxrod.solve_homeostasis"),
    "HOMEOSTASIS_STATUS": (
        "._straight.homeostasis", "HOMEOSTASIS_STATUS", "jaxrod.RESULTS (stagnation_point, ...)"
    ),
    "StderrProgressMeter": (
        "._evolution.quasistatic", "StderrProgressMeter", "jaxrod.internal.StderrProgressMeter"
    ),
}


def __getattr__(name):
    if name in _DEPRECATED:
        import importlib
        import warnings

        module, attr, instead = _DEPRECATED[name]
        warnings.warn(
            f"jaxrod.{name} is deprecated and will be removed; use {instead} instead.",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(module, __name__), attr)
    raise AttributeError(f"module 'jaxrod' has no attribute {name!r}")
