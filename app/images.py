"""Camera image next to the top-3 nearest success memories (paper Sec. 2.3) with their scores."""

from __future__ import annotations

import numpy as np
import viser

from sct_core.records import TerminationDiagnostics

TOP_K = 3
THUMB = 112  # memory thumbnails are shown at half the camera size


def placeholder(size: int) -> np.ndarray:
    """A light grey tile shown where there is no memory match yet."""
    return np.full((size, size, 3), 225, dtype=np.uint8)


def match_caption(rank: int, memory_index: int, score: float, tau: float) -> str:
    verdict = "above τ" if score > tau else "below τ"
    return f"#{rank + 1} memory {memory_index}: S = {score:.3f} ({verdict})"


def thumbnail(image: np.ndarray, size: int = THUMB) -> np.ndarray:
    """Nearest-neighbour downscale to at most `size` px on the long side (cheap, no dependency)."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    step = max(1, int(np.ceil(max(img.shape[:2]) / size)))
    return np.ascontiguousarray(img[::step, ::step, :3]).astype(np.uint8)


class ImagesView:
    """The camera feed and the memory matches; re-encodes a thumbnail only when its match changes."""

    def __init__(self, server: viser.ViserServer, camera: str = "agentview"):
        self.camera = camera
        gui = server.gui
        self.camera_image = gui.add_image(placeholder(224), label=f"camera: {camera}", format="jpeg")
        self.caption = gui.add_markdown("**Nearest success memories** (termination, Pearson)")
        self.matches = [
            gui.add_image(placeholder(THUMB), label=f"#{k + 1}: no match yet", format="jpeg")
            for k in range(TOP_K)
        ]
        self._shown: list[int] = [-1] * TOP_K

    def set_camera(self, images: dict[str, np.ndarray]) -> None:
        image = images.get(self.camera)
        if image is None and images:
            self.camera, image = next(iter(images.items()))
            self.camera_image.label = f"camera: {self.camera}"
        if image is not None:
            self.camera_image.image = image

    def set_matches(self, diag: TerminationDiagnostics | None) -> None:
        top = tuple(diag.top) if diag is not None else ()
        images = tuple(diag.top_images) if diag is not None else ()
        for k, handle in enumerate(self.matches):
            if k < len(top):
                index, score = top[k]
                handle.label = match_caption(k, int(index), float(score), float(diag.threshold))
                if self._shown[k] != int(index) and k < len(images):
                    handle.image = thumbnail(images[k])
                    self._shown[k] = int(index)
            else:
                # viser skips unchanged properties, so re-assigning the label each step is free.
                why = "no match" if diag is not None else "module C off or too early"
                handle.label = f"#{k + 1}: {why}"
                if self._shown[k] != -1:
                    handle.image = placeholder(THUMB)
                    self._shown[k] = -1
