"""Gauges: why SCT acted at this step, as bars with threshold ticks plus gate and stop badges.

`gauge_rows(record, max_steps)` is pure (tested); `GaugesView` renders it as one HTML block and
keeps a few numbers as read-only fields that tests and the browser can read.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import viser

from sct_core.records import StepRecord, page_step

GOOD, BAD, NEUTRAL = "#2ca02c", "#d62728", "#8c9db5"  # neutral: not compared with anything


@dataclass(frozen=True)
class Gauge:
    label: str
    value: float  # NaN when unknown
    low: float
    high: float
    threshold: float | None  # drawn as a tick; NaN/None for none
    good_above: bool  # colour: green when value is on the good side of the threshold
    text: str

    @property
    def fraction(self) -> float:
        if not math.isfinite(self.value) or self.high <= self.low:
            return 0.0
        return min(1.0, max(0.0, (self.value - self.low) / (self.high - self.low)))

    @property
    def color(self) -> str:
        if self.threshold is None or not math.isfinite(self.value) or not math.isfinite(self.threshold):
            return NEUTRAL
        return GOOD if (self.value >= self.threshold) == self.good_above else BAD


def _fmt(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "—"


@dataclass(frozen=True)
class Thresholds:
    """What the gauges compare against: the recorded step's own values, or the current knobs
    (a knob moved while paused shows at once; it applies from the next step)."""

    quality: float
    tau: float
    weights: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)  # efficiency, stability, smoothness

    @classmethod
    def of(cls, record: StepRecord) -> Thresholds:
        t = record.termination
        return cls(float(record.quality_threshold), float(t.threshold) if t is not None else math.nan)


SUB_SCORES = ("efficiency", "stability", "smoothness")


def gauge_rows(record: StepRecord, max_steps: int, thresholds: Thresholds | None = None) -> list[Gauge]:
    """The gauges for one step. Only what is compared is coloured: quality against the quality
    threshold, S_max against τ; the sub-scores are neutral, labelled with their weight in the
    quality mean. Step is the page's (1-based) step against the limit."""
    th = thresholds or Thresholds.of(record)
    rows: list[Gauge] = []
    q = th.quality
    s = record.scores
    total = sum(th.weights) or 1.0
    for name, w in zip(SUB_SCORES, th.weights, strict=True):
        v = float(getattr(s, name)) if s is not None else math.nan
        rows.append(Gauge(f"{name} ×{w / total:.2f}", v, 0.0, 1.0, None, True, _fmt(v)))
    v = float(s.quality) if s is not None else math.nan
    rows.append(Gauge("quality", v, 0.0, 1.0, q, True, f"{_fmt(v)} / {q:.3f}"))
    t = record.termination
    best = float(t.best_score) if t is not None else math.nan
    tau = th.tau
    # Above τ means "stop": red marks the stop side so a premature stop stands out. Four digits
    # as in the stop event, so a value just below τ never reads as equal to it.
    rows.append(Gauge("S_max vs τ", best, 0.0, 1.0, tau, False, f"{_fmt(best, 4)} / {_fmt(tau, 4)}"))
    n_eff = float(record.lwme.n_eff) if record.lwme is not None else math.nan
    rows.append(
        Gauge(
            "LWME n_eff",
            n_eff,
            0.0,
            max(10.0, n_eff if math.isfinite(n_eff) else 0),
            None,
            True,
            _fmt(n_eff) if math.isfinite(n_eff) else "—",
        )
    )
    steps = page_step(record.step)
    rows.append(Gauge("step", float(steps), 0.0, float(max_steps), None, True, f"{steps} / {max_steps}"))
    return rows


def badges(record: StepRecord, gate_opened_at: int | None = None) -> list[tuple[str, str]]:
    """(text, colour) badges for the discrete state at this step; `gate_opened_at` is the page
    step the gate first opened in this episode (it closes again after the grasp phase)."""
    if record.gate_open:
        gate = ("gate open", BAD)
    elif gate_opened_at is not None:
        gate = (f"gate closed (was open from step {gate_opened_at})", "#7f7f7f")
    else:
        gate = ("gate closed", GOOD)
    out = [gate]
    if record.perturbed:
        out.append(("perturbed", "#ff7f0e"))
    if record.lwme is not None and not record.lwme.supported:
        out.append((f"no LWME support: {record.lwme.reason}", "#7f7f7f"))
    if record.stop:
        out.append(("STOP issued", BAD))
    if record.goal_holds:
        out.append(("goal holds", GOOD))
    return out


def render_html(rows: list[Gauge], badge_list: list[tuple[str, str]], note: str = "") -> str:
    parts = ['<div style="font-size:0.78em;line-height:1.3;padding:0 1em 0 0.75em">']
    if note:
        parts.append(f'<div style="color:#666">{html.escape(note)}</div>')
    for text, color in badge_list:
        parts.append(
            f'<span style="display:inline-block;padding:1px 6px;margin:0 4px 4px 0;border-radius:8px;'
            f'background:{color};color:white">{html.escape(text)}</span>'
        )
    # Fixed column widths: the side panel is narrow and the value column must never be clipped.
    parts.append('<table style="width:100%;border-collapse:collapse;table-layout:fixed">')
    parts.append('<col style="width:28%"><col style="width:38%"><col style="width:34%">')
    for g in rows:
        tick = ""
        if g.threshold is not None and math.isfinite(g.threshold) and g.high > g.low:
            left = 100.0 * min(1.0, max(0.0, (g.threshold - g.low) / (g.high - g.low)))
            tick = (
                f'<div style="position:absolute;left:{left:.1f}%;top:-2px;bottom:-2px;'
                'width:2px;background:#222"></div>'
            )
        bar = (
            f'<div style="position:relative;height:9px;background:#e6e6e6;border-radius:3px">'
            f'<div style="width:{100 * g.fraction:.1f}%;height:100%;background:{g.color};'
            'border-radius:3px"></div>'
            f"{tick}</div>"
        )
        parts.append(
            f'<tr><td style="white-space:nowrap;overflow:hidden">{html.escape(g.label)}</td>'
            f"<td>{bar}</td>"
            f'<td style="white-space:nowrap;text-align:right;padding-right:2px;font-family:monospace;'
            f'font-size:0.95em">'
            f"{html.escape(g.text)}</td></tr>"
        )
    parts.append("</table></div>")
    return "".join(parts)


class GaugesView:
    def __init__(self, server: viser.ViserServer):
        self.html = server.gui.add_html(render_html([], [], "no episode yet"))
        # A plain field as well: the step counter tests and scripts read back.
        self.step = server.gui.add_number("Step", 0, step=1, disabled=True)

    def update(
        self,
        record: StepRecord,
        max_steps: int,
        gate_opened_at: int | None = None,
        thresholds: Thresholds | None = None,
        note: str = "",
    ) -> None:
        self.html.content = render_html(
            gauge_rows(record, max_steps, thresholds), badges(record, gate_opened_at), note
        )
        self.step.value = page_step(record.step)

    def clear(self, note: str) -> None:
        self.html.content = render_html([], [], note)
        self.step.value = 0
