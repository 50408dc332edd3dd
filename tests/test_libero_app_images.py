"""The app's camera picture on LIBERO (issue 24 item 5): the policy sees OpenVLA's frame (the camera
view mirrored left-right), the person sees the camera's own view, and the page says which is which."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from app.images import SIDE, TILE, ImagesView, composite, human_view
from sct_core.records import TerminationDiagnostics


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def _frame() -> np.ndarray:
    img = np.zeros((SIDE, SIDE, 3), np.uint8)
    img[:, : SIDE // 4] = (255, 0, 0)  # red on the policy frame's left
    return img


def test_mirrored_frames_are_shown_as_the_camera_sees_them(server):
    view = ImagesView(server)
    assert not view.policy.visible and "as a person sees it" not in view.image.label
    view.set_view("mirrored")
    assert view.policy.visible and "as a person sees it" in view.image.label
    assert "mirrored" in view.policy.label and "policy" in view.policy.label
    memory = _frame()
    diag = TerminationDiagnostics(0.5, 0, 0.9, top=((0, 0.5),), top_images=(memory,))
    view.update({"agentview": _frame()}, diag)
    shown = view.image.image
    camera_tile = shown[:, :SIDE].astype(int)
    assert camera_tile[:, -10:, 0].min() > 200 and camera_tile[:, :10, 0].max() < 60  # red now on the right
    memory_tile = shown[:TILE, SIDE : SIDE + TILE].astype(int)
    assert memory_tile[: TILE - 20, -5:, 0].min() > 200  # the memory image is flipped alike
    policy = view.policy.image.astype(int)
    assert policy[:, :5, 0].min() > 200 and policy[:, -5:, 0].max() < 60  # the policy's frame as it is
    # back on an env whose frames are the camera's own view: nothing is flipped
    view.set_view("camera")
    view.update({"agentview": _frame()}, None)
    np.testing.assert_array_equal(view.image.image, composite(_frame(), None))
    assert not view.policy.visible


def test_human_view_undoes_the_mirror_only():
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    np.testing.assert_array_equal(human_view(img, "mirrored"), img[:, ::-1])
    assert human_view(img, "camera") is img and human_view(None, "mirrored") is None


def _started(env: str, warmup_at_start: bool | None) -> list[str]:
    """What `app.main.started` does with an empty memory: the calls it makes on the session."""
    from types import SimpleNamespace

    from app.main import AppConfig, started
    from sct_core.memory import ExperienceMemory
    from sct_core.stack import RunSpec

    calls: list[str] = []
    session = SimpleNamespace(
        memory=ExperienceMemory(),
        memory_path=None,
        stack=SimpleNamespace(features=SimpleNamespace(dim=256)),
        needs_warm_up=lambda: True,
        warm_up_in_background=lambda: calls.append("warm-up"),  # beside the page (app.warmup_background)
        view=SimpleNamespace(show_note=lambda text: calls.append(f"note: {text}")),
    )
    suite = "libero_spatial" if env == "libero" else "spatial"
    run = RunSpec(env=env, suite=suite, warmup_episodes=4)  # the app's default
    cfg = AppConfig(run=run, port=0, warmup_at_start=warmup_at_start)
    assert started(cfg, session, None, "vla-sct app")
    return calls


def test_libero_opens_without_waiting_for_the_warm_up():
    assert _started("embedded", None) == ["warm-up"]  # seconds there: warmed at start, beside the page
    (note,) = _started("libero", None)  # minutes there: the page is usable at once and says why
    assert note.startswith("note: ") and "Warm up" in note and "Memory tab" in note
    assert _started("libero", True) == ["warm-up"]
