"""Array shape aliases used in annotations across jaxrod."""

from typing import Any

from jaxtyping import Array, ArrayLike, Bool, Float, Int, PyTree

Scalar = Float[Array, ""]
ScalarLike = float | Float[ArrayLike, ""]
Mesh = Float[Array, " nodes"]
NodeValues = Float[Array, "nodes state"]
StateVector = Float[Array, " state"]
ParameterVector = Float[Array, " params"]
Args = PyTree[Any]

__all__ = [
    "Any",
    "Args",
    "Array",
    "ArrayLike",
    "Bool",
    "Float",
    "Int",
    "Mesh",
    "NodeValues",
    "ParameterVector",
    "PyTree",
    "Scalar",
    "ScalarLike",
    "StateVector",
]
