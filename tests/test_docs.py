"""The documentation's generated parts: API and CLI reference pages, and the thesis gallery.

- Every public name of `jaxrod` and `jaxrod.internal` gets an API entry, and every subcommand of
  `jaxrod.internal.build_parser()` a CLI section (`docs/hooks.py`, which `mkdocs build` runs).
- The gallery's custom foundation is what it says: with `sign = +1` exactly jaxrod's
  `ViscoelasticFoundation` / `RemodellingFoundation`, with `sign = -1` a stress that grows at a
  fixed displacement (the author's sign), checked against the closed-form solution of its ODE.
- Executed notebook copies show the figures the notebooks save.
- `docs/gallery/make_gallery.py --quick` runs end to end: every thesis figure of Chapters 2-4 has
  an entry with a status, an image where implemented, and the discrepancies with the thesis come out
  as stated (Chapter 2 stability by the dynamic test, Fig. 4.17's bimodality, the viscoelastic
  sign, Fig. 3.15's sigma_b claim).

The quick gallery is made once per session by the `quick_gallery` fixture (a file lock guards
it), which `test_docs_site.py` reuses; both files are one xdist group (`tests/conftest.py`).
"""

import fcntl
import importlib.util
import json
import os
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod
import jaxrod.internal

ROOT = Path(__file__).resolve().parent.parent
GALLERY_SCRIPT = ROOT / "docs" / "gallery" / "make_gallery.py"


def load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def hooks():
    pytest.importorskip("mkdocs")
    return load(ROOT / "docs" / "hooks.py", "jaxrod_docs_hooks")


@pytest.fixture(scope="module")
def gallery_module():
    return load(GALLERY_SCRIPT, "jaxrod_docs_gallery")


@pytest.fixture(scope="session")
def quick_gallery(tmp_path_factory):
    """`make_gallery.py --quick` output directory, generated once per session (or an existing
    one named by `$JAXROD_DOCS_QUICK_GALLERY`, to iterate on the site tests).

    The script runs in this process (its `main`, as `python make_gallery.py --quick` would),
    after `test_crypt.py` on the same worker (one xdist group, `conftest.py`): its self-contact
    figures are that file's compiled simulation, found in memory. It runs under the tests'
    strict dtype promotion, and it is documentation: it may use no deprecated jaxrod name."""
    if os.environ.get("JAXROD_DOCS_QUICK_GALLERY"):
        return Path(os.environ["JAXROD_DOCS_QUICK_GALLERY"])
    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = shared.parent  # this session's directory, common to its xdist workers
    out = shared / "docs-quick-gallery"
    with open(shared / "docs-quick-gallery.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = out / "gallery.json"
        if not (done.is_file() and not json.loads(done.read_text()).get("partial")):
            gallery = load(GALLERY_SCRIPT, "jaxrod_docs_gallery_quick")
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                gallery.main(["--quick", "--out", str(out)])
            deprecated = [str(w.message) for w in caught if "is deprecated; use" in str(w.message)]
            assert not deprecated, deprecated
    return out


EXPECTED = ([f"2.{i}" for i in range(1, 11)] + [f"3.{i}" for i in range(7, 23)]
            + [f"4.{i}" for i in range(3, 18)])


def test_quick_gallery(quick_gallery):
    data = json.loads((quick_gallery / "gallery.json").read_text())
    records = {r["figure"]: r for r in data["entries"]}
    assert sorted(records, key=EXPECTED.index) == EXPECTED
    for fig, r in records.items():
        assert r["status"] in ("reproduced", "reproduced with a stated difference",
                               "not reproduced"), r
        assert r["reason"]
        assert "computation failed" not in r["reason"], (fig, r["reason"])
        assert r["image"] and (quick_gallery / r["image"]).stat().st_size > 1000, fig
    page = (quick_gallery / "index.md").read_text()
    assert page.count("**Status:**") == len(EXPECTED)

    # Fig. 4.17: k = 10 is not bimodal by (4.61), k = 1000 is.
    n417 = records["4.17"]["numbers"]
    assert not n417["k = 10"]["bimodal"] and n417["k = 1000"]["bimodal"]
    assert 10 < n417["k = 10"]["k_c(rho = 1)"] < 1000
    # Viscoelastic sign: (3.16) deepens after growth stops; the author's sign makes the
    # small-nu rod shallower with a higher peak.
    n38 = records["3.8"]["numbers"]
    for nu in (0.01, 0.5):
        lib = n38[f"(3.16) $\\nu$ = {nu:g}"]
        assert lib["depth(2)"] >= lib["depth(1)"] and lib["peak(2)"] <= lib["peak(1)"]
    author = n38["author's sign, $\\nu$ = 0.5"]
    assert author["depth(2)"] < author["depth(1)"] and author["peak(2)"] > author["peak(1)"]
    # Self-contact (Figs. 3.18-3.21, test_crypt.py's mesh): contact alone bulges widest, q = 10
    # least; constant area changes nothing before contact; q hastens contact; the Wnt crypt
    # reaches t = 5.25 without contact (not reproduced).
    n318 = records["3.18"]["numbers"]
    widths = [n318[m]["W_a"] for m in ("contact alone", "constant area", "repulsion q = 1",
                                       "repulsion q = 10")]
    assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1] + 0.3
    assert n318["contact alone"]["t_contact"] == n318["constant area"]["t_contact"]
    n319 = records["3.19"]["numbers"]
    assert n319["contact alone"]["t_region"] is None
    assert n319["repulsion q = 10"]["t_region"] == pytest.approx(4.326, abs=0.01)
    t320 = [records["3.20"]["numbers"][f"q {q}"] for q in (0, 1, 10)]
    assert t320 == sorted(t320, reverse=True) and t320[2] == pytest.approx(2.634, abs=0.005)
    assert records["3.21"]["status"] == "not reproduced"
    n321 = records["3.21"]["numbers"]
    assert n321["t_contact"] is None and 2.0 < n321["D_a / W_a"] < 2.6
    # Fig. 3.15: sigma_b = 0.24 does not give a larger N than 0.08 at b = 0.5.
    n315 = records["3.15"]["numbers"]
    assert n315["sigma_b 0.24"]["b 0.5"]["N"] <= n315["sigma_b 0.08"]["b 0.5"]["N"]


def test_quick_gallery_chapter2_stability(quick_gallery):
    """The dynamic test (A.4) confirms the Chapter 2 stability discrepancies.

    At the quick gallery's reduced size the continuation stops before the second secondary
    branch points (k = 0.15: 2.666; k = 0.625: 4.439 and 4.600, located by the full gallery),
    and the last k = 0.625 probe may not converge on the coarse mesh; what it does compute is
    checked as values here."""
    st = json.loads((quick_gallery / "gallery.json").read_text())["stability"]
    k15 = st["k = 0.15"]
    assert any(abs(p - 2.2786) < 0.01 for p in k15["branch points"])
    assert [p["gamma"] for p in k15["dynamic test"]] == [2.272, 2.45, 2.8]
    assert [p["stable"] for p in k15["dynamic test"]] == [True, False, True]
    assert k15["dynamic test"][1]["unstable modes"] == 1
    k625 = st["k = 0.625"]
    assert any(abs(f - 4.3133) < 0.01 for f in k625["folds"])
    probes = k625["dynamic test"]
    assert [p["gamma"] for p in probes] == [4.38, 4.5, 4.7]
    assert [p["stable"] for p in probes[:2]] == [True, False]
    assert probes[1]["unstable modes"] == 1 and 1.0 < probes[1]["max|y|"] < 1.5
    if "stable" in probes[2]:
        assert probes[2]["stable"]


def test_api_pages_cover_every_public_name(hooks):
    pages = hooks.api_pages()
    text = "\n".join(pages.values())
    public = [n for n in dir(jaxrod) if not n.startswith("_") and n != "internal"]
    public = [n for n in public if not isinstance(getattr(jaxrod, n), type(jaxrod))]
    missing = [n for n in public if f"::: jaxrod.{n}\n" not in text]
    assert not missing, missing
    internal = [n for n in dir(jaxrod.internal) if not n.startswith("_")
                and not isinstance(getattr(jaxrod.internal, n), type(jaxrod))]
    assert internal and all(f"::: jaxrod.internal.{n}\n" in pages["api/internal.md"]
                            for n in internal)
    # Only public paths: mkdocstrings never points at a private module.
    assert "::: jaxrod._" not in text


def test_cli_page_covers_every_subcommand(hooks):
    page = hooks.cli_page()
    parser = jaxrod.internal.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert sub.choices
    for name, p in sub.choices.items():
        assert f"## `jaxrod {name}`" in page
        assert p.format_help().splitlines()[0].split()[-1] in page


def test_gallery_foundation_sign(gallery_module):
    g = gallery_module
    s0 = jnp.asarray(0.3)
    r = jnp.array([0.32, -0.05])
    q = jnp.array([1.5, -2.0])
    k, beta, nu = 868.0, 0.5, 0.1
    # sign = +1, rho = 0: exactly jaxrod's viscoelastic foundation (3.16).
    ours = g.GalleryFoundation(k=k, beta=beta, nu=nu)
    lib = jaxrod.ViscoelasticFoundation(beta, nu, k)
    state = jnp.concatenate([q, jnp.stack([s0, 0.0 * s0])])
    np.testing.assert_allclose(ours.tension(s0, r, state), lib.tension(s0, r, q), rtol=1e-14)
    np.testing.assert_allclose(ours.rate(s0, r, state)[:2], lib.rate(s0, r, q), rtol=1e-14)
    # beta = 0: exactly the remodelling foundation.
    p = jnp.array([0.31, -0.01])
    rem = g.GalleryFoundation(k=k, rho=10.0)
    lib_r = jaxrod.RemodellingFoundation(10.0, k)
    st = jnp.concatenate([jnp.zeros(2), p])
    np.testing.assert_allclose(rem.tension(s0, r, st), lib_r.tension(s0, r, p), rtol=1e-14)
    np.testing.assert_allclose(rem.rate(s0, r, st)[2:], lib_r.rate(s0, r, p), rtol=1e-14)
    # At a fixed displacement D, sigma_dot = -sign beta nu sigma + beta (1 - beta) nu k D, so
    # sigma(t) = s_inf + (k D - s_inf) exp(-sign beta nu t) with s_inf = sign (1 - beta) k D:
    # (3.16) relaxes to (1 - beta) k D, the author's sign grows without bound.
    d = 0.01
    for sign in (1.0, -1.0):
        f = g.GalleryFoundation(k=k, beta=beta, nu=nu, sign=sign)
        rr = jnp.array([0.0, d])
        t, dt = 5.0, 1e-3

        def rk4(_, x, f=f, rr=rr, dt=dt):  # one RK4 step of the state ODE at fixed r
            k1 = f.rate(s0, rr, x)
            k2 = f.rate(s0, rr, x + 0.5 * dt * k1)
            k3 = f.rate(s0, rr, x + 0.5 * dt * k2)
            k4 = f.rate(s0, rr, x + dt * k3)
            return x + dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6

        # State (Q_x, Q_y, p_x, p_y) from zero, r = (0, d), to t = 5.
        x = jax.jit(lambda x0: jax.lax.fori_loop(0, 5000, rk4, x0))(jnp.zeros(4))
        s_inf = sign * (1 - beta) * k * d
        exact = s_inf + (k * d - s_inf) * np.exp(-sign * beta * nu * t)
        np.testing.assert_allclose(float(f.tension(s0, rr, x)[1]), exact, rtol=1e-9)
        assert (exact < k * d) if sign > 0 else (exact > k * d)


def test_notebook_execution_for_docs(hooks, tmp_path):
    """`JAXROD_DOCS_EXECUTE_NOTEBOOKS=1` renders executed copies: outputs (figures) stored,
    cached by content, the source notebook untouched."""
    nbformat = pytest.importorskip("nbformat")
    pytest.importorskip("nbclient")
    src = tmp_path / "nb" / "tiny.ipynb"
    src.parent.mkdir()
    code = ("import os\nimport matplotlib.pyplot as plt\n"
            "print(os.environ['JAXROD_NOTEBOOK_FAST'])\nfig, ax = plt.subplots()\n"
            "ax.plot([0, 1], [1, 0])\nfig.savefig('tiny.png')\nplt.close(fig)")
    nbformat.write(nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code)]), src)
    hooks._execute_notebook(src, tmp_path / "out")
    out = nbformat.read(tmp_path / "out" / "notebooks" / "tiny.ipynb", as_version=4)
    assert len(out.cells) == 1  # the figure-showing cell is not rendered
    outputs = out.cells[0].outputs
    assert any(o.get("text", "").strip() == "1" for o in outputs)
    assert any("image/png" in o.get("data", {}) for o in outputs)
    assert not nbformat.read(src, as_version=4).cells[0].outputs
    stamp = (tmp_path / "out" / "notebooks" / "tiny.sha256").stat().st_mtime
    hooks._execute_notebook(src, tmp_path / "out")  # cached: not executed again
    assert (tmp_path / "out" / "notebooks" / "tiny.sha256").stat().st_mtime == stamp


def test_ci_runs_the_readme_test_command():
    """`.ci/run` runs the README's test command (and `docs/getting-started.md` shows the same
    one): the install with the test and docs extras, ruff, and the same pytest options (CI adds
    only `--durations`)."""
    import re
    import shlex

    def pytest_options(line):
        words = shlex.split(line[line.index("pytest -q"):])
        return [w for w in words if not w.startswith("--durations")]

    readme = (ROOT / "README.md").read_text()
    (command,) = [line for line in readme.splitlines()
                  if line.startswith("pip install") and "pytest -q" in line]
    guide = (ROOT / "docs" / "getting-started.md").read_text()
    assert command in guide
    ci = (ROOT / ".ci" / "run").read_text()
    (ci_pytest,) = [line for line in ci.splitlines() if line.startswith("pytest -q")]
    assert pytest_options(ci_pytest) == pytest_options(command)
    install = re.search(r'pip install "(\.\[[^\]]*\])"', command).group(1)
    assert f'pip install --quiet --no-compile "{install}"' in ci
    assert "ruff check ." in ci
