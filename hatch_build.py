"""Hatchling build hook: compile jaxrod's native block-banded kernel into the wheel.

`pip install .` (and editable installs) run this. It compiles `jaxrod/_bvp/_native/block_banded.cc`
with the C++ compiler `$CXX` (default `c++`) against the XLA FFI headers (jaxlib's when jaxlib is
importable in the build environment, else the copies vendored next to the source) and puts the
shared library, named after a hash of the source, into the wheel (editable installs: next to the
source). Without a compiler the build still succeeds; jaxrod then compiles the kernel on first use
or, failing that, warns once and uses its pure-JAX solver. `JAXROD_BUILD_NATIVE=0` skips it.
"""

import importlib.util
import os
import sys

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

_NATIVE = os.path.join("jaxrod", "_bvp", "_native")


def _load_native_module(root):
    # The loader module has no jax import at top level, so it can run in the build environment.
    path = os.path.join(root, _NATIVE, "__init__.py")
    spec = importlib.util.spec_from_file_location("_jaxrod_native_build", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class CustomBuildHook(BuildHookInterface):
    def initialize(self, version, build_data):
        if self.target_name != "wheel":
            return
        if os.environ.get("JAXROD_BUILD_NATIVE", "1").strip().lower() in ("0", "off", "false"):
            return
        native = _load_native_module(self.root)
        name = native.library_name()
        include_dirs = [native.VENDORED_INCLUDE]
        try:
            import jax.ffi

            include_dirs.insert(0, jax.ffi.include_dir())
        except Exception:
            pass
        if version == "editable":
            output = os.path.join(self.root, _NATIVE, name)
        else:
            output = os.path.join(self.directory, "native-build", name)
        try:
            native.compile_library(output, include_dirs)
        except Exception as e:  # a missing compiler must not break the install
            print(
                f"jaxrod: could not compile the native kernel ({str(e).splitlines()[0]}); "
                "it will be compiled on first use, or the pure-JAX solver used.",
                file=sys.stderr,
            )
            return
        build_data["pure_python"] = False
        build_data["infer_tag"] = True
        if version != "editable":
            build_data["force_include"][output] = f"{_NATIVE}/{name}".replace(os.sep, "/")
