"""Benchmark of the live app: steps/s while playing at full speed, without a browser and with a
headless Chromium connected (measured side by side in one run), and slider-to-effect latency.

    .venv/bin/python benchmarks/app.py [--seconds 15] [--repeats 5]

Targets (issue 6): >= 20 steps/s with a browser connected; slider-to-effect < 0.5 s. The latency
is measured from the key press on the quality-threshold slider in Chromium to (a) the new value in
the session's config and (b) the first StepRecord that carries it (the effect), while playing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

# This file is benchmarks/app.py: keep its folder off sys.path so `app` is the package, not us.
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from app.headless import open_page  # noqa: E402
from app.main import AppConfig, serve  # noqa: E402
from app.session import Session  # noqa: E402
from sct_core.config import TUNABLES  # noqa: E402


def play_for(session: Session, seconds: float) -> tuple[int, float]:
    """Play at full speed for `seconds` of wall time (new episodes as each ends); (steps, time)."""
    session.set_speed(0)
    start_steps, t0 = session.steps_run, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if not session.playing:
            session.play()
        time.sleep(0.05)
    session.pause()
    session.wait_idle()
    return session.steps_run - start_steps, time.perf_counter() - t0


def slider_latency(session: Session, page, repeats: int) -> dict[str, list[float]]:
    """Three clocks per key press on the quality-threshold slider while playing at 20 steps/s:
    the browser's keydown (`Date.now()` in the page, same machine clock as `time.time()`), the new
    value in the session config, and the first StepRecord carrying it. The Playwright round trip
    (press call to config) is also kept: under load it is dominated by the renderer being busy."""
    page.get_by_role("tab", name="SCT knobs").click(no_wait_after=True, timeout=120_000)
    page.evaluate("document.addEventListener('keydown', () => { window.__keydown = Date.now(); }, true)")
    slider = page.get_by_role("slider").nth(list(TUNABLES).index("quality_threshold"))
    slider.focus()
    out: dict[str, list[float]] = {"event": [], "effect": [], "roundtrip": []}
    session.set_speed(20)
    for k in range(repeats):
        if not session.playing:
            session.play()
        time.sleep(0.3)
        old = session.config.quality_threshold
        t0 = time.perf_counter()
        slider.press("ArrowRight" if k % 2 == 0 else "ArrowLeft")
        while session.config.quality_threshold == old:
            time.sleep(0.001)
        arrived_wall, arrived = time.time(), time.perf_counter()
        new = session.config.quality_threshold
        while not (session.episode.records and session.episode.records[-1].quality_threshold == new):
            if session.episode.done:
                session.play()
            time.sleep(0.001)
        effect = time.perf_counter()
        keydown = page.evaluate("window.__keydown") / 1000.0
        out["event"].append(arrived_wall - keydown)
        out["effect"].append(arrived_wall - keydown + effect - arrived)
        out["roundtrip"].append(arrived - t0)
    # Our side alone: the slider's server-side callback (what a websocket update triggers) to the
    # first StepRecord with the new value, same playing episode.
    slider_handle = session.page.knobs.sliders["quality_threshold"]
    out["server"] = []
    for k in range(repeats):
        if not session.playing:
            session.play()
        time.sleep(0.3)
        new = round(slider_handle.value + (0.01 if k % 2 == 0 else -0.01), 2)
        t0 = time.perf_counter()
        slider_handle.value = new
        while not (session.episode.records and session.episode.records[-1].quality_threshold == new):
            if session.episode.done:
                session.play()
            time.sleep(0.001)
        out["server"].append(time.perf_counter() - t0)
    session.pause()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = AppConfig(
            port=0, memory=Path(tmp) / "memory.npz", record_dir=Path(tmp) / "rec", warmup_episodes=2
        )
        with serve(cfg) as (session, url):
            session.warm_up()
            rows = []
            steps, secs = play_for(session, args.seconds)
            rows.append(("no browser", steps, secs))
            with open_page(url) as page:
                steps, secs = play_for(session, args.seconds)
                rows.append(("headless Chromium connected", steps, secs))
                latency = slider_latency(session, page, args.repeats)
    print(
        f"\nembedded spatial task 0, scripted policy, all SCT modules, recording on, {os.cpu_count()} CPUs\n"
    )
    print("| client | steps | seconds | steps/s |")
    print("|---|---:|---:|---:|")
    for name, steps, secs in rows:
        print(f"| {name} | {steps} | {secs:.1f} | {steps / secs:.1f} |")
    print(f"| ratio (browser / none) | | | {rows[1][1] / rows[1][2] / (rows[0][1] / rows[0][2]):.2f} |")
    print(f"\nslider-to-effect latency over {args.repeats} key presses (target < 0.5 s):\n")
    print("| measure | median s | max s |")
    print("|---|---:|---:|")
    names = {
        "event": "browser keydown -> session config",
        "effect": "browser keydown -> first StepRecord with it",
        "roundtrip": "Playwright press() -> session config",
        "server": "server-side slider callback -> first StepRecord with it",
    }
    for key, name in names.items():
        print(f"| {name} | {statistics.median(latency[key]):.3f} | {max(latency[key]):.3f} |")
    print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
