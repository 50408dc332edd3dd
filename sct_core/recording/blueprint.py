"""The layout a recording opens in: cameras and the nearest success match, the 3-D scene with
both end-effector paths, and the score and action time series."""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from sct_core.recording import entities as E


def _whole_past(timeline: str) -> rrb.VisibleTimeRange:
    """Everything from the start up to the time cursor: how the per-step path segments add up."""
    return rrb.VisibleTimeRange(
        timeline, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
    )


def default_blueprint(
    camera_names: tuple[str, ...] | list[str], view_point: tuple[np.ndarray, np.ndarray] | None = None
) -> rrb.Blueprint:
    """The layout; `view_point` (eye, target) aims the 3-D view (default: Rerun fits the scene)."""
    eye = None if view_point is None else rrb.EyeControls3D(position=view_point[0], look_target=view_point[1])
    images = [rrb.Spatial2DView(origin=E.camera_entity(c), name=c) for c in camera_names]
    images.append(rrb.Spatial2DView(origin=E.NEAREST_SUCCESS, name="nearest success"))
    scene = rrb.Spatial3DView(
        origin=E.WORLD,
        name="scene: executed (orange) vs bare policy (blue)",
        time_ranges=[_whole_past(E.STEP), _whole_past(E.SIM_TIME)],
        eye_controls=eye,
    )
    scores = rrb.Vertical(
        rrb.TimeSeriesView(origin=E.SCORES_TRAJECTORY, name="trajectory scores"),
        rrb.TimeSeriesView(origin=E.SCORES_QUALITY, name="quality vs threshold"),
        rrb.TimeSeriesView(origin=E.TERMINATION, name="termination: best score vs tau"),
        rrb.TimeSeriesView(origin=E.LWME, name="LWME n_eff, support"),
        rrb.TimeSeriesView(origin=E.STATUS, name="gate / perturbed / stop / goal, gripper opening"),
    )
    # one plot of all 14 action series (each view costs ~8 KB of blueprint in every file); the
    # legend toggles series, e.g. to compare one dimension's original and final
    actions = rrb.TimeSeriesView(origin=E.ACTIONS, name="actions: original vs final per dimension")
    text = rrb.Tabs(
        rrb.TextLogView(origin=E.EVENTS, name="events"),
        rrb.TextDocumentView(origin=E.OVERVIEW, name="episode"),
    )
    left = rrb.Vertical(rrb.Horizontal(*images), scene, text, row_shares=[2, 3, 1])
    right = rrb.Tabs(scores, actions, name="series")
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=True)
