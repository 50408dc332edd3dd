"""OpenVLA's conventions on the client side: prompt, LIBERO image preprocessing, gripper mapping.

Shared by the local adapter (`openvla.py`), the remote client (`remote.py`) and the server, so that
an action is produced the same way whether the model runs in-process or behind `POST /act`.
Sources: openvla/openvla `experiments/robot/libero/libero_utils.py` (`resize_image`: JPEG round
trip, lanczos3 antialiased resize), `experiments/robot/openvla_utils.py` (`get_vla_action`: prompt,
optional centre crop of 0.9 area) and `experiments/robot/robot_utils.py` (`normalize_gripper_action`,
`invert_gripper_action`). OpenVLA does these with TensorFlow; we use Pillow (JPEG quality 95 as
`tf.io.encode_jpeg`'s default, LANCZOS, and a bilinear box resize for the crop), so pixels can
differ from TensorFlow's by a few grey levels.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image

from sct_core.envs.base import validate_action
from sct_core.envs.libero_render import openvla_resize  # OpenVLA's resize_image, shared with LiberoEnv

IMAGE_SIZE = 224  # OpenVLA's input resolution
CENTER_CROP_AREA = 0.9  # area fraction of OpenVLA's test-time centre crop
RESIZE_MODES = ("auto", "always", "never")


def openvla_prompt(instruction: str) -> str:
    """OpenVLA's prompt for an instruction (`get_vla_action`, non-v01 checkpoints)."""
    if not isinstance(instruction, str) or not instruction.strip():
        raise ValueError(f"instruction must be a non-empty string, got {instruction!r}")
    return f"In: What action should the robot take to {instruction.lower()}?\nOut:"


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """An RGB uint8 HxWx3 image, or a ValueError naming `name` and what was received."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy uint8 HxWx3 array, got {type(image).__name__}")
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 1:
        raise ValueError(f"{name} must be uint8 HxWx3, got dtype {image.dtype} shape {image.shape}")
    return image


def center_crop(image: np.ndarray, area: float = CENTER_CROP_AREA) -> np.ndarray:
    """Centre crop keeping `area` of the image (side fraction sqrt(area)), resized back to its size.

    OpenVLA's `crop_and_resize` (the dlimp augmentation it trained with) does this with
    `tf.image.crop_and_resize` (bilinear); a bilinear resize of the float crop box matches it.
    """
    if not 0.0 < area <= 1.0:
        raise ValueError(f"area must be in (0, 1], got {area}")
    h, w = image.shape[:2]
    side = math.sqrt(area)
    box = ((1 - side) / 2 * w, (1 - side) / 2 * h, (1 + side) / 2 * w, (1 + side) / 2 * h)
    return np.asarray(Image.fromarray(image).resize((w, h), Image.BILINEAR, box=box))


def preprocess_image(
    image: np.ndarray, crop: bool = False, resize: str = "auto", size: int = IMAGE_SIZE
) -> np.ndarray:
    """OpenVLA's LIBERO eval preprocessing of an upright camera image -> uint8 HxWx3.

    resize: OpenVLA's `resize_image` step (JPEG round trip + lanczos to `size`) "always", "never",
        or "auto": only when the image is not already `size` x `size`. "auto" exists because
        `LiberoEnv` applies that step itself (by default), and it must happen once, not twice.
    crop: then OpenVLA's centre crop of 0.9 area, resized back.
    """
    check_image(image)
    if resize not in RESIZE_MODES:
        raise ValueError(f"resize must be one of {', '.join(RESIZE_MODES)}, got {resize!r}")
    if resize == "always" or (resize == "auto" and image.shape[:2] != (size, size)):
        image = openvla_resize(image, size)
    return center_crop(image) if crop else image


check_action = validate_action  # one 7-vector check for envs, controller and policy adapters


def gripper_to_env(raw_action: np.ndarray) -> np.ndarray:
    """OpenVLA's raw gripper (dataset convention: 0 close, 1 open) -> LIBERO's (-1 open, +1 close).

    `normalize_gripper_action(binarize=True)` maps [0, 1] to [-1, 1] and takes the sign, then
    `invert_gripper_action` flips it. The arm dimensions pass through unchanged.
    """
    a = check_action(raw_action, "raw action").copy()
    a[-1] = -np.sign(2.0 * a[-1] - 1.0)
    return a


def gripper_from_env(action: np.ndarray) -> np.ndarray:
    """Inverse of `gripper_to_env` for a binary env gripper: lets our env-convention policies answer
    in OpenVLA's raw convention, so one client post-processing fits every server."""
    a = check_action(action).copy()
    a[-1] = (1.0 - np.sign(a[-1])) / 2.0
    return a
