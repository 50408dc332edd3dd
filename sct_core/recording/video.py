"""Camera frames as a video stream (`rr.VideoStream`): one encoded sample per control step.

A fixed camera changes little between steps, so a video codec stores a 300-step episode in
about a quarter of the bytes of per-frame JPEGs at the same error (docs/recording.md). Encoding
is low-delay (no B-frames, no look-ahead): every frame comes out as one sample at once, so a
file cut off mid-episode still decodes up to its last sample, and the Rerun viewer needs no
decode timestamps (which `VideoStream` cannot carry).

AV1 (SVT-AV1 through PyAV) is the default because the Rerun viewer decodes it itself (dav1d,
native x86-64 and web); H.264 (x264) needs `ffmpeg` on the PATH of a native viewer.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import cv2
import numpy as np
import rerun as rr


@dataclass(frozen=True)
class VideoCodecSpec:
    encoder: str  # FFmpeg encoder name
    decoder: str  # FFmpeg decoder name (reading back)
    rerun: rr.VideoCodec
    max_crf: int
    default_crf: int  # about the error of JPEG quality 75 on our renders
    options: dict[str, str]  # encoder options besides the CRF


VIDEO_CODECS = {
    # preset 11 of 0-13: ~0.65 ms a 224² frame on one core; lp=1 keeps the encoder on the caller's
    # core (the env renders on the others); pred-struct=1 is SVT-AV1's low-delay structure
    "av1": VideoCodecSpec(
        "libsvtav1",
        "libdav1d",
        rr.VideoCodec.AV1,
        63,
        42,
        {"preset": "11", "svtav1-params": "pred-struct=1:lookahead=0:lp=1"},
    ),
    "h264": VideoCodecSpec(
        "libx264", "h264", rr.VideoCodec.H264, 51, 26, {"preset": "veryfast", "tune": "zerolatency"}
    ),
}


def _av():
    try:
        import av
    except ImportError as exc:  # a core dependency; only a broken install lands here
        raise RuntimeError(
            "video recording needs PyAV: pip install av (or record with image_codec='jpeg')"
        ) from exc
    return av


class VideoEncoder:
    """Encodes the frames of one camera, all of one size, into samples for `rr.VideoStream`."""

    def __init__(
        self, codec: str, width: int, height: int, crf: int, keyframe_interval: int, fps: float
    ) -> None:
        if codec not in VIDEO_CODECS:
            raise ValueError(f"video codec must be one of {', '.join(VIDEO_CODECS)}, got {codec!r}")
        spec = VIDEO_CODECS[codec]
        if codec == "h264" and (width % 2 or height % 2):
            raise ValueError(f"H.264 (yuv420p) needs even image sides, got {width}x{height}: use av1 or jpeg")
        if not 0 <= crf <= spec.max_crf:
            raise ValueError(f"{codec} CRF must be in [0, {spec.max_crf}], got {crf}")
        av = _av()
        self.codec, self.width, self.height = codec, int(width), int(height)
        ctx = av.CodecContext.create(spec.encoder, "w")
        ctx.width, ctx.height, ctx.pix_fmt = self.width, self.height, "yuv420p"
        rate = Fraction(fps).limit_denominator(1000)
        ctx.time_base, ctx.framerate = 1 / rate, rate
        ctx.gop_size = int(keyframe_interval)
        ctx.max_b_frames = 0
        ctx.thread_count = 1
        ctx.options = {**spec.options, "crf": str(int(crf))}
        self._ctx = ctx
        self._frame_type = av.VideoFrame
        self._pts = 0

    def encode(self, image: np.ndarray) -> tuple[bytes, bool]:
        """One upright uint8 RGB (H, W, 3) frame -> (sample bytes, is keyframe)."""
        img = np.ascontiguousarray(image)
        if img.dtype != np.uint8 or img.shape != (self.height, self.width, 3):
            raise ValueError(
                f"frames must be uint8 ({self.height}, {self.width}, 3) like the first,"
                f" got {img.dtype} {img.shape}"
            )
        if self.width % 2 == 0 and self.height % 2 == 0:  # OpenCV's conversion: half swscale's time
            frame = self._frame_type.from_ndarray(cv2.cvtColor(img, cv2.COLOR_RGB2YUV_I420), format="yuv420p")
        else:
            frame = self._frame_type.from_ndarray(img, format="rgb24").reformat(format="yuv420p")
        frame.pts = self._pts
        self._pts += 1
        packets = self._ctx.encode(frame)
        if len(packets) != 1:  # low-delay settings give exactly one packet per frame
            raise RuntimeError(f"{self.codec} encoder returned {len(packets)} packets for one frame")
        return bytes(packets[0]), bool(packets[0].is_keyframe)

    def close(self) -> None:
        """End the stream (the encoder holds no frames back, so nothing is lost)."""
        if self._ctx is not None:
            ctx, self._ctx = self._ctx, None
            ctx.encode(None)

    def __del__(self) -> None:  # a recorder dropped mid-episode: SVT-AV1 complains if not ended
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: nothing left to report to
            pass


def decode_samples(codec: str, samples: list[bytes]) -> list[np.ndarray]:
    """Decode the samples of one stream, in order from its first keyframe, to uint8 RGB frames."""
    if codec not in VIDEO_CODECS:
        raise ValueError(f"unknown video codec {codec!r}")
    av = _av()
    ctx = av.CodecContext.create(VIDEO_CODECS[codec].decoder, "r")
    frames = []
    try:
        for data in samples:
            frames += [f.to_ndarray(format="rgb24") for f in ctx.decode(av.Packet(data))]
        frames += [f.to_ndarray(format="rgb24") for f in ctx.decode(None)]  # frames the decoder held
    except av.FFmpegError as exc:
        raise ValueError(f"{codec} stream does not decode after {len(frames)} frames: {exc}") from exc
    if len(frames) != len(samples):
        raise ValueError(f"{len(samples)} {codec} samples decoded to {len(frames)} frames")
    return frames


def codec_name(value: int) -> str:
    """Our name of a `VideoCodec` value read back from a file."""
    for name, spec in VIDEO_CODECS.items():
        if spec.rerun.value == value:
            return name
    raise ValueError(f"video codec {value:#x} is not one the recorder writes")
