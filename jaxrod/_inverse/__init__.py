"""Inverse problems (thesis Appendix A.6): profile parameterisations, shape losses and branch
checks, profile fitting, and a small dense least-squares driver.

The public names are re-exported by `jaxrod` (and `jaxrod.internal`); import them from there.
"""

from .._continuation.homotopy import (
    Homotopy as Homotopy,
    buckled_start as buckled_start,
    homotopy_solve as homotopy_solve,
)
from .fit import (
    FitProblem as FitProblem,
    FitResult as FitResult,
    MultiStartResult as MultiStartResult,
    fit_multistart as fit_multistart,
    fit_profile as fit_profile,
)
from .least_squares import (
    LeastSquaresResult as LeastSquaresResult,
    damped_step as damped_step,
    least_squares as least_squares,
)
from .losses import (
    BranchCheck as BranchCheck,
    ShapeTarget as ShapeTarget,
    branch_jump as branch_jump,
    curve as curve,
    mirror as mirror,
    resample_by_arclength as resample_by_arclength,
    shape_rmse as shape_rmse,
)
from .parameterisations import BSplineProfile as BSplineProfile, FourierProfile as FourierProfile
