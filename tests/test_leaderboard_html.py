"""The HTML board reads like a report: contents first, the headline table and the learning curves up top,
each plot beside its table, sortable columns, the provenance folded, one file that fetches nothing.

The structure is checked on the page itself; the behaviour in a real browser: headless Chromium driven
through chromedriver's W3C WebDriver protocol (plain HTTP, no client library), on the published classic
board. Skipped with the reason where no Chromium is installed (Debian: `apt-get install chromium
chromium-driver`; `.ci/run` does that when it runs as root with apt).
"""

from __future__ import annotations

import base64
import contextlib
import json
import shutil
import socket
import struct
import subprocess
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, cli
from test_leaderboard import fill_classic

from viac_bench.report import build_tables, load, metadata, render
from viac_bench.report.plots import make_plots
from viac_bench.report.render import PLOTS_BESIDE

PUBLISHED = REPO / "leaderboard" / "classic-quick" / "results.db"


class _Outline(HTMLParser):
    """The page's elements in order (tag, attributes, the id of the enclosing section and of the .pair)."""

    def __init__(self) -> None:
        super().__init__()
        self.items: list[tuple[str, dict[str, str], str | None, int | None]] = []
        self.stack: list[tuple[str, dict[str, str]]] = []
        self.pairs = 0
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if a.get("class") == "pair":
            self.pairs += 1
            a["pair"] = str(self.pairs)
        section = next((x.get("id") for t, x in reversed(self.stack) if t == "section"), None)
        pair = next((int(x["pair"]) for _, x in reversed(self.stack) if "pair" in x), None)
        self.items.append((tag, a, section, pair))
        if tag not in ("img", "meta", "br", "input"):
            self.stack.append((tag, a))

    def handle_endtag(self, tag: str) -> None:
        while self.stack:
            if self.stack.pop()[0] == tag:
                break


@pytest.fixture(scope="module")
def page(tmp_path_factory: pytest.TempPathFactory) -> str:
    board = load(fill_classic(tmp_path_factory.mktemp("html") / "results.db"))
    return render("html", build_tables(board), metadata(board), make_plots(board, None))


def test_contents_first_then_the_headline_table_and_the_learning_curves(page: str) -> None:
    outline = _Outline()
    outline.feed(page)
    tags = [(t, a) for t, a, _, _ in outline.items]
    nav = next(i for i, (t, _) in enumerate(tags) if t == "nav")
    sections = [a["id"] for t, a in tags if t == "section"]
    links = [a["href"] for t, a in tags[nav:] if t == "a" and a.get("href", "").startswith("#")]
    assert links == [f"#{s}" for s in sections]  # the contents list names every section, in order
    assert sections[:2] == ["normalized", "final"] and sections[-1] == "provenance"
    first_table = next(i for i, (t, _) in enumerate(tags) if t == "table")
    assert nav < first_table
    figures = {a["id"]: (section, pair) for t, a, section, pair in outline.items if t == "figure"}
    assert figures["plot-learning_curves"][0] == "final"  # the learning curves beside table 2, up top
    for key, names in PLOTS_BESIDE.items():  # each plot in the same .pair block as its table
        table_pair = next(p for t, a, s, p in outline.items if t == "table" and s == key)
        for name in names:
            if f"plot-{name}" in figures:
                assert figures[f"plot-{name}"] == (key, table_pair), name


def test_provenance_is_folded_and_every_table_is_sortable(page: str) -> None:
    outline = _Outline()
    outline.feed(page)
    details = [s for t, _, s, _ in outline.items if t == "details"]
    assert details == ["provenance"]
    assert "<details><summary>Provenance" in page and "<b>store</b>" in page.split("<details>", 1)[1]
    tables = [a for t, a, _, _ in outline.items if t == "table"]
    assert tables and all(a.get("class") == "sortable" for a in tables)
    assert page.count("<script>") == 1 and "aria-sort" in page


def test_one_file_that_fetches_nothing(page: str) -> None:
    outline = _Outline()
    outline.feed(page)
    for tag, attrs, _, _ in outline.items:
        for name in ("src", "href"):
            value = attrs.get(name, "")
            assert not value or value.startswith(("data:", "#")), (tag, name, value)
        assert tag not in ("link", "iframe", "object", "embed"), tag
    assert "@import" not in page and "url(" not in page.split("</style>", 1)[0]
    assert page.count("data:image/png;base64,") == 4
    assert "@media print" in page and "@media (max-width" in page


# --- in a real browser -----------------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
needs_chromium = pytest.mark.skipif(
    not (CHROMIUM and CHROMEDRIVER),
    reason="no Chromium with chromedriver installed (Debian: apt-get install chromium chromium-driver)",
)


class _WebDriver:
    """The W3C WebDriver protocol over plain HTTP: enough to load a page, run a script, read the browser's
    console log, take a screenshot and print."""

    def __init__(self, port: int, profile: Path, size: tuple[int, int]) -> None:
        self.base = f"http://127.0.0.1:{port}"
        args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}",
            "--hide-scrollbars",
        ]
        caps = {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": CHROMIUM, "args": args},
            "goog:loggingPrefs": {"browser": "ALL"},
        }
        self.session = self.call("POST", "/session", {"capabilities": {"alwaysMatch": caps}})["sessionId"]

    def call(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(req, timeout=120) as resp:
            return json.loads(resp.read())["value"]

    def do(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        return self.call(method, f"/session/{self.session}{path}", body)

    def run(self, script: str, *args: Any) -> Any:
        return self.do("POST", "/execute/sync", {"script": script, "args": list(args)})

    def load(self, path: Path) -> None:
        """Open a file and wait for its load event (on a busy machine navigation can return before)."""
        self.do("POST", "/url", {"url": path.as_uri()})
        deadline = time.time() + 120
        while self.run("return document.readyState") != "complete":
            assert time.time() < deadline, "the page never finished loading"
            time.sleep(0.2)

    def console(self) -> list[dict[str, Any]]:
        return self.do("POST", "/se/log", {"type": "browser"})

    def close(self) -> None:
        self.do("DELETE", "")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    """A chromedriver on a free loopback port, and a function that opens a fresh headless Chromium."""
    port = _free_port()
    log = tmp_path_factory.mktemp("chromedriver") / "log"
    proc = subprocess.Popen([CHROMEDRIVER, f"--port={port}", f"--log-path={log}"])
    try:
        deadline = time.time() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=5) as resp:
                    if json.loads(resp.read())["value"]["ready"]:
                        break
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(0.2)
        opened: list[_WebDriver] = []

        def open_browser(size: tuple[int, int]) -> _WebDriver:
            driver = _WebDriver(port, tmp_path_factory.mktemp("profile"), size)
            opened.append(driver)
            return driver

        yield open_browser
        for driver in opened:
            with contextlib.suppress(OSError):
                driver.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def published_page(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("board") / "leaderboard.html"
    proc = cli("leaderboard", "--store", str(PUBLISHED), "--format", "html", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def _png_size(png: bytes) -> tuple[int, int]:
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and png[12:16] == b"IHDR"
    return struct.unpack(">II", png[16:24])


@needs_chromium
@pytest.mark.slow
def test_the_page_loads_without_console_errors_sorts_and_renders(
    browser: Any, published_page: Path, tmp_path: Path
) -> None:
    driver = browser((1280, 1600))
    driver.load(published_page)
    errors = [e for e in driver.console() if e.get("level") == "SEVERE"]
    assert not errors, errors
    ready = driver.run("return document.querySelectorAll('table[data-sortable=ready]').length")
    assert ready == driver.run("return document.querySelectorAll('table').length") > 0
    fetched = driver.run("return performance.getEntriesByType('resource').map(e => e.name)")
    assert [u for u in fetched if not u.startswith("data:")] == []
    # sorting table 2 by its first task's column: ascending, then descending, numerically
    column = """
        const t = document.querySelector('#final table'), col = arguments[0];
        return Array.from(t.tBodies[0].rows).map(r => r.cells[col].textContent);"""
    click = "document.querySelectorAll('#final th button')[arguments[0]].click();"
    driver.run(click, 1)
    up = driver.run(column, 1)
    driver.run(click, 1)
    down = driver.run(column, 1)

    def first_number(text: str) -> float:
        return float(text.split()[0].replace("\u2212", "-"))

    assert [first_number(x) for x in up] == sorted(first_number(x) for x in up)
    assert down == up[::-1]
    assert driver.run(
        "return document.querySelector('#final th:nth-child(2)').getAttribute('aria-sort')"
    ) == ("descending")
    png = base64.b64decode(driver.do("GET", "/screenshot"))
    (tmp_path / "wide.png").write_bytes(png)
    width, height = _png_size(png)
    assert (width, height) == tuple(driver.run("return [window.innerWidth, window.innerHeight]"))
    assert width >= 1000 and height >= 1000 and len(png) > 50_000  # a page of tables and plots, not blank
    # printing unfolds the provenance, and gives a PDF
    driver.run("window.dispatchEvent(new Event('beforeprint'))")
    assert driver.run("return document.querySelector('#provenance details').open") is True
    pdf = base64.b64decode(driver.do("POST", "/print", {"background": False}))
    assert pdf.startswith(b"%PDF") and pdf.count(b"/Type /Page") > 1


@needs_chromium
def test_on_a_narrow_screen_nothing_overflows_the_page(browser: Any, published_page: Path) -> None:
    driver = browser((420, 900))
    driver.load(published_page)
    widths = driver.run("return [document.documentElement.scrollWidth, window.innerWidth]")
    assert widths[0] <= widths[1], widths  # wide tables scroll inside their own box
    plot = driver.run(
        "return document.querySelector('#plot-learning_curves img').getBoundingClientRect().width"
    )
    assert 0 < plot <= widths[1]
    png = base64.b64decode(driver.do("GET", "/screenshot"))
    assert _png_size(png)[0] == widths[1] and len(png) > 10_000
