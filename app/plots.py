"""uPlot time series: the trajectory and termination scores with their thresholds, and the
policy's original against the final (sent) action along a chosen dimension."""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as uplot

from app.history import ACTION_NAMES, History

SCORE_STYLE = {
    "efficiency": ("#1f77b4", ()),
    "stability": ("#2ca02c", ()),
    "smoothness": ("#9467bd", ()),
    "quality": ("#000000", ()),
    "quality threshold": ("#000000", (6.0, 4.0)),
    "termination S_max": ("#d62728", ()),
    "tau": ("#d62728", (6.0, 4.0)),
}


def _series(label: str, stroke: str, dash: tuple[float, ...] = ()) -> uplot.Series:
    kw = {"label": label, "stroke": stroke, "width": 2.0}
    if dash:
        kw["dash"] = dash
    return uplot.Series(**kw)


def plot_data(x: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """uPlot data with at least two x values: viser 1.1.1's chart, once given empty data, stays
    blank through later updates, so short series are padded with NaN (drawn as nothing)."""
    x = np.asarray(x, dtype=np.float64)
    ys = tuple(np.asarray(y, dtype=np.float64) for y in ys)
    if len(x) >= 2:
        return (x, *ys)
    start = float(x[0]) if len(x) else 0.0
    pad = 2 - len(x)
    return (np.array([start, start + 1.0]), *(np.r_[y, np.full(pad, np.nan)] for y in ys))


class PlotsView:
    def __init__(self, server: viser.ViserServer):
        gui = server.gui
        empty = np.zeros(0)  # padded to two points by plot_data
        score_series = (uplot.Series(label="step"),) + tuple(
            _series(name, color, dash) for name, (color, dash) in SCORE_STYLE.items()
        )
        self.scores = gui.add_uplot(
            data=plot_data(empty, *(empty,) * (len(score_series) - 1)),
            series=score_series,
            title="Scores and thresholds",
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(range=(0.0, 1.0))},
            aspect=1.6,
        )
        self.dimension = gui.add_dropdown("Action dimension", ACTION_NAMES, initial_value="dx")
        self.actions = gui.add_uplot(
            data=plot_data(empty, empty, empty),
            series=(
                uplot.Series(label="step"),
                _series("original", "#7f7f7f", (6.0, 4.0)),
                _series("final", "#ff7f0e"),
            ),
            title="Original vs final action",
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(range=(-1.05, 1.05))},
            aspect=1.6,
        )
        self._history: History | None = None
        self.dimension.on_update(lambda _: self._history is not None and self.update(self._history))

    def update(self, history: History) -> None:
        self._history = history
        steps = np.asarray(history.steps, dtype=np.float64)
        series = history.score_series()
        self.scores.data = plot_data(steps, *(series[name] for name in SCORE_STYLE))
        original, final = history.action_series(ACTION_NAMES.index(self.dimension.value))
        self.actions.data = plot_data(steps, original, final)
