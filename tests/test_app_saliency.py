"""The saliency toggle on a real app (viser server, tiny VLA, embedded benchmark)."""

from __future__ import annotations

import numpy as np

from app.images import SIDE, fit
from app.main import AppConfig, serve
from sct_core.policies.spec import PolicySpec
from sct_core.stack import RunSpec


def camera_tile(app) -> np.ndarray:
    return np.asarray(app.view.page.images.image.image)[:, :SIDE].astype(int)


def test_saliency_overlays_the_camera_for_the_chosen_dimension(tmp_path):
    run = RunSpec(policy=PolicySpec(name="tinyvla"), record="none", memory=tmp_path / "m.npz")
    with serve(AppConfig(run=run, port=0)) as (app, _):
        page = app.view.page
        box, dim = page.saliency
        app.step()
        plain = camera_tile(app)
        np.testing.assert_array_equal(
            plain, fit(app.episode.records[-1].images["agentview"], SIDE).astype(int)
        )
        box.value = True  # as a click in the browser: the callback runs
        app.wait_idle()
        app.step()
        frame = fit(app.episode.records[-1].images["agentview"], SIDE).astype(int)
        shown_x = camera_tile(app)
        assert np.abs(shown_x - frame).mean() > 10  # a heat map over the frame, not the frame
        dim.value = "gripper"
        app.wait_idle()
        shown_g = camera_tile(app)
        assert np.abs(shown_g - shown_x).mean() > 1  # another dimension, another map
        box.value = False
        app.wait_idle()
        np.testing.assert_array_equal(camera_tile(app), frame)  # off: the plain frame again


def test_saliency_is_refused_with_the_reason_for_a_policy_without_a_model(tmp_path):
    run = RunSpec(record="none", memory=tmp_path / "m.npz")  # the scripted stand-in
    with serve(AppConfig(run=run, port=0)) as (app, _):
        app.set_saliency(True, 0)
        app.wait_idle()
        assert not app.saliency.on
        assert "saliency needs a local torch policy" in app.view.page.outcome.content
        app.step()
        np.testing.assert_array_equal(
            camera_tile(app), fit(app.episode.records[-1].images["agentview"], SIDE).astype(int)
        )
