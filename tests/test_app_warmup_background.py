"""The app's start-up warm-up runs beside the page (`app.warmup_background`, issue 26 point 13):
the page steps while it runs, the memory it brings is the foreground warm-up's, and the step after
the swap uses it, with the log saying from which step on. Real embedded env, scripted policy, a
real spawned process."""

from __future__ import annotations

import time

import numpy as np

from app.main import AppConfig, serve, started
from sct_core.stack import RunSpec
from sct_core.warmup import run_warmup


def wait_for(condition, timeout: float = 180.0) -> None:
    t0 = time.monotonic()
    while not condition():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"not done after {timeout} s")
        time.sleep(0.1)


def test_the_page_steps_during_the_background_warm_up_and_the_next_step_uses_its_memory(tmp_path):
    run = RunSpec(memory=tmp_path / "memory.npz", record="none", warmup_episodes=2)
    cfg = AppConfig(run=run, port=0)
    with serve(cfg) as (app, _):
        key = app.stack.task(0).key
        assert started(cfg, app, None, "vla-sct app")  # the app's own start: the warm-up goes beside
        badge = app.view.page.state.content
        assert "in the background: episode 1/2" in badge and app.view.page.episode.transport.visible

        def step_while_warming():
            record = app.step()
            return record, app.background is not None, app.memory.num_images(key)

        for _ in range(3):  # on the worker: nothing can swap the memory in during the step
            record, warming, images = app.worker.call(step_while_warming)
            assert record is not None and warming and images == 0
            assert record.termination.best_index == -1  # module C had no success image to match
            caption = app.view.page.images.caption.content
            assert "yet (the warm-up runs in the background)" in caption and "press Warm up" not in caption
        wait_for(lambda: app.worker.call(lambda: app.background is None))
        progress = [line.text for line in app.view.log if line.text.startswith("background warm-up")]
        assert len(progress) == len(set(progress))  # each episode's count once

        assert app.memory.num_images(key) == 2 and app.memory_path.exists()  # saved for the next start
        assert app.stack.controller.memory is app.memory
        ready = [line.text for line in app.view.log if line.text.startswith("memory ready")]
        pairs = app.memory.num_steps(key)
        assert ready == [
            f"memory ready: {pairs} pairs from 2 of 2 warm-up episodes ({key}); this run uses it from step 4"
        ]
        assert "in the background" not in app.view.page.state.content
        record = app.step()
        assert record.step == 3 and record.termination.best_index >= 0  # it matched a success image

        # the child's memory is the foreground warm-up's (same episodes on this process's stack)
        def foreground():
            return run_warmup(app.stack, app.stack.task(0), 2, exclude=(0,), base_seed=0)

        added, successes, total = app.worker.call(foreground)
        assert (successes, total) == (2, 2)
        np.testing.assert_array_equal(added.features(key), app.memory.features(key))
        np.testing.assert_array_equal(added.actions(key), app.memory.actions(key))
        np.testing.assert_array_equal(added.success_images(key), app.memory.success_images(key))


def test_a_run_not_stepped_yet_starts_again_with_the_memory(tmp_path):
    run = RunSpec(memory=tmp_path / "memory.npz", record="none", warmup_episodes=1)
    cfg = AppConfig(run=run, port=0)
    with serve(cfg) as (app, _):
        key = app.stack.task(0).key
        before = app.episode
        assert started(cfg, app, None, "vla-sct app")
        wait_for(lambda: app.worker.call(lambda: app.background is None))
        assert app.episode is not before and not app.episode.records  # a fresh run, paused at step 0
        assert any(line.text.startswith("memory ready: ") and line.step == 0 for line in app.view.log)
        record = app.step()
        assert app.memory.num_images(key) == 1 and record.termination.best_index >= 0


def test_another_task_chosen_during_the_warm_up_gets_its_own_and_the_first_never_arrives(tmp_path):
    run = RunSpec(memory=tmp_path / "memory.npz", record="none", warmup_episodes=1)
    cfg = AppConfig(run=run, port=0)
    with serve(cfg) as (app, _):
        first, second = app.stack.task(0).key, app.stack.task(1).key
        assert started(cfg, app, None, "vla-sct app")
        app.choose(task_id=1)  # while task 0's warm-up runs: it is cancelled, task 1's starts
        assert f"warming up {second} in the background" in app.view.page.state.content
        wait_for(lambda: app.worker.call(lambda: app.background is None))
        time.sleep(1.0)  # a late message of the cancelled child would be handed over by now
        app.wait_idle()
        ready = [line.text for line in app.view.log if line.text.startswith("memory ready")]
        assert len(ready) == 1 and ready[0].endswith(f"({second})")
        assert app.memory.num_steps(first) == 0 and app.memory.num_images(first) == 0
