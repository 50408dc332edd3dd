"""The video encoder behind camera recording: one sample per frame, keyframes where asked,
decodable from any keyframe (how the viewer seeks), and clear errors on bad input."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sct_core.envs.rendering import close_renderer
from sct_core.recording.video import VIDEO_CODECS, VideoEncoder, codec_name, decode_samples

XML = """
<mujoco><worldbody>
  <light pos="0 0 2"/>
  <geom type="plane" size="1 1 .1" rgba=".8 .8 .8 1"/>
  <body name="ball" mocap="true" pos="0 0 .1"><geom type="sphere" size=".08" rgba="1 .2 .1 1"/></body>
  <camera name="top" pos="0 0 1.2"/>
</worldbody></mujoco>
"""


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    """30 real renders of a ball moving across a plane (96 x 128)."""
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, 96, 128)
    out = []
    try:
        for i in range(30):
            data.mocap_pos[0] = [0.3 * np.cos(0.2 * i), 0.2 * np.sin(0.2 * i), 0.1]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="top")
            out.append(renderer.render().copy())
    finally:
        close_renderer(renderer)
    return out


def encode_all(codec: str, frames, keyframe_interval: int = 10, crf: int = 30):
    encoder = VideoEncoder(codec, 128, 96, crf, keyframe_interval, fps=20.0)
    try:
        return [encoder.encode(f) for f in frames]
    finally:
        encoder.close()


@pytest.mark.parametrize("codec", sorted(VIDEO_CODECS))
def test_one_sample_per_frame_and_keyframes_where_asked(frames, codec):
    samples = encode_all(codec, frames, keyframe_interval=10)
    assert len(samples) == len(frames)
    assert [k for _, k in samples] == [i % 10 == 0 for i in range(len(frames))]
    decoded = decode_samples(codec, [s for s, _ in samples])
    errors = [np.abs(d.astype(int) - f.astype(int)).mean() for d, f in zip(decoded, frames, strict=True)]
    assert max(errors) < 4.0
    # the moving ball makes consecutive frames differ; a decoder that repeated frames would fail
    assert np.abs(decoded[0].astype(int) - decoded[15].astype(int)).mean() > 1.0


@pytest.mark.parametrize("codec", sorted(VIDEO_CODECS))
def test_decodes_from_a_later_keyframe(frames, codec):
    samples = [s for s, _ in encode_all(codec, frames, keyframe_interval=10)]
    tail = decode_samples(codec, samples[20:])  # what a viewer seeking to step 20+ decodes
    for got, want in zip(tail, frames[20:], strict=True):
        assert np.abs(got.astype(int) - want.astype(int)).mean() < 4.0


def test_a_lower_crf_keeps_more_detail(frames):
    def error_and_size(crf):
        samples = [s for s, _ in encode_all("av1", frames, crf=crf)]
        decoded = decode_samples("av1", samples)
        err = np.mean(
            [np.abs(d.astype(int) - f.astype(int)).mean() for d, f in zip(decoded, frames, strict=True)]
        )
        return err, sum(map(len, samples))

    (fine_err, fine_size), (coarse_err, coarse_size) = error_and_size(10), error_and_size(55)
    assert fine_err < coarse_err and fine_size > coarse_size


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="codec"):
        VideoEncoder("mpeg2", 64, 48, 30, 10, 20.0)
    with pytest.raises(ValueError, match="CRF"):
        VideoEncoder("av1", 64, 48, 64, 10, 20.0)
    with pytest.raises(ValueError, match="even"):
        VideoEncoder("h264", 63, 48, 23, 10, 20.0)
    encoder = VideoEncoder("av1", 64, 48, 30, 10, 20.0)
    try:
        with pytest.raises(ValueError, match="like the first"):
            encoder.encode(np.zeros((48, 32, 3), np.uint8))
        with pytest.raises(ValueError, match="uint8"):
            encoder.encode(np.zeros((48, 64, 3), np.float32))
    finally:
        encoder.close()
    with pytest.raises(ValueError, match="does not decode"):
        decode_samples("av1", [b"not a video sample"])
    with pytest.raises(ValueError, match="not one the recorder writes"):
        codec_name(1234)
