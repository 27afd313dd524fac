"""Small helpers shared by every room: float64 conversion, concreteness tests and spreading a
batch over the available devices."""

import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float

__all__ = [
    "FRAMES",
    "as_float",
    "concrete_float",
    "frame_flag",
    "frame_name",
    "is_concrete",
    "shard_batch",
]

FRAMES = ("eulerian", "lagrangian")
"""The frames a signal or stiffness profile can be attached to: `"eulerian"` (fixed in space, a
function of the current arc length `s`) or `"lagrangian"` (fixed to the material, a function of
the reference arc length `S0`); thesis Sections 3.3.3 and 4.3."""


def as_float(x) -> Float[Array, "..."]:
    """`x` as a float64 JAX array."""
    return jnp.asarray(x, dtype=jnp.float64)


def concrete_float(x) -> float | None:
    """`float(x)` when `x` is a concrete scalar, `None` when it is traced (inside `jit`,
    `vmap` or `grad`), so that host-side argument checks apply only to concrete values."""
    try:
        return float(x)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return None


def is_concrete(*xs) -> bool:
    """Whether none of `xs` is a JAX tracer."""
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def shard_batch(*arrays, axis_name: str = "batch"):
    """Spread arrays with a common leading batch axis over `jax.devices()`.

    With one device the arrays are returned unchanged. With several, the batch is padded to a
    multiple of the device count by repeating its last element and placed with a
    `jax.sharding.NamedSharding` along the leading axis, so that a jitted `vmap` over it runs
    on every device. Returns `(arrays, size)`, `size` the unpadded batch length: slice outputs
    with `[:size]`.
    """
    size = arrays[0].shape[0]
    devices = jax.devices()
    if len(devices) == 1:
        return list(arrays), size
    pad = (-size) % len(devices)
    padded = [jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) if pad else a
              for a in arrays]
    mesh = jax.sharding.Mesh(np.asarray(devices), (axis_name,))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(axis_name))
    return [jax.device_put(a, sharding) for a in padded], size


def frame_flag(frame: str) -> Float[Array, ""]:
    """The frame as a number, `1.0` for `"eulerian"` and `0.0` for `"lagrangian"`, so that models
    in either frame share one compiled program. Raises `ValueError` for any other name."""
    if frame not in FRAMES:
        raise ValueError(
            f"frame must be 'eulerian' (current arc length s) or 'lagrangian' (material "
            f"coordinate S0), got {frame!r}"
        )
    return as_float(1.0 if frame == "eulerian" else 0.0)


def frame_name(eulerian) -> str:
    """The name of a [`frame_flag`][jaxrod._misc.frame_flag] (`"traced"` under a transform)."""
    v = concrete_float(eulerian)
    return "traced" if v is None else ("eulerian" if v == 1.0 else "lagrangian")
