"""Test configuration: float64 everywhere and strict dtype promotion.

Strict promotion makes any implicit mixing of dtypes inside jaxrod (say an int32 array with a
float64 one) an error, so accidental promotions show up in the tests rather than as silent
precision loss. Python scalars stay weakly typed and are unaffected.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
