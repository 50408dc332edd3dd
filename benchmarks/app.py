"""Benchmark of the live app: steps/s while playing at full speed, without a browser and with a
headless Chromium connected (measured side by side in one run), and slider-to-effect latency at
several 3-D redraw rates (`--scene-hz`), side by side on the same page.

    .venv/bin/python benchmarks/app.py [--seconds 15] [--repeats 5] [--scene-hz 1 2 10]
    .venv/bin/python benchmarks/app.py --policy tinyvla [--seconds 15]   # issue 26 point 13

With `--policy tinyvla` (issue 26 point 13, targets >= 20 steps/s at full speed, >= 10 with
Saliency on, a usable page <= 20 s after start) it measures instead, with a headless Chromium
attached: the time from start to a usable page (a Step pressed in Chromium has run) on a first
start (empty memory: the app's warm-up runs beside the page) and a second (the memory the first
saved), then steps/s at full speed with Saliency off and on and of the evaluation loop on the same
stack and memory, side by side in one run.

Targets (issue 6): >= 20 steps/s with a browser connected; slider-to-effect < 0.5 s. The latency
is measured from the key press on the quality-threshold slider in Chromium to (a) the new value in
the session's config and (b) the first StepRecord that carries it (the effect), while playing.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sct_core.process_env import configure_process

if TYPE_CHECKING:
    from app.session import Session

# The page notes when a key reaches it (capture phase: before the slider's own handler).
KEYDOWN_CLOCK = "document.addEventListener('keydown', () => { window.__keydown = Date.now(); }, true)"
MEASURES = {
    "roundtrip": "Playwright press() -> session config",
    "event": "browser keydown -> session config",
    "effect": "browser keydown -> first StepRecord with it",
    "server": "server-side slider callback -> first StepRecord with it",
}


def use_repo_paths() -> None:
    """Run as `python benchmarks/app.py`, this file's folder is sys.path[0], where `import app`
    would find this file instead of the `app` package: drop it. Put tests/ on for the headless
    client (`tests/headless.py`). Called from main, before anything imports `app`."""
    here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
    sys.path.insert(0, str(here.parent / "tests"))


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


class Arrival(threading.Thread):
    """Waits, on its own thread, for a new quality threshold in the session config and then for the
    first StepRecord carrying it, and keeps both wall times. Its own thread because Playwright's
    press() returns only after the page has handled the key release as well: timing from the
    calling thread would add that to every number."""

    def __init__(self, session: Session, old: float):
        super().__init__(daemon=True)
        self.session, self.old = session, old
        self.config_at = self.effect_at = None

    def run(self) -> None:
        s = self.session
        while s.config.quality_threshold == self.old:
            time.sleep(0.0005)
        self.config_at = time.time()
        new = s.config.quality_threshold
        while not (s.episode.records and s.episode.records[-1].quality_threshold == new):
            if s.episode.done:
                s.play()
            time.sleep(0.0005)
        self.effect_at = time.time()

    def wait(self, timeout: float = 120.0) -> Arrival:
        self.join(timeout)
        if self.effect_at is None:
            raise TimeoutError(f"no StepRecord with the new threshold after {timeout} s")
        return self


def keep_playing(session: Session, rng: random.Random) -> None:
    """Play on, then wait a random 0.3-0.8 s so key presses do not lock to the redraw rhythm."""
    if not session.playing:
        session.play()
    time.sleep(rng.uniform(0.3, 0.8))


def slider_latency(session: Session, page, repeats: int, scene_hz: float) -> dict[str, list[float]]:
    """Key presses on the quality-threshold slider while playing at 20 steps/s, with the 3-D view
    redrawn `scene_hz` times a second. Clocks: the page's keydown (`Date.now()`, the same machine
    clock as `time.time()`), the new value in the session config, the first StepRecord carrying it,
    and the start of Playwright's press() (what a user feels: it includes the wait for a busy
    renderer to take the key at all)."""
    from sct_core.config import TUNABLES

    session.view.set_scene_hz(scene_hz)
    # sliders in page order: the timeline, then the knobs tab's
    slider = page.get_by_role("slider").nth(1 + list(TUNABLES).index("quality_threshold"))
    slider.focus()
    session.set_speed(20)
    rng = random.Random(0)
    out: dict[str, list[float]] = {key: [] for key in MEASURES}
    for k in range(repeats):
        keep_playing(session, rng)
        arrival = Arrival(session, session.config.quality_threshold)
        arrival.start()
        pressed = time.time()
        slider.press("ArrowRight" if k % 2 == 0 else "ArrowLeft")
        arrival.wait()
        keydown = page.evaluate("window.__keydown") / 1000.0
        out["roundtrip"].append(arrival.config_at - pressed)
        out["event"].append(arrival.config_at - keydown)
        out["effect"].append(arrival.effect_at - keydown)
    # Our side alone: the slider's server-side callback (what a websocket update triggers) to the
    # first StepRecord with the new value, same playing episode.
    handle = session.view.page.knobs.sliders["quality_threshold"]
    for k in range(repeats):
        keep_playing(session, rng)
        arrival = Arrival(session, session.config.quality_threshold)
        arrival.start()
        t0 = time.time()
        handle.value = round(handle.value + (0.01 if k % 2 == 0 else -0.01), 2)
        out["server"].append(arrival.wait().effect_at - t0)
    session.pause()
    session.wait_idle()
    return out


def eval_loop(session: Session, seconds: float) -> tuple[int, float]:
    """The evaluation's loop on the page's own stack and memory, for comparison: the episode the
    page plays, run by `Episode.run` with no observer (no page, no recording), again and again
    until `seconds` have passed; (steps, time). On the session's worker (the env's EGL thread)."""

    def run() -> tuple[int, float]:
        c, stack = session.choice, session.stack
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            episode = stack.episode(c.task_id, c.init_state, c.seed, protocol=c.protocol)
            episode.run()
            steps += len(episode.records)
        return steps, time.perf_counter() - t0

    return session.worker.call(run)


def commit() -> str:
    import subprocess

    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True).stdout.strip()

    dirty = git("status", "--porcelain", "--untracked-files=no")
    return git("rev-parse", "--short", "HEAD") + (" (working tree with uncommitted changes)" if dirty else "")


def start_to_usable(cfg, prog: str, seconds: float | None) -> tuple[dict[str, float], list[tuple]]:
    """Start the app as `vla-sct app` does (`serve`, then `started`: the warm-up beside the page
    when the memory is empty), attach Chromium, press Step; seconds from the start to each
    milestone. With `seconds`, then play at full speed (Saliency off, on) and run the evaluation
    loop on the same stack, side by side: rows (name, steps, seconds, load)."""
    from headless import open_page

    from app.main import serve, started

    times, rows = {}, []
    t0 = time.perf_counter()
    with serve(cfg) as (session, url):
        times["stack built, page served"] = time.perf_counter() - t0
        if not started(cfg, session, None, prog):
            raise SystemExit("the memory file does not fit")
        warming = getattr(session, "background", None) is not None  # None: before the background warm-up
        session.requests.request_step()  # what the page's Step does, without a browser
        while not session.episode.records:
            time.sleep(0.01)
        times["a Step request has run (no browser)"] = time.perf_counter() - t0
        with open_page(url, ready=None) as page:  # Step waits for a foreground warm-up (before)
            page.get_by_role("button", name="Step", exact=True).wait_for(timeout=900_000)
            times["Step shown in Chromium"] = time.perf_counter() - t0
            before = len(session.episode.records)
            page.get_by_role("button", name="Step", exact=True).click()
            while len(session.episode.records) == before:
                time.sleep(0.01)
            times["usable: a Step pressed in Chromium has run"] = time.perf_counter() - t0
            times["(the warm-up still running then)"] = float(
                getattr(session, "background", None) is not None
            )
            while session.worker.call(lambda: getattr(session, "background", None) is not None):
                time.sleep(0.1)
            if warming:
                times["memory ready (background warm-up swapped in)"] = time.perf_counter() - t0
            if seconds:
                for saliency in (False, True):
                    session.set_saliency(saliency, 0)
                    steps, secs = play_for(session, seconds)
                    name = f"app, Saliency {'on' if saliency else 'off'}"
                    rows.append((name, steps, secs, os.getloadavg()[0]))
                session.set_saliency(False, 0)
                steps, secs = eval_loop(session, seconds)
                rows.append(("evaluation loop (Episode.run, no observers)", steps, secs, os.getloadavg()[0]))
    return times, rows


def learned_policy(policy: str, seconds: float, warmup: int) -> None:
    """Point 13: a first start (empty memory: the warm-up runs beside the page) and a second start
    (the memory cached by the first), each to a usable page with Chromium attached; steps/s at
    full speed with Saliency off / on against the evaluation loop on the same stack."""
    from app.main import AppConfig
    from sct_core.policies.spec import PolicySpec
    from sct_core.stack import RunSpec

    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        run = RunSpec(
            memory=Path(tmp) / "memory.npz",
            record_dir=Path(tmp) / "rec",
            warmup_episodes=warmup,
            policy=PolicySpec(name=policy),
        )
        cfg = AppConfig(run=run, port=0)
        first, rows = start_to_usable(cfg, "vla-sct app", seconds)
        second, _ = start_to_usable(cfg, "vla-sct app", None)
    print(
        f"\n{policy} policy, embedded spatial task 0, all SCT modules, recording on (av1), "
        f"{os.cpu_count()} CPUs, headless Chromium attached, warm-up of {warmup} episodes, "
        f"commit {commit()}\n"
        f"load average at the start: {', '.join(f'{x:.1f}' for x in load_start)}\n"
    )
    print("| from start to | first start (empty memory) | second start (memory cached) |")
    print("|---|---:|---:|")
    for name in first:
        cells = [times.get(name) for times in (first, second)]
        text = ["-" if t is None else ("yes" if t else "no") if name[0] == "(" else f"{t:.1f}" for t in cells]
        print(f"| {name} | {text[0]} | {text[1]} |")
    print("\n| playing at full speed | steps | seconds | steps/s | load (1 min) |")
    print("|---|---:|---:|---:|---:|")
    for name, steps, secs, load in rows:
        print(f"| {name} | {steps} | {secs:.1f} | {steps / secs:.1f} | {load:.1f} |")
    base = rows[-1][1] / rows[-1][2]
    for name, steps, secs, _ in rows[:-1]:
        print(f"| ratio {name} / evaluation loop | | | {steps / secs / base:.2f} | |")
    print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scene-hz", type=float, nargs="+", default=[1.0, 2.0, 10.0])
    parser.add_argument("--policy", default="scripted", help="tinyvla: issue 26 point 13's measurement")
    parser.add_argument(
        "--warmup-episodes", type=int, default=4, help="with --policy tinyvla (the app's default)"
    )
    args = parser.parse_args()
    configure_process()  # before mujoco and numpy's BLAS are imported
    use_repo_paths()
    if args.policy != "scripted":
        learned_policy(args.policy, args.seconds, args.warmup_episodes)
        return
    from headless import open_page

    from app.main import AppConfig, serve
    from sct_core.stack import RunSpec

    default_hz = AppConfig.scene_hz
    with tempfile.TemporaryDirectory() as tmp:
        run = RunSpec(memory=Path(tmp) / "memory.npz", record_dir=Path(tmp) / "rec", warmup_episodes=2)
        cfg = AppConfig(run=run, port=0)
        with serve(cfg) as (session, url):
            session.warm_up()
            rows = []
            steps, secs = play_for(session, args.seconds)
            rows.append(("no browser", steps, secs, os.getloadavg()[0]))
            with open_page(url) as page:
                steps, secs = play_for(session, args.seconds)
                rows.append(("headless Chromium connected", steps, secs, os.getloadavg()[0]))
                page.get_by_role("tab", name="SCT knobs").click(no_wait_after=True, timeout=120_000)
                page.evaluate(KEYDOWN_CLOCK)
                latency, loads = {}, {}
                for hz in args.scene_hz:
                    latency[hz] = slider_latency(session, page, args.repeats, hz)
                    loads[hz] = os.getloadavg()[0]
                session.view.set_scene_hz(default_hz)
    print(
        f"\nembedded spatial task 0, scripted policy, all SCT modules, recording on, {os.cpu_count()} CPUs, "
        f"3-D redraws at {default_hz:g}/s (the default) while measuring steps/s\n"
    )
    print("| client | steps | seconds | steps/s | load (1 min) |")
    print("|---|---:|---:|---:|---:|")
    for name, steps, secs, load in rows:
        print(f"| {name} | {steps} | {secs:.1f} | {steps / secs:.1f} | {load:.1f} |")
    print(f"| ratio (browser / none) | | | {rows[1][1] / rows[1][2] / (rows[0][1] / rows[0][2]):.2f} | |")
    print(
        f"\nslider-to-effect latency while playing at 20 steps/s, median / max over {args.repeats} key "
        "presses, by 3-D redraws per second (target < 0.5 s):\n"
    )
    heads = (f"{hz:g}/s" + (" (default)" if hz == default_hz else "") for hz in latency)
    print("| measure | " + " | ".join(heads) + " |")
    print("|---|" + "---:|" * len(latency))
    for key, name in MEASURES.items():
        cells = (f"{statistics.median(v[key]):.3f} / {max(v[key]):.3f}" for v in latency.values())
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("| load (1 min) after | " + " | ".join(f"{loads[hz]:.1f}" for hz in latency) + " |")
    print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
