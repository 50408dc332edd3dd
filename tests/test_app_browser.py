"""End to end in real headless Chromium (Playwright, /usr/bin/chromium) against the real app:
the page loads, the canvas draws, Step advances the counter, the τ slider reaches Python, and
the camera image updates. Set VLA_SCT_SCREENSHOT=docs/app.png to refresh the README picture."""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("playwright")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("needs /usr/bin/chromium (apt-get install chromium)", allow_module_level=True)

from headless import dismiss_notifications, open_page  # noqa: E402
from PIL import Image  # noqa: E402
from playwright.sync_api import expect  # noqa: E402

from app.main import AppConfig, serve  # noqa: E402
from sct_core.config import TUNABLES  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# Software WebGL on two shared cores: a frame (and so a screenshot) can take tens of seconds.
SLOW_MS = 120_000


def wait_for(predicate, timeout: float = 20.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("app")
    cfg = AppConfig(port=0, memory=tmp / "memory.npz", record_dir=tmp / "rec", warmup_episodes=2)
    with serve(cfg) as (session, url):
        session.warm_up()  # so the memory tiles have something to show
        yield session, url


def canvas_variance(page) -> float:
    # A clipped page screenshot: no element-stability wait (the canvas redraws continuously).
    png = page.screenshot(clip=page.locator("canvas").first.bounding_box(), timeout=SLOW_MS)
    return float(np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float).std())


def test_page_steps_tunes_and_updates_the_camera(app):
    session, url = app
    with open_page(url) as page:
        # the canvas draws the MuJoCo scene (not a blank clear colour)
        wait_for(lambda: canvas_variance(page) > 5.0, timeout=180, what="the 3-D scene to draw")

        counter = page.get_by_label("Step", exact=True)
        expect(counter).to_have_value("0", timeout=SLOW_MS)
        camera = page.locator("img[src^='blob:']").first
        before = camera.get_attribute("src")
        page.get_by_role("button", name="Step", exact=True).click()
        expect(counter).to_have_value("1", timeout=SLOW_MS)
        assert len(session.episode.records) == 1
        wait_for(lambda: camera.get_attribute("src") != before, timeout=120, what="a new camera image")

        # the τ slider: keyboard moves it one step; the value reaches the session and the controller
        page.get_by_role("tab", name="SCT knobs").click()
        tau = page.get_by_role("slider").nth(list(TUNABLES).index("tau"))
        expect(tau).to_have_attribute("aria-valuenow", str(session.config.tau), timeout=SLOW_MS)
        old = session.config.tau
        tau.focus()
        tau.press("ArrowRight")
        step = TUNABLES["tau"].step
        wait_for(
            lambda: abs(session.config.tau - (old + step)) < 1e-9, timeout=120, what="tau to reach Python"
        )
        session.step()
        assert abs(session.controller.config.tau - (old + step)) < 1e-9
        expect(counter).to_have_value("2", timeout=SLOW_MS)

        # play on (from Python: cheaper than more clicks) so the screenshot shows paths and plots
        page.get_by_role("tab", name="Episode").click()
        session.set_speed(0)
        session.play()
        wait_for(lambda: len(session.episode.records) >= 60 or session.episode.done, timeout=90, what="play")
        session.pause()
        dismiss_notifications(page)
        page.set_viewport_size({"width": 1600, "height": 1400})  # tall enough to show the plots
        page.get_by_text("Scores and thresholds").wait_for(timeout=SLOW_MS)
        target = os.environ.get("VLA_SCT_SCREENSHOT")
        path = Path(target) if target else Path(session.memory_path).parent / "app.png"
        page.screenshot(path=str(path), timeout=SLOW_MS)
        assert path.stat().st_size > 10_000
