"""`jaxrod fit` works from an installed wheel and from any working directory.

The studies live in the repository's `inverse/`; the wheel ships them as `jaxrod._studies`
(hatch force-include) and a source checkout loads `inverse/` under that name, so neither
depends on the working directory or on `sys.path`.

The wheel here is built without the native kernel (`JAXROD_BUILD_NATIVE=0`: compiling it is
most of the build's time, and the install that runs this suite built and ships it, which
`test_linear.py::test_native_kernel_is_built` checks); the installed run finds the kernel this
process loaded through `$JAXROD_NATIVE_DIR`, as a user's first call finds the one it compiled.
"""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import jaxrod
from jaxrod._bvp import _native as jaxrod_native  # white-box: where the kernel library is
from jaxrod._cli import fit as cli_fit  # white-box: the studies the wheel ships

ROOT = Path(__file__).resolve().parent.parent  # the repository (jaxrod may be installed)
STUDY_FILES = {f"jaxrod/_studies/{name}.py" for name in cli_fit.STUDIES}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", str(ROOT), "-w",
           str(out)]
    if importlib.util.find_spec("hatchling") is not None:
        cmd.insert(5, "--no-build-isolation")
    env = dict(os.environ, JAXROD_BUILD_NATIVE="0")
    subprocess.run(cmd, check=True, cwd=out, timeout=600, env=env)
    (path,) = out.glob("jaxrod-*.whl")
    return path


def test_wheel_ships_the_studies(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert STUDY_FILES | {"jaxrod/_studies/__init__.py"} <= names
    # the shipped studies are the repository's, byte for byte
    with zipfile.ZipFile(wheel) as z:
        for name in cli_fit.STUDIES:
            shipped = z.read(f"jaxrod/_studies/{name}.py")
            assert shipped == (ROOT / "inverse" / f"{name}.py").read_bytes()


@pytest.mark.slow
def test_installed_fit_runs_from_any_directory(wheel, tmp_path):
    """Install the wheel into a bare folder and, with that folder (not the checkout) first on
    the path and an empty working directory, find `recover_foundation` inside the installed
    package and run `python -m jaxrod fit homeostasis_fit --quick --json` (the cheapest study)
    end to end: one JSON object on stdout with the required keys, the three parameters
    recovered jointly, the report and its figure written to `--out`."""
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
                    "--target", str(site), str(wheel)], check=True, timeout=300)
    work = tmp_path / "elsewhere"
    work.mkdir()
    native = tmp_path / "native"
    native.mkdir()
    kernel = Path(jaxrod_native.__file__).parent / jaxrod_native.library_name()
    if kernel.exists():  # else the installed run compiles it (or uses the pure-JAX solver)
        shutil.copy(kernel, native / kernel.name)
    env = dict(os.environ, PYTHONPATH=str(site), JAXROD_NATIVE_DIR=str(native))
    where = subprocess.run(
        [sys.executable, "-c", "import jaxrod; from jaxrod._cli.fit import _load; "
         "print(jaxrod.__file__); print(_load('recover_foundation').__file__); "
         "print(_load('which_heterogeneity').__file__)"],
        cwd=work, env=env, capture_output=True, text=True, check=True, timeout=300)
    package, *studies = where.stdout.split()
    assert Path(package).is_relative_to(site)
    for study in studies:
        assert Path(study).is_relative_to(site) and Path(study).parent.name == "_studies"
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "jaxrod", "fit", "homeostasis_fit", "--quick", "--json",
         "--out", str(out)],
        cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["study"] == "homeostasis_fit"
    assert report["shape_rmse"] < 1e-8 and report["profile_rel_error"] < 1e-8
    for key in ("mu", "n_star", "sigma_w"):  # the three parameters recovered jointly
        assert report["parameter_rel_error"][key] < 1e-6
    assert report["jacobian_condition"] < 50
    assert (out / "homeostasis_fit.json").exists() and (out / "homeostasis_fit.png").exists()
    assert not any(work.iterdir())  # nothing written to the working directory


def test_checkout_loads_studies_without_sys_path(tmp_path, monkeypatch):
    """In a source checkout (no `jaxrod._studies` installed) the study module comes from the
    repository's `inverse/`, whatever the working directory, and `sys.path` is untouched."""
    monkeypatch.chdir(tmp_path)
    before = list(sys.path)
    module = cli_fit._load("which_heterogeneity")  # imports recover_foundation relatively
    installed = Path(jaxrod.__file__).resolve().parent / "_studies"
    home = installed if installed.is_dir() else ROOT / "inverse"  # a wheel install ships them
    assert Path(module.__file__).resolve() == home / "which_heterogeneity.py"
    assert module.__name__ == "jaxrod._studies.which_heterogeneity"
    assert callable(module.main) and module.L0 == 20.0
    assert sys.path == before
