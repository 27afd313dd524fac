"""Test configuration: float64 everywhere, strict dtype promotion, and quick XLA compiles.

Strict promotion makes any implicit mixing of dtypes inside jaxrod (say an int32 array with a
float64 one) an error, so accidental promotions show up in the tests rather than as silent
precision loss. Python scalars stay weakly typed and are unaffected.

The test problems are tiny, so the suite's time is almost all XLA compilation. Compiling for the
CPU without LLVM optimisation and with the classic (non-MLIR) fusion emitters makes a typical
jaxrod solve compile 2-4x faster; the numerics are the same IEEE arithmetic. Set
`JAXROD_TEST_FAST_COMPILE=0` to compile with XLA's defaults instead. Flags already in `XLA_FLAGS`
come later and so take precedence.
"""

import os

if os.environ.get("JAXROD_TEST_FAST_COMPILE", "1") != "0":
    fast = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
    os.environ["XLA_FLAGS"] = f"{fast} {os.environ.get('XLA_FLAGS', '')}".strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
