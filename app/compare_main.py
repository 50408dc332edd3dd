"""`vla-sct app --compare RUN_A [RUN_B] [--episodes ID_A ID_B]` and `vla-sct app --flips DIR [--row
ROW]`: the compare view and the flip view, on a page of their own (records only: nothing runs a
policy unless **Re-simulate** is pressed)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import tyro
import viser

from app.compare import AT_DIFFERENCE, AT_INTERVENTION, ComparePanel
from app.flip_view import FlipPanel
from sct_core.errors import VlaSctError
from sct_core.evaluation.flips import default_row, flip_grid, read_run_episodes
from sct_core.exposure import exposure_warning
from sct_core.preflight import check_port_free


@dataclass(frozen=True)
class CompareConfig:
    """Compare two evaluated episodes side by side, or see which episodes a row flipped."""

    compare: tuple[Path, ...] = ()
    """One or two `vla-sct eval` output (or result) folders: episode A from the first, B from the
    last."""
    episodes: tuple[str, ...] = ()
    """The episode ids of A and B (default: the first two episodes of one run, the first of each of two)."""
    flips: Path | None = None
    """An ablation folder: the (task x init state) grid of a row against the baseline."""
    row: str | None = None
    """With --flips: the row shown first (default: all, the row with every module)."""
    baseline: str = "none"
    """With --flips: the row the others are compared with (e.g. ab to see what C adds to A+B)."""
    host: str = "127.0.0.1"
    """Interface to serve the page on (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port of the page (0: any free port)."""

    def __post_init__(self) -> None:
        if (self.flips is None) == (not self.compare):
            raise ValueError("pass --compare RUN_A [RUN_B] or --flips DIR (one of them)")
        if len(self.compare) > 2:
            raise ValueError(f"--compare takes one or two folders, got {len(self.compare)}")
        if self.episodes and len(self.episodes) != 2:
            raise ValueError(f"--episodes takes two episode ids (A and B), got {len(self.episodes)}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")

    @property
    def runs(self) -> tuple[Path, Path]:
        if self.flips is not None:
            return self.flips, self.flips
        return self.compare[0], self.compare[-1]


def _line(episodes: list[dict], episode_id: str, folder: Path) -> dict:
    found = [e for e in episodes if e["episode_id"] == episode_id]
    if not found:
        raise ValueError(f"--episodes: no evaluated episode {episode_id!r} in {folder}")
    return found[0]


def first_pair(
    cfg: CompareConfig, panel: ComparePanel, flips: FlipPanel | None
) -> tuple[dict, dict, int | str]:
    """The pair shown at the start (ValueError for an unknown --episodes id): a flip cell where the
    row's SCT first acted, any other pair where the two episodes' actions first differ."""
    eps_a, eps_b = panel.episodes
    if cfg.episodes:
        a, b = _line(eps_a, cfg.episodes[0], cfg.runs[0]), _line(eps_b, cfg.episodes[1], cfg.runs[1])
        return a, b, AT_DIFFERENCE
    if flips is not None:
        cells = sorted(flips.grid.cells, key=lambda c: c.cls in ("no intervention", "error"))
        if cells:
            return cells[0].baseline, cells[0].row, AT_INTERVENTION
    if cfg.runs[0] == cfg.runs[1]:
        if len(eps_a) < 2:
            raise ValueError(f"{cfg.runs[0]} holds one evaluated episode: nothing to compare it with")
        return eps_a[0], eps_a[1], AT_DIFFERENCE
    return eps_a[0], eps_b[0], AT_DIFFERENCE


@dataclass
class ComparePage:
    compare: ComparePanel
    flips: FlipPanel | None


def build(
    server: viser.ViserServer, cfg: CompareConfig, pair: tuple[dict, dict] | None = None
) -> ComparePage:
    """The page; it opens `pair` (two JSONL lines of the runs, e.g. picked on the `--from` page)
    at their first difference, else the pair `first_pair` names."""
    gui = server.gui
    gui.configure_theme(control_layout="fixed", control_width="large", dark_mode=False, show_logo=False)
    flips_folder = gui.add_folder("Flips", expand_by_default=True) if cfg.flips is not None else None
    with gui.add_folder("Compare", expand_by_default=True):
        panel = ComparePanel(server, cfg.runs)
    flips = None
    if flips_folder is not None:
        with flips_folder:
            flips = FlipPanel(server, cfg.flips, panel, cfg.row, cfg.baseline)
    a, b, step = (*pair, AT_DIFFERENCE) if pair is not None else first_pair(cfg, panel, flips)
    panel.open_pair(a, b, step)
    return ComparePage(panel, flips)


def check(cfg: CompareConfig) -> None:
    """Before the server starts: the folders, the episode ids, the row (ValueError, one line)."""
    episodes = [read_run_episodes(r) for r in cfg.runs]
    for eps, run, eid in zip(episodes, cfg.runs, cfg.episodes, strict=False):  # no --episodes: none to check
        _line(eps, eid, run)
    if cfg.flips is not None:
        try:
            flip_grid(episodes[0], cfg.row or default_row(episodes[0], cfg.baseline), cfg.baseline)
        except ValueError as exc:
            raise ValueError(f"--flips {cfg.flips}: {exc}; pick them with --row ROW --baseline ROW") from None


@contextlib.contextmanager
def serve(cfg: CompareConfig, pair: tuple[dict, dict] | None = None) -> Iterator[tuple[ComparePage, str]]:
    """The page on `cfg.host:cfg.port` (0: a free one), showing `pair` first if given (`build`);
    yields it and its URL, stops it on exit."""
    check_port_free(cfg.host, cfg.port)
    server = viser.ViserServer(host=cfg.host, port=cfg.port, label="vla-sct compare", verbose=False)
    page = None
    try:
        page = build(server, cfg, pair)
        yield page, f"http://{cfg.host}:{server.get_port()}"
    finally:
        if page is not None:
            page.compare.close()
        server.stop()


def compare_main(argv: list[str], prog: str) -> int:
    """`vla-sct app --compare ...` / `--flips ...` (routed here by `app.main.main`)."""
    try:
        cfg = tyro.cli(CompareConfig, args=argv, prog=prog)
        check(cfg)
    except VlaSctError:
        raise
    except (ValueError, OSError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    warning = exposure_warning(cfg.host, "this page")
    if warning:
        print(f"{prog}: warning: {warning}", file=sys.stderr)
    try:
        with serve(cfg) as (_page, url), contextlib.suppress(KeyboardInterrupt):
            print(f"vla-sct app: open {url}  (Ctrl+C to quit)", flush=True)
            while True:
                time.sleep(1.0)
    except KeyboardInterrupt:
        return 130
    return 0
