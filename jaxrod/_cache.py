"""JAX's persistent compilation cache for jaxrod's entry points.

Compilation is user time: jaxrod's compiled programs hold no host callbacks, so JAX can store
them on disk and a second process reuses them. The command line, the benchmarks, the notebooks
and the test session call [`jaxrod.internal.enable_compilation_cache`][] at start-up.
"""

import os

import jax

ENV_VAR = "JAXROD_CACHE_DIR"
NO_CACHE_VAR = "JAXROD_NO_CACHE"
_OFF = ("", "0", "off", "none", "false")


def default_cache_dir() -> str | None:
    """The cache directory: `None` (no cache) if `$JAXROD_NO_CACHE` is set to anything but
    empty/`0`; else `$JAXROD_CACHE_DIR` if set (empty, `0` or `off` disables the cache); else
    `$XDG_CACHE_HOME/jaxrod/jax` (default `~/.cache/jaxrod/jax`)."""
    if os.environ.get(NO_CACHE_VAR, "").strip().lower() not in _OFF:
        return None
    if ENV_VAR in os.environ:
        value = os.environ[ENV_VAR].strip()
        return None if value.lower() in _OFF else os.path.expanduser(value)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxrod", "jax")


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache and return its directory (`None` if off).

    **Arguments:**

    - `path`: the directory; default [`default_cache_dir`][jaxrod.internal.default_cache_dir]
      (`$JAXROD_CACHE_DIR`, or `~/.cache/jaxrod/jax`; `JAXROD_CACHE_DIR=0` (or empty, `off`)
      or `JAXROD_NO_CACHE=1` disables it).

    Every program is cached, however quick its compilation (`jax_persistent_cache_min_*` set to
    0), so that the many small programs of a continuation run are reused too.
    """
    path = default_cache_dir() if path is None else path
    if path is None:
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
