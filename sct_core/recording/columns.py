"""Per-step values buffered in Python and sent to Rerun as one columnar chunk per entity.

One `rr.log` call costs tens of microseconds and a recording has ~30 entities per step, so the
recorder buffers a few steps and sends each entity's rows with one `send_columns` call.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import rerun as rr

from sct_core.recording import entities as E

SCALARS, JPEG, VIDEO, SEGMENT, TRANSFORM, TEXT, CLEAR = (
    "scalars",
    "jpeg",
    "video",
    "segment",
    "transform",
    "text",
    "clear",
)


def _columns(kind: str, rows: list):
    if kind == SCALARS:  # rows: k floats each -> one rr.Scalars batch of k per step
        return rr.Scalars.columns(scalars=np.asarray(rows, dtype=np.float64))
    if kind == JPEG:  # rows: JPEG bytes
        return rr.EncodedImage.columns(blob=rows, media_type=["image/jpeg"] * len(rows))
    if kind == VIDEO:  # rows: encoded sample bytes, one frame each
        # no is_keyframe: rerun wants it sparse (only `true`) and derives it from the samples
        return rr.VideoStream.columns(sample=rows)
    if kind == SEGMENT:  # rows: (2, 3) arrays, one line strip per step
        return rr.LineStrips3D.columns(strips=rows).partition([1] * len(rows))
    if kind == TRANSFORM:  # rows: (translation (3,), quaternion xyzw (4,), frame name), one per body
        # one row per body: the viewer does not resolve a batch of child frames in one row
        translations, quaternions, frames = zip(*rows, strict=True)
        return rr.Transform3D.columns(
            translation=np.asarray(translations), quaternion=np.asarray(quaternions), child_frame=list(frames)
        )
    if kind == TEXT:  # rows: (text, level)
        texts, levels = zip(*rows, strict=True)
        return rr.TextLog.columns(text=list(texts), level=list(levels))
    if kind == CLEAR:
        return rr.Clear.columns(is_recursive=[False] * len(rows))
    raise ValueError(f"unknown column kind {kind!r}")


class ColumnBuffer:
    """Rows waiting to be sent, grouped by (entity, kind), each with its step and sim time."""

    def __init__(self) -> None:
        self._rows: dict[tuple[str, str], tuple[list[int], list[float], list]] = defaultdict(
            lambda: ([], [], [])
        )

    def add(self, entity: str, kind: str, step: int, sim_time: float, value) -> None:
        steps, times, rows = self._rows[(entity, kind)]
        steps.append(step)
        times.append(sim_time)
        rows.append(value)

    def rows(self, entity: str, kind: str) -> list[tuple[int, float, object]]:
        """The buffered (step, sim time, value) rows of one entity and kind."""
        steps, times, values = self._rows.get((entity, kind), ([], [], []))
        return list(zip(steps, times, values, strict=True))

    def __len__(self) -> int:
        return sum(len(steps) for steps, _, _ in self._rows.values())

    def send(self, rec: rr.RecordingStream) -> None:
        """Send every buffered row (one chunk per entity and kind) and empty the buffer."""
        # the reader counts a step by its status row: sent last, a step read back from a file cut
        # off mid-write has all its other rows too
        items = sorted(self._rows.items(), key=lambda item: item[0][0] == E.STATUS)
        for (entity, kind), (steps, times, rows) in items:
            indexes = [rr.TimeColumn(E.STEP, sequence=steps), rr.TimeColumn(E.SIM_TIME, duration=times)]
            rec.send_columns(entity, indexes=indexes, columns=_columns(kind, rows))
        self._rows.clear()
