"""A headless Chromium client for the page (browser test, benchmark, docs screenshot).

Uses the system Chromium through Playwright (`pip install playwright`; never `playwright install`).
WebGL falls back to SwiftShader there, so waits are for elements, never for fixed times.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Iterator

CHROMIUM = "/usr/bin/chromium"
ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
# The GUI panel appears after 6-10 s on an idle 2-core machine; a busy one is several times slower.
TIMEOUT_MS = 120_000


@contextlib.contextmanager
def open_page(
    url: str,
    width: int = 1600,
    height: int = 1000,
    executable: str = CHROMIUM,
    ready: str | None = "Step",
    extra_args: tuple[str, ...] = (),
) -> Iterator:
    """Yield a Playwright page showing `url` once its canvas and GUI panel are there (the panel
    counts as there when the button named `ready` shows; None: do not wait for one);
    `extra_args`: more Chromium flags."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:  # the [test] extra
        raise RuntimeError("the headless client needs playwright: pip install 'vla-sct[test]'") from exc
    with tempfile.TemporaryDirectory(prefix="vla-sct-chromium-") as profile, sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            profile,
            executable_path=executable,
            headless=True,
            args=[*ARGS, *extra_args],
            viewport={"width": width, "height": height},
        )
        try:
            page = context.new_page()
            page.set_default_timeout(TIMEOUT_MS)
            page.set_default_navigation_timeout(TIMEOUT_MS)
            page.goto(url)
            page.wait_for_selector("canvas", timeout=TIMEOUT_MS)
            if ready is not None:
                page.get_by_role("button", name=ready, exact=True).wait_for(timeout=TIMEOUT_MS)
            yield page
        finally:
            context.close()


def dismiss_notifications(page) -> None:
    """Hide viser's "software WebGL" toast so screenshots show the scene (it animates, so a click
    on its close button is unreliable under SwiftShader; a style rule is not)."""
    page.add_style_tag(content="#webgl-software-rendering { display: none !important; }")


def wait_for(predicate, timeout: float = 20.0, what: str = "condition") -> None:
    """Poll `predicate` until it is true; fail after `timeout` seconds naming `what`."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
