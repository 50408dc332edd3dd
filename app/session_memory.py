"""The memory half of the app's session: warm-up episodes that fill it (on the worker, or in the
background while the page stays usable: `app.warmup_background`), clearing and reloading it, and
what the page shows of it. Runs on the session's worker like the rest (`app.worker`)."""

from __future__ import annotations

from tqdm import tqdm

from app.warmup_background import BackgroundWarmUp, WarmUpJob
from app.worker import on_worker
from sct_core.memory import ExperienceMemory
from sct_core.stack import load_memory
from sct_core.warmup import run_warmup


class SessionMemory:
    """Mixed into `app.session.Session` (it reads the session's stack, choice, view and memory)."""

    background: BackgroundWarmUp | None = None  # the warm-up running beside the episode, if any

    @on_worker
    def warm_up(self, episodes: int | None = None) -> int:
        """Fill the memory for the current task from bare-policy episodes (`sct_core.warmup`'s
        rule: initial states from the last down, never the chosen one); returns the successes.
        The memory file is written only when an episode succeeded."""
        self.cancel_background_warm_up()  # this one fills the same memory
        n = self.options.warmup_episodes if episodes is None else episodes
        task = self.stack.task(self.choice.task_id)
        bar = tqdm(total=n, desc=f"warm-up {task.key}", unit="episode")

        def progress(done: int, total: int) -> None:
            bar.n = done
            bar.refresh()
            self.view.show_warm_up(done, total, task.key)

        try:
            added, successes, total = run_warmup(
                self.stack,
                task,
                n,
                exclude=(self.choice.init_state,),
                base_seed=self.choice.seed,
                on_episode=progress,
            )
        finally:
            self.view.show_warm_up(n, n, task.key)  # Play / Step back on, even after an error
        bar.close()
        self._take_warm_up(added, successes, total, task.key)
        self.start_episode()  # the env was used by the warm-up: begin the chosen episode again
        return successes

    @on_worker
    def warm_up_in_background(self, episodes: int | None = None) -> None:
        """The warm-up of `warm_up` (same episodes, same memory) in a child process, while the
        page stays usable: steps meanwhile use the memory as it is; when the child is done its
        memory is merged, saved and handed to the controller between two steps, and the log says
        from which step on (a run not stepped yet starts again, so all of it uses the memory)."""
        self.cancel_background_warm_up()
        n = self.options.warmup_episodes if episodes is None else episodes
        c = self.choice
        job = WarmUpJob(
            self.options.spec.replace(suite=c.suite),
            self.stack.controller.config,
            c.task_id,
            n,
            (c.init_state,),
            c.seed,
        )
        key = self.stack.task(c.task_id).key
        self.view.show_background_warm_up(0, n, key)
        handle: list[BackgroundWarmUp] = []

        def on_message(kind: str, *values) -> None:  # a reader thread: hand it to the worker
            self.worker.submit(lambda: self._background_message(handle[0], key, kind, *values))

        handle.append(BackgroundWarmUp(job, on_message))
        self.background = handle[0]

    def cancel_background_warm_up(self) -> None:
        if self.background is not None:
            self.background.cancel()
            self.background = None
            if self.view is not None:
                self.view.show_background_warm_up(1, 1, "")

    def _background_message(self, handle: BackgroundWarmUp, key: str, kind: str, *values) -> None:
        if handle is not self.background:
            return  # cancelled since (another suite or task): its memory is not this one's
        if kind == "progress":
            self.view.show_background_warm_up(*values, key)
            return
        self.background = None
        self.view.show_background_warm_up(1, 1, key)
        if kind == "error":
            self.view.show_error(f"background warm-up: {values[0]}")
            return
        added, successes, total = values
        self._take_warm_up(added, successes, total, key)
        episode = self.episode
        own = getattr(episode, "controller", None)
        if own is not None and own is not self.stack.controller:
            own.set_memory(self.memory)  # a fork has its own controller
        pairs = added.num_steps(key)
        ready = f"memory ready: {pairs} pairs from {successes} of {total} warm-up episodes ({key})"
        if episode is not None and episode.records and not episode.done:
            step = len(episode.records)
            self.view.show_memory_swap(f"{ready}; this run uses it from step {step + 1}")
            return
        if episode is not None and not episode.done and self.replay_of is None:
            self.start_episode()  # not stepped yet: all of the run uses the memory
        self.view.show_warm_up_result(ready)

    def _take_warm_up(self, added, successes: int, total: int, key: str) -> None:
        """Merge a warm-up's memory in, save it when an episode succeeded, hand it to the
        controller and say so (log, Memory tab)."""
        self.memory.merge(added)
        note = f"warm-up: {successes}/{total} bare episodes succeeded"
        if successes:
            self.memory.save(self.memory_path)
            note += "; saved"
        self.view.show_warm_up_result(f"{note} ({key})")
        self.stack.controller.set_memory(self.memory)
        self._show_memory(note)

    @on_worker
    def clear_memory(self) -> None:
        self.memory = ExperienceMemory()
        self.stack.controller.set_memory(self.memory)
        self._show_memory("cleared (the file is kept until the next warm-up)")

    @on_worker
    def reload_memory(self) -> None:
        self.memory, note = load_memory(self.memory_path)
        self.stack.controller.set_memory(self.memory)
        self._show_memory(note)

    def needs_warm_up(self) -> bool:
        return self.memory.num_images(self.stack.task(self.choice.task_id).key) == 0

    def _show_memory(self, note: str) -> None:
        key = self.stack.task(self.choice.task_id).key
        self.view.show_memory(self.memory, key, self.memory_path, note)
