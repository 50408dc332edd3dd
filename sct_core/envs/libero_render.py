"""Camera images of a LIBERO scene, oriented and sized the way OpenVLA's LIBERO eval feeds a VLA.

We render with our own `mujoco.Renderer` instead of robosuite's render context: the fast settings
(no multisampling, no shadows or reflections) then apply without patching robosuite, and cameras are
rendered only when an observation is built (not during the no-op wait steps).

Orientation: OpenVLA takes robosuite's image buffer and rotates it 180 degrees (`img[::-1, ::-1]`).
robosuite returns the buffer bottom row first, so the result is the camera view mirrored left-right;
`mujoco.Renderer` returns the view itself, hence the single horizontal flip below. It reproduces
robosuite + OpenVLA pixel for pixel (checked in tests/test_libero.py) - what a LIBERO-trained VLA saw
in training, so it is the "upright" image for every consumer.
"""

from __future__ import annotations

import io

import mujoco
import numpy as np
from PIL import Image

from sct_core.envs.rendering import close_renderer, disable_slow_effects

CAMERA_ALIASES = {"agentview": "agentview", "wrist": "robot0_eye_in_hand"}
RENDER_QUALITIES = ("fast", "full")
OPENVLA_RENDER_SIZE = 256  # OpenVLA renders LIBERO at 256 and resizes to the model's 224
OPENVLA_JPEG_QUALITY = 95  # tf.image.encode_jpeg's default, used by OpenVLA's resize_image


def openvla_resize(img: np.ndarray, size: int) -> np.ndarray:
    """OpenVLA's `resize_image`: JPEG round trip, then antialiased Lanczos resize to `size`.

    OpenVLA does this with TensorFlow (`encode_jpeg` / `resize(method="lanczos3", antialias=True)`);
    PIL's LANCZOS filter is the same 3-lobe antialiased kernel, so values agree up to rounding.
    """
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=OPENVLA_JPEG_QUALITY)
    decoded = Image.open(io.BytesIO(buf.getvalue())).convert("RGB")
    return np.asarray(decoded.resize((size, size), Image.LANCZOS), dtype=np.uint8)


class LiberoCameras:
    """Renders named cameras of one MuJoCo model; create once per scene (texture upload is slow)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        image_size: int,
        render_quality: str = "fast",
        openvla_preprocessing: bool = True,
    ):
        if render_quality not in RENDER_QUALITIES:
            raise ValueError(f"render_quality must be one of {RENDER_QUALITIES}, got {render_quality!r}")
        self.image_size = image_size
        self.render_size = OPENVLA_RENDER_SIZE if openvla_preprocessing else image_size
        self._resize = openvla_preprocessing and self.render_size != image_size
        self._fast = render_quality == "fast"
        if self._fast:
            model.vis.quality.offsamples = 0  # read when the GL context is created, so set it first
        self._renderer = mujoco.Renderer(model, self.render_size, self.render_size)
        # what robosuite shows by default: visual meshes (group 1), not collision geoms (group 0)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[0] = 0
        self._option.geomgroup[1] = 1
        self._camera_ids = {
            alias: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            for alias, name in CAMERA_ALIASES.items()
        }

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """Upright uint8 (image_size, image_size, 3) image of `camera` ("agentview" or "wrist")."""
        cam_id = self._camera_ids.get(camera, -1)
        if cam_id < 0:
            raise ValueError(f"unknown LIBERO camera {camera!r}; choose one of {', '.join(CAMERA_ALIASES)}")
        self._renderer.update_scene(data, camera=cam_id, scene_option=self._option)
        if self._fast:  # scene flags are reset by update_scene, so set them after it
            disable_slow_effects(self._renderer)
        img = np.ascontiguousarray(self._renderer.render()[:, ::-1])
        return openvla_resize(img, self.image_size) if self._resize else img

    def close(self) -> None:
        close_renderer(self._renderer)
