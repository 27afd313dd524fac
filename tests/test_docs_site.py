"""Build the documentation site and look at it in a real browser (headless Chromium).

`mkdocs build --strict` (no broken reference or link) into a temporary directory, with the quick
gallery of `test_docs.py` (both files are one xdist group, see `tests/conftest.py`, so the
gallery is computed once); then the built site is served over HTTP and opened with Selenium in
Debian's `chromium` + `chromium-driver`:

- every image of the gallery page loads (`naturalWidth > 0`), one per implemented figure;
- every link on the API reference pages resolves: the browser's resolved `href`s that stay on
  the site point to an existing file and, with a fragment, to an existing `id` in it;
- the search box returns `solve_bvp`;
- a screenshot of the gallery is saved (to `build/docs-test/gallery.png` as well).

Without a browser the test skips locally, but fails in CI (`CI=true`), where `.ci/run` installs
one.
"""

import functools
import html.parser
import http.server
import os
import shutil
import subprocess
import sys
import threading
import urllib.parse
from pathlib import Path

import pytest
from test_docs import ROOT, quick_gallery  # noqa: F401  (the quick gallery, made once)

pytest.importorskip("mkdocs")

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=1280,2000"]


@pytest.fixture(scope="module")
def site(quick_gallery, tmp_path_factory):  # noqa: F811
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, "JAXROD_GALLERY_DIR": str(quick_gallery),
             "NO_MKDOCS_2_WARNING": "1", "JAXROD_DOCS_EXECUTE_NOTEBOOKS": "0"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    return out


def test_strict_build(site, quick_gallery):  # noqa: F811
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


def test_gallery_images_load(browser, served, site, quick_gallery):  # noqa: F811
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
