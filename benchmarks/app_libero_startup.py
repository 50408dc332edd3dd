"""Start-up of `vla-sct app --env libero`: seconds from a fresh interpreter to a usable page, by phase.

    MUJOCO_GL=egl .venv/bin/python benchmarks/app_libero_startup.py [--suite libero_spatial]
        [--starts 2] [--tree DIR] [--no-browser] [--shots DIR] [--warmup-at-start]

`--starts` app starts one after the other, each in a fresh interpreter, sharing one `--out` folder
and one cache folder (XDG_CACHE_HOME), so the second finds what the first saved (the memory file,
the converted 3-D scene). `--tree` runs the app code of another checkout (e.g. a `git worktree` of
an older commit; its imports come first on the path), this file's measuring stays the same.

For each start, from the interpreter's start: `page served` (what `serve` yields: env, scene,
policy, view built, the first episode open), then with a headless Chromium attached: the GUI panel
shown (its Step button), the 3-D scene drawn (a canvas screenshot with more than 20 % of its
pixels off the page's plain background, the same as the one taken a second before: every mesh has
arrived), and `usable` (a Step pressed in Chromium has run).
Phases are timed by wrapping the functions that do them, each with its wall seconds and the app
process's CPU seconds (all its threads; Chromium's own processes are reported apart), because on a
shared host the wall time grows with the load while the CPU time says what the work costs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
# (label, "module:attribute" to wrap); nested phases are reported on their own, their time not
# subtracted from the enclosing one's.
PHASES = (
    ("build_stack: policy, features, controller", "app.session:build_stack"),
    ("LIBERO scene built (robosuite env)", "sct_core.envs.libero:_Scene.__init__"),
    ("first reset (10 wait steps, first render)", "sct_core.envs.libero:LiberoEnv.reset"),
    ("3-D view built (app.scene_view)", "app.scene_view:SceneView.ensure_model"),
)


class Phases:
    """Wall and process-CPU seconds spent in each wrapped function (first call only)."""

    def __init__(self) -> None:
        self.times: dict[str, tuple[float, float]] = {}

    def wrap(self, label: str, target: str) -> None:
        import importlib

        module_name, attr = target.split(":")
        owner = importlib.import_module(module_name)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part)
        inner = getattr(owner, name)

        def timed(*args, **kwargs):
            if label in self.times:
                return inner(*args, **kwargs)
            w, c = time.perf_counter(), time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                self.times[label] = (time.perf_counter() - w, time.process_time() - c)

        setattr(owner, name, timed)


def chromium_cpu() -> float:
    """CPU seconds of this process's descendants (Playwright's driver, Chromium's processes)."""
    import psutil

    total = 0.0
    for child in psutil.Process().children(recursive=True):
        try:
            t = child.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def scene_drawn(page, threshold: float = 0.2) -> tuple[bool, bytes]:
    """Whether the largest canvas (the 3-D view) has more than `threshold` of its pixels off
    viser's white background (the LIBERO floor and walls fill most of the first view)."""
    import io

    import numpy as np
    from PIL import Image

    box = page.evaluate(
        "() => { const c = [...document.querySelectorAll('canvas')].sort((a, b) =>"
        " b.width * b.height - a.width * a.height)[0]; const r = c.getBoundingClientRect();"
        " return {x: r.x, y: r.y, width: r.width, height: r.height}; }"
    )
    png = page.screenshot(clip=box, animations="disabled")
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    off = (255 - img).sum(axis=2) > 40
    return bool(off.mean() > threshold), png


def child(out: str, suite: str, at_start: bool, browser: bool, shots: str | None, k: int) -> None:
    t0w, t0c = time.perf_counter(), time.process_time()
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
    sys.path.insert(1, str(ROOT / "tests"))  # the headless client; the app tree stays first
    from sct_core.process_env import configure_process

    configure_process()
    from app.main import AppConfig, serve, started
    from sct_core.stack import RunSpec

    marks = {"imports": (time.perf_counter() - t0w, time.process_time() - t0c)}
    phases = Phases()
    for label, target in PHASES:
        phases.wrap(label, target)
    extra = {"warmup_at_start": True} if at_start else {}
    cfg = AppConfig(run=RunSpec(env="libero", suite=suite, warmup_episodes=4), port=0, out=out, **extra)

    def since() -> tuple[float, float]:
        return time.perf_counter() - t0w, time.process_time() - t0c

    with serve(cfg) as (session, url):
        marks["page served"] = since()
        assert started(cfg, session, None, "bench")
        scene = session.view.scene
        info = {
            "conversions": getattr(scene, "conversions", None),
            "cache_hit": getattr(scene, "cache_hit", None),
            "display": repr(getattr(scene, "display_stats", None)),
        }
        if browser:
            from headless import dismiss_notifications, open_page

            with open_page(url, ready="Step") as page:
                marks["GUI panel shown in Chromium"] = since()
                dismiss_notifications(page)
                polls, previous = 0, None
                while True:  # drawn, and the same picture twice in a row: every mesh is in
                    drawn, png = scene_drawn(page)
                    polls += 1
                    if shots and polls == 1:
                        Path(shots, f"start{k}-first-poll.png").write_bytes(png)
                    if (drawn and png == previous) or time.perf_counter() - t0w > 900:
                        break
                    previous = png
                    time.sleep(1.0)
                marks["3-D scene drawn in Chromium"] = since()
                info["scene_polls"] = polls
                if shots:
                    Path(shots, f"start{k}-scene.png").write_bytes(png)
                before = len(session.episode.records)
                page.get_by_role("button", name="Step", exact=True).click()
                while len(session.episode.records) == before:
                    time.sleep(0.02)
                marks["usable: a Step pressed in Chromium has run"] = since()
                info["chromium_cpu_s"] = chromium_cpu()
        session.wait_idle(3000)
        info["memory_images"] = session.memory.num_images(session.stack.task(0).key)
    result = {"marks": marks, "phases": phases.times, **info, "load": os.getloadavg()[0]}
    print("STARTUP " + json.dumps(result))


def run_once(args, out: str, cache: str, k: int) -> dict:
    tree = str(Path(args.tree).resolve())
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), XDG_CACHE_HOME=cache)
    env["PYTHONPATH"] = os.pathsep.join(
        [tree, str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    argv = [sys.executable, str(Path(__file__).resolve()), "--child", out, args.suite]
    argv += ["--warmup-at-start"] * args.warmup_at_start + ["--no-browser"] * args.no_browser
    argv += ["--shots", args.shots] if args.shots else []
    argv += ["--start-index", str(k)]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tree)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("STARTUP ")), None)
    if proc.returncode != 0 or line is None:
        raise SystemExit(f"the app did not start:\n{proc.stderr[-3000:]}")
    return json.loads(line[len("STARTUP ") :])


def table(runs: list[dict]) -> str:
    labels = list(dict.fromkeys(k for r in runs for k in (*r["marks"], *r["phases"])))
    head = " | ".join(f"start {k} wall / CPU (s)" for k in range(1, len(runs) + 1))
    lines = [f"| milestone (from the start) or phase | {head} |", "|---|" + "---:|" * len(runs)]
    for label in labels:
        cells = []
        for r in runs:
            v = r["marks"].get(label) or r["phases"].get(label)
            cells.append(f"{v[0]:.1f} / {v[1]:.1f}" if v else "-")
        kind = "phase: " if label in runs[0]["phases"] else ""
        lines.append(f"| {kind}{label} | " + " | ".join(cells) + " |")
    for key in ("chromium_cpu_s", "scene_polls", "conversions", "cache_hit", "memory_images", "load"):
        lines.append(
            f"| {key} | "
            + " | ".join(
                str(round(r.get(key), 1) if isinstance(r.get(key), float) else r.get(key)) for r in runs
            )
            + " |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--warmup-at-start", action="store_true")
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--tree", default=str(ROOT), help="checkout whose app code runs (default: this one)")
    ap.add_argument("--no-browser", action="store_true", help="stop at the page served")
    ap.add_argument("--shots", default=None, help="folder for each start's canvas screenshot")
    ap.add_argument("--child", nargs=2, metavar=("OUT", "SUITE"), help=argparse.SUPPRESS)
    ap.add_argument("--start-index", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child, args.warmup_at_start, not args.no_browser, args.shots, args.start_index)
        return
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as cache:
        runs = [run_once(args, out, cache, k) for k in range(1, args.starts + 1)]
    flag = " --warmup-at-start" if args.warmup_at_start else ""
    print(
        f"vla-sct app --env libero --suite {args.suite}{flag}; tree {args.tree}; cores {os.cpu_count()}; "
        f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    )
    print(table(runs))
    for k, r in enumerate(runs, 1):
        print(f"start {k}: 3-D view {r['display']}")


if __name__ == "__main__":
    main()
