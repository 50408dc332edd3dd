"""`app.recording_thread.RecorderThread`: the page's recorder does its per-step work on a thread of
its own, and nothing about the recording changes: steps in order and all written before the
episode's end, the frames drawn on the caller's (the env's) thread, a failed step raised on the
caller's thread at the next call. Plus a real recording made through it, read back."""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest

from app.recording_thread import RecorderThread


class DrawnFrames(Mapping):
    """Frames that note which thread drew each camera."""

    def __init__(self, cameras):
        self.cameras, self.drawn_on = cameras, {}

    def __getitem__(self, camera):
        self.drawn_on.setdefault(camera, threading.current_thread().name)
        return camera

    def __iter__(self):
        return iter(self.cameras)

    def __len__(self):
        return len(self.cameras)


@dataclass
class SlowRecorder:
    """An `EpisodeRecorder` stand-in whose steps wait for `release`, each noting what it saw."""

    config: SimpleNamespace = field(default_factory=lambda: SimpleNamespace(cameras=()))
    calls: list = field(default_factory=list)
    fail_at: int | None = None
    path: str = "episode.rrd"
    release: threading.Event = field(default_factory=threading.Event)

    def on_episode_start(self, meta):
        self.calls.append(("start", threading.current_thread().name))

    def on_step(self, record):
        self.release.wait(timeout=30)
        if record.step == self.fail_at:
            raise RuntimeError(f"cannot record step {record.step}")
        record.images["agentview"]
        self.calls.append(("step", record.step, threading.current_thread().name))

    def on_episode_end(self, result):
        self.calls.append(("end", threading.current_thread().name))

    def close(self, drop_empty=False):
        self.calls.append(("close", drop_empty))


def meta():
    return SimpleNamespace(scene=SimpleNamespace(camera_names=("agentview", "wrist")))


def record(step):
    return SimpleNamespace(step=step, images=DrawnFrames(("agentview", "wrist")))


def test_steps_run_on_its_thread_in_order_and_are_all_written_before_the_end():
    inner = SlowRecorder()
    wrapped = RecorderThread(inner)
    here = threading.current_thread().name
    wrapped.on_episode_start(meta())
    records = [record(k) for k in range(20)]
    for r in records:  # returns while the recorder is still held at the first step
        wrapped.on_step(r)
    assert [c[0] for c in inner.calls] == ["start"]
    inner.release.set()
    wrapped.on_episode_end(None)
    steps = [c for c in inner.calls if c[0] == "step"]
    assert [c[1] for c in steps] == list(range(20)) and inner.calls[-1] == ("end", here)
    assert {c[2] for c in steps} == {"vla-sct-recorder"} and inner.calls[0] == ("start", here)
    # the recorded camera was drawn on the caller's thread, the one it does not record was not drawn
    assert all(r.images.drawn_on == {"agentview": here} for r in records)
    assert wrapped.path == "episode.rrd"
    wrapped.close(drop_empty=True)
    assert inner.calls[-1] == ("close", True)


def test_a_step_that_fails_to_record_raises_on_the_callers_thread():
    inner = SlowRecorder(fail_at=2)
    inner.release.set()
    wrapped = RecorderThread(inner)
    wrapped.on_episode_start(meta())
    for k in range(4):
        wrapped.on_step(record(k))
    with pytest.raises(RuntimeError, match="cannot record step 2"):
        wrapped.on_episode_end(None)
    assert [c[1] for c in inner.calls if c[0] == "step"] == [0, 1]  # nothing after the failure


def test_a_real_recording_through_the_thread_has_every_step(tmp_path):
    from sct_core.recording import EpisodeRecorder
    from sct_core.recording.reader import read_recording
    from sct_core.stack import RunSpec, build_stack

    with build_stack(RunSpec(record="none", max_steps=12)) as stack:
        wrapped = RecorderThread(EpisodeRecorder(directory=tmp_path, mode="all", image_codec="jpeg"))
        result = stack.episode(0, 0, 0, observers=(wrapped,)).run()
        wrapped.close()
    recording = read_recording(wrapped.recorder.path)
    assert result.steps == 12 and recording.truncation is None and recording.num_steps == 12
    assert sorted(recording.camera_frames("agentview")) == list(range(12))  # a frame at every step
