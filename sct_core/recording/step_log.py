"""What one `StepRecord` becomes in a recording: scalars, images, path segments, events."""

from __future__ import annotations

import math

import cv2
import numpy as np
import rerun as rr

from sct_core.recording import entities as E
from sct_core.records import StepRecord


def encode_jpeg(image: np.ndarray, quality: int) -> rr.EncodedImage:
    """JPEG-encode an upright uint8 RGB (H, W, 3) or grey (H, W) image."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"image must be uint8 (H, W, 3) RGB or (H, W) grey, got {img.dtype} {img.shape}")
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img  # OpenCV encodes BGR
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for an image of shape {img.shape}")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")


def step_scalars(record: StepRecord) -> dict[str, list[float]]:
    """The per-step series, in the order of `entities.SERIES`; NaN where a value does not exist
    yet (scores before the window is full, termination before it runs)."""
    nan = math.nan
    s, lw, term = record.scores, record.lwme, record.termination
    out = {
        f"actions/{name}": [float(record.original_action[i]), float(record.final_action[i])]
        for i, name in enumerate(E.ACTION_NAMES)
    }
    out[E.SCORES_TRAJECTORY] = [s.efficiency, s.stability, s.smoothness] if s else [nan] * 3
    out[E.SCORES_QUALITY] = [s.quality if s else nan, record.quality_threshold]
    out[E.LWME] = [lw.n_eff, float(lw.supported)] if lw else [nan, nan]
    out[E.TERMINATION] = [term.best_score, term.threshold] if term else [nan, nan]
    out[E.STATUS] = [
        float(record.gate_open),
        float(record.perturbed),
        float(record.stop),
        float(record.goal_holds),
    ]
    return {k: [float(v) for v in vals] for k, vals in out.items()}


def event_level(text: str) -> str:
    """TextLog level of an event: errors stand out, decisions are warnings, the rest info."""
    t = text.lower()
    if "error" in t:
        return "ERROR"
    if t.startswith(("stop", "goal")):
        return "WARN"
    return "INFO"


class StepLogger:
    """Logs `StepRecord`s to one recording; remembers what it needs between steps (the previous
    path points, which success image is shown)."""

    def __init__(self, rec: rr.RecordingStream, jpeg_quality: int) -> None:
        self.rec = rec
        self.jpeg_quality = jpeg_quality
        self._prev: dict[str, np.ndarray] = {}
        self._nearest_index: int | None = None

    def log_series_names(self) -> None:
        """Name every series once (static), so plots show `original`/`final` etc."""
        for entity, names in E.SERIES.items():
            self.rec.log(entity, rr.SeriesLines(names=list(names)), static=True)
        for entity, color in E.PATH_COLORS.items():
            self.rec.log(entity, rr.LineStrips3D.from_fields(colors=[color], radii=[0.002]), static=True)

    def log(self, record: StepRecord) -> None:
        rec = self.rec
        rec.set_time(E.STEP, sequence=record.step)
        rec.set_time(E.SIM_TIME, duration=record.sim_time)
        for entity, values in step_scalars(record).items():
            rec.log(entity, rr.Scalars(values))
        for name, image in record.images.items():
            rec.log(E.camera_entity(name), encode_jpeg(image, self.jpeg_quality))
        self._log_path(E.PATH_EXECUTED, record.eef_pos)
        self._log_path(E.PATH_BARE, record.bare_eef_pos)
        self._log_nearest(record)
        for text in record.events:
            rec.log(E.EVENTS, rr.TextLog(text, level=event_level(text)))

    def _log_path(self, entity: str, point: np.ndarray) -> None:
        """One segment from the previous point (the view's time range draws the whole path)."""
        p = np.asarray(point, dtype=np.float32).reshape(3)
        prev = self._prev.get(entity, p)
        self.rec.log(entity, rr.LineStrips3D([np.stack([prev, p])]))
        self._prev[entity] = p

    def _log_nearest(self, record: StepRecord) -> None:
        """The best-matching success image, logged only when the match changes."""
        term = record.termination
        index = term.best_index if term is not None and term.top_images and term.best_index >= 0 else None
        if index == self._nearest_index:
            return
        if index is None:
            self.rec.log(E.NEAREST_SUCCESS, rr.Clear(recursive=False))
        else:
            self.rec.log(E.NEAREST_SUCCESS, encode_jpeg(term.top_images[0], self.jpeg_quality))
        self._nearest_index = index
