"""The documentation's generated parts: API and CLI reference pages, and the thesis gallery.

- Every public name of `jaxrod` and `jaxrod.internal` gets an API entry, and every subcommand of
  `jaxrod.internal.build_parser()` a CLI section (`docs/hooks.py`, which `mkdocs build` runs).
- The gallery's custom foundation is what it says: with `sign = +1` exactly jaxrod's
  `ViscoelasticFoundation` / `RemodellingFoundation`, with `sign = -1` a stress that grows at a
  fixed displacement (the author's sign), checked against the closed-form solution of its ODE.
- Executed notebook copies show the figures the notebooks save.

The quick gallery itself (`make_gallery.py --quick`) is run and checked in `test_docs_site.py`,
next to the site build that needs it, so that one test file (one xdist worker) does that work.
"""

import importlib.util
import sys
from pathlib import Path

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
        x = jnp.array([0.0, 0.0, 0.0, 0.0])  # Q_x, Q_y, p_x, p_y; r = (0, d)
        rr = jnp.array([0.0, d])
        t, dt = 0.0, 1e-3
        for _ in range(5000):  # RK4 to t = 5
            k1 = f.rate(s0, rr, x)
            k2 = f.rate(s0, rr, x + 0.5 * dt * k1)
            k3 = f.rate(s0, rr, x + 0.5 * dt * k2)
            k4 = f.rate(s0, rr, x + dt * k3)
            x = x + dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6
            t += dt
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
