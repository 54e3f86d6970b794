"""Shared fixtures: a headless system Chromium driven by Selenium, and throwaway static servers.

``browser`` (session scope) is one ``selenium.webdriver.Chrome`` on Debian's ``chromium`` and
``chromedriver`` (both on PATH), started with the flags below and a fresh user-data dir,
so WebGL2 runs in software (SwiftShader).  It skips, with the reason, when selenium, chromium or
chromedriver is missing — unless ``PRTBAKE_REQUIRE_BROWSER=1``, which turns a missing browser into
a failure (for CI, where ``.ci/run`` installs them).  A browser that is present but fails to
start is a failure, never a skip.  At the end of the session the driver quits, and every process
it started (chromedriver and its chromium tree) is checked to be gone; leftovers are killed by pid
and reported as an error.

``static_server(directory)`` serves a folder on 127.0.0.1 (a free port) in a background thread
and returns its base URL (ending in "/"); the servers stop at the end of the session.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pytest

# One path for the whole session: prtbake's compiled kernels load once a process's work would pay for
# numba (prtbake.kernels.compiled), and in a test session that moment would fall wherever the calls
# happen to add up, switching later tests (a bake compared across worker counts, say) mid-way.  The
# default session runs the numpy paths; PRTBAKE_KERNELS=compiled runs the kernels throughout (a second
# pass in .ci/run); tests/test_kernels.py compares the two explicitly in either.
os.environ.setdefault("PRTBAKE_KERNELS", "numpy")

#: Chromium flags: headless, no sandbox (CI runs as root), software GL, and nothing that
#: reaches the network or runs background jobs during a test.
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--disable-quic",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=800,600",
)


def _missing(reason: str):
    """Skip with ``reason``, or fail when PRTBAKE_REQUIRE_BROWSER=1 says a browser must be there."""
    if os.environ.get("PRTBAKE_REQUIRE_BROWSER") == "1":
        pytest.fail(f"{reason} (PRTBAKE_REQUIRE_BROWSER=1)", pytrace=False)
    pytest.skip(reason)


def _descendants(pid: int) -> set[int]:
    """Pids of every live descendant of ``pid`` (from /proc; empty where there is no /proc)."""
    children: dict[int, list[int]] = {}
    proc = Path("/proc")
    if not proc.is_dir():
        return set()
    for d in proc.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses, so split after the last ")"
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        children.setdefault(ppid, []).append(int(d.name))
    out: set[int] = set()
    todo = [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"  # a zombie has exited; its parent just has not reaped it


@pytest.fixture(scope="session")
def browser(tmp_path_factory):
    """A headless Chromium WebDriver (selenium 4) on the system chromium; one per test session.

    Browser console messages are kept (``browser.get_log("browser")``); script and page-load
    timeouts are 60 s.  Tests share the one browser: load your own page with ``browser.get``.
    """
    try:
        from selenium import webdriver
        from selenium.common.exceptions import WebDriverException
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _missing("selenium is not installed (pip install -e '.[test]')")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        _missing("no system Chromium on PATH (Debian: apt-get install chromium)")
    chromedriver = shutil.which("chromedriver")
    if chromedriver is None:
        _missing("no chromedriver on PATH (Debian: apt-get install chromium-driver)")

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in CHROMIUM_ARGS:
        options.add_argument(arg)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    service = Service(executable_path=chromedriver)
    try:
        driver = webdriver.Chrome(options=options, service=service)
    except WebDriverException as exc:
        pytest.fail(f"chromium ({chromium}) with chromedriver ({chromedriver}) failed to start: "
                    f"{str(exc).strip().splitlines()[0]}", pytrace=False)
    driver.set_script_timeout(60)
    driver.set_page_load_timeout(60)
    driver_pid = service.process.pid
    started = _descendants(driver_pid) | {driver_pid}
    try:
        yield driver
    finally:
        started |= _descendants(driver_pid)
        driver.quit()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(p) for p in started):
            time.sleep(0.05)
        left = sorted(p for p in started if _alive(p))
        for p in left:
            with contextlib.suppress(OSError):
                os.kill(p, signal.SIGKILL)
        if left:
            raise RuntimeError(f"browser fixture: processes {left} outlived driver.quit(); killed them")


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    """Static files, no request log on stderr, ``.js`` served as JavaScript (ES modules need it)."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".js": "text/javascript",
                      ".mjs": "text/javascript"}

    def log_message(self, format, *args):  # noqa: A002 (the base class's name)
        pass


@pytest.fixture(scope="session")
def static_server():
    """Factory: ``static_server(directory) -> base URL`` of a 127.0.0.1 server for that folder.

    For pages a test writes itself (the viewer's own server is ``prtbake.viewer.server``).
    """
    servers = []

    def serve(directory) -> str:
        handler = functools.partial(_QuietHandler, directory=str(directory))
        httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        thread = threading.Thread(target=httpd.serve_forever, name=f"static-server-{directory}", daemon=True)
        thread.start()
        servers.append((httpd, thread))
        return f"http://127.0.0.1:{httpd.server_address[1]}/"

    try:
        yield serve
    finally:
        for httpd, thread in servers:
            httpd.shutdown()
            httpd.server_close()
            thread.join(timeout=5)
