"""Pages checked the way a reader sees them: in a real headless Chromium.

Each case is ``(root, page, least number of images)``: ``root`` names a session fixture
``<root>_root`` that returns the folder to serve (``docs`` → the built documentation site).
A page of another folder — the HTML report that ``impc report`` writes, say — is one more
case plus a ``report_root`` fixture (``study_root``: the report of ``impc study --quick``).
Every image must have loaded (``naturalWidth > 0``), the console must show no error, and a
screenshot of the whole page is saved (``out/browser/<root>-<page>.png``).
"""

from __future__ import annotations

import functools
import http.server
import shutil
import threading
from pathlib import Path

import pytest

from impc_framework.reporting.study import SPEC_REPORT

ROOT = Path(__file__).resolve().parent.parent
SCREENSHOTS = ROOT / "out" / "browser"
# Chromium's flags for this kind of machine: no sandbox as root, no GPU, and no background
# connections (a closed network refuses them, and each refusal is a console error).
CHROMIUM_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
# The gallery shows one plot per spec in examples/ (docs/hooks.py globs them).
EXAMPLES = [p for p in (ROOT / "examples").glob("*") if p.suffix in (".yaml", ".yml", ".toml")]
# The committed report: its HTML page shows every figure its README shows.
REPORT = ROOT / "reports"
REPORT_FIGURES = (REPORT / "README.md").read_text(encoding="utf-8").count("![")
# A study's report (`impc study --quick`, the session's fixture): every figure it declares.
STUDY_FIGURES = sum(len(study.figures) for study in SPEC_REPORT.studies)
PAGES = [
    # (root, page, least number of images)
    pytest.param("docs", "index.html", 1, id="docs-landing"),
    pytest.param("docs", "gallery.html", len(EXAMPLES), id="docs-gallery"),
    pytest.param("report", "report.html", REPORT_FIGURES, id="report"),
    pytest.param("study", "report.html", STUDY_FIGURES, id="study-report"),
]


@pytest.fixture(scope="session")
def report_root() -> Path:
    """The report on main (``impc report --out reports``), as a reader opens it."""
    return REPORT


@pytest.fixture(scope="session")
def study_root(quick_study) -> Path:
    """The folder of the quick study the session ran (``tests/conftest.py``)."""
    return quick_study[1]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip(
        "no Chromium on this machine: install Debian's package (apt-get install -y chromium), "
        "as .ci/run does before the tests"
    )


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the base class's signature
        pass


@pytest.fixture
def serve():
    """``serve(folder) -> base URL`` of a local HTTP server (a web worker needs http://)."""
    servers = []

    def start(folder: Path) -> str:
        handler = functools.partial(_Quiet, directory=str(folder))
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return f"http://127.0.0.1:{server.server_address[1]}/"

    yield start
    for server in servers:
        server.shutdown()
        server.server_close()


@pytest.mark.slow
@pytest.mark.parametrize(("root", "page", "least_images"), PAGES)
def test_page_renders_with_every_image_and_no_console_error(
    request, serve, tmp_path, root, page, least_images
):
    from playwright.sync_api import sync_playwright

    executable = _chromium()
    folder = request.getfixturevalue(f"{root}_root")
    url = serve(folder) + page
    errors: list[str] = []
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"),  # a fresh --user-data-dir
            executable_path=executable,
            headless=True,
            args=list(CHROMIUM_FLAGS),
            viewport={"width": 1280, "height": 900},
        )
        try:
            tab = context.new_page()
            tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            tab.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
            tab.on("requestfailed", lambda r: errors.append(f"request failed: {r.url}"))
            response = tab.goto(url, wait_until="networkidle")
            assert response is not None and response.ok, url
            # Images below the fold load too (nothing lazy is left unchecked).
            tab.evaluate("window.scrollTo(0, document.body.scrollHeight)")
            tab.wait_for_load_state("networkidle")
            images = tab.eval_on_selector_all(
                "img",
                "els => els.map(e => ({src: e.currentSrc || e.src, complete: e.complete,"
                " width: e.naturalWidth}))",
            )
            SCREENSHOTS.mkdir(parents=True, exist_ok=True)
            shot = SCREENSHOTS / f"{root}-{Path(page).stem}.png"
            tab.screenshot(path=str(shot), full_page=True)
        finally:
            context.close()
    assert len(images) >= least_images, f"{url} shows {len(images)} images"
    broken = [img["src"] for img in images if not (img["complete"] and img["width"] > 0)]
    assert not broken, f"images that did not load on {url}: {broken}"
    assert not errors, f"console errors on {url}: {errors}"
    assert shot.stat().st_size > 10_000
