"""The layout a recording opens in: cameras and the nearest success match, the 3-D scene with
both end-effector paths, and the score and action time series."""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from sct_core.recording import entities as E

# The app's colours (app/scene.py, app/plots.py): executed path blue, bare estimate grey; quality
# and its threshold one hue (the threshold lighter: Rerun draws no dashes), S_max and τ another.
EXECUTED = (31, 119, 180)
BARE = (150, 150, 150)
QUALITY = ((8, 81, 156), (107, 174, 214))
TERMINATION = ((214, 39, 40), (252, 146, 114))
SUB_SCORES = ((158, 202, 225), (161, 217, 155), (188, 189, 220))
# gate_open, perturbed, stop, goal_holds, gripper opening: the 0/1 flags overlap, so the wider
# line is drawn under the narrower one and both stay visible
STATUS = ((214, 39, 40), (255, 127, 14), (20, 20, 20), (44, 160, 44), (150, 150, 150))
STATUS_WIDTHS = (6.0, 2.5, 2.0, 4.0, 1.5)
# per action dimension one hue: the policy's original light, the final (sent) action dark
ACTION_HUES = (
    ((158, 202, 225), (31, 119, 180)),
    ((161, 217, 155), (44, 160, 44)),
    ((252, 146, 114), (214, 39, 40)),
    ((188, 189, 220), (117, 107, 177)),
    ((253, 208, 162), (230, 85, 13)),
    ((199, 233, 192), (0, 109, 44)),
    ((200, 200, 200), (60, 60, 60)),
)
LEGEND = rrb.PlotLegend(corner=rrb.Corner2D.LeftTop)


def _lines(colors, widths=None) -> rr.SeriesLines:
    return rr.SeriesLines.from_fields(colors=list(colors), widths=None if widths is None else list(widths))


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
        name="scene: executed (blue) vs bare policy estimate (grey)",
        time_ranges=[_whole_past(E.STEP), _whole_past(E.SIM_TIME)],
        eye_controls=eye,
        overrides={
            E.PATH_EXECUTED: rr.LineStrips3D.from_fields(colors=[EXECUTED]),
            E.PATH_BARE: rr.LineStrips3D.from_fields(colors=[BARE]),
        },
    )

    def series(origin: str, name: str, colors, widths=None) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            origin=origin, name=name, plot_legend=LEGEND, overrides={origin: _lines(colors, widths)}
        )

    scores = rrb.Vertical(
        series(E.SCORES_TRAJECTORY, "trajectory scores", SUB_SCORES),
        series(E.SCORES_QUALITY, "quality vs threshold", QUALITY),
        series(E.TERMINATION, "termination: best score vs tau", TERMINATION),
        rrb.TimeSeriesView(origin=E.LWME, name="LWME n_eff, support", plot_legend=LEGEND),
        series(E.STATUS, "gate / perturbed / stop / goal, gripper opening", STATUS, STATUS_WIDTHS),
    )
    # one plot of all 14 action series (each view costs ~8 KB of blueprint in every file), grouped
    # by colour: one hue per dimension, original light and final dark; the legend toggles series
    actions = series(
        E.ACTIONS,
        "actions: original (light) vs final (dark) per dimension",
        [c for pair in ACTION_HUES for c in pair],
    )
    text = rrb.Tabs(
        rrb.TextLogView(origin=E.EVENTS, name="events"),
        rrb.TextDocumentView(origin=E.OVERVIEW, name="episode"),
    )
    left = rrb.Vertical(rrb.Horizontal(*images), scene, text, row_shares=[2, 3, 1])
    right = rrb.Tabs(scores, actions, name="series")
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=True)
