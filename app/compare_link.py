"""The `--from` page's way into the compare view: the page `vla-sct app --compare DIR --episodes A B`
serves (`app.compare_main`), started in this process on a free port of the app's host at the first
request and reused after it; every later pair opens through `ComparePanel.open_pair`, as a cell of
the flip view opens its pair. Each pair opens at the step where its executed actions first differ."""

from __future__ import annotations

import contextlib
import html
import threading
from pathlib import Path

from app.compare import AT_DIFFERENCE
from app.compare_main import CompareConfig, ComparePage, serve


def link_html(url: str, port: int) -> str:
    """A link to the compare page. Its address is made in the browser from the host name this page
    was reached by (the app may listen on 0.0.0.0, or be reached by another name), `url` is the
    fallback; viser's HTML runs no scripts, but an `onclick` attribute runs."""
    return (
        "<div style='font-size:0.8em;padding:0 1em 0 0.75em'>"
        f"<a class='compare-link' href='{html.escape(url)}/' target='_blank' rel='noopener' "
        f"onclick=\"this.href=location.protocol+'//'+location.hostname+':{port}/'\">"
        f"open the compare view</a> (a page of its own, on port {port})</div>"
    )


class CompareLink:
    """One compare page per `--from` page; `open` is called from the session's loop thread,
    `close` when the app closes."""

    def __init__(self, folder: Path, host: str):
        self.folder, self.host = Path(folder), host
        self.page: ComparePage | None = None
        self.url: str | None = None
        self._stack = contextlib.ExitStack()
        self._lock = threading.Lock()

    def open(self, line_a: dict, line_b: dict) -> str:
        """Show episode A against episode B (two lines of the folder) on the compare page, starting
        it if needed; returns its URL."""
        with self._lock:
            if self.page is None:
                cfg = CompareConfig(compare=(self.folder,), host=self.host, port=0)
                self.page, self.url = self._stack.enter_context(serve(cfg, (line_a, line_b)))
            else:
                self.page.compare.open_pair(line_a, line_b, AT_DIFFERENCE)
            return self.url

    @property
    def port(self) -> int:
        return int(self.url.rsplit(":", 1)[1]) if self.url else 0

    def close(self) -> None:
        with self._lock:
            self._stack.close()
            self.page, self.url = None, None
