"""The page's Rerun recorder, its per-step work on a thread of its own (issue 26 point 13): the
video encoding and logging of each step (`EpisodeRecorder.on_step`, ~5 ms a step on this 2-core
host) then run beside the session's loop instead of in it, on the other core.

The recording is the same: steps reach the recorder in order, and an episode's start and end
(which create and finish its file) run on the caller's thread once every earlier step is written,
so the file exists and is complete when the page names it. The frames a step records are drawn on
the caller's thread first (the env's EGL context is bound to it; a frame read later, on the
recorder's thread, is then one already drawn). A step that fails to record raises at the next
call, where the runner ends the episode as "error" as it would have at the step itself.
"""

from __future__ import annotations

import queue
import threading

from sct_core.recording.recorder import default_cameras
from sct_core.records import EpisodeMeta, EpisodeResult, StepRecord


class RecorderThread:
    """Wraps an `EpisodeRecorder` (an `EpisodeObserver`); everything else is forwarded to it
    after the steps queued so far are written."""

    def __init__(self, recorder) -> None:
        self.recorder = recorder
        self._cameras: tuple[str, ...] = ()
        self._steps: queue.Queue[StepRecord | None] = queue.Queue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="vla-sct-recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (record := self._steps.get()) is not None:
            try:
                if self._error is None:
                    self.recorder.on_step(record)
            except BaseException as exc:  # noqa: BLE001 - raised on the caller's thread (`drain`)
                self._error = exc
            finally:
                self._steps.task_done()
        self._steps.task_done()

    def drain(self) -> None:
        """Wait until every queued step is written; raise what failed meanwhile."""
        self._steps.join()
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    # -- EpisodeObserver ------------------------------------------------------------------------
    def on_episode_start(self, meta: EpisodeMeta) -> None:
        self.drain()
        cameras = self.recorder.config.cameras
        if not cameras and meta.scene is not None:
            cameras = default_cameras(tuple(meta.scene.camera_names))
        self._cameras = tuple(cameras or ())
        self.recorder.on_episode_start(meta)

    def on_step(self, record: StepRecord) -> None:
        if self._error is not None:
            self.drain()
        for camera in self._cameras:  # drawn here, on the env's thread
            if camera in record.images:
                record.images[camera]
        self._steps.put(record)

    def on_episode_end(self, result: EpisodeResult) -> None:
        self.drain()
        self.recorder.on_episode_end(result)

    # -- the rest of the recorder ----------------------------------------------------------------
    def close(self, drop_empty: bool = False) -> None:
        try:
            self.drain()
        finally:
            self.recorder.close(drop_empty=drop_empty)
            self._steps.put(None)
            self._thread.join(timeout=10)

    def __getattr__(self, name: str):  # path, config, ...: as the recorder has them now
        if name == "recorder":
            raise AttributeError(name)
        self.drain()
        return getattr(self.recorder, name)
