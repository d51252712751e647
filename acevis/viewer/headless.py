"""Headless Chromium for screenshots and end-to-end tests: Debian's ``/usr/bin/chromium`` driven
by Playwright (never a downloaded browser: ``playwright install`` is not used anywhere).

WebGL runs on SwiftShader (CPU); viser then shows a "software WebGL" notice, which
:func:`dismiss_notifications` closes before a screenshot.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

CHROMIUM = os.environ.get("ACEVIS_CHROMIUM", "/usr/bin/chromium")
"""The browser binary (Debian package ``chromium``); override with ``ACEVIS_CHROMIUM``."""
CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
]
"""Flags under which WebGL2 renders the viser scene on a machine without a GPU."""


class BrowserUnavailable(RuntimeError):
    """No usable Chromium or Playwright; the message says how to get them."""


def check_browser() -> None:
    """Raise :class:`BrowserUnavailable` unless Chromium and Python playwright are installed."""
    if not os.path.exists(CHROMIUM):
        raise BrowserUnavailable(f"{CHROMIUM} not found: install it with `apt-get install -y chromium` "
                                 "(or `make setup-browser`), or point ACEVIS_CHROMIUM at a Chromium binary")
    try:
        import playwright  # noqa: F401
    except ImportError as e:
        raise BrowserUnavailable("Python playwright is not installed: `pip install playwright` "
                                 "(the browser itself comes from apt, never `playwright install`)") from e


@contextlib.contextmanager
def chromium_page(url: str | None = None, width: int = 1280, height: int = 800,
                  extra_args: Sequence[str] = ()) -> Iterator[Any]:
    """A Playwright page in headless Chromium with a fresh profile, closed (with its profile) on exit;
    ``extra_args``: more Chromium flags (e.g. ``--host-resolver-rules=...``)."""
    check_browser()
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="acevis-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, args=[*CHROMIUM_FLAGS, *extra_args], headless=True,
                viewport={"width": width, "height": height})
            try:
                page = ctx.pages[0] if ctx.pages else ctx.new_page()
                # what the page said, for a test's failure message: console errors/warnings, a crash
                log: list[str] = []
                setattr(page, "acevis_console", log)  # noqa: B010 - Playwright's Page has no such field
                page.on("console", lambda m: log.append(f"{m.type}: {m.text}"[:300])
                        if m.type in ("error", "warning") else None)
                page.on("pageerror", lambda e: log.append(f"pageerror: {e}"[:300]))
                page.on("crash", lambda _p: log.append("crash: the page's renderer crashed"))
                # SwiftShader renders WebGL on the CPU: on a busy 2-core machine a screenshot or a click
                # can take far longer than Playwright's 30 s default (a liveness limit, not a speed test)
                page.set_default_timeout(1000 * float(os.environ.get("ACEVIS_BROWSER_TIMEOUT_S", "120")))
                if url is not None:
                    page.goto(url)
                yield page
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def dismiss_notifications(page: Any) -> None:
    """Hide viser's notifications (the "software WebGL" notice a CPU-rendered page always shows)
    so they do not cover the scene in screenshots."""
    page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")


def click(locator: Any, timeout: float = 60.0) -> None:
    """Click like a user, without Playwright's wait for the element to be "stable": under
    SwiftShader a heavy 3D scene makes animation frames slow, and that wait can take minutes."""
    locator.click(force=True, timeout=timeout * 1000)


def open_tab(page: Any, name: str, timeout: float = 120.0) -> None:
    """Click the panel tab ``name`` until the page shows it selected (``aria-selected``).

    A forced click (see :func:`click`) on a busy page can land while React re-renders the panel,
    or under a notification, and be lost; a user would click again, and so does this. Raises
    ``TimeoutError`` naming the tab when it never becomes selected."""
    tab = page.get_by_role("tab", name=name).first
    t_end = time.monotonic() + timeout
    while True:
        click(tab, timeout=max(1.0, t_end - time.monotonic()))
        if wait_until(lambda: tab.get_attribute("aria-selected") == "true", min(10.0, max(0.0, t_end - time.monotonic()))):
            return
        if time.monotonic() >= t_end:
            raise TimeoutError(f"the {name!r} tab did not open within {timeout:.0f} s")


def text_box(page: Any, label: str = "filter") -> Any:
    """The visible text box labelled ``label`` (default the Evaluation tab's filter). viser's
    connection box (its value is the ``ws://`` server address) is a text input too and is visible
    for a moment while the page connects, and the dashboard has its own ("open episode"): the box is
    found from its label, the nearest element around the label that holds an input."""
    lab = page.get_by_text(label, exact=True).locator("visible=true").first
    return lab.locator("xpath=ancestor::*[.//input[contains(@class, 'mantine-TextInput-input')]][1]"
                       "//input[contains(@class, 'mantine-TextInput-input')]").first


def wait_until(pred: Callable[[], bool], timeout: float = 20.0, interval: float = 0.05) -> bool:
    """Poll ``pred`` until it is true (True) or ``timeout`` seconds pass (False)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(interval)
    return bool(pred())
