"""The thesis gallery at reduced size, the site built with it, and the site in a real browser.

`docs/gallery/make_gallery.py --quick` runs end to end: every thesis figure of Chapters 2-4 has
an entry with a status and an image where implemented, and the discrepancies of issue 15 come
out as stated (Chapter 2 stability by the dynamic test, Fig. 4.17's bimodality, the viscoelastic
sign, Fig. 3.15's sigma_b claim).

`mkdocs build --strict` (no broken reference or link) into a temporary directory, with that
gallery; then the built site is served over HTTP and opened with Selenium in
Debian's `chromium` + `chromium-driver`:

- every image of the gallery page loads (`naturalWidth > 0`), one per implemented figure;
- every link on the API reference pages resolves: the browser's resolved `href`s that stay on
  the site point to an existing file and, with a fragment, to an existing `id` in it;
- the search box returns `solve_bvp`;
- a screenshot of the gallery is saved (to `build/docs-test/gallery.png` as well).

Without a browser the test skips locally, but fails in CI (`CI=true`), where `.ci/run` installs
one.
"""

import fcntl
import functools
import html.parser
import http.server
import json
import os
import shutil
import subprocess
import sys
import threading
import urllib.parse
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GALLERY_SCRIPT = ROOT / "docs" / "gallery" / "make_gallery.py"
GALLERY_TIMEOUT = 900  # seconds; the quick gallery takes about 2-4 minutes on 2 free cores

pytest.importorskip("mkdocs")

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=1280,2000"]


@pytest.fixture(scope="session")
def quick_gallery(tmp_path_factory):
    """`make_gallery.py --quick` output directory, generated once per session (or an existing
    one named by `$JAXROD_DOCS_QUICK_GALLERY`, to iterate on the site tests)."""
    if os.environ.get("JAXROD_DOCS_QUICK_GALLERY"):
        return Path(os.environ["JAXROD_DOCS_QUICK_GALLERY"])
    shared = tmp_path_factory.getbasetemp().parent  # common to all xdist workers
    out = shared / "docs-quick-gallery"
    with open(shared / "docs-quick-gallery.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (out / "gallery.json").is_file():
            proc = subprocess.run(
                [sys.executable, str(GALLERY_SCRIPT), "--quick", "--out", str(out)],
                cwd=ROOT, capture_output=True, text=True, timeout=GALLERY_TIMEOUT,
                env={**os.environ, "MPLBACKEND": "Agg"},
            )
            assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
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
        if fig in ("3.18", "3.19", "3.20", "3.21"):
            assert r["status"] == "not reproduced"
            assert r["reason"] == "self-contact not yet implemented"
            continue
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
    # Fig. 3.15: sigma_b = 0.24 does not give a larger N than 0.08 at b = 0.5.
    n315 = records["3.15"]["numbers"]
    assert n315["sigma_b 0.24"]["b 0.5"]["N"] <= n315["sigma_b 0.08"]["b 0.5"]["N"]


def test_quick_gallery_chapter2_stability(quick_gallery):
    """The dynamic test (A.4) confirms the Chapter 2 stability discrepancies."""
    st = json.loads((quick_gallery / "gallery.json").read_text())["stability"]
    k15 = st["k = 0.15"]
    bp = k15["branch points"]
    assert any(abs(p - 2.2786) < 0.01 for p in bp) and any(abs(p - 2.666) < 0.03 for p in bp)
    assert [p["gamma"] for p in k15["dynamic test"]] == [2.272, 2.45, 2.8]
    assert [p["stable"] for p in k15["dynamic test"]] == [True, False, True]
    k625 = st["k = 0.625"]
    assert any(abs(f - 4.3133) < 0.01 for f in k625["folds"])
    assert any(abs(p - 4.439) < 0.02 for p in k625["branch points"])
    probes = k625["dynamic test"]
    assert [p["gamma"] for p in probes] == [4.38, 4.5, 4.7]
    assert [p["stable"] for p in probes] == [True, False, True]
    assert probes[1]["unstable modes"] == 1 and 1.0 < probes[1]["max|y|"] < 1.5


@pytest.fixture(scope="module")
def site(quick_gallery, tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, "JAXROD_GALLERY_DIR": str(quick_gallery),
             "NO_MKDOCS_2_WARNING": "1", "JAXROD_DOCS_EXECUTE_NOTEBOOKS": "0"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    return out


def test_strict_build(site, quick_gallery):
    assert (site / "gallery" / "index.html").is_file()
    pngs = sorted(p.name for p in quick_gallery.glob("*.png"))
    assert pngs and all((site / "gallery" / p).is_file() for p in pngs)
    for page in ("api", "cli", "getting-started", "notebooks/02_post_buckling"):
        assert (site / page / "index.html").is_file(), page
    assert "jaxrod buckle" in (site / "cli" / "index.html").read_text()


def browser_paths():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not (chromium and driver):
        message = "headless Chromium (Debian chromium + chromium-driver) is not installed"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message + " in CI: .ci/run installs it")
        pytest.skip(message)
    return chromium, driver


class Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def served(site):
    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Quiet, directory=str(site)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    chromium, driver_path = browser_paths()
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    driver = webdriver.Chrome(service=Service(driver_path), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


class Ids(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids = set()

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("id", "name") and value:
                self.ids.add(value)


@functools.cache
def ids_of(path):
    parser = Ids()
    parser.feed(Path(path).read_text(errors="replace"))
    return parser.ids


def test_gallery_images_load(browser, served, site, quick_gallery):
    browser.get(served + "gallery/")
    images = browser.execute_script(
        "return Array.from(document.querySelectorAll('article img')).map("
        "i => [i.getAttribute('src'), i.complete, i.naturalWidth]);")
    expected = len(list(quick_gallery.glob("*.png")))
    assert len(images) == expected, images
    broken = [src for src, complete, width in images if not (complete and width > 0)]
    assert not broken, broken
    shot = Path(site) / "gallery-screenshot.png"
    assert browser.save_screenshot(str(shot))
    keep = ROOT / "build" / "docs-test"
    keep.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, keep / "gallery.png")
    assert shot.stat().st_size > 10_000


def test_api_links_resolve(browser, served, site):
    pages = sorted(p.parent.name for p in (site / "api").glob("*/index.html")) + [""]
    checked = 0
    for page in pages:
        browser.get(served + "api/" + (page + "/" if page else ""))
        hrefs = browser.execute_script(
            "return Array.from(document.querySelectorAll('article a[href]')).map(a => a.href);")
        for href in hrefs:
            url = urllib.parse.urlparse(href)
            if not href.startswith(served):
                continue  # external (none expected) or javascript:
            rel = urllib.parse.unquote(url.path)[1:]
            target = site / rel
            if target.is_dir() or rel.endswith("/") or rel == "":
                target = target / "index.html"
            assert target.is_file(), f"{href} (on api/{page}) points to a missing page"
            if url.fragment:
                assert url.fragment in ids_of(str(target)), f"{href} (on api/{page}): no anchor"
            checked += 1
    assert checked > 200  # the cross-references of every API page were looked at


def test_search_finds_solve_bvp(browser, served):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(served)
    # Open the search dialog as a user would (the header's search field, or its toggle on a
    # narrow screen), then type into the box.
    browser.execute_script("document.getElementById('__search').click();")
    box = WebDriverWait(browser, 20).until(
        ec.element_to_be_clickable((By.CSS_SELECTOR, "input.md-search__input")))
    box.click()
    box.send_keys("solve_bvp")

    def results(driver):
        items = driver.find_elements(By.CSS_SELECTOR, ".md-search-result__item")
        return [i.text for i in items if "solve_bvp" in i.text] or False

    found = WebDriverWait(browser, 30).until(results)
    assert found
