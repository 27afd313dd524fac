"""JAX's persistent compilation cache for jaxrod's entry points.

Compilation is user time: jaxrod's compiled programs hold no host callbacks, so JAX can store
them on disk and a second process reuses them; `cached_jit` stores the traced programs of
jaxrod's drivers as well (`jax.export`), so that a second process does not trace them again.
The command line, the benchmarks, the notebooks and the test session call
[`jaxrod.internal.enable_compilation_cache`][] at start-up.
"""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

ENV_VAR = "JAXROD_CACHE_DIR"
NO_CACHE_VAR = "JAXROD_NO_CACHE"
NO_PROGRAMS_VAR = "JAXROD_NO_STORED_PROGRAMS"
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
    0), so that the many small programs of a continuation run are reused too. jaxrod's drivers
    (those written with `cached_jit`) also store their traced programs in `<path>/programs`, so
    that a later process skips tracing them as well as compiling them
    (`JAXROD_NO_STORED_PROGRAMS=1` keeps only the compilation cache).
    """
    path = default_cache_dir() if path is None else path
    if path is None:
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    off = os.environ.get(NO_PROGRAMS_VAR, "").strip().lower() not in _OFF
    _programs_state["dir"] = None if off else os.path.join(path, _PROGRAMS)
    return path


# ---------------------------------------------------------------------------------------------
# Programs stored traced: `cached_jit`.
# ---------------------------------------------------------------------------------------------
#
# JAX's persistent cache stores the *compiled* program, but every new process still traces the
# Python function and lowers it to StableHLO before it can look the program up, and for
# jaxrod's drivers that is most of a warm process's time (tracing the Newton solver, its
# Jacobian and the model's vector field: ~1 s per driver). `cached_jit` stores the traced and
# lowered program itself (`jax.export`), keyed by the function, the exact static arguments and
# the array shapes, and replays it in later processes without running the Python function.

_PROGRAMS = "programs"
_programs_state: dict = {"dir": None, "env": {}}


class _Leaf:
    """An array argument or result in the key or the stored output structure: its shape and
    dtype (results: only its position)."""

    __slots__ = ("shape", "dtype", "weak")

    def __init__(self, shape=(), dtype="", weak=False):
        self.shape, self.dtype, self.weak = tuple(shape), str(dtype), bool(weak)

    def __reduce__(self):
        return (_Leaf, (self.shape, self.dtype, self.weak))


def _environment_key(promotion: str | None = None) -> bytes:
    """Everything besides the arguments that the traced program depends on: jaxrod's source
    (every file of the package), the versions of JAX and the libraries jaxrod traces through,
    the backend, the devices, whether the native kernel is used, and the JAX options that change
    tracing. `promotion`: the dtype promotion mode to key for (default: the current one)."""
    if promotion is None:
        promotion = str(jax.config.jax_numpy_dtype_promotion)
    envs = _programs_state.setdefault("env", {})
    if promotion not in envs:
        import hashlib
        import importlib.metadata as md

        from ._bvp._native import available as native_available

        digest = hashlib.sha256()
        root = os.path.dirname(os.path.abspath(__file__))
        for folder, dirs, files in sorted(os.walk(root)):
            dirs.sort()
            for name in sorted(files):
                if name.endswith((".py", ".cc")):
                    path = os.path.join(folder, name)
                    digest.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as f:
                        digest.update(f.read())
        versions = []
        for dist in ("jax", "jaxlib", "equinox", "lineax", "optimistix", "diffrax", "jaxtyping"):
            try:
                versions.append((dist, md.version(dist)))
            except md.PackageNotFoundError:
                versions.append((dist, None))
        config = (("jax_numpy_dtype_promotion", promotion),) + tuple(
            (name, str(getattr(jax.config, name, None)))
            for name in (
                "jax_enable_x64",
                "jax_default_matmul_precision",
                "jax_enable_checks",
                "jax_debug_nans",
                "jax_debug_infs",
                "jax_disable_jit",
            )
        )
        devices = jax.devices()
        digest.update(
            repr(
                (versions, config, jax.default_backend(), len(devices), devices[0].device_kind,
                 native_available(), os.environ.get("JAXROD_NATIVE", ""))
            ).encode()
        )
        envs[promotion] = digest.digest()
    return envs[promotion]


def _skeleton(tree, traced_ok=False):
    """`tree` with every array leaf replaced by its `_Leaf` (shape, dtype, weak type), and the
    array leaves; `None` if some leaf is traced (then `cached_jit` just jits)."""
    leaves = []

    def leaf(x):
        if isinstance(x, jax.core.Tracer) and not traced_ok:
            raise _Traced
        if isinstance(x, (jax.Array, np.ndarray, np.generic)):
            x = jnp.asarray(x) if not isinstance(x, jax.Array) else x
            leaves.append(x)
            return _Leaf(x.shape, x.dtype, getattr(x, "weak_type", False))
        return x

    try:
        return jax.tree_util.tree_map(leaf, tree), leaves
    except _Traced:
        return None, None


class _Traced(Exception):
    pass


class _TracedMarker:
    def __repr__(self):
        return "TRACED"


TRACED = _TracedMarker()
"""What `cached_jit(fn).concrete(...)` returns, without calling `fn`, when an argument is
traced."""


# Functions and classes are pickled by name, so a key may only name code whose source is part
# of the key (jaxrod's) or fixed by a version in it; anything else (a user's vector field or
# model class) makes the call a plain jit.
_KNOWN_MODULES = (
    "jaxrod", "equinox", "jax", "jaxlib", "numpy", "lineax", "optimistix", "diffrax",
    "jaxtyping", "ml_dtypes", "builtins", "functools", "operator", "_operator", "copyreg",
    "collections", "enum", "typing", "dataclasses", "abc",
)


def _known(obj) -> bool:
    module = getattr(obj, "__module__", None) or ""
    return module.split(".")[0] in _KNOWN_MODULES


def _key_bytes(tree) -> bytes:
    """A pickle of `tree` that names only known code (`ValueError` otherwise)."""
    import io
    import pickle
    import types

    class KeyPickler(pickle.Pickler):
        def reducer_override(self, obj):
            code = (type, types.FunctionType, types.BuiltinFunctionType, types.MethodType)
            if isinstance(obj, code) and not _known(obj):
                raise ValueError(f"{obj!r} is not jaxrod's")
            if isinstance(obj, types.FunctionType) and obj.__name__ == "<lambda>":
                raise ValueError("a lambda has no stable name")
            return NotImplemented

    buffer = io.BytesIO()
    KeyPickler(buffer, protocol=4).dump(tree)
    return buffer.getvalue()


def _debugging() -> bool:
    """Whether JAX runs in a debugging mode (no jit, NaN/inf checks): then plain jit calls."""
    config = jax.config
    return bool(config.jax_disable_jit or config.jax_debug_nans or config.jax_debug_infs)


def _serialisable() -> bool:
    """Whether `jax.export` can serialise here (it needs the `flatbuffers` package)."""
    if "serialisable" not in _programs_state:
        try:
            import flatbuffers  # noqa: F401

            _programs_state["serialisable"] = True
        except ImportError:
            _programs_state["serialisable"] = False
    return _programs_state["serialisable"]


class _Program:
    """One stored program: the exported function of the flat array arguments, and the structure
    of its output with `_Leaf`s where the arrays go."""

    def __init__(self, exported, out_skeleton, name, compiler_options=None):
        def run(*arrays):
            return exported.call(*arrays)

        # The replay is named for the function (profiles, the compilation cache's file names).
        run.__name__ = run.__qualname__ = f"stored_{name}"
        self.call = jax.jit(run, compiler_options=compiler_options)
        self.out_skeleton = out_skeleton
        flat, self.out_treedef = jax.tree_util.tree_flatten(out_skeleton)
        self.out_flat = flat
        self.out_slots = [i for i, x in enumerate(flat) if isinstance(x, _Leaf)]

    def __call__(self, leaves):
        flat = list(self.out_flat)
        for i, x in zip(self.out_slots, self.call(*leaves) or ()):  # no array results: None
            flat[i] = x
        return jax.tree_util.tree_unflatten(self.out_treedef, flat)


def _lapack_targets() -> set:
    """jaxlib's LAPACK custom-call targets; empty if this jaxlib does not list them (then a
    program that uses them is not stored: a plain jit)."""
    try:
        from jaxlib import lapack

        return set(lapack._lapack.registrations())
    except Exception:
        return set()


def _export(jitted, skeleton, leaves):
    """Trace `jitted` for these arguments through `jax.export`: the exported program and the
    output skeleton."""
    from jax import export

    from ._bvp._native import TARGETS as native_targets

    box = {}

    def flat(*arrays):
        it = iter(arrays)
        args, kwargs = jax.tree_util.tree_map(
            lambda x: next(it) if isinstance(x, _Leaf) else x, skeleton
        )
        out = jitted(*args, **kwargs)
        out_skeleton, out_leaves = _skeleton(out, traced_ok=True)
        box["out"] = out_skeleton
        return out_leaves

    flat.__name__ = flat.__qualname__ = getattr(jitted, "__name__", "fn")
    # A stored program is replayed only by the same JAX version and backend (both are in its
    # key), so custom calls without cross-version guarantees (jaxlib's LAPACK kernels, e.g.
    # `lapack_dormqr_ffi` in lineax's QR) are safe to store; host callbacks never are (export
    # refuses them).
    targets = sorted(set(native_targets) | _lapack_targets())
    checks = [export.DisabledSafetyCheck.custom_call(t) for t in targets]
    specs = [jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=x.weak_type) for x in leaves]
    exported = export.export(jax.jit(flat), disabled_checks=checks)(*specs)
    return exported, box["out"]


# XLA's default optimisation of the generated CPU code (`--xla_backend_optimization_level`,
# with LLVM's expensive passes).
_FULL_OPTIMISATION = {"xla_backend_optimization_level": 3,
                      "xla_llvm_disable_expensive_passes": False}


def cached_jit(fn=None, *, store_if=None, hot=False):
    """`equinox.filter_jit(fn)`, whose traced program is also stored on disk for later processes.

    With the compilation cache on ([`jaxrod.internal.enable_compilation_cache`][]), a call with
    concrete arguments looks its program up in `<cache>/programs`, keyed by the function, its
    static (non-array) arguments, the array shapes and dtypes, jaxrod's source and the versions
    of JAX and the libraries it traces through. A stored program runs without tracing `fn`
    (with the compiled program from JAX's cache it runs without compiling too); a new one is
    traced once by `jax.export` and stored. Calls with traced arguments (inside `jit`, `vmap`,
    `grad`), static arguments that cannot be pickled, several devices, or a function that
    cannot be exported, are plain `equinox.filter_jit` calls. Results are the same arrays either
    way (the stored program is the one `fn` traces to). Programs with host callbacks (a
    progress meter) cannot be stored: `store_if(*args, **kwargs)`, if given, says from the
    arguments whether to try, so that such a call is traced once (as a plain jit), not twice.
    As a decorator with options: `@cached_jit(store_if=...)`. `wrapper.concrete(*args,
    **kwargs)` is the call, or `TRACED` (not calling) if an argument is traced, for entry points
    that take another path under a caller's transformation (one flattening of the arguments
    serves the check and the call).

    `hot=True` marks a program that its driver runs many times per call (the continuation's
    corrector, once per point of a branch): it is compiled with XLA's full optimisation of the
    generated code (`xla_backend_optimization_level=3` with LLVM's expensive passes, XLA's
    default) even when `XLA_FLAGS` lowers it process-wide to compile faster (as the test suite
    does), since its run time is paid thousands of times and its compilation once. (This
    applies to the stored programs, i.e. with the compilation cache on; a plain `filter_jit`
    call compiles as `XLA_FLAGS` says.)
    """
    import functools

    if fn is None:
        return functools.partial(cached_jit, store_if=store_if, hot=hot)
    import hashlib
    import pickle
    import tempfile

    options = _FULL_OPTIMISATION if hot else None
    jitted = eqx.filter_jit(fn)
    programs: dict = {}
    name = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        out = _call(args, kwargs, None)
        return jitted(*args, **kwargs) if out is TRACED else out

    def concrete(*args, **kwargs):
        """The call, or `TRACED` (without calling) if some argument is traced: one flattening
        of the arguments serves both the check and the call (an entry point that takes another
        path under a caller's `jit`/`vmap`/`grad` saves its own `is_traced`)."""
        flat, treedef = jax.tree_util.tree_flatten((args, kwargs))
        if any(isinstance(x, jax.core.Tracer) for x in flat):
            return TRACED
        return _call(args, kwargs, (flat, treedef))

    def _call(args, kwargs, flattened):
        folder = _programs_state["dir"]
        if folder is None or _debugging() or not _serialisable() or jax.device_count() != 1:
            return jitted(*args, **kwargs)
        if store_if is not None and not store_if(*args, **kwargs):
            return jitted(*args, **kwargs)
        if flattened is None:
            flat, treedef = jax.tree_util.tree_flatten((args, kwargs))
            if any(isinstance(x, jax.core.Tracer) for x in flat):
                return TRACED
        else:
            flat, treedef = flattened
        if any(isinstance(x, (np.ndarray, np.generic)) for x in flat):
            flat = [jnp.asarray(x) if isinstance(x, (np.ndarray, np.generic)) else x
                    for x in flat]
        # This process's programs, by structure, array types and static values (as
        # `filter_jit` keys them). An array's `aval` (shape, dtype, weak type) is one
        # attribute: this key is most of the Python time of a warm call.
        fast = (treedef, tuple([x.aval if isinstance(x, jax.Array) else (type(x), x)
                                for x in flat]))
        leaves = [x for x in flat if isinstance(x, jax.Array)]
        try:
            program = seen.get(fast)
        except TypeError:  # an unhashable static value
            fast, program = None, None
        if program is None:
            program = _program_for(args, kwargs)
            if fast is not None:
                seen[fast] = program
        if program is False:
            return jitted(*args, **kwargs)
        return program(leaves)

    def _program_for(args, kwargs):
        skeleton, leaves = _skeleton((args, kwargs))
        try:
            material = _key_bytes((name, skeleton))
        except Exception:  # a static argument without a stable pickle: no stable key
            return False
        keys = [hashlib.sha256(_environment_key() + material).hexdigest()[:40]]
        if str(jax.config.jax_numpy_dtype_promotion) != "strict":
            # A program traced under strict promotion is also the one standard promotion
            # traces (strict only refuses implicit promotions; where it traces, the operations
            # are the same), so a test suite's programs serve notebooks and scripts. Never the
            # other way round: strict tracing must still check the code.
            keys.append(hashlib.sha256(_environment_key("strict") + material).hexdigest()[:40])
        if keys[0] not in programs:
            folder = _programs_state["dir"]
            programs[keys[0]] = _load_or_export(folder, keys, jitted, skeleton, leaves, pickle,
                                                tempfile, options)
        return programs[keys[0]]

    seen: dict = {}
    wrapper.jitted = jitted
    wrapper.concrete = concrete
    return wrapper


def _load_or_export(folder, keys, jitted, skeleton, leaves, pickle, tempfile, options=None):
    """The program stored under the first of `keys` found, or a new one traced and stored under
    `keys[0]` (`False`: not exportable)."""
    from jax import export

    for key in keys:
        path = os.path.join(folder, key + ".jaxprog")
        if os.path.exists(path):
            try:
                with open(path, "rb") as f:
                    blob, out_skeleton = pickle.load(f)
                return _Program(export.deserialize(bytearray(blob)), out_skeleton,
                                jitted.__name__, options)
            except Exception:  # unreadable or stale: trace again and overwrite
                pass
    path = os.path.join(folder, keys[0] + ".jaxprog")
    try:
        exported, out_skeleton = _export(jitted, skeleton, leaves)
        data = pickle.dumps((bytes(exported.serialize()), out_skeleton), protocol=4)
    except Exception:  # not exportable (e.g. host callbacks) or no serialiser: plain jit
        return False
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)  # atomic: a concurrent process never reads half a file
    except OSError:
        pass
    return _Program(exported, out_skeleton, jitted.__name__, options)
