"""Camera image next to the top-3 nearest success memories (paper Sec. 2.3) with their scores.

All four go into one composite picture (camera on the left, a 2x2 grid on the right: three
memories and a tile with S_max against τ) so the narrow side panel shows them at a glance and the
browser decodes one image per step instead of four.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import viser

from sct_core.records import TerminationDiagnostics

TOP_K = 3
SIDE = 224  # camera tile; memory tiles are half of it
TILE = SIDE // 2
EMPTY = 225  # light grey where there is nothing to show


def fit(image: np.ndarray, size: int) -> np.ndarray:
    """Any HxW(x3) uint8 image -> size x size x 3 (area resize; grayscale repeated)."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = np.ascontiguousarray(img[:, :, :3]).astype(np.uint8)
    if img.shape[:2] != (size, size):
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return img


def _caption(tile: np.ndarray, text: str, color=(255, 255, 255)) -> None:
    """White text on a dark strip at the bottom of a tile (in place)."""
    h = tile.shape[0]
    tile[h - 16 :, :] = (tile[h - 16 :, :] * 0.35).astype(np.uint8)
    cv2.putText(tile, text, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.36, color, 1, cv2.LINE_AA)


def not_checked(module_c: bool, min_steps: int) -> tuple[str, str]:
    """Why a step has no termination check: (short text for the picture, sentence)."""
    if not module_c:
        return "C is off", "module C (termination) is off"
    first = min_steps + 1
    return f"from step {first}", f"S_max is checked from step {first} (min steps before stop {min_steps})"


NO_IMAGE = "no success image for this task (press Warm up on the Memory tab)"
NO_IMAGE_YET = "no success image for this task yet (the warm-up runs in the background)"


def composite(
    camera: np.ndarray | None, diag: TerminationDiagnostics | None, reason: str = "not checking"
) -> np.ndarray:
    """The 448x224 picture: camera | (#1 #2 / #3 S_max-vs-τ); `reason` says why there is no
    check when `diag` is None."""
    out = np.full((SIDE, 2 * SIDE, 3), EMPTY, np.uint8)
    if camera is not None:
        out[:, :SIDE] = fit(camera, SIDE)
    top = tuple(diag.top) if diag is not None else ()
    images = tuple(diag.top_images) if diag is not None else ()
    for k in range(TOP_K):
        r, c = divmod(k, 2)
        tile = out[r * TILE : (r + 1) * TILE, SIDE + c * TILE : SIDE + (c + 1) * TILE]
        if k < len(top) and k < len(images):
            tile[:] = fit(images[k], TILE)
            _caption(tile, f"#{k + 1} S={float(top[k][1]):.3f}")
        else:
            _caption(tile, f"#{k + 1} none")
    info = out[TILE:, SIDE + TILE :]
    info[:] = 250
    if diag is None:
        lines = ["no check:", reason]
    elif not np.isfinite(diag.best_score):
        lines = ["no success", "image for", "this task"]
    else:
        stop = diag.best_score > diag.threshold
        lines = [f"S_max {float(diag.best_score):.4f}", f"tau   {float(diag.threshold):.4f}"]
        lines.append("-> stop" if stop else "-> go on")
    for i, line in enumerate(lines):
        cv2.putText(
            info, line, (6, 30 + 24 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (40, 40, 40), 1, cv2.LINE_AA
        )
    return out


def match_lines(
    diag: TerminationDiagnostics | None, reason: str = "no check at this step", no_image: str = NO_IMAGE
) -> str:
    """Markdown list of the matches with exact scores (the picture shows rounded ones); `reason`
    says why there is no check when `diag` is None, `no_image` why there is nothing to match."""
    if diag is None:
        return f"Nearest success memories: {reason}."
    if not diag.top or not np.isfinite(diag.best_score):
        return f"Nearest success memories: {no_image}."
    rows = [
        f"#{k + 1} memory {int(i)}: S = {float(s):.4f} ({'above' if s > diag.threshold else 'below'} τ)"
        for k, (i, s) in enumerate(diag.top)
    ]
    return "Nearest success memories:  \n" + "  \n".join(rows)


def human_view(image: np.ndarray | None, view: str) -> np.ndarray | None:
    """The camera's own view (as a person standing there sees it) of a policy frame whose
    orientation is `view` (`SceneInfo.image_view`: "camera" or "mirrored")."""
    if image is None or view != "mirrored":
        return image
    return np.ascontiguousarray(np.asarray(image)[:, ::-1])


POLICY_LABEL = "policy's input ({camera}): mirrored left-right, OpenVLA's LIBERO frame"


class ImagesView:
    def __init__(self, server: viser.ViserServer, camera: str = "agentview"):
        self.camera = camera
        self.view = "camera"
        self.no_image = NO_IMAGE  # NO_IMAGE_YET while a background warm-up fills the memory
        self._label = f"camera ({camera}) · top-3 success memories"
        self.image = server.gui.add_image(composite(None, None), label=self._label, format="jpeg")
        # shown when the policy's frames are not the camera's own view (LIBERO): the policy's
        # input as it is, while the picture above shows the scene as a person sees it
        self.policy = server.gui.add_image(
            np.full((TILE, TILE, 3), EMPTY, np.uint8),
            label=POLICY_LABEL.format(camera=camera),
            format="jpeg",
            visible=False,
        )
        self.caption = server.gui.add_markdown(match_lines(None))
        self._camera_frame: np.ndarray | None = None
        self._last: tuple = (None, ("not checking", "no check at this step"))

    def set_view(self, view: str) -> None:
        """How the env's frames are oriented (`SceneInfo.image_view`); "mirrored" frames are
        shown flipped back to the camera's view, with the policy's own frame beside them."""
        if view == self.view:
            return
        self.view = view
        mirrored = view == "mirrored"
        self.image.label = (
            f"camera ({self.camera}) as a person sees it · top-3 success memories"
            if mirrored
            else self._label
        )
        self.policy.visible = mirrored

    def _composite(self, frame, diag, reason: str) -> np.ndarray:
        if self.view == "mirrored" and frame is not None:
            self.policy.image = fit(frame, TILE)
        if diag is not None and self.view == "mirrored":
            diag = dataclasses.replace(
                diag, top_images=tuple(human_view(i, self.view) for i in diag.top_images)
            )
        return composite(human_view(frame, self.view), diag, reason)

    def show_overlay(self, frame: np.ndarray | None) -> None:
        """Redraw the picture with `frame` (e.g. the saliency overlay) as its camera tile."""
        diag, reason = self._last
        self.image.image = self._composite(
            frame if frame is not None else self._camera_frame, diag, reason[0]
        )

    def update(
        self,
        images: dict[str, np.ndarray],
        diag: TerminationDiagnostics | None,
        reason: tuple[str, str] = ("not checking", "no check at this step"),
    ) -> None:
        frame = images.get(self.camera)
        if frame is None and images:  # a policy/env without that camera: show the first one
            frame = next(iter(images.values()))
        self._camera_frame = frame
        self._last = (diag, reason)
        self.image.image = self._composite(frame, diag, reason[0])
        self.caption.content = match_lines(diag, reason[1], self.no_image)


def thumbnails(images: np.ndarray, count: int = 8, side: int = 56) -> np.ndarray | None:
    """A strip of up to `count` of a task's success images (evenly spaced); None if there are none."""
    if len(images) == 0:
        return None
    picks = np.linspace(0, len(images) - 1, min(count, len(images))).round().astype(int)
    return np.concatenate([fit(images[i], side) for i in picks], axis=1)
