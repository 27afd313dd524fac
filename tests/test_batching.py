"""`jaxrod.internal.map_batches`: tiles of a `vmap`, spread over the devices, equal to single
solves.

The multi-device path runs in a subprocess with two host CPU devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=2`), as CI has one CPU device otherwise.
"""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod
from jaxrod.internal import map_batches

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    import jaxrod
    from jaxrod.internal import map_batches

    assert jax.device_count() == 2, jax.devices()
    bratu = jaxrod.BVP(
        lambda u, z, q, lam: jnp.stack([z[1], -lam * jnp.exp(z[0])]),
        lambda za, zb, q, lam: jnp.stack([za[0], zb[0]]),
    )
    guess = jaxrod.Guess(jnp.linspace(0.0, 1.0, 21), jnp.zeros((21, 2)))
    one = lambda lam: jaxrod.solve_bvp(bratu, jaxrod.LobattoIIIA(), guess, lam, throw=False)
    lams = jnp.linspace(0.5, 4.0, 7)  # odd: padded to the devices; lam > 3.51 fails alone
    out = jax.jit(lambda lams: map_batches(one, lams, batch_size=2))(lams)
    assert out.values.shape == (7, 21, 2)
    for i, lam in enumerate(lams):
        single = one(lam)
        np.testing.assert_array_equal(out.values[i], single.values)
        assert int(out.num_steps[i]) == int(single.num_steps)
        assert int(out.result._value[i]) == int(single.result._value)
    assert not bool(out.converged[-1]) and bool(out.converged[0])
    print("two devices ok")
    """
)


def _bratu_solve(lam):
    bratu = jaxrod.BVP(
        lambda u, z, q, lam: jnp.stack([z[1], -lam * jnp.exp(z[0])]),
        lambda za, zb, q, lam: jnp.stack([za[0], zb[0]]),
    )
    guess = jaxrod.Guess(jnp.linspace(0.0, 1.0, 21), jnp.zeros((21, 2)))
    return jaxrod.solve_bvp(bratu, jaxrod.LobattoIIIA(), guess, lam, throw=False)


@pytest.mark.parametrize("batch_size", [1, 3, 16])
def test_tiles_equal_vmap(batch_size):
    lams = jnp.linspace(0.5, 3.0, 7)
    tiled = jax.jit(lambda lams: map_batches(_bratu_solve, lams, batch_size=batch_size))(lams)
    batched = jax.jit(jax.vmap(_bratu_solve))(lams)
    np.testing.assert_array_equal(tiled.values, batched.values)
    np.testing.assert_array_equal(tiled.num_steps, batched.num_steps)


def test_bad_batches_are_refused():
    with pytest.raises(ValueError, match="batch_size"):
        map_batches(lambda x: x, jnp.zeros(3), batch_size=0)
    with pytest.raises(ValueError, match="leading batch size"):
        map_batches(lambda x, y: x + y, jnp.zeros(3), jnp.zeros(4))


def test_two_cpu_devices():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2")
    env["JAX_PLATFORMS"] = "cpu"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "two devices ok" in proc.stdout
