"""The three jobs of docs/app.md's walkthrough, end to end in real headless Chromium (Playwright,
/usr/bin/chromium), each checked against what the session or the recording holds, and each
leaving the docs' picture when VLA_SCT_DOC_SHOTS=docs is set:

1. step an episode (`vla-sct app`): Step advances the counter with the session, Play runs it to
   its stop, the log gives the stop's reason (app.png);
2. tune a threshold by slider (`vla-sct app --tune-from DIR`): a τ typed into the Tune tab's
   slider reaches the session, the SCT knobs tab and the Tune tab's line (app-tune.png);
3. replay a run in Rerun (`vla-sct replay FILE --web`): the real command serves Rerun's web viewer
   for the episode the page just recorded, and headless Chromium draws it (app-rerun.png). Only
   with VLA_SCT_DOC_SHOTS set: software WebGL takes minutes to draw the viewer here; the command's
   start and stop are tests/test_app_replay_web.py's."""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("playwright")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("needs /usr/bin/chromium (apt-get install chromium)", allow_module_level=True)

from headless import dismiss_notifications, open_page, wait_for  # noqa: E402
from PIL import Image  # noqa: E402
from playwright.sync_api import expect  # noqa: E402
from test_app_replay_web import free_port_pair  # noqa: E402
from test_compare_browser import (  # noqa: E402
    SLOW_MS,
    field,
    folder,  # noqa: F401 - a real ablation eval run with traces (the Tune tab's batch)
    save_small,
)

from app.main import AppConfig, serve  # noqa: E402
from sct_core.config import TUNABLES  # noqa: E402
from sct_core.stack import RunSpec  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SHOTS = os.environ.get("VLA_SCT_DOC_SHOTS")
# Rerun's viewer draws with WebGPU/WebGL2: software rendering needs SwiftShader allowed explicitly.
RERUN_ARGS = ("--enable-unsafe-swiftshader", "--use-angle=swiftshader")


@pytest.fixture(scope="module")
def app(folder, tmp_path_factory):  # noqa: F811
    tmp = tmp_path_factory.mktemp("walkthrough")
    run = RunSpec(memory=tmp / "memory.npz", record_dir=tmp / "rec", warmup_episodes=2)
    cfg = AppConfig(run=run, port=0, init_state=1, tune_from=folder).replace(protocol="self-stop")
    with serve(cfg) as (session, url):
        session.warm_up()  # the memory C compares with
        yield session, url, run.record_dir


def shot(page, name: str) -> None:
    if SHOTS:
        page.wait_for_timeout(2000)
        save_small(page, str(Path(SHOTS) / name))


def test_step_an_episode_then_tune_tau_by_slider(app):
    session, url, _ = app
    with open_page(url, width=1400, height=1200) as page:
        dismiss_notifications(page)
        counter = page.get_by_label("Step", exact=True)
        expect(counter).to_have_value("0", timeout=SLOW_MS)
        for n in (1, 2):
            page.get_by_role("button", name="Step", exact=True).click()
            expect(counter).to_have_value(str(n), timeout=SLOW_MS)
        session.wait_idle()
        assert len(session.episode.records) == 2
        page.get_by_role("button", name="Play", exact=True).click()
        wait_for(lambda: session.episode.done, timeout=300, what="the episode to end")
        session.wait_idle()
        result = session.episode.result
        assert result.self_stopped, "init state 1 with self-stop stopped in earlier runs: changed?"
        expect(page.get_by_text("stop issued (S_max", exact=False).first).to_be_visible(timeout=SLOW_MS)
        stop = next(r for r in session.episode.records if r.stop)
        s_max = stop.termination.best_score
        expect(page.get_by_text(f"stop issued (S_max {s_max:.4f}", exact=False).first).to_be_visible()
        expect(page.get_by_text("finished: self-stopped", exact=False).first).to_be_visible(timeout=SLOW_MS)
        page.get_by_text("Scores and thresholds").wait_for(timeout=SLOW_MS)
        shot(page, "app.png")

        # tune: a tau typed into the Tune tab's slider is the session's tau, shown in both tabs
        page.get_by_role("tab", name="Tune").click()
        tau = field(page, "termination tau (same as in SCT knobs)")
        tau.fill("0.95")
        tau.press("Enter")
        wait_for(lambda: abs(session.config.tau - 0.95) < 1e-9, timeout=120, what="tau to reach the session")
        expect(
            page.get_by_text(re.compile(r"^at tau 0\.950 \(min steps \d+\) over \d+ episodes"))
        ).to_be_visible(timeout=SLOW_MS)
        # where tau 0.95 would have stopped this run, counted here from its records (persistence 1)
        cfg = session.config
        records = session.view.records
        at = next(
            t
            for t, r in enumerate(records)
            if r.termination is not None
            and r.termination.best_score > 0.95
            and t >= cfg.min_steps_before_stop
        )
        line = (
            f"with tau 0.950 and min steps {cfg.min_steps_before_stop} this run would stop at step {at + 1}"
        )
        expect(page.get_by_text(line, exact=False)).to_be_visible(timeout=SLOW_MS)
        shot(page, "app-tune.png")
        page.get_by_role("tab", name="SCT knobs").click()  # the same tau, on the knobs tab's slider
        knob = page.get_by_role("slider").nth(1 + list(TUNABLES).index("tau"))
        expect(knob).to_have_attribute("aria-valuenow", "0.95", timeout=SLOW_MS)
        session.set_param("tau", 0.98)


def red_in_the_plots(page) -> int:
    """Pixels of the S_max and gate reds in the right third of the viewer, where its score plots
    are: none until the recording's series have streamed in (the layout alone comes first)."""
    img = np.asarray(Image.open(io.BytesIO(page.screenshot(timeout=SLOW_MS))).convert("RGB"), dtype=np.int16)
    plots = img[40:, int(img.shape[1] * 0.6) :]
    r, g, b = plots[..., 0], plots[..., 1], plots[..., 2]
    return int(((r > 180) & (g < 90) & (b < 90)).sum())


@pytest.mark.skipif(
    not SHOTS,
    reason="draws Rerun's web viewer under software WebGL (minutes, unbounded on a loaded host): only "
    "when refreshing docs/app-rerun.png (VLA_SCT_DOC_SHOTS=docs); the command itself is tested in "
    "tests/test_app_replay_web.py",
)
def test_replay_the_recorded_episode_in_rerun_web(app):
    _session, _url, recordings = app
    files = sorted(Path(recordings).glob("**/*.rrd"), key=lambda p: p.stat().st_mtime)
    assert files, "the page recorded no episode"
    port = free_port_pair()
    vla_sct = str(Path(sys.executable).with_name("vla-sct"))  # the command a user runs
    cmd = [vla_sct, "replay", str(files[-1]), "--web", "--web-port", str(port)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        line = proc.stdout.readline()
        found = re.search(r"open (http://\S+)", line)
        assert found, f"replay --web printed {line!r}"
        with open_page(found.group(1), width=1400, height=900, ready=None, extra_args=RERUN_ARGS) as page:
            # software WebGL on a loaded 2-core machine: minutes until the series are drawn
            wait_for(lambda: red_in_the_plots(page) > 200, timeout=600, what="the recording's plots")
            page.wait_for_timeout(20_000)  # more of it (the AV1 camera video can take longer still)
            shot(page, "app-rerun.png")
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=60)
