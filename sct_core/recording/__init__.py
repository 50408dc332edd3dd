"""Rerun recording of every episode (one `.rrd` per episode) and reading it back."""

from sct_core.recording.reader import Recording, decode_jpeg, read_recording
from sct_core.recording.recorder import RECORD_MODES, EpisodeRecorder, RecorderConfig

__all__ = ["RECORD_MODES", "EpisodeRecorder", "RecorderConfig", "Recording", "decode_jpeg", "read_recording"]
